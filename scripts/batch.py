"""The batch entry point of a checkout: runs the extension's own addon/batch.py (see its
docstring and docs/ADDON.md for the options).

    blender -b --python scripts/batch.py -- --input DIR --out DIR [options]
    python scripts/batch.py --input DIR --out DIR ...          (with the `bpy` module installed)
"""

import importlib.util
import os

if __name__ == "__main__":
    HERE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "addon",
                        "batch.py")
    spec = importlib.util.spec_from_file_location("meshformer_batch_entry", HERE)
    entry = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(entry)
    entry.load_as_package(os.path.dirname(os.path.dirname(HERE))).run()
