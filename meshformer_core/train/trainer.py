"""The training loop: Adam, cosine schedule with warm-up, bf16 autocast where supported, DDP
across torchrun processes, checkpoints with optimizer state, bit-for-bit resume on CPU, JSONL
metrics and periodic held-out evaluation against the visual hull of the same views.

Determinism: the model is initialised from `seed`; the sample order of epoch e is a permutation
drawn from (seed, e); the global batch of step s is positions s*B .. s*B+B-1 of that stream, split
into equal contiguous parts across the processes. Nothing else is random, so a resumed run (model,
optimizer and scheduler state restored) repeats the uninterrupted run exactly on CPU.
"""

import json
import logging
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from meshformer_core.data.dataset import SampleDataset, collate
from meshformer_core.formats import atomic
from meshformer_core.model.config import ModelConfig, get_config
from meshformer_core.model.meshformer import build_model, count_parameters
from meshformer_core.shared.errors import InputError
from meshformer_core.train.config import TrainConfig
from meshformer_core.train.distributed import World, barrier, init_world, mean_over_world, shutdown
from meshformer_core.train.losses import perceptual_module
from meshformer_core.train.objective import ObjectiveConfig, TrainingModule

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay from 1 to min_lr_ratio at max_steps."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    t = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.max_steps - cfg.warmup_steps))
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))


def batch_indices(step: int, cfg: TrainConfig, count: int, world: World) -> list:
    """Dataset indices of this process's share of the global batch of `step`."""
    per = cfg.batch_size // world.size
    out = []
    for j in range(world.rank * per, (world.rank + 1) * per):
        g = step * cfg.batch_size + j
        perm = np.random.default_rng([cfg.seed, g // count]).permutation(count)
        out.append(int(perm[g % count]))
    return out


def data_folders(root) -> tuple:
    """(training folder, held-out folder or None) of a data root."""
    root = Path(root)
    if (root / "train").is_dir():
        held = root / "heldout"
        return root / "train", held if held.is_dir() else None
    if not root.is_dir():
        raise InputError(f"data folder not found: {root}", "make one with `meshformer data procedural`")
    return root, None


def _autocast(cfg: TrainConfig, device: torch.device):
    use = cfg.precision == "bf16" or (cfg.precision == "auto" and device.type == "cuda"
                                      and torch.cuda.is_bf16_supported())
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=use)


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def save_checkpoint(path: Path, model, optimizer, scheduler, step: int, cfg: TrainConfig,
                    model_cfg: ModelConfig) -> None:
    """Atomically write model, optimizer and scheduler state, the step and both configs."""
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
             "scheduler": scheduler.state_dict(), "step": step, "train_config": asdict(cfg),
             "model_config": model_cfg.to_dict()}
    with atomic.replaced_file(path) as staged:
        torch.save(state, staged)


