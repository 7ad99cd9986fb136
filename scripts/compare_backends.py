#!/usr/bin/env python
"""Compare the Mitsuba and raster backends (the same as ``ntdm compare-backends``; see --help)."""
import argparse
import sys

from ntdm.commands.compare_backends import add_arguments, main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
