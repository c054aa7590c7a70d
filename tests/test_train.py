"""Training (issue 4): gradients, dual marching cubes gradient, overfitting, DDP equivalence,
bit-for-bit resume, perceptual weights, schedule, plots and the network engine's plumbing."""

import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from meshformer_core.data.build import SampleOptions, build_procedural
from meshformer_core.data.dataset import SampleDataset, collate
from meshformer_core.geometry.extract import sparse_dual_marching_cubes
from meshformer_core.model.config import get_config
from meshformer_core.model.meshformer import build_model
from meshformer_core.shared.errors import InputError
from meshformer_core.train.losses import VGG16_LAYOUT, VGGPerceptual, perceptual_module
from meshformer_core.train.objective import ObjectiveConfig, TrainingModule
from meshformer_core.train.plot import plot_run
from meshformer_core.train.surface import ray_triangle_points
from meshformer_core.train.trainer import TrainConfig, Trainer, lr_factor

torch.set_num_threads(1)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_DATA = SampleOptions(image_size=32, sdf_res=16, occupancy_res=16, shape_resolution=40)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("samples")
    build_procedural(root / "train", 2, TINY_DATA, seed=3)
    build_procedural(root / "heldout", 1, TINY_DATA, seed=4)
    return root


def _config(data_dir, out, **changes) -> TrainConfig:
    base = dict(model="tiny", data=str(data_dir), out=str(out), max_steps=4, lr=3e-3, warmup_steps=1,
                eval_every=0, render_res=32, device="cpu", checkpoint_every=100)
    return TrainConfig(**{**base, **changes})


def _train_records(out) -> list:
    lines = open(os.path.join(out, "metrics.jsonl")).read().splitlines()
    return [r for r in map(json.loads, lines) if r["kind"] == "train"]


def _centre_sdf_head(model, batch) -> None:
    """Shift the SDF head's last bias so that the median predicted SDF is zero: a surface then
    exists (at initialisation the SDF has one sign), so the colour / normal MLPs are rendered."""
    with torch.no_grad():
        views = model.encode_views(batch["rgb"], batch["normal"], batch["c2w"], batch["fov_x"])
        occ = F.max_pool3d(batch["occupancy"][:, None].float(), 2)[:, 0] > 0.5
        feats = model.sparse_features(views, occ, batch["center"], batch["half"])
        lattice, points = model.lattice_points(feats, batch["center"], batch["half"])
        f = model.query(feats, points, lattice[:, 0], batch["center"], batch["half"])
        model.heads.sdf_mlp[-1].bias -= model.heads.sdf_mlp(f)[:, 0].median()


def test_gradient_reaches_every_parameter_group(data_dir):
    torch.manual_seed(0)
    module = TrainingModule(build_model(get_config("tiny")), ObjectiveConfig(render_res=32))
    batch = collate([SampleDataset(data_dir / "train")[0]])
    _centre_sdf_head(module.model, batch)
    loss, terms = module(batch)
    assert set(terms) == {"occupancy", "sdf", "colour_mse", "normal_mse"}
    loss.backward()
    groups = {}
    for name, p in module.model.named_parameters():
        if not p.requires_grad:
            assert name.endswith("mask_token")
            continue
        assert p.grad is not None, f"{name} is not connected to the loss"
        group = ".".join(name.split(".")[:2]) if name.startswith("heads") else name.split(".")[0]
        groups[group] = groups.get(group, 0.0) + float(p.grad.abs().sum())
    assert set(groups) == {"rgb_encoder", "normal_encoder", "voxelformer", "sparse_voxelformer",
                           "heads.sdf_mlp", "heads.colour_mlp", "heads.normal_mlp"}
    assert all(v > 0 for v in groups.values()), groups


def test_dual_marching_cubes_gradient_matches_finite_differences():
    r = 5
    axis = np.arange(r + 1)
    pts = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    values = np.linalg.norm(pts - 2.6, axis=1) - 1.7 + 0.05 * rng.normal(size=len(pts))
    sdf = torch.tensor(values, dtype=torch.float64, requires_grad=True)
    verts, faces = sparse_dual_marching_cubes(pts, sdf, np.zeros(3), 0.1)
    weights = torch.tensor(rng.normal(size=tuple(verts.shape)))
    (verts * weights).sum().backward()
    eps = 1e-6
    for i in rng.choice(np.flatnonzero(np.abs(values) < 1.0), size=12, replace=False):
        plus, minus = values.copy(), values.copy()
        plus[i] += eps
        minus[i] -= eps
        vp, fp = sparse_dual_marching_cubes(pts, plus, np.zeros(3), 0.1)
        vm, _ = sparse_dual_marching_cubes(pts, minus, np.zeros(3), 0.1)
        assert np.array_equal(fp, np.asarray(faces))
        fd = float(((vp - vm) * weights.numpy()).sum() / (2 * eps))
        assert sdf.grad[i].item() == pytest.approx(fd, rel=1e-4, abs=1e-7)