class Trainer:
    """Builds everything from a TrainConfig; `run()` trains and returns the final step."""

    def __init__(self, cfg: TrainConfig, model_cfg: Optional[ModelConfig] = None):
        self.cfg = cfg
        self.world = init_world(cfg.device)
        if cfg.batch_size % self.world.size:
            raise InputError(f"batch size {cfg.batch_size} does not split over {self.world.size} "
                             "processes", "use a multiple of the number of processes")
        self.model_cfg = model_cfg or get_config(cfg.model)
        train_dir, self.heldout_dir = data_folders(cfg.data)
        self.dataset = SampleDataset(train_dir)
        torch.manual_seed(cfg.seed)
        self.model = build_model(self.model_cfg).to(self.world.device)
        self.module = TrainingModule(self.model, ObjectiveConfig(render_res=cfg.render_res),
                                     perceptual_module(cfg.perceptual_weights))
        self.module.to(self.world.device)
        self.ddp = self.module
        if self.world.size > 1:
            from torch.nn.parallel import DistributedDataParallel
            ids = [self.world.device.index] if self.world.device.type == "cuda" else None
            self.ddp = DistributedDataParallel(self.module, device_ids=ids,
                                               find_unused_parameters=True)
        params = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(params, lr=cfg.lr)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: lr_factor(s, cfg))
        self.out = Path(cfg.out)
        self.step = 0
        if self.world.main:
            self.out.mkdir(parents=True, exist_ok=True)
        barrier(self.world)
        if cfg.resume and (self.out / CHECKPOINT).exists():
            self._resume(self.out / CHECKPOINT)

    def _resume(self, path: Path) -> None:
        state = torch.load(path, map_location=self.world.device, weights_only=False)
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = int(state["step"])
        log.info("resumed from %s at step %d", path, self.step)

    def _log(self, record: dict) -> None:
        if self.world.main:
            with open(self.out / METRICS, "a") as f:
                f.write(json.dumps(record) + "\n")

    def train_step(self) -> dict:
        """One optimisation step on this step's global batch; returns its logged record."""
        started = time.perf_counter()
        items = [self.dataset[i] for i in batch_indices(self.step, self.cfg, len(self.dataset), self.world)]
        batch = _to_device(collate(items), self.world.device)
        self.module.train()
        with _autocast(self.cfg, self.world.device):
            loss, terms = self.ddp(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        record = {"kind": "train", "step": self.step,
                  "loss": mean_over_world(float(loss.detach()), self.world),
                  **{k: mean_over_world(v, self.world) for k, v in terms.items()},
                  "grad_norm": float(grad_norm), "lr": lr,
                  "step_s": time.perf_counter() - started}
        return record

    def save(self) -> None:
        if self.world.main:
            save_checkpoint(self.out / CHECKPOINT, self.model, self.optimizer, self.scheduler,
                            self.step, self.cfg, self.model_cfg)
        barrier(self.world)

    def evaluate(self) -> Optional[dict]:
        """Held-out F-score / Chamfer of the network (and of the visual hull, computed once)."""
        if self.heldout_dir is None or not self.world.main:
            barrier(self.world)
            return None
        from meshformer_core.train.evaluate import evaluate_heldout, visual_hull_baseline

        held = SampleDataset(self.heldout_dir)
        count = min(self.cfg.eval_samples, len(held))
        baseline_path = self.out / "visual_hull.json"
        if not baseline_path.exists():
            baseline_path.write_text(json.dumps(visual_hull_baseline(held, count, self.cfg.eval_points)))
        self.model.eval()
        scores = evaluate_heldout(self.model, held, count, self.cfg.eval_points, self.world.device)
        record = {"kind": "eval", "step": self.step, **scores,
                  "visual_hull": json.loads(baseline_path.read_text())}
        self._log(record)
        barrier(self.world)
        return record

    def run(self) -> int:
        cfg, started = self.cfg, time.perf_counter()
        if self.world.main:
            log.info("model %s: %s parameters; %d training samples; world size %d on %s",
                     self.model_cfg.name, f"{count_parameters(self.model)['total']:,}",
                     len(self.dataset), self.world.size, self.world.device)
        if self.step == 0 and cfg.eval_every:
            self.evaluate()
        while self.step < cfg.max_steps:
            record = self.train_step()
            record["elapsed_s"] = time.perf_counter() - started
            self._log(record)
            if self.world.main:
                log.info("step %d loss %.4f (%.2f s)", self.step, record["loss"], record["step_s"])
            out_of_time = cfg.time_limit_s is not None and record["elapsed_s"] > cfg.time_limit_s
            out_of_time = mean_over_world(float(out_of_time), self.world) > 0
            if self.step % cfg.checkpoint_every == 0 or self.step == cfg.max_steps or out_of_time:
                self.save()
            if cfg.eval_every and (self.step % cfg.eval_every == 0 or self.step == cfg.max_steps
                                   or out_of_time):
                self.evaluate()
            if out_of_time:
                log.info("time limit reached at step %d", self.step)
                break
        shutdown(self.world)
        return self.step
