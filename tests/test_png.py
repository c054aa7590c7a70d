"""png: headers read without decoding, the 16-bit decoder, and images too large to decode."""

import struct
import time
import tracemalloc
import zlib

import numpy as np
import pytest
from PIL import Image

from meshformer_core.formats import png
from meshformer_core.shared.errors import InputError

from formats_util import write_huge_png16, write_png16


def test_sizes_come_from_the_header(tmp_path):
    write_png16(tmp_path / "a.png", np.zeros((6, 8, 4), np.uint16))
    Image.new("RGB", (5, 3)).save(tmp_path / "b.jpg")
    assert png.image_size(tmp_path / "a.png") == (8, 6)
    assert png.image_size(tmp_path / "b.jpg") == (5, 3)


def test_16_bit_pixels_round_trip_through_every_filter(tmp_path):
    pixels = np.random.default_rng(0).integers(0, 65536, (7, 5, 3)).astype(np.uint16)
    write_png16(tmp_path / "a.png", pixels, filters=(0, 1, 2, 3, 4))
    np.testing.assert_array_equal(np.round(png.read_image(tmp_path / "a.png") * 65535), pixels)


def test_a_huge_header_is_refused_before_decoding(tmp_path):
    write_huge_png16(tmp_path / "huge.png")
    assert (tmp_path / "huge.png").stat().st_size < 1_000_000
    tracemalloc.start()
    start = time.perf_counter()
    with pytest.raises(InputError) as info:
        png.read_image(tmp_path / "huge.png")
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "huge.png" in info.value.message and "12000x12000" in info.value.message
    assert str(png.MAX_SIDE) in info.value.hint
    assert seconds < 1.0 and peak < 50_000_000  # bytes: nothing near the 1.1 GB it promises


def test_image_data_longer_than_its_header_is_not_decompressed_past_it(tmp_path):
    write_png16(tmp_path / "a.png", np.zeros((2, 2, 4), np.uint16))
    data = (tmp_path / "a.png").read_bytes()
    header = png.read_header(data)
    assert (header.width, header.height, header.depth, header.colour) == (2, 2, 16, 6)
    # The same header over 50 MB of zeros: only the 2 rows it needs are inflated.
    body = zlib.compress(bytes(50_000_000))
    idat = struct.pack(">I", len(body)) + b"IDAT" + body + b"\0\0\0\0"
    tracemalloc.start()
    pixels = png.decode_png16(data[:33] + idat)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert pixels.shape == (2, 2, 4) and peak < 5_000_000
