"""scripts/ holds the maintained tools, and the finished studies that still wait for their move
out of the tree: each Python script starts (``--help``), and no maintained tool imports a private
name of ntdm or another script (library code belongs in the package; a finished study leaves the
tree, its result in a decision record and docs/results)."""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
MAINTAINED = {"setup_env.sh", "check_wheel.sh", "bench_render.py", "bench_infer.py", "bench_cli.py", "gpu_check.py"}
# Finished studies whose results the decision records cite by these commands; each is to leave
# the tree (its result is in docs/results) once its record names the commit that still has it.
STUDIES = {"amodal_area.py", "bench_backbone_layout.py", "bench_infer_workers.py", "bench_render_ab.py",
           "bench_render_threads.py", "demo_variants.py", "flip_margins.py", "oracle_fits.py",
           "silhouette_noise.py"}
PYTHON_TOOLS = sorted(n for n in MAINTAINED if n.endswith(".py"))
PYTHON_SCRIPTS = sorted(n for n in MAINTAINED | STUDIES if n.endswith(".py"))


def test_scripts_holds_the_maintained_tools_and_the_listed_studies_only():
    assert {p.name for p in SCRIPTS.iterdir() if p.is_file()} == MAINTAINED | STUDIES


@pytest.mark.parametrize("name", PYTHON_SCRIPTS)
def test_a_script_starts_and_explains_itself(name):
    p = subprocess.run([sys.executable, str(SCRIPTS / name), "--help"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "usage:" in p.stdout


@pytest.mark.parametrize("name", sorted(n for n in MAINTAINED if n.endswith(".sh")))
def test_a_shell_tool_parses(name):
    p = subprocess.run(["bash", "-n", str(SCRIPTS / name)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


def private_or_script_imports(source: str, scripts: set[str]) -> list[str]:
    """The imports of ``source`` that reach a private ntdm name (``from ntdm.x import _y``, a
    ``_module``) or another script (by module name)."""
    bad = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module:
            parts = node.module.split(".")
            if parts[0] == "ntdm" and (any(p.startswith("_") for p in parts[1:])
                                       or any(a.name.startswith("_") for a in node.names)):
                bad.append(f"from {node.module} import {', '.join(a.name for a in node.names)}")
            if parts[0] in scripts:
                bad.append(f"from {node.module} import ...")
        elif isinstance(node, ast.Import):
            bad += [f"import {a.name}" for a in node.names if a.name.split(".")[0] in scripts]
    return bad


@pytest.mark.parametrize("name", PYTHON_TOOLS)
def test_a_tool_imports_no_private_name_and_no_other_script(name):
    others = {Path(n).stem for n in PYTHON_TOOLS}
    assert private_or_script_imports((SCRIPTS / name).read_text(), others) == []


def test_the_import_check_finds_what_it_forbids():
    source = "import compare_runs\nfrom compare_runs import compare\nfrom ntdm.demo import _x\nfrom ntdm import io\n"
    assert private_or_script_imports(source, {"compare_runs"}) == [
        "import compare_runs", "from compare_runs import ...", "from ntdm.demo import _x"]


def unresolved_imports(source: str) -> list[str]:
    """The imports of ``source`` (anywhere in it, functions included) that do not resolve here: a
    module that cannot be found (a script beside it counts: a script's folder is on its path), or
    an ntdm name its module does not define."""
    import importlib
    import importlib.util

    def found(name: str) -> bool:
        return (SCRIPTS / f"{name}.py").is_file() or importlib.util.find_spec(name) is not None

    bad = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            if node.module.split(".")[0] == "ntdm":
                module = importlib.import_module(node.module)
                bad += [f"from {node.module} import {a.name}" for a in node.names
                        if not hasattr(module, a.name) and importlib.util.find_spec(f"{node.module}.{a.name}") is None]
            elif not found(node.module.split(".")[0]):
                bad.append(f"from {node.module} import ...")
        elif isinstance(node, ast.Import):
            bad += [f"import {a.name}" for a in node.names if not found(a.name.split(".")[0])]
    return bad


@pytest.mark.parametrize("name", PYTHON_SCRIPTS)
def test_every_import_of_a_script_resolves(name):
    # An import inside a function fails only when that path runs: a moved module must not wait
    # for a user to find it.
    assert unresolved_imports((SCRIPTS / name).read_text()) == []


def test_the_resolution_check_finds_what_is_gone():
    source = ("def f():\n    from compare_runs import compare\n    from ntdm.evaluation import no_such_name\n"
              "    from ntdm.evaluation import compare_runs\n")
    assert unresolved_imports(source) == ["from compare_runs import ...", "from ntdm.evaluation import no_such_name"]
