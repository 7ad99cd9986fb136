"""The package's layer order: no module imports from a package above its own.

Every top-level module or package of ``ntdm`` sits in one layer of :data:`LAYERS` (lowest first);
an import (at module level or inside a function: a lazy import is a dependency too) may reach
its own layer or a lower one. The order is the data path of the package layout in docs/concepts.md: files
and settings at the bottom, geometry and shading, the renderer contract and its backends, data
and features, training, inference, evaluation, the experiments and the demo that run it all,
and the CLI on top. A new package must be placed here, which is the point: where it sits is a
decision.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ntdm

LAYERS: tuple[tuple[str, ...], ...] = (
    ("_llvm", "determinism", "device", "extras", "io"),
    ("fingerprint", "variant", "camera"),
    ("template", "shading", "image_to_surface", "geometry"),
    ("renderer",),
    ("raster", "mi_integrator", "cpu_threads"),
    ("data", "features"),
    ("training",),
    ("export",),
    ("inference",),
    ("evaluation",),
    ("baselines",),
    ("experiments", "demo"),
    ("commands", "cli"),
)
# ``from ntdm import NAME`` of these reads the package root's metadata, not a module.
ROOT_METADATA = {"__version__"}
PACKAGE = Path(ntdm.__file__).parent


def layer_of() -> dict[str, int]:
    return {name: i for i, layer in enumerate(LAYERS) for name in layer}


def top_level_units(package: Path = PACKAGE) -> set[str]:
    """Top-level modules and subpackages of the package (``__init__`` excluded)."""
    units = {p.stem for p in package.glob("*.py") if p.stem != "__init__"}
    units |= {p.name for p in package.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    return units


def imports_of(source: str, unit: str) -> list[tuple[str, int]]:
    """(imported top-level unit, line) for every absolute ``ntdm`` import in ``source`` that
    leaves ``unit``; ``from ntdm import X`` counts as an import of ``X`` unless X is root metadata."""
    found = []
    for node in ast.walk(ast.parse(source)):
        targets: list[str] = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            parts = node.module.split(".")
            if parts[0] != "ntdm":
                continue
            if len(parts) > 1:
                targets = [parts[1]]
            else:
                targets = [a.name for a in node.names if a.name not in ROOT_METADATA]
        elif isinstance(node, ast.Import):
            targets = [a.name.split(".")[1] for a in node.names if a.name.startswith("ntdm.")]
        found += [(t, node.lineno) for t in targets if t != unit]
    return found


def violations(package: Path = PACKAGE, layers: dict[str, int] | None = None) -> list[str]:
    """Every import that reaches a higher layer, as ``file:line: a (layer i) imports b (layer j)``."""
    layers = layer_of() if layers is None else layers
    out = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        if rel.parts == ("__init__.py",):
            continue  # the package root re-exports the public API from every layer
        unit = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        for target, line in imports_of(path.read_text(), unit):
            if target not in layers:
                out.append(f"{rel}:{line}: imports ntdm.{target}, which is in no layer")
            elif layers[target] > layers[unit]:
                out.append(f"{rel}:{line}: {unit} (layer {layers[unit]}) imports {target} (layer {layers[target]})")
    return out


def test_every_package_has_a_layer():
    missing = top_level_units() - set(layer_of())
    assert not missing, f"place these in LAYERS: {sorted(missing)}"
    stale = set(layer_of()) - top_level_units()
    assert not stale, f"LAYERS names units that do not exist: {sorted(stale)}"


def test_no_import_reaches_a_higher_layer():
    bad = violations()
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_the_checker_finds_an_upward_import(tmp_path):
    # A lower unit importing a higher one, lazily inside a function, must be reported.
    pkg = tmp_path / "ntdm"
    (pkg / "low").mkdir(parents=True)
    (pkg / "low" / "__init__.py").write_text("")
    (pkg / "low" / "a.py").write_text("def f():\n    from ntdm.high.b import g\n    return g\n")
    (pkg / "high.py").write_text("from ntdm.low.a import f\nfrom ntdm import __version__\n")
    bad = violations(pkg, {"low": 0, "high": 1})
    assert bad == ["low/a.py:2: low (layer 0) imports high (layer 1)"]


@pytest.mark.parametrize("source,expected", [
    ("from ntdm import _llvm", [("_llvm", 1)]),
    ("from ntdm import __version__", []),
    ("import ntdm.camera as c", [("camera", 1)]),
    ("from .x import y", []),  # relative imports stay inside their unit
])
def test_imports_of(source, expected):
    assert imports_of(source, "unit") == expected
