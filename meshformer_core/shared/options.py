"""The product's vocabulary and defaults, one definition for both sides of the wall: the CLI, the
pipeline and the add-on all read them from here (stdlib only).

Views are rendered at `RESOLUTION` pixels square with `SAMPLES` Cycles samples; the enhancement's
`ENHANCE_STRENGTH` is the weight of the normal term (Nehab's position weight lam = 1 - strength);
textures are `TEXTURE_SIZE` texels square.
"""

from dataclasses import dataclass

PRESETS = ("fast", "default", "high")
"""Names of the fit engine's presets (fit/config.py holds what each one sets)."""

DEFAULT_PRESET = "default"

ENGINES = ("fit", "network", "network+fit")
"""fit: the fields fitted to the views (no weights); network: the trained feed-forward model;
network+fit: the network's mesh refined by the fit engine's enhancement."""

DEFAULT_ENGINE = "fit"

RESOLUTION = 320
"""pixels: side of the square views the add-on renders and the engine is tuned for (Zero123++
tiles are 320 px)."""

SAMPLES = 16
"""Cycles samples per pixel of the add-on's renders (0.4 s a view on a laptop CPU)."""

ENHANCE_STRENGTH = 0.9
"""in (0, 1): weight of the normal term of the geometry enhancement; lam = 1 - strength."""

TEXTURE_SIZE = 1024
"""texels: side of the baked colour and normal maps."""

TEXTURE_SIZES = (256, 512, 1024, 2048, 4096)
"""The texture sizes offered in the add-on."""


@dataclass(frozen=True)
class LayoutFiles:
    """What one generator layout's import reads, for the add-on's pickers and its checks before
    a run (formats/layouts.py holds the whole convention; a test keeps the two in step)."""

    title: str
    """The generator's name as its authors write it."""
    folder: bool
    """True: one scene folder holds every view; False: grid images, colour [and normals]."""
    normals: str
    """Grid layouts: "required", "optional" or "none", the normal grid image."""
    orthographic: bool
    """True: orthographic views, whose width `--ortho-scale` may override."""


LAYOUT_FILES = {
    "wonder3d": LayoutFiles("Wonder3D", folder=True, normals="required", orthographic=True),
    "era3d": LayoutFiles("Era3D", folder=True, normals="required", orthographic=True),
    "unique3d": LayoutFiles("Unique3D", folder=False, normals="optional", orthographic=True),
    "mv-adapter": LayoutFiles("MV-Adapter", folder=False, normals="none", orthographic=True),
    "zero123pp": LayoutFiles("Zero123++ v1.2", folder=False, normals="required",
                             orthographic=False),
}

LAYOUTS = tuple(LAYOUT_FILES)
"""The generators' output layouts that `--layout` reads."""

TRANSFORMS_FILE = "transforms.json"
"""The view set's camera file, NeRF/Blender convention (DESIGN.md)."""

MIN_TARGET_FACES = 100
"""faces: the smallest face budget (`reconstruct --target-faces`) accepted; fewer faces cannot
hold a shape worth a normal map. 0 means no budget."""
