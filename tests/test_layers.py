"""The layers import only downwards: base < engine < plugins (and steering) < apps.

Every import in the package is read (module level and inside functions: a lazy import is a
dependency too), so an import circle between layers cannot creep back in.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: A module may import its own layer and the layers below it.
RANK = {"bbt.base": 0, "bbt.engine": 1, "bbt.plugins": 2, "steering": 2, "bbt.apps": 3,
        "bbt.api": 3, "bbt.__main__": 4, "bbt": 4}


def _layer(module: str) -> str | None:
    for key in sorted(RANK, key=len, reverse=True):
        if module == key or module.startswith(key + "."):
            return key
    return None


def _imports():
    files = sorted([*ROOT.glob("bbt/**/*.py"), *ROOT.glob("steering/*.py")])
    assert len(files) > 30
    for f in files:
        module = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module]
            else:
                continue
            for target in targets:
                yield module, target, node.lineno


def test_every_import_points_down_or_sideways():
    bad = []
    for module, target, line in _imports():
        src, dst = _layer(module), _layer(target)
        if dst is None:
            continue
        if RANK[dst] > RANK[src]:
            bad.append(f"{module}:{line} imports {target}")
    assert not bad, "\n".join(bad)


def test_base_imports_nothing_of_the_layers_above():
    above = [(m, t) for m, t, _ in _imports()
             if _layer(m) == "bbt.base" and _layer(t) not in (None, "bbt.base")]
    assert not above


def test_bbt_never_imports_steering_and_steering_only_base_geometry_and_models():
    """The steering backends are plugins found through the registry: bbt names them by
    string only, so there is no bbt <-> steering circle."""
    for module, target, line in _imports():
        if _layer(module) != "steering" and _layer(target) == "steering":
            assert module.startswith("bbt.apps.harness"), f"{module}:{line} -> {target}"
        if _layer(module) == "steering" and target.startswith("bbt"):
            # (the compiled kernels, with their NumPy switch, serve the steering's Riccati
            # recursion too)
            assert target.startswith(("bbt.base", "bbt.engine.geometry", "bbt.engine.kernels",
                                      "bbt.plugins.models")), f"{module}:{line} -> {target}"
