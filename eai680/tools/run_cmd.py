"""eai680 run / eai680 check."""
from __future__ import annotations

import sys

from ..emulator import report, static
from ..emulator.api import load, run
from ..emulator.compile import compile_patch as compile_case
from ..emulator.resolve import default_case
from .common import EXIT_BAD_INPUT, EXIT_OK, EXIT_OVERLOAD, add_case_arguments
from ..errors import PatchErrors, UsageError


def add_parsers(sub):
    p = sub.add_parser("run", help="run a patch and write trace.csv and overloads.csv")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--until", type=float, help="run length, problem seconds")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--strict", action="store_true", help="exit 3 when anything overloaded")
    p.set_defaults(func=cmd_run)
    c = sub.add_parser("check", help="check a patch (every case); exit 2 on errors")
    c.add_argument("patch")
    c.set_defaults(func=cmd_check)


def cmd_run(args) -> int:
    r = run(args.patch, case=args.case, set=args.set, until=args.until)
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


def check_patch(path: str):
    """Compile every case of a patch and check its [equations]; return the errors and
    warnings as Diagnostics, deduplicated."""
    patch = load(path)
    # every case, and the configuration a plain `eai680 run` uses when there is no default
    cases = list(patch.cases)
    if default_case(patch) is None:
        cases = [None] + cases
    seen, diags = set(), []
    for case in cases:
        try:
            model = compile_case(patch, case)
            found = model.diagnostics
        except PatchErrors as exc:
            found = exc.diagnostics
        for d in found:
            key = (d.line, d.col, d.message, d.severity)
            if key not in seen:
                seen.add(key)
                diags.append(d)
    return diags + static.equation_diagnostics(patch)


def cmd_check(args) -> int:
    diags = check_patch(args.patch)
    errors = [d for d in diags if d.severity == "error"]
    for d in diags:
        print(d, file=sys.stderr if d.severity == "error" else sys.stdout)
    patch = load(args.patch)
    if errors:
        print(f"{len(errors)} error{'s' if len(errors) != 1 else ''}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"{args.patch}: ok ({len(patch.elements)} elements, {len(patch.cases)} cases, "
          f"{sum(1 for d in diags if d.severity == 'warning')} warnings)")
    return EXIT_OK
