"""`meshformer doctor`: what this interpreter can run (the add-on's "Check environment")."""

import importlib
import os
import platform
import sys

REQUIRED = ("numpy", "scipy", "PIL", "torch", "trimesh", "xatlas")
OPTIONAL = {
    "normal_position_combination": "reference C++ Nehab solver (benchmarks only)",
    "bpy": "Blender as a module (add-on tests, Blender-rendered benchmarks)",
}


def _version(name: str):
    """The version string of module `name`, or None when it does not import."""
    try:
        module = importlib.import_module(name)
    except Exception:  # a broken install counts as missing, whatever it raises
        return None
    return str(getattr(module, "__version__", "installed"))


def _check_weights(path: str, torch_ok: bool) -> dict:
    """Whether the checkpoint at `path` exists and loads as a network (the parameter count)."""
    found = {"path": os.path.abspath(path), "exists": os.path.isfile(path), "loads": False}
    if found["exists"] and torch_ok:
        from meshformer_core import inference
        from meshformer_core.errors import InputError
        try:
            model = inference.load_network(path)
        except InputError as error:
            found["error"] = error.message
        else:
            found["loads"] = True
            found["parameters"] = sum(p.numel() for p in model.parameters())
    return found


def check(weights=None) -> dict:
    """A JSON-able report; ``ok`` is False when a required module is missing or the given
    weights file does not exist."""
    from meshformer_core import __version__

    required = {name: _version(name) for name in REQUIRED}
    report = {
        "meshformer_core": __version__,
        "python": sys.version.split()[0],
        "executable": sys.executable,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "required": required,
        "optional": {name: _version(name) for name in OPTIONAL},
        "missing": [name for name, version in required.items() if version is None],
    }
    if required["torch"]:
        import torch
        report["torch_threads"] = torch.get_num_threads()
        report["cuda"] = torch.cuda.is_available()
    if weights is not None:
        report["weights"] = _check_weights(weights, torch_ok=bool(required["torch"]))
    report["ok"] = not report["missing"] and report.get("weights", {}).get("loads", True)
    return report


def format_report(report: dict) -> str:
    """The report as lines for a person."""
    lines = [f"meshformer_core {report['meshformer_core']} on Python {report['python']} "
             f"({report['executable']})", f"platform: {report['platform']}, "
             f"{report['cpu_count']} CPUs, torch threads {report.get('torch_threads', '-')}, "
             f"CUDA {'yes' if report.get('cuda') else 'no'}"]
    for name, version in report["required"].items():
        lines.append(f"  {name:<28} {version or 'MISSING (pip install -r requirements.txt)'}")
    for name, version in report["optional"].items():
        lines.append(f"  {name:<28} {version or 'not installed'}  (optional: {OPTIONAL[name]})")
    if "weights" in report:
        w = report["weights"]
        state = ("NOT FOUND" if not w["exists"] else
                 f"loads ({w['parameters']:,} parameters)" if w["loads"] else
                 f"does NOT load: {w.get('error', 'torch missing')}")
        lines.append(f"  weights {w['path']}: {state}")
    if report["ok"]:
        lines.append("ok")
    elif report["missing"]:
        lines.append("NOT ready: install what is missing above (pip install -r requirements.txt)")
    else:
        lines.append("NOT ready: the weights file above does not load")
    return "\n".join(lines)
