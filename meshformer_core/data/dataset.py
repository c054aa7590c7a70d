"""Loading the samples written by data.build for training and evaluation."""

from pathlib import Path

import numpy as np
import torch

from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared.errors import InputError


def sample_files(folder) -> list:
    """Sorted sample files (*.npz) of a folder; InputError when there are none."""
    files = sorted(Path(folder).glob("*.npz"))
    if not files:
        raise InputError(f"no samples (*.npz) in {folder}",
                         "make some with `meshformer data procedural OUT --count N` or `data build`")
    return files


class SampleDataset:
    """Samples of a folder as torch tensors.

    item i -> dict: rgb (m, 3, s, s) float32 [0, 1] on white; normal (m, 3, s, s) float32 unit world
    (zeros off the object); mask (m, s, s) bool; c2w (m, 4, 4) float32; fov_x () float32;
    sdf (r+1,)*3 float32 world units; occupancy (o,)*3 bool (o = 64 by default); center (3,); half ();
    mesh: the ground-truth Mesh (numpy, for metrics); name: file stem.
    """

    def __init__(self, folder):
        self.files = sample_files(folder)

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> dict:
        with np.load(self.files[index]) as z:
            data = {k: z[k] for k in z.files}
        normal = data["normal"].astype(np.float32) / 255.0 * 2 - 1
        normal *= data["mask"][..., None]
        colours = data["vertex_colors"]
        return {
            "rgb": torch.from_numpy(data["rgb"].astype(np.float32) / 255.0).permute(0, 3, 1, 2),
            "normal": torch.from_numpy(normal).permute(0, 3, 1, 2),
            "mask": torch.from_numpy(data["mask"]),
            "c2w": torch.from_numpy(data["c2w"].astype(np.float32)),
            "fov_x": torch.tensor(float(data["fov_x"])),
            "sdf": torch.from_numpy(data["sdf"].astype(np.float32)),
            "occupancy": torch.from_numpy(data["occupancy"]),
            "center": torch.from_numpy(data["center"].astype(np.float32)),
            "half": torch.tensor(float(data["half"])),
            "mesh": Mesh(data["vertices"], data["faces"],
                         vertex_colors=colours.astype(np.float32) / 255.0 if colours.any() else None),
            "name": self.files[index].stem,
        }


def collate(items: list) -> dict:
    """Stack a list of items into a batch (tensors get a leading batch axis; meshes and names
    stay lists)."""
    return {k: torch.stack([it[k] for it in items]) if torch.is_tensor(items[0][k])
            else [it[k] for it in items] for k in items[0]}
