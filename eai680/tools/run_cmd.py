"""eai680 run / eai680 check."""
from __future__ import annotations

import sys

from ..emulator import report
from ..emulator.api import CLI_WORDS, check, run
from ..errors import PatchErrors, UsageError
from .common import (EXIT_BAD_INPUT, EXIT_OK, EXIT_OVERLOAD, add_case_arguments,
                     print_diagnostics)


def add_parsers(sub):
    p = sub.add_parser("run", help="run a patch and write trace.csv and overloads.csv")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--until", type=float, help="run length, problem seconds")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--strict", action="store_true", help="exit 3 when anything overloaded")
    p.set_defaults(func=cmd_run)
    c = sub.add_parser("check", help="check patches (every case of each); exit 2 on errors")
    c.add_argument("patch", nargs="+", help="one or more patch files")
    c.set_defaults(func=cmd_check)


def cmd_run(args) -> int:
    r = run(args.patch, case=args.case, set=args.set, until=args.until, words=CLI_WORDS)
    for d in r.model.diagnostics:
        if d.severity == "warning":
            print(d, file=sys.stderr)
    try:
        tp, op = report.write_run(r, args.out)
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot write the traces: "
                         f"{exc.strerror or exc}") from None
    print(report.summary(r))
    print(f"wrote {tp} and {op}")
    if args.strict and r.overloads:
        return EXIT_OVERLOAD
    return EXIT_OK


def cmd_check(args) -> int:
    """Check each file named (read once each); exit 2 when any has an error."""
    n_errors = 0
    for path in args.patch:
        try:
            patch, diags = check(path)
        except PatchErrors as exc:
            print_diagnostics(exc)
            n_errors += len(exc.errors)
            continue
        except UsageError as exc:
            print(f"error: {exc}", file=sys.stderr)
            n_errors += 1
            continue
        errors = [d for d in diags if d.severity == "error"]
        for d in diags:
            print(d, file=sys.stderr if d.severity == "error" else sys.stdout)
        n_errors += len(errors)
        if errors:
            print(f"{len(errors)} error{'s' if len(errors) != 1 else ''}", file=sys.stderr)
        else:
            print(f"{path}: ok ({len(patch.elements)} elements, {len(patch.cases)} cases, "
                  f"{len(diags)} warnings)")
    return EXIT_BAD_INPUT if n_errors else EXIT_OK
