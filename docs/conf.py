"""Sphinx configuration of ntdm's documentation (``make docs``; decision record 001 says why Sphinx).

Two pages are generated at build time, so they cannot drift from the code: the API reference
(one page per top-level module or package of ``ntdm``, from the docstrings) and the CLI reference
(the ``--help`` of every ``ntdm`` command, from the argparse parsers of :mod:`ntdm.cli`). They go
to ``reference/_generated/`` (not in git). The build is offline: no intersphinx.
"""
from __future__ import annotations

import importlib
import io
import pkgutil
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))

import ntdm  # noqa: E402

project = "ntdm"
author = "the ntdm developers"
release = ntdm.__version__
version = release

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "myst_parser"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
html_theme = "furo"
html_title = f"ntdm {release}"
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "signature"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
GENERATED = DOCS / "reference" / "_generated"

# Files under results/ are raw outputs (tables.md of a run, ...): only the index and the scoring
# log are pages.
RESULT_PAGES = ("README.md", "scoring_log.md")
exclude_patterns = ["_build"] + [
    str(p.relative_to(DOCS)) for p in (DOCS / "results").rglob("*.md")
    if p.relative_to(DOCS / "results").as_posix() not in RESULT_PAGES
]

# Pages that other work adds: until a page exists, links to it render as plain text.
OPTIONAL_PAGES = ("gpu",)


# ---- API reference: one page per top-level unit of ntdm ----
def _units() -> list[tuple[str, list[str]]]:
    """(unit, [its submodules]) for every top-level module and package of ntdm, sorted."""
    out = []
    for info in sorted(pkgutil.iter_modules(ntdm.__path__), key=lambda m: m.name):
        name = f"ntdm.{info.name}"
        subs = []
        if info.ispkg:
            pkg = importlib.import_module(name)
            subs = [f"{name}.{m.name}" for m in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name)]
        out.append((name, subs))
    return out


def _write_if_changed(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def write_api_pages() -> None:
    units = _units()
    index = ["API reference", "=============", "",
             "Generated from the docstrings of every module (``ntdm.<unit>``, lowest layer first in",
             ":doc:`/concepts`). The package root re-exports ``Camera`` and ``make_renderer``.", "",
             ".. toctree::", "   :maxdepth: 1", ""]
    for name, subs in units:
        index.append(f"   api/{name}")
        lines = [name, "=" * len(name), "", f".. automodule:: {name}", ""]
        for sub in subs:
            lines += [sub, "-" * len(sub), "", f".. automodule:: {sub}", ""]
        _write_if_changed(GENERATED / "api" / f"{name}.rst", "\n".join(lines))
    for stale in (GENERATED / "api").glob("*.rst"):  # pages of units that no longer exist
        if stale.stem not in {name for name, _ in units}:
            stale.unlink()
    _write_if_changed(GENERATED / "api.rst", "\n".join(index) + "\n")


# ---- CLI reference: every command's --help ----
def write_cli_page() -> None:
    import argparse

    from ntdm.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    lines = ["# Command-line reference", "",
             "Generated from the argparse parsers of `ntdm.cli`: what `ntdm --help` and",
             "`ntdm COMMAND --help` print. How the commands resume, fail and seed:",
             "[Running the commands](../../commands.md).", "", "```text", _help(parser), "```", ""]
    for name, p in sub.choices.items():
        lines += [f"## ntdm {name}", "", "```text", _help(p), "```", ""]
    _write_if_changed(GENERATED / "cli.md", "\n".join(lines))


def _help(parser) -> str:
    import os

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal; the page has a fixed width
    try:
        return parser.format_help().rstrip()
    finally:
        if old is None:
            os.environ.pop("COLUMNS")
        else:
            os.environ["COLUMNS"] = old


# ---- docstrings that are not valid reStructuredText are shown verbatim ----
_ROLE = re.compile(r":[a-z]+(:[a-z]+)?:`")
_IGNORED = ("Unknown interpreted text role", "Unknown directive type", 'No role entry for', 'No directive entry for',
            'Unknown target name', "Duplicate explicit target name", "Duplicate implicit target name")
VERBATIM: list[str] = []


def _rst_problems(text: str) -> list[str]:
    """docutils' warnings and errors for ``text``, Sphinx's roles and directives aside."""
    from docutils.core import publish_doctree
    from docutils.nodes import system_message

    tree = publish_doctree(_ROLE.sub("`", text), settings_overrides={
        "report_level": 2, "halt_level": 5, "warning_stream": io.StringIO(), "file_insertion_enabled": False})
    messages = list(tree.findall(system_message)) + list(tree.transform_messages)  # the latter: substitutions
    return [m.astext() for m in messages if m["level"] >= 2 and not any(s in m.astext() for s in _IGNORED)]


def verbatim_if_invalid(app, what, name, obj, options, lines: list[str]) -> None:
    import inspect

    origin = obj.__name__ if inspect.ismodule(obj) else getattr(obj, "__module__", None) or ""
    if not origin.startswith("ntdm"):
        return  # an imported name (tqdm, contextmanager, ...): not ours to judge
    if lines and _rst_problems("\n".join(lines)):
        qualname = "" if inspect.ismodule(obj) else "." + getattr(obj, "__qualname__", name.rsplit(".", 1)[-1])
        VERBATIM.append(origin + qualname)
        lines[:] = ["::", ""] + ["    " + line for line in lines] + [""]


def unlink_missing_pages(app, docname, source) -> None:
    for page in OPTIONAL_PAGES:
        if not (DOCS / f"{page}.md").exists():
            source[0] = re.sub(r"\[([^\]]+)\]\(" + page + r"\.md(#[^)]*)?\)", r"\1", source[0])


def report_verbatim(app, exc) -> None:
    if exc is None and VERBATIM:
        out = Path(app.outdir) / "verbatim-docstrings.txt"
        out.write_text("\n".join(sorted(set(VERBATIM))) + "\n")
        print(f"[docs] {len(set(VERBATIM))} docstrings are not valid reST and are shown verbatim: {out}")


def setup(app):
    write_api_pages()
    write_cli_page()
    app.connect("autodoc-process-docstring", verbatim_if_invalid, priority=900)  # after napoleon (500)
    app.connect("source-read", unlink_missing_pages)
    app.connect("build-finished", report_verbatim)
