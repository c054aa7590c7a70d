"""Meshes and PNG files shared by the format tests."""

import struct
import zlib

import numpy as np
import trimesh

from meshformer_core.geometry.mesh import Mesh
from meshformer_core.texture.uv import unwrap


def textured_mesh() -> Mesh:
    """An off-centre, squashed, UV-mapped icosphere with small textures (Z up world)."""
    sphere = trimesh.creation.icosphere(2)
    vertices, faces, uv, _ = unwrap(sphere.vertices * [1.0, 0.7, 0.5] + [0.3, -0.2, 0.4],
                                    sphere.faces)
    rng = np.random.default_rng(0)
    return Mesh(vertices, faces, uv=uv,
                albedo=rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
                normal_map=np.full((8, 8, 3), (128, 128, 255), dtype=np.uint8))


def _chunk(kind: bytes, body: bytes) -> bytes:
    """One PNG chunk: length, type, body, CRC."""
    return struct.pack(">I", len(body)) + kind + body + struct.pack(
        ">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def write_png16(path, pixels, filters=(0, 1, 2, 3, 4)):
    """Write pixels (h, w, c) uint16 as a 16-bit PNG, row r filtered with filters[r % len]."""
    h, w, c = pixels.shape
    raw = pixels.astype(">u2").view(np.uint8).reshape(h, w, 2 * c).astype(np.int32)
    rows = []
    for r in range(h):
        x = raw[r]
        a = np.concatenate([np.zeros((1, 2 * c), np.int32), x[:-1]])  # left pixel
        b = raw[r - 1] if r else np.zeros_like(x)  # pixel above
        ab = np.concatenate([np.zeros((1, 2 * c), np.int32), b[:-1]])
        p = a + b - ab
        pa, pb, pc = abs(p - a), abs(p - b), abs(p - ab)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, ab))
        kind = filters[r % len(filters)]
        pred = [0, a, b, (a + b) // 2, paeth][kind]
        rows.append(bytes([kind]) + ((x - pred) % 256).astype(np.uint8).tobytes())

    colour = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, colour,
                                                                        0, 0, 0))
                     + _chunk(b"IDAT", zlib.compress(b"".join(rows))) + _chunk(b"IEND", b""))


def write_huge_png16(path, side=12000, idat_bytes=10_000_000):
    """A small file whose header promises side x side 16-bit RGBA (1.1 GB of pixels): an IHDR
    and a few kB of compressed zeros."""
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 16, 6,
                                                                 0, 0, 0))
                     + _chunk(b"IDAT", zlib.compress(bytes(idat_bytes))) + _chunk(b"IEND", b""))
