"""The fit engine's settings: one documented FitConfig, presets named as the CLI and the add-on
name them, and no tunable left at module level in fit/."""

import ast
import dataclasses
import pathlib

from meshformer_core.fit import config
from meshformer_core.shared import options

FIT = pathlib.Path(config.__file__).parent


def test_every_field_has_a_docstring_below_it():
    tree = ast.parse((FIT / "config.py").read_text(encoding="utf-8"))
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "FitConfig").body
    documented = {field.target.id for field, after in zip(body, body[1:])
                  if isinstance(field, ast.AnnAssign) and isinstance(after, ast.Expr)
                  and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)}
    assert documented == {f.name for f in dataclasses.fields(config.FitConfig)}


def test_presets_are_the_shared_names_and_differ_where_documented():
    assert tuple(config.PRESETS) == options.PRESETS
    assert config.PRESETS[options.DEFAULT_PRESET] == config.FitConfig()
    fast, high = config.FAST, config.HIGH
    assert fast.coarse_resolution < config.DEFAULT.coarse_resolution and fast.rounds == 2
    assert (fast.enhance_passes, fast.enhance_iterations) == (4, 2)
    assert high.fine_factor == 3 and high.rounds == 4


def test_no_module_level_tunables_in_fit():
    """Module-level names in fit/ bound to numbers (or tuples / calls of them) would be tunables
    outside the config; only the presets (FitConfig instances made by replace) hold numbers."""
    loose = []
    for path in sorted(FIT.glob("*.py")):
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if isinstance(node, (ast.Assign, ast.AnnAssign)):
                value = node.value
                if path.name == "config.py" and isinstance(value, ast.Call) and \
                        getattr(value.func, "id", None) in ("replace", "FitConfig"):
                    continue
                numbers = [n for n in ast.walk(value) if isinstance(n, ast.Constant)
                           and isinstance(n.value, (int, float)) and not isinstance(n.value, bool)]
                if numbers:
                    loose.append(f"{path.name}:{node.lineno}")
    assert loose == []
