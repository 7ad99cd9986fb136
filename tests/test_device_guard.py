"""The device rule, checked on the package's source (docs/conventions.md, "Devices").

A guard, not a type checker: it reads every module of ``ntdm`` with ``ast`` and reports

- ``numpy``: a ``.numpy()`` call. ``Tensor.numpy()`` refuses a CUDA tensor and one that requires
  grad; every tensor leaves through ``ntdm.io.to_numpy`` (which also takes numpy arrays);
- ``tolist``: a ``.tolist()`` call; use ``ntdm.io.to_list`` (one copy off the device, numpy too);
- ``item-in-loop``: an ``.item()`` inside a ``for``/``while`` body or a comprehension: one
  device-to-host synchronisation per element; convert once, outside the loop;
- ``constructor``: ``torch.zeros/ones/rand/randn/empty/arange/tensor/full/eye/linspace`` without
  ``device=`` (or ``**kwargs``) where a device is in scope. "In scope" is syntactic: the call sits
  in a function (or a function nested in one) that has a parameter annotated with a type naming
  ``Tensor``, ``Module`` or ``Camera`` (not inside a ``Callable[...]``), or in a method of a class
  deriving from ``nn.Module`` other than ``__init__`` (whose buffers and parameters follow the
  module's ``.to(device)``). A constructor whose result is moved at once,
  ``torch.rand(n, generator=g).to(x)``, passes: drawing on the CPU from a CPU generator and moving
  the draw is the reproducible way (a CUDA draw gives other numbers than the CPU for the same
  seed). A tensor that lives on the CPU by design says ``device="cpu"``.

What it cannot see (a tensor that reaches numpy through ``np.asarray``, a constructor in a function
without annotations) the reviewers and the CPU-side device tests (tests/test_device.py) cover.
"""
from __future__ import annotations

import ast
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import ntdm

PACKAGE = Path(ntdm.__file__).parent
HELPER = "io/tensors.py"  # the helper itself is where tensors may call .numpy()
CONSTRUCTORS = frozenset({"zeros", "ones", "rand", "randn", "empty", "arange", "tensor", "full", "eye", "linspace"})
DEVICE_TYPES = ("Tensor", "Module", "Camera")  # an annotation naming one of these puts a device in scope

# Exceptions: (file, function, rule) -> why. The function is the innermost def's qualified name
# ("<module>" at module level). A tensor that lives on the CPU by design needs no entry: it says so
# with ``device="cpu"`` (search maps in host memory, indices for numpy), which the guard accepts.
ALLOWED: dict[tuple[str, str, str], str] = {}


@dataclass(frozen=True)
class Violation:
    file: str  # relative to the package
    line: int
    function: str  # qualified name of the innermost function, "<module>" at module level
    rule: str

    @property
    def key(self) -> tuple[str, str, str]:
        return self.file, self.function, self.rule

    def __str__(self) -> str:
        return f"{self.file}:{self.line} in {self.function}: {self.rule}"


def _names_device_type(annotation: ast.expr | None) -> bool:
    text = "" if annotation is None else ast.unparse(annotation)
    # A Callable's signature names what the callable takes, not a tensor this function holds.
    return not text.startswith("Callable") and any(t in text for t in DEVICE_TYPES)


def _is_module_class(node: ast.ClassDef) -> bool:
    return any(ast.unparse(b).split(".")[-1] == "Module" for b in node.bases)


def _has_device_argument(call: ast.Call) -> bool:
    return any(k.arg in ("device", None) for k in call.keywords)  # None: **kwargs


