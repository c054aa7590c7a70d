"""Settings of `meshformer train`, apart from the trainer so that the command line can build its
flags without importing torch (the fit engine's commands never need it)."""

from dataclasses import dataclass
from typing import Optional


@dataclass
class TrainConfig:
    """Settings of `meshformer train` (flags of the same names)."""

    model: str = "small"
    data: str = "data/procedural"   # DIR/train (+ DIR/heldout for evaluation), or DIR itself
    out: str = "runs/small"
    max_steps: int = 1000           # also the length of the cosine schedule
    batch_size: int = 1             # global: split across the processes
    lr: float = 3e-4
    warmup_steps: int = 20
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    seed: int = 0
    checkpoint_every: int = 50
    eval_every: int = 100           # 0 = no periodic evaluation
    eval_samples: int = 8
    eval_points: int = 20_000       # surface samples per mesh for F-score / Chamfer
    render_res: int = 64
    perceptual_weights: Optional[str] = None
    precision: str = "auto"         # auto (bf16 on CUDA with bf16 support) | fp32 | bf16
    time_limit_s: Optional[float] = None  # stop (with a checkpoint) after this much wall time
    device: str = "auto"
    resume: bool = True
