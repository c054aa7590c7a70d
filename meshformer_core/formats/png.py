"""Images in and out: PNG headers, the 16-bit PNG decoder, the PNG encoder.

Pillow reads 16-bit colour PNGs as 8-bit, so those are decoded here (`decode_png16`); every other
image goes through Pillow. An image's size is read from its header before any pixel is decoded
(`image_size`: a PNG's IHDR, Pillow's lazy open for other formats), and `read_image` refuses
images larger than MAX_SIDE pixels a side before decoding them, so a small file that would
decode to gigabytes is refused at once.
"""

import io
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from meshformer_core.shared.errors import InputError

SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Largest accepted image side in pixels: 8192^2 16-bit RGBA is 512 MiB of pixels and 1 GiB as
# float32 after decoding; the views the core is made for are 320 to 2048 pixels a side.
MAX_SIDE = 8192
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # PNG colour type -> channels (grey, RGB, grey+A, RGBA)
_READ_ERRORS = (OSError, ValueError, IndexError, zlib.error, struct.error, SyntaxError,
                Image.DecompressionBombError)


@dataclass(frozen=True)
class PngHeader:
    """The IHDR chunk of a PNG file: size in pixels, bits per sample, colour type, interlace."""

    width: int
    height: int
    depth: int
    colour: int
    interlace: int


def read_header(data: bytes) -> PngHeader:
    """The IHDR of PNG file contents (at least the first 33 bytes); ValueError if not a PNG."""
    if data[:8] != SIGNATURE or data[12:16] != b"IHDR" or len(data) < 33:
        raise ValueError("not a PNG file (no signature and IHDR)")
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data[16:29])
    return PngHeader(w, h, depth, colour, interlace)


def _unfilter(ftype: np.ndarray, data: np.ndarray) -> np.ndarray:
    """Undo PNG row filters.

    ftype (h,) uint8 filter type per row, data (h, w, bpp) uint8 filtered bytes -> (h, w, bpp)
    uint8. Each byte depends on its left, upper and upper-left neighbours, so all pixels of one
    anti-diagonal (row + col = t) are independent: h + w - 1 vectorised steps instead of a loop
    over every byte.
    """
    h, w, _ = data.shape
    out = np.zeros((h + 1, w + 1, data.shape[2]), dtype=np.int32)  # zero row and column pad
    x = data.astype(np.int32)
    for t in range(h + w - 1):
        r = np.arange(max(0, t - w + 1), min(h - 1, t) + 1)
        c = t - r
        a, b, ab = out[r + 1, c], out[r, c + 1], out[r, c]
        p = a + b - ab
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - ab)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, ab))
        ft = ftype[r][:, None]
        pred = np.select([ft == 1, ft == 2, ft == 3, ft == 4], [a, b, (a + b) >> 1, paeth], 0)
        out[r + 1, c + 1] = (x[r, c] + pred) & 255
    return out[1:, 1:].astype(np.uint8)


def decode_png16(data: bytes) -> np.ndarray:
    """Decode a non-interlaced 16-bit grey / grey-alpha / RGB / RGBA PNG -> (h, w, c) float32
    in [0, 1]. Raises ValueError on anything malformed (the caller names the file); the
    decompressed data is never allowed to grow past what the header's size needs."""
    header = read_header(data)
    channels = _CHANNELS.get(header.colour)
    if header.depth != 16 or channels is None or header.interlace:
        raise ValueError(f"unsupported 16-bit PNG (colour type {header.colour}, "
                         f"interlace {header.interlace})")
    pos, idat = len(SIGNATURE), []
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"IDAT":
            idat.append(data[pos + 8:pos + 8 + length])
        elif kind == b"IEND":
            break
        pos += 12 + length
    w, h = header.width, header.height
    row = 1 + w * channels * 2
    raw = np.frombuffer(zlib.decompressobj().decompress(b"".join(idat), h * row), dtype=np.uint8)
    if raw.size < h * row:
        raise ValueError("truncated image data")
    rows = raw.reshape(h, row)
    if rows[:, 0].max() > 4:
        raise ValueError("bad filter type")
    pixels = _unfilter(rows[:, 0], rows[:, 1:].reshape(h, w, channels * 2))
    big_endian = pixels.reshape(h, w, channels, 2).astype(np.uint32)
    return ((big_endian[..., 0] << 8) | big_endian[..., 1]).astype(np.float32) / 65535.0


def _missing(path: Path) -> InputError:
    return InputError(f"image file {path} not found",
                      "check the file_path / normal_path / mask_path entries of transforms.json")


def _unreadable(path: Path, exc) -> InputError:
    return InputError(f"cannot read image {path}: {exc}",
                      "re-save it as a PNG (8 or 16 bit, not interlaced)")


def image_size(path) -> tuple:
    """(width, height) in pixels of the image file at `path`, read from its header only (a
    PNG's IHDR, Pillow's lazy open otherwise): no pixel is decoded. InputError naming the file
    when it is missing or not an image."""
    path = Path(path)
    if not path.is_file():
        raise _missing(path)
    try:
        with path.open("rb") as f:
            start = f.read(33)
        if start[:8] == SIGNATURE:
            header = read_header(start)
            return header.width, header.height
        with Image.open(path) as im:
            return im.size
    except _READ_ERRORS as exc:
        raise _unreadable(path, exc) from exc


def check_side(size: tuple, path) -> None:
    """InputError unless both sides of `size` (w, h) are in [1, MAX_SIDE] pixels."""
    w, h = size
    if min(w, h) <= 0:
        raise InputError(f"{path} is {w}x{h} pixels: empty", "give images of at least 1x1 pixels")
    if max(w, h) > MAX_SIDE:
        raise InputError(f"{path} is {w}x{h} pixels, larger than the {MAX_SIDE} pixels a side "
                         "the core reads", f"scale the images down to at most {MAX_SIDE}x{MAX_SIDE}")


def read_image(path) -> np.ndarray:
    """Read an 8- or 16-bit PNG (or any image Pillow reads) -> (h, w, c) float32 in [0, 1],
    c = 1 (grey), 2 (grey, alpha), 3 (RGB) or 4 (RGBA). Its header is checked against MAX_SIDE
    before decoding. Raises InputError naming the file when it is missing, too large or
    unreadable."""
    path = Path(path)
    check_side(image_size(path), path)
    try:
        data = path.read_bytes()
        if data[:8] == SIGNATURE and read_header(data).depth == 16:
            return decode_png16(data)
        with Image.open(path) as im:
            im.load()
            if im.mode not in ("L", "LA", "RGB", "RGBA"):
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            arr = np.asarray(im, dtype=np.float32) / 255.0
    except _READ_ERRORS as exc:
        raise _unreadable(path, exc) from exc
    return arr.reshape(arr.shape[0], arr.shape[1], -1)


def png_bytes(image: np.ndarray) -> bytes:
    """PNG file contents of an (H, W, 3) or (H, W, 4) uint8 image."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def texture_pngs(mesh) -> dict:
    """The PNG file contents of the textures `mesh` maps: {"albedo"?: bytes, "normal"?: bytes}
    (none without UVs). Encoding is a good part of writing a mesh: a caller writing one mesh
    to several files encodes once and passes the result on."""
    if mesh.uv is None:
        return {}
    return {key: png_bytes(image) for key, image in (("albedo", mesh.albedo),
                                                      ("normal", mesh.normal_map))
            if image is not None}
