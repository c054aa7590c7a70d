"""`meshformer doctor`: what this interpreter can run (the add-on's "Check environment").

Versions come from the installed distributions' metadata (importlib.metadata) and modules are
found without being imported (importlib.util.find_spec): the doctor's own process never loads
bpy, mathutils or torch. What only a running torch can say (its threads, CUDA, whether a
checkpoint loads) is asked of a child process of the same interpreter, so a broken torch is
reported, not crashed on.
"""

import importlib.metadata
import importlib.util
import json
import os
import platform
import subprocess
import sys

# What the fit engine (and `enhance`) imports: the extension bundles all but numpy as wheels.
REQUIRED = ("numpy", "scipy", "PIL", "trimesh", "xatlas")
# What the network engines need on top (pyproject.toml's `network` extra).
NETWORK = ("torch",)
OPTIONAL = {
    "normal_position_combination": "reference C++ Nehab solver (benchmarks only)",
    "bpy": "Blender as a module (add-on tests, Blender-rendered benchmarks)",
}
TORCH_PROBE_TIMEOUT_S = 300  # importing torch and loading a large checkpoint on a slow disk
_CORE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Run by a child interpreter: torch's threads and CUDA, and the checkpoint argv[1] (if any).
_TORCH_PROBE = """
import json, sys
import torch
found = {"torch_threads": torch.get_num_threads(), "cuda": torch.cuda.is_available()}
if len(sys.argv) > 1:
    from meshformer_core import inference
    from meshformer_core.shared.errors import InputError
    try:
        model = inference.load_network(sys.argv[1])
    except InputError as error:
        found["error"] = error.message
    else:
        found["parameters"] = sum(p.numel() for p in model.parameters())
print(json.dumps(found))
"""


def _version(name: str):
    """The installed version of module `name` (from its distribution's metadata; "installed"
    for a module without one), or None when it cannot be found. Nothing is imported."""
    try:
        found = importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        return None
    for distribution in importlib.metadata.packages_distributions().get(name, [name]):
        try:
            return importlib.metadata.version(distribution)
        except importlib.metadata.PackageNotFoundError:
            continue
    return "installed"


def _origin(name: str):
    """The folder module `name` would be imported from (the site-packages or wheel folder), or
    None. Found without importing it."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen"):
        return None
    path = os.path.dirname(os.path.abspath(spec.origin))
    return os.path.dirname(path) if os.path.basename(path) == name else path


def _probe_torch(weights=None) -> dict:
    """What a child interpreter running torch reports (_TORCH_PROBE), or {"torch_error": ...}
    when it fails."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (_CORE_PARENT, env.get("PYTHONPATH")) if p)
    command = [sys.executable, "-c", _TORCH_PROBE] + ([os.path.abspath(weights)] if weights else [])
    try:
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env, timeout=TORCH_PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"torch_error": f"importing torch took over {TORCH_PROBE_TIMEOUT_S} s"}
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        return {"torch_error": lines[-1] if lines else f"exit code {done.returncode}"}
    return json.loads(done.stdout.strip().splitlines()[-1])


def check(weights=None) -> dict:
    """A JSON-able report; ``ok`` is False when a module the fit engine needs is missing or the
    given weights file does not exist or load; ``network_ok`` also needs a working torch."""
    from meshformer_core import __version__

    required = {name: _version(name) for name in REQUIRED}
    network = {name: _version(name) for name in NETWORK}
    report = {
        "meshformer_core": __version__,
        "python": sys.version.split()[0],
        "executable": sys.executable,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "required": required,
        "origins": {name: _origin(name) for name in (*REQUIRED, *NETWORK)},
        "network": network,
        "optional": {name: _version(name) for name in OPTIONAL},
        "missing": [name for name, version in required.items() if version is None],
        "network_missing": [name for name, version in network.items() if version is None],
    }
    weights_found = None
    if weights is not None:
        weights_found = {"path": os.path.abspath(weights), "exists": os.path.isfile(weights),
                         "loads": False}
        report["weights"] = weights_found
    if network["torch"]:
        probe = _probe_torch(weights if weights_found and weights_found["exists"] else None)
        report.update({k: v for k, v in probe.items() if k in ("torch_threads", "cuda",
                                                               "torch_error")})
        if weights_found and weights_found["exists"] and "torch_error" not in probe:
            if "error" in probe:
                weights_found["error"] = probe["error"]
            else:
                weights_found["loads"] = True
                weights_found["parameters"] = probe["parameters"]
    report["ok"] = not report["missing"] and report.get("weights", {}).get("loads", True)
    report["network_ok"] = report["ok"] and not report["network_missing"] and \
        "torch_error" not in report
    return report


def format_report(report: dict) -> str:
    """The report as lines for a person."""
    lines = [f"meshformer_core {report['meshformer_core']} on Python {report['python']} "
             f"({report['executable']})", f"platform: {report['platform']}, "
             f"{report['cpu_count']} CPUs, torch threads {report.get('torch_threads', '-')}, "
             f"CUDA {'yes' if report.get('cuda') else 'no'}"]
    for name, version in report["required"].items():
        where = f"  ({report['origins'][name]})" if version else ""
        lines.append(f"  {name:<28} {version or 'MISSING (the fit engine needs it)'}{where}")
    for name, version in report["network"].items():
        lines.append(f"  {name:<28} {version or 'not installed'}  (the network engines need it)")
    if "torch_error" in report:
        lines.append(f"  torch does NOT import: {report['torch_error']}")
    for name, version in report["optional"].items():
        lines.append(f"  {name:<28} {version or 'not installed'}  (optional: {OPTIONAL[name]})")
    if "weights" in report:
        w = report["weights"]
        state = ("NOT FOUND" if not w["exists"] else
                 f"loads ({w['parameters']:,} parameters)" if w["loads"] else
                 f"does NOT load: {w.get('error', 'torch missing or broken')}")
        lines.append(f"  weights {w['path']}: {state}")
    if report["ok"]:
        lines.append("ok")
    elif report["missing"]:
        lines.append("NOT ready: install what is missing above (the extension's zip for your "
                     "platform brings it; in a checkout: pip install -r requirements.txt)")
    else:
        lines.append("NOT ready: the weights file above does not load")
    return "\n".join(lines)
