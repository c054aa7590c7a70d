"""formats/ knows no engine: no module of it imports (at any depth, read from the AST) the fit
engine, the network, the pipeline or the enhancement stage."""

import ast
import glob
import os

import pytest

FORMATS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                       "meshformer_core", "formats")
ENGINE = ("meshformer_core.fit", "meshformer_core.inference", "meshformer_core.pipeline",
          "meshformer_core.enhance", "meshformer_core.model", "meshformer_core.train",
          "torch", "bpy", "mathutils")


def _imports(path):
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module
            yield from (f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module":
            yield from (a.value for a in node.args if isinstance(a, ast.Constant))


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(FORMATS, "*.py"))),
                         ids=os.path.basename)
def test_no_format_module_imports_an_engine(path):
    bad = [name for name in _imports(path) if name.split(".")[0] in ("torch", "bpy", "mathutils")
           or any(name == e or name.startswith(e + ".") for e in ENGINE)]
    assert bad == [], f"{os.path.basename(path)} imports {bad}"
