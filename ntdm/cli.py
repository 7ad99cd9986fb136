"""The ``ntdm`` command line. Each subcommand lives beside the code it drives.

A module listed in :data:`COMMANDS` defines ``register(subparsers)``, which adds its parser and sets
``func`` to a function taking the parsed arguments and returning an exit code. Every command
does what one public function call does; the CLI only parses arguments.

Help is quick. ``ntdm --help`` imports no command module: the one-line summaries are listed in
:data:`COMMANDS` (``tests/test_cli_help.py`` holds them to the parsers' own). A command builds only
its own parser. Most parsers take their defaults from the settings dataclasses of the packages
they drive, which import torch (seconds), so ``ntdm COMMAND --help`` prints a cached copy of that
command's help when one exists for this exact source tree and terminal width (see
:func:`help_cache_path`); any other use of the command builds its parser.
"""
from __future__ import annotations

import argparse
import importlib
import shutil
import sys
from pathlib import Path

from ntdm.cache import cache_dir, read_cached, source_stat_key, write_cached

# command -> (module that registers it, the summary `ntdm --help` lists)
COMMANDS: dict[str, tuple[str, str]] = {
    "render-check": ("ntdm.commands.render_check", "render a deformed sphere's features and check one gradient"),
    "gradcheck": ("ntdm.commands.gradcheck", "renderer gradients against central finite differences"),
    "train": ("ntdm.commands.train", "train the feature extractor and the neural textures"),
    "make-data": ("ntdm.commands.make_data", "generate the offline PASCAL3D+-style benchmark"),
    "infer": ("ntdm.commands.infer", "pose, shape, masks and class of every image of a data folder"),
    "evaluate": ("ntdm.commands.evaluate", "score inference results: metrics.json, tables.md, plots"),
    "compare-runs": ("ntdm.commands.compare_runs", "whether two inference result folders predict the same"),
    "overlay-sheet": ("ntdm.commands.overlay_sheet", "a contact sheet of an inference split's overlays"),
    "demo": ("ntdm.commands.demo", "make data, fit shapes, train, infer, evaluate (minutes on a CPU: docs/demo.md)"),
    "fit-shapes": ("ntdm.commands.fit_shapes", "fit deformable meshes to CAD models"),
    "compare-backends": ("ntdm.commands.compare_backends", "compare the Mitsuba and raster backends"),
}
HELP_FLAGS = ("-h", "--help")


def _root_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(prog="ntdm", description="Neural Textured Deformable Meshes")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    return parser, sub


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser: every command's (``only=NAME``: that command's, the others listed by their
    summary alone, without importing their modules)."""
    parser, sub = _root_parser()
    for name, (module, summary) in COMMANDS.items():
        if only is None or name == only:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=summary, add_help=False)
    return parser


def help_cache_path(command: str) -> Path:
    """Where the help text of ``command`` is cached: ``ntdm.cache.cache_dir()/cli-help/COMMAND-KEY.txt``,
    KEY the package's :func:`ntdm.cache.source_stat_key` with the terminal width, so that an edit
    of the code, another install or another width misses the cache."""
    key = source_stat_key(Path(__file__).parent, salt=f"width {shutil.get_terminal_size().columns}")
    return cache_dir() / "cli-help" / f"{command}-{key[:16]}.txt"


def _command_help(command: str) -> str:
    """``ntdm COMMAND --help``'s text, from the cache or from the command's parser (then cached)."""
    path = help_cache_path(command)
    text = read_cached(path)
    if text is not None:
        return text
    parser, sub = _root_parser()
    importlib.import_module(COMMANDS[command][0]).register(sub)
    text = sub.choices[command].format_help()
    write_cached(path, text)  # a read-only home: help stays correct, only slower
    return text


def main(argv: list[str] | None = None) -> int:
    """Run a command; bad input (a ValueError or a missing file, whose messages name the argument
    or the file) prints ``ntdm COMMAND: error: ...`` and exits with status 2, not a traceback; so
    does a missing optional dependency (:class:`ntdm.extras.MissingExtraError`, naming the extra)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in COMMANDS and argv[:1] == [command] and len(argv) == 2 and argv[1] in HELP_FLAGS:
        sys.stdout.write(_command_help(command))
        return 0
    args = build_parser(only=command if command in COMMANDS else "").parse_args(argv)
    from ntdm.extras import MissingExtraError

    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, MissingExtraError) as err:
        print(f"ntdm {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
