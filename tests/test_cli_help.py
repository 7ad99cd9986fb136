"""Quick help: ``ntdm --help`` imports no command module (nor torch), its summaries are the
parsers' own, and ``ntdm COMMAND --help`` prints the parser's help, cached per source tree."""
import argparse
import os
import subprocess
import sys

import pytest

from ntdm import cli


def test_summaries_are_the_registered_parsers_help():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    registered = {c.dest: c.help for c in sub._choices_actions}
    assert registered == {name: summary for name, (_, summary) in cli.COMMANDS.items()}


def test_root_help_imports_neither_torch_nor_a_command():
    code = ("import sys, contextlib, io\nfrom ntdm import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: cli.main(['--help'])\n    except SystemExit: pass\n"
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('ntdm.commands')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("command", ["evaluate", "infer"])
def test_command_help_is_the_parsers_and_is_cached(command, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("NTDM_CACHE_DIR", str(tmp_path))
    parser, sub = cli._root_parser()
    __import__(cli.COMMANDS[command][0], fromlist=["register"]).register(sub)
    expected = sub.choices[command].format_help()
    assert cli.main([command, "--help"]) == 0
    assert capsys.readouterr().out == expected
    cached = cli.help_cache_path(command)
    assert cached.read_text() == expected
    cached.write_text("from the cache\n")  # the second call reads it
    assert cli.main([command, "-h"]) == 0
    assert capsys.readouterr().out == "from the cache\n"


def test_the_cache_key_follows_the_source_and_the_width(tmp_path, monkeypatch):
    import os

    monkeypatch.setenv("NTDM_CACHE_DIR", str(tmp_path))
    first = cli.help_cache_path("infer")
    assert cli.help_cache_path("infer") == first
    source = cli.Path(cli.__file__)
    st = source.stat()
    try:
        os.utime(source, ns=(st.st_atime_ns, st.st_mtime_ns + 1))  # as an edit would
        assert cli.help_cache_path("infer") != first
    finally:
        os.utime(source, ns=(st.st_atime_ns, st.st_mtime_ns))
    monkeypatch.setattr(cli.shutil, "get_terminal_size", lambda: os.terminal_size((37, 20)))
    assert cli.help_cache_path("infer") != first


def test_a_missing_extra_is_a_clear_error(monkeypatch, capsys):
    import ntdm.extras

    monkeypatch.setattr(ntdm.extras, "missing", lambda extra: ["pybullet"])
    assert cli.main(["make-data", "out_never_written"]) == 2
    err = capsys.readouterr().err
    assert "ntdm make-data: error:" in err and "pip install 'ntdm[data]'" in err and "pybullet" in err


# A process in which the data extra's packages cannot be imported (as in a core-only install).
WITHOUT_EXTRAS = """
import importlib.abc, importlib.util, sys
BLOCKED = {"pybullet", "manifold3d", "skimage", "sklearn", "matplotlib"}
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}")
sys.meta_path.insert(0, Blocked())
find = importlib.util.find_spec
importlib.util.find_spec = lambda name, *a: None if name.split(".")[0] in BLOCKED else find(name, *a)
from ntdm.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("command", ["make-data", "fit-shapes", "train", "infer", "evaluate", "demo"])
def test_every_command_parses_without_the_extras_and_make_data_names_the_one_it_needs(tmp_path, command):
    """Building a command's parser imports only the core: without the data extra's packages
    ``--help`` works for every command, and ``make-data`` stops with the named extra (exit 2)."""
    env = {**os.environ, "NTDM_CACHE_DIR": str(tmp_path / "cache")}  # empty: the parser is built
    run = subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS, command, "--help"], capture_output=True, text=True,
                         cwd=tmp_path, env=env)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith(f"usage: ntdm {command}")
    if command == "make-data":
        run = subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS, "make-data", "out"], capture_output=True,
                             text=True, cwd=tmp_path, env=env)
        assert run.returncode == 2 and "pip install 'ntdm[data]'" in run.stderr, run.stderr
        assert not (tmp_path / "out").exists()
