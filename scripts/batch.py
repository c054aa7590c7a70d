"""The batch entry point of a checkout: runs the extension's own addon/batch.py (see its
docstring and docs/ADDON.md for the options).

    blender -b --python scripts/batch.py -- --input DIR --out DIR [options]
    python scripts/batch.py --input DIR --out DIR ...          (with the `bpy` module installed)

`checkout_batch()` is also how the benchmarks load the checkout as the add-on package.
"""

import importlib.util
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def checkout_batch():
    """The checkout's `addon.batch`, with the checkout imported as package `meshformer` (so
    `meshformer.addon.api` imports too); needs bpy."""
    spec = importlib.util.spec_from_file_location("meshformer_batch_entry",
                                                  os.path.join(ROOT, "addon", "batch.py"))
    entry = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(entry)
    return entry.load_as_package(ROOT)


if __name__ == "__main__":
    checkout_batch().run()