def test_surface_point_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    tri = torch.tensor(rng.normal(size=(4, 3, 3)) * 0.2 + [0, 0, -2.0], dtype=torch.float64,
                       requires_grad=True)
    dirs = F.normalize(tri.detach().mean(1) + torch.tensor(rng.normal(size=(4, 3)) * 0.01), dim=1)
    origin = torch.zeros(3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda t: ray_triangle_points(origin, dirs, t), (tri,))
    hit = ray_triangle_points(origin, dirs, tri)
    normal = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
    assert torch.allclose(((hit - tri[:, 0]) * normal).sum(1), torch.zeros(4, dtype=torch.float64), atol=1e-9)


def test_few_steps_overfit_two_procedural_shapes(data_dir, tmp_path):
    trainer = Trainer(_config(data_dir, tmp_path / "run", batch_size=2, max_steps=25, lr=5e-3))
    trainer.run()
    records = _train_records(tmp_path / "run")
    assert len(records) == 25

    def drop(term):
        first, last = (np.mean([r[term] for r in part]) for part in (records[:3], records[-3:]))
        return 1 - last / first

    assert drop("loss") > 0.2 and drop("sdf") > 0.4 and drop("occupancy") > 0.4, records[-1]


def test_resume_continues_bit_for_bit(data_dir, tmp_path):
    straight = Trainer(_config(data_dir, tmp_path / "a"))
    straight.run()
    interrupted = Trainer(_config(data_dir, tmp_path / "b"))
    interrupted.train_step()
    interrupted.train_step()
    interrupted.save()
    del interrupted
    resumed = Trainer(_config(data_dir, tmp_path / "b"))
    assert resumed.step == 2
    resumed.run()
    a, b = _train_records(tmp_path / "a"), _train_records(tmp_path / "b")
    assert [r["loss"] for r in a[2:]] == [r["loss"] for r in b]
    for (name, pa), pb in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(pa, pb), name
    state = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert state["step"] == 4 and state["optimizer"]["state"]


def test_two_process_gloo_equals_one_process(data_dir, tmp_path):
    common = ["--model", "tiny", "--data", str(data_dir), "--batch-size", "2", "--max-steps", "2",
              "--lr", "3e-3", "--warmup-steps", "1", "--eval-every", "0", "--render-res", "32",
              "--device", "cpu", "--threads", "1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                    "-m", "meshformer_core.train", *common, "--out", str(tmp_path / "ddp")],
                   check=True, cwd=ROOT, env=env, capture_output=True, timeout=300)
    Trainer(_config(data_dir, tmp_path / "one", batch_size=2, max_steps=2)).run()
    ddp, one = _train_records(tmp_path / "ddp"), _train_records(tmp_path / "one")
    assert len(ddp) == len(one) == 2
    for r2, r1 in zip(ddp, one):
        assert r2["loss"] == pytest.approx(r1["loss"], rel=1e-4)
        assert r2["sdf"] == pytest.approx(r1["sdf"], rel=1e-4)


def test_batch_must_split_over_processes(data_dir, tmp_path, monkeypatch):
    monkeypatch.setattr("meshformer_core.train.trainer.init_world",
                        lambda device: __import__("meshformer_core.train.distributed",
                                                  fromlist=["World"]).World(0, 0, 2))
    with pytest.raises(InputError):
        Trainer(_config(data_dir, tmp_path / "x", batch_size=3))