class _Checker(ast.NodeVisitor):
    """Walks one module, keeping the stack of enclosing functions, classes and loops."""

    def __init__(self, file: str):
        self.file = file
        self.scopes: list[tuple[str, bool, bool]] = []  # (name, a device is in scope, an nn.Module class)
        self.loops = 0
        self.moved: set[int] = set()  # ids of constructor calls that are the receiver of .to(...)
        self.found: list[Violation] = []

    def _report(self, node: ast.AST, rule: str) -> None:
        name = ".".join(s[0] for s in self.scopes) or "<module>"
        self.found.append(Violation(self.file, node.lineno, name, rule))

    def _device_in_scope(self) -> bool:
        return bool(self.scopes) and self.scopes[-1][1]

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        self.scopes.append((node.name, False, _is_module_class(node)))
        self.generic_visit(node)
        self.scopes.pop()

    def visit_FunctionDef(self, node) -> None:
        args = node.args.posonlyargs + node.args.args + node.args.kwonlyargs
        # An enclosing function's device reaches a nested one; a Module class's reaches its methods
        # but __init__, whose buffers and parameters follow the module's .to(device).
        in_module = bool(self.scopes) and self.scopes[-1][2]
        if in_module and node.name == "__init__":
            in_scope = False
        else:
            in_scope = any(_names_device_type(a.annotation) for a in args) or self._device_in_scope() or in_module
        self.scopes.append((node.name, in_scope, False))
        loops, self.loops = self.loops, 0  # a loop around a def does not run the def's body
        self.generic_visit(node)
        self.loops = loops
        self.scopes.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def _loop(self, node) -> None:
        self.loops += 1
        self.generic_visit(node)
        self.loops -= 1

    visit_For = visit_While = visit_ListComp = visit_SetComp = visit_DictComp = visit_GeneratorExp = _loop

    def visit_Call(self, node: ast.Call) -> None:
        f = node.func
        if isinstance(f, ast.Attribute):
            if f.attr == "to" and isinstance(f.value, ast.Call):
                self.moved.add(id(f.value))
            if f.attr == "numpy" and not node.args and self.file != HELPER:
                self._report(node, "numpy")
            elif f.attr == "tolist" and not node.args and self.file != HELPER:
                self._report(node, "tolist")
            elif f.attr == "item" and not node.args and self.loops:
                self._report(node, "item-in-loop")
            elif (f.attr in CONSTRUCTORS and isinstance(f.value, ast.Name) and f.value.id == "torch"
                  and self._device_in_scope() and not _has_device_argument(node) and id(node) not in self.moved):
                self._report(node, "constructor")
        self.generic_visit(node)


def violations_in(path: Path, relative_to: Path) -> list[Violation]:
    """Every violation of the rules in one source file."""
    checker = _Checker(path.relative_to(relative_to).as_posix())
    checker.visit(ast.parse(path.read_text(), filename=str(path)))
    return checker.found


def violations(package: Path = PACKAGE) -> list[Violation]:
    """Every violation in the package, allowed ones included."""
    return [v for p in sorted(package.rglob("*.py")) for v in violations_in(p, package)]


def unexplained(package: Path = PACKAGE) -> list[Violation]:
    """The violations that no allow-list entry explains."""
    return [v for v in violations(package) if v.key not in ALLOWED]


# ---- The package follows the rule ----

def test_the_package_keeps_tensors_on_their_device():
    bad = unexplained()
    assert not bad, ("device-rule violations (docs/conventions.md, 'Devices'; ntdm.io.to_numpy / to_list, "
                     "device= on constructors):\n" + "\n".join(map(str, bad)))


def test_the_allow_list_has_no_stale_entries():
    found = {v.key for v in violations()}
    stale = [k for k in ALLOWED if k not in found]
    assert not stale, f"allowed violations that no longer occur (remove them): {stale}"


# ---- The guard finds what it should ----

FIXTURE = Path(__file__).parent / "fixtures" / "device_guard"


def test_a_planted_numpy_call_on_a_model_output_fails_the_guard(tmp_path):
    """The package with one fixture module added (export code calling ``.numpy()`` on a model's
    output): the guard reports that call and nothing else."""
    package = tmp_path / "ntdm"
    shutil.copytree(PACKAGE, package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(FIXTURE / "planted.py", package / "export" / "planted.py")
    bad = unexplained(package)
    line = next(i + 1 for i, text in enumerate((FIXTURE / "planted.py").read_text().splitlines()) if "mask.numpy()" in text)
    assert bad == [Violation("export/planted.py", line, "export_prediction", "numpy")]


def test_the_guard_reports_each_rule_and_passes_the_allowed_forms():
    found = sorted((v.line, v.function, v.rule) for v in violations_in(FIXTURE / "rules.py", FIXTURE))
    lines = (FIXTURE / "rules.py").read_text().splitlines()
    marks = [(i + 1, re.search(r"# expect: (\S+) (\S+)$", line)) for i, line in enumerate(lines)]
    expected = sorted((i, m[1], m[2]) for i, m in marks if m)
    assert found == expected
