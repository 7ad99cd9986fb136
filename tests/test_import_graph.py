"""The package's import graph: a layer order between its parts, and no circle anywhere.

Every top-level module or package of ``ntdm`` sits in one layer of :data:`LAYERS` (lowest first);
an import (at module level or inside a function: a lazy import is a dependency too) may reach
its own layer or a lower one. The order is the data path of the package layout in
docs/concepts.md: files and settings at the bottom, geometry and shading, the renderer contract
and its backends, data and features (the CAD contact sheet renders with the raster backend),
training, inference, evaluation, the experiments and the demo that run it all, and the CLI on top. A new
package must be placed here, which is the point: where it sits is a decision. Inside the layers,
between modules, imports run one way: no module reaches itself through others (:func:`cycles`),
a two-file circle included. The layer table of docs/concepts.md is this list
(:func:`documented_layers`).
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import ntdm

LAYERS: tuple[tuple[str, ...], ...] = (
    ("_llvm", "cache", "determinism", "device", "extras", "io", "settings", "benchmark"),
    ("fingerprint", "variant", "camera", "threads"),
    ("template", "shading", "image_to_surface", "geometry"),
    ("renderer",),
    ("raster", "mi_integrator"),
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
CONCEPTS = Path(__file__).resolve().parents[1] / "docs" / "concepts.md"  # its "Package layout" table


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


# ---- No circles between modules ----

def module_name(path: Path, package: Path = PACKAGE) -> str:
    """``ntdm/inference/fit.py`` -> ``ntdm.inference.fit``; a package's ``__init__.py`` -> the package."""
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_imports(source: str, modules: set[str]) -> set[str]:
    """The modules of ``modules`` that ``source`` imports by an absolute ``ntdm`` import, lazy ones
    included: ``from ntdm.a import b`` is module ``ntdm.a.b`` when that is a module, else ``ntdm.a``.
    The package root (``ntdm``: the public API and its metadata) is no module of the graph."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.startswith("ntdm"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                found.add(sub if sub in modules else node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("ntdm")}
    return (found & modules) - {"ntdm"}


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """{module: the modules it imports} over every module of the package."""
    paths = {module_name(p, package): p for p in sorted(package.rglob("*.py"))}
    return {m: module_imports(p.read_text(), set(paths)) - {m} for m, p in paths.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of more than one
    module (Tarjan's algorithm), each sorted, the list sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_no_module_imports_itself_through_others():
    found = cycles(import_graph())
    assert not found, "import circles (each list imports itself round):\n" + "\n".join(map(str, found))


def test_the_checker_finds_a_two_file_circle(tmp_path):
    # A circle through a lazy import, inside one package: the layer rule cannot see it.
    pkg = tmp_path / "ntdm"
    (pkg / "inner").mkdir(parents=True)
    for init in (pkg / "__init__.py", pkg / "inner" / "__init__.py"):
        init.write_text("")
    (pkg / "inner" / "a.py").write_text("from ntdm.inner.b import g\n")
    (pkg / "inner" / "b.py").write_text("def g():\n    from ntdm.inner import a\n    return a\n")
    (pkg / "inner" / "c.py").write_text("from ntdm.inner import a, b\nimport ntdm\n")  # imports both: no circle
    assert cycles(import_graph(pkg)) == [["ntdm.inner.a", "ntdm.inner.b"]]


# ---- The documented layer table is LAYERS ----

LAYER_TABLE_HEADER = "| layer | packages | what they hold |"


def documented_layers(text: str) -> list[tuple[str, ...]]:
    """The packages of each row of docs/concepts.md's layer table (the table under
    :data:`LAYER_TABLE_HEADER`, rows ``| i | `a`, `b` | ... |``), in order."""
    lines = text.splitlines()
    start = lines.index(LAYER_TABLE_HEADER) + 2  # past the header and its |---| line
    rows = []
    for line in lines[start:]:
        m = re.match(r"\| (\d+) \| ([^|]+) \|", line)
        if m is None:
            break
        rows.append(tuple(re.findall(r"`([^`]+)`", m.group(2))))
    return rows


def test_the_documented_layer_table_lists_the_layers():
    table = documented_layers(CONCEPTS.read_text())
    assert [set(row) for row in table] == [set(layer) for layer in LAYERS], (
        "docs/concepts.md's layer table (section 'Package layout') differs from tests/test_import_graph.LAYERS; "
        "rows should be:\n"
        + "\n".join(f"| {i} | {', '.join(f'`{n}`' for n in layer)} |" for i, layer in enumerate(LAYERS)))