def test_perceptual_loss_from_a_local_vgg_file(tmp_path, caplog):
    layers, c = [], 3
    for v in VGG16_LAYOUT:
        if v == "M":
            layers.append(torch.nn.MaxPool2d(2))
        else:
            layers += [torch.nn.Conv2d(c, v, 3, padding=1), torch.nn.ReLU()]
            c = v
    torch.manual_seed(0)
    state = {f"features.{k}": v for k, v in torch.nn.Sequential(*layers).state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)  # torchvision files carry the classifier too
    path = tmp_path / "vgg16.pth"
    torch.save(state, path)
    vgg = VGGPerceptual(str(path))
    assert torch.equal(vgg.features[28].weight, state["features.28.weight"])
    x, y = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    assert torch.allclose(vgg(x, x), torch.zeros(2), atol=1e-6)
    assert (vgg(x, y) > 0).all()
    assert not any(p.requires_grad for p in vgg.parameters())
    with caplog.at_level(logging.WARNING):
        assert perceptual_module(None) is None
    assert "perceptual" in caplog.text
    module = TrainingModule(build_model(get_config("tiny")), ObjectiveConfig(), None)
    assert module.cfg.weights.colour_lpips == module.cfg.weights.normal_lpips == 0.0
    assert module.cfg.weights.colour_mse == 80 and module.cfg.weights.sdf == 8


def test_schedule_warms_up_then_decays_to_the_floor():
    cfg = TrainConfig(max_steps=100, warmup_steps=10, min_lr_ratio=0.1)
    assert lr_factor(0, cfg) == pytest.approx(0.1)
    assert lr_factor(9, cfg) == pytest.approx(1.0)
    assert lr_factor(10, cfg) == pytest.approx(1.0)
    assert lr_factor(55, cfg) == pytest.approx(0.55)
    assert lr_factor(100, cfg) == pytest.approx(0.1)


def test_evaluation_and_plot(data_dir, tmp_path):
    out = tmp_path / "run"
    Trainer(_config(data_dir, out, max_steps=2, eval_every=2, eval_samples=1, eval_points=2000)).run()
    lines = [json.loads(line) for line in open(out / "metrics.jsonl")]
    evals = [r for r in lines if r["kind"] == "eval"]
    assert [r["step"] for r in evals] == [0, 2]
    hull = evals[0]["visual_hull"]
    assert hull["count"] == 1 and hull["fscore"] > 0.5 and hull["chamfer"] > 0
    png = plot_run(out)
    assert png.stat().st_size < 150_000
    from PIL import Image
    assert Image.open(png).size == (900, 300)


def test_run_network_plumbing_from_a_checkpoint(data_dir, tmp_path, monkeypatch):
    """run_network from a checkpoint whose fields are replaced by an analytic sphere (r = 0.3),
    so that the mesh and the bakers (which query the MLPs) can be checked exactly."""
    from meshformer_core import inference
    from meshformer_core.geometry.mesh import Mesh
    from meshformer_core.texture.uv import unwrap
    from meshformer_core.train.evaluate import sample_views

    Trainer(_config(data_dir, tmp_path / "run", max_steps=1)).run()
    real_load = inference.load_network

    def sphere_network(path, device="cpu"):
        model = real_load(path, device)
        torch.nn.init.constant_(model.voxelformer.out[-1].bias, 20.0)  # every coarse voxel occupied
        model.query = lambda feats, points, batch, center, half: points
        model.heads.sdf = lambda f: ((f.norm(dim=1) - 0.3) / 0.0625).clamp(-1, 1)
        model.heads.colour = lambda f: torch.full_like(f, 0.25)
        model.heads.normal = lambda f: F.normalize(f, dim=1)
        return model

    monkeypatch.setattr(inference, "load_network", sphere_network)
    views = sample_views(SampleDataset(data_dir / "heldout")[0])
    stages = []
    out = inference.run_network(views, str(tmp_path / "run" / "checkpoint.pt"),
                                progress=lambda s, f, m: stages.append(s), texture_size=64)
    radius = np.linalg.norm(out.vertices, axis=1)
    assert len(out.faces) > 100 and np.abs(radius - 0.3).max() < 0.04  # lattice step 1/16
    assert stages == ["coarse", "fine", "extract", "enhance"]
    assert set(out.timings) == {"network", "enhance"} and out.warnings == []
    v, f, uv, _ = unwrap(out.vertices, out.faces)
    albedo = out.bake_albedo(Mesh(v, f, uv=uv))
    assert albedo.shape == (64, 64, 3) and np.all(albedo == 64)
    # The normal MLP is exactly radial, and so nearly the sphere mesh's own normal: the baked
    # tangent-space map is nearly flat (0, 0, 1) where the mesh's UV charts cover it.
    normal_map = out.bake_normal_map(Mesh(v, f, uv=uv))
    assert normal_map.shape == (64, 64, 3)
    assert np.median(normal_map[..., 2]) > 250 and np.median(np.abs(normal_map[..., :2] - 127.5)) < 8
