"""The eai680 console script: a thin layer over the Python API."""
from __future__ import annotations

import argparse
import sys

from . import edit_cmd, reproduce_cmd, run_cmd, scale_cmd, sheets_cmd, static_cmd
from .common import EXIT_BAD_INPUT, guarded

#: Subcommand modules, each with add_parsers(subparsers). Explicit, no scanning.
COMMANDS = [run_cmd, sheets_cmd, static_cmd, edit_cmd, reproduce_cmd, scale_cmd]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="eai680", description="EAI 680 analog-computer emulator")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        mod.add_parsers(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse already printed a one-line usage error
        return EXIT_BAD_INPUT if exc.code not in (0, None) else 0
    if not getattr(args, "func", None):
        ap.print_help()
        return EXIT_BAD_INPUT
    return guarded(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
