"""The stdlib-only part of the core: the only modules `addon/` imports (Blender's Python has
neither torch nor, always, scipy). Nothing here may import numpy, torch or any other core package;
tests/test_wall.py checks it."""
