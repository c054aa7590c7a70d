"""Reading rendered view sets back in tests (Blender's image loader: the 4.2 environment has
no PIL)."""

import json
import math
import os

import bpy
import numpy as np


def load_png(path):
    """(h, w, 4) float array of the stored values in [0, 1], row 0 at the top."""
    image = bpy.data.images.load(path, check_existing=False)
    image.colorspace_settings.name = 'Non-Color'
    w, h = image.size
    pixels = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    bpy.data.images.remove(image)
    return pixels.reshape(h, w, 4)[::-1]


def load_view_set(folder):
    with open(os.path.join(folder, "transforms.json")) as stream:
        transforms = json.load(stream)
    frames = []
    for frame in transforms["frames"]:
        rgba = load_png(os.path.join(folder, frame["file_path"]))
        normal = load_png(os.path.join(folder, frame["normal_path"]))
        frames.append({"rgb": rgba[..., :3], "mask": rgba[..., 3] > 0.5,
                       "normal": normal[..., :3] * 2.0 - 1.0, "normal_alpha": normal[..., 3],
                       "c2w": np.array(frame["transform_matrix"])})
    return transforms, frames


def project(points, c2w, transforms):
    """docs/ARCHITECTURE.md's pixel convention: (x, y) image coordinates and depth of world
    points (n, 3) in the camera `c2w` of a view set with `transforms` (its PERSPECTIVE
    `camera_angle_x` or its ORTHOGRAPHIC `ortho_scale`, and `w`, `h`)."""
    w, h = transforms["w"], transforms["h"]
    world_to_camera = np.linalg.inv(c2w)
    camera = points @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    depth = -camera[:, 2]
    if transforms.get("camera_model") == "ORTHOGRAPHIC":
        scale, divisor = w / transforms["ortho_scale"], 1.0
    else:
        scale, divisor = (w / 2) / math.tan(transforms["camera_angle_x"] / 2), depth
    x = w / 2 + scale * camera[:, 0] / divisor
    y = h / 2 - scale * camera[:, 1] / divisor
    return np.stack([x, y], axis=1), depth


def pixel_view_directions(c2w, transforms):
    """(h, w, 3) unit world directions along which each pixel centre sees (see `project`)."""
    w, h = transforms["w"], transforms["h"]
    if transforms.get("camera_model") == "ORTHOGRAPHIC":
        return np.broadcast_to(-np.asarray(c2w)[:3, 2], (h, w, 3))
    focal = (w / 2) / math.tan(transforms["camera_angle_x"] / 2)
    j, i = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    camera = np.stack([(j - w / 2) / focal, -(i - h / 2) / focal, -np.ones_like(j)], axis=-1)
    world = camera @ c2w[:3, :3].T
    return world / np.linalg.norm(world, axis=-1, keepdims=True)


def world_vertices(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    matrix = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]
