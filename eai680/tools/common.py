"""What every subcommand shares: loading a patch and turning errors into exit codes."""
from __future__ import annotations

import os
import sys

from ..errors import EmulatorError, PatchErrors, RunFault, UsageError
from .cli import EXIT_INTERRUPTED  # defined there: the start-up must reach it before this

EXIT_OK, EXIT_FINDINGS, EXIT_BAD_INPUT, EXIT_OVERLOAD = 0, 1, 2, 3


def print_diagnostics(exc: PatchErrors, stream=None) -> None:
    stream = stream or sys.stderr
    for d in exc.diagnostics:
        print(d, file=stream)
    n = len(exc.errors)
    print(f"{n} error{'s' if n != 1 else ''}", file=stream)


def guarded(fn, args) -> int:
    """Run a subcommand; bad input of any kind exits 2 with a one-line reason."""
    try:
        return fn(args)
    except PatchErrors as exc:
        print_diagnostics(exc)
        return EXIT_BAD_INPUT
    except RunFault as exc:
        print(f"run fault: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (UsageError, EmulatorError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the reader (e.g. `| head`) went away: not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_OK


def add_case_arguments(p) -> None:
    """--case and --set, as run, pots and static take them."""
    p.add_argument("--case", help="named case (default: the patch's default_case)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter, pot id or machine setting (repeatable)")
