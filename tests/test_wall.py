"""The wall between the add-on and the core, read from the sources' syntax trees (not grep): the
core never imports bpy or mathutils (also not through importlib.import_module / __import__ with
a literal name); meshformer_core/shared imports only the standard library; the add-on imports
from the core only meshformer_core.shared, and never torch."""

import ast
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
CORE = ROOT / "meshformer_core"
ADDON = ROOT / "addon"
BLENDER = {"bpy", "mathutils", "bmesh", "gpu", "bl_math"}


def imported_modules(source: str, package: str):
    """(dotted module, line) of every import in `source`, a module of the dotted `package`:
    import statements, from-imports (relative ones resolved against the package; `from . import
    x` yields package.x) and importlib.import_module / __import__ calls with a literal name."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module
            if node.module is None:  # from . import x: the names are modules
                found += [(f"{module}.{alias.name}", node.lineno) for alias in node.names]
            else:
                found.append((module, node.lineno))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in ("import_module", "__import__"):
                found.append((node.args[0].value, node.lineno))
    return found


def _modules(folder: pathlib.Path, package: str):
    """(path, dotted package of the file, source) of every .py under folder."""
    for path in sorted(folder.rglob("*.py")):
        # A module's relative imports resolve against its folder's package (an __init__'s too).
        folders = path.relative_to(folder).parts[:-1]
        yield path, ".".join((package,) + folders), path.read_text(encoding="utf-8")


def core_violations(source, package):
    return [f"{module} (line {line})" for module, line in imported_modules(source, package)
            if module.split(".")[0] in BLENDER]


def shared_violations(source, package):
    return [f"{module} (line {line})" for module, line in imported_modules(source, package)
            if module.split(".")[0] not in sys.stdlib_module_names
            and not module.startswith("meshformer_core.shared")]


def addon_violations(source, package):
    bad = []
    for module, line in imported_modules(source, package):
        core = module.split(".meshformer_core", 1)[-1] if ".meshformer_core" in module else \
            (module[len("meshformer_core"):] if module.split(".")[0] == "meshformer_core" else None)
        if module.split(".")[0] == "torch" or (core is not None and not core.startswith(".shared")):
            bad.append(f"{module} (line {line})")
    return bad


@pytest.mark.parametrize("folder, package, rule", [
    (CORE, "meshformer_core", core_violations),
    (CORE / "shared", "meshformer_core.shared", shared_violations),
    (ADDON, "root.addon", addon_violations),
])
def test_the_wall_holds(folder, package, rule):
    files = list(_modules(folder, package))
    assert files
    broken = {str(path.relative_to(ROOT)): bad for path, dotted, source in files
              if (bad := rule(source, dotted))}
    assert broken == {}


def test_the_rules_catch_each_kind_of_breach():
    assert core_violations("import bpy", "meshformer_core") == ["bpy (line 1)"]
    assert core_violations("from mathutils import Matrix", "meshformer_core.geometry")
    assert core_violations("import importlib\nimportlib.import_module('bpy')", "meshformer_core")
    assert core_violations("__import__('mathutils.geometry')", "meshformer_core")
    assert core_violations("import numpy\nfrom . import cameras", "meshformer_core.geometry") == []
    assert shared_violations("import numpy as np", "meshformer_core.shared") == ["numpy (line 1)"]
    assert shared_violations("import json\nfrom . import errors\nfrom .layout import FOV_DEG",
                             "meshformer_core.shared") == []
    assert addon_violations("from ..meshformer_core.shared import layout", "root.addon") == []
    assert addon_violations("from ..meshformer_core import pipeline", "root.addon")
    assert addon_violations("from ..meshformer_core.fit import engine", "root.addon")
    assert addon_violations("from .. import meshformer_core", "root.addon")
    assert addon_violations("import torch", "root.addon")
    assert addon_violations("from meshformer_core.texture import bake", "root.addon")
