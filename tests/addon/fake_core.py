"""Stands in for `PYTHON -m meshformer_core ...` in the error-path tests.

Usage: fake_core.py MODE -m meshformer_core ARGS...; MODE is
  fail    report an error event with a hint and exit 2 (bad input)
  crash   no event: a traceback on stderr and exit 1 (an interpreter without the core's packages)
  slow    progress events every 0.05 s until killed
  replay  copy the folder $MESHFORMER_FAKE_RESULT (a real core's output) to the -o folder and
          report done: the add-on's import path without the core's minutes; its `preview`
          writes that folder's albedo.png as the picture
"""

import json
import os
import shutil
import sys
import time

mode = sys.argv[1]
if mode == "fail":
    print(json.dumps({"event": "progress", "stage": "load", "fraction": 0.0, "message": "reading"}))
    print(json.dumps({"event": "error", "message": "transforms.json: frame 3 has no image",
                      "hint": "render the views again"}))
    sys.exit(2)
if mode == "crash":
    sys.stderr.write("Traceback (most recent call last):\nModuleNotFoundError: No module named "
                     "'torch'\n")
    sys.exit(1)
if mode == "slow":
    step = 0
    while True:
        print(json.dumps({"event": "progress", "stage": "fine", "fraction": min(0.9, step / 1000),
                          "message": f"step {step}"}), flush=True)
        step += 1
        time.sleep(0.05)
if mode == "replay" and "preview" in sys.argv:
    out = sys.argv[sys.argv.index("-o") + 1]
    shutil.copyfile(os.path.join(os.environ["MESHFORMER_FAKE_RESULT"], "albedo.png"), out)
    sys.exit(0)
if mode == "replay":
    out = sys.argv[sys.argv.index("-o") + 1]
    print(json.dumps({"event": "progress", "stage": "fine", "fraction": 0.5, "message": "replay"}))
    shutil.copytree(os.environ["MESHFORMER_FAKE_RESULT"], out)
    print(json.dumps({"event": "done", "outputs": {"glb": os.path.join(out, "mesh.glb")}}))
    sys.exit(0)
sys.exit(f"unknown mode {mode}")
