"""The ``ntdm`` command line. Each subcommand lives beside the code it drives.

A module listed in ``_COMMANDS`` defines ``register(subparsers)``, which adds its parser and sets
``func`` to a function taking the parsed arguments and returning an exit code. Every command
does what one public function call does; the CLI only parses arguments.
"""
from __future__ import annotations

import argparse
import importlib
import sys

_COMMANDS = (
    "ntdm.commands.render_check",
    "ntdm.commands.train",
    "ntdm.commands.make_data",
    "ntdm.commands.infer", "ntdm.commands.evaluate", "ntdm.commands.demo",
    "ntdm.commands.fit_shapes", "ntdm.commands.compare_backends",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ntdm", description="Neural Textured Deformable Meshes")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command; bad input (a ValueError or a missing file, whose messages name the argument
    or the file) prints ``ntdm COMMAND: error: ...`` and exits with status 2, not a traceback."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"ntdm {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
