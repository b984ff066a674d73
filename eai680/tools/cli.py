"""The eai680 console script: a thin layer over the Python API.

Importing this module imports nothing but sys and signal; argparse, the subcommands and numpy are
imported inside main(), so that a Ctrl-C during start-up (numpy takes most of it) ends
the command like one at any later moment: exit 130, no traceback. What is left outside
is the interpreter's own start-up and the import of three small files.
"""
from __future__ import annotations

import signal
import sys

EXIT_INTERRUPTED = 130   # 128 + SIGINT, what a shell reports for a Ctrl-C


def build_parser():
    """The argparse parser of the eai680 command and all its subcommands."""
    import argparse

    import eai680

    from . import (draw_cmd, edit_cmd, plot_cmd, reproduce_cmd, run_cmd, scale_cmd, sheets_cmd,
                   static_cmd, sweep_cmd)

    ap = argparse.ArgumentParser(prog="eai680", description="EAI 680 analog-computer emulator")
    ap.add_argument("--version", action="version", version=f"eai680 {eai680.__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    # the subcommand modules, each with add_parsers(subparsers): explicit, no scanning
    for mod in (run_cmd, sweep_cmd, sheets_cmd, static_cmd, edit_cmd, reproduce_cmd, scale_cmd,
                draw_cmd, plot_cmd):
        mod.add_parsers(sub)
    return ap


def main(argv=None) -> int:
    """Run the command; a Ctrl-C at any moment exits 130 without a traceback. A Ctrl-C
    does not always surface as KeyboardInterrupt: landing while a C extension imports a
    module of its own (numpy importing datetime) it becomes that extension's ImportError,
    landing inside a class body's __set_name__ (a dataclass field) a RuntimeError whose
    cause is the interrupt. So the SIGINT is recorded, and whatever exception follows it
    is known for the interrupt it is. Landing inside a callback whose exceptions Python
    only reports (importlib's module-lock weakref callback) it would be printed as
    "Exception ignored" and lost, the command going on: such an interrupt is delivered
    again to the main flow. One landing while the handler is put in place or taken away
    again (before or after the command ran) is caught here."""
    try:
        return _interruptible(argv)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def _interruptible(argv) -> int:
    import _thread

    seen, previous, report_unraisable = [], None, sys.unraisablehook

    def on_sigint(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    def on_unraisable(unraisable):
        if seen and issubclass(unraisable.exc_type, KeyboardInterrupt):
            # from another thread, so it lands once this hook and the callback are done
            _thread.start_new_thread(_thread.interrupt_main, ())
        else:
            report_unraisable(unraisable)

    try:
        try:
            previous = signal.signal(signal.SIGINT, on_sigint)
        except ValueError:      # not the main thread: leave the handler alone
            pass
        else:
            sys.unraisablehook = on_unraisable
        return _main(argv)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BaseException:
        if seen:
            return EXIT_INTERRUPTED
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
            sys.unraisablehook = report_unraisable


def _held_stderr(build):
    """build() (the parser: the subcommands and numpy imported) with sys.stderr held. A
    C extension that a Ctrl-C interrupts while it imports can print the interrupt's
    traceback itself before the KeyboardInterrupt reaches main (seen once in 1,200
    interrupted start-ups): what was held is dropped when build() raises, and written
    out once it returns."""
    import io
    real, held = sys.stderr, io.StringIO()
    sys.stderr = held
    try:
        out = build()
    finally:
        sys.stderr = real
    real.write(held.getvalue())
    return out


def _main(argv) -> int:
    from .common import EXIT_BAD_INPUT, guarded

    ap = _held_stderr(build_parser)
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
