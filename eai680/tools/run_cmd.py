"""eai680 run / eai680 check."""
from __future__ import annotations

import os
import sys

from .. import __version__
from ..emulator import report
from ..emulator.api import CLI_WORDS, check, compile_patch, run
from ..emulator.files import OutputSet
from .progress import RunProgress
from ..errors import PatchErrors, UsageError
from .common import (EXIT_BAD_INPUT, EXIT_OK, EXIT_OVERLOAD, add_case_arguments,
                     print_diagnostics)


def add_parsers(sub):
    p = sub.add_parser("run", help="run a patch and write trace.csv, trace.units.csv, "
                                   "overloads.csv and run.csv")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--until", type=float, help="run length, problem seconds")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--strict", action="store_true", help="exit 3 when anything overloaded")
    p.add_argument("--verbose", action="store_true",
                   help="also print the solver's steps, rejected steps, events and evaluations")
    p.set_defaults(func=cmd_run)
    c = sub.add_parser("check", help="check patches (every case of each); exit 2 on errors")
    c.add_argument("patch", nargs="+", help="one or more patch files")
    c.set_defaults(func=cmd_check)


def cmd_run(args) -> int:
    """Run, streaming the trace to a temporary file; the outputs replace the previous
    run's together at the end. A run that fails removes the previous run's outputs, so
    what is in --out is always the last successful run."""
    out = OutputSet(args.out, report.OUTPUT_FILES)
    try:
        r, stats, written = _run_into(out, args)
    except BaseException:
        out.discard()
        removed = out.remove_targets()
        if removed:
            print(f"this run failed: removed the previous run's {', '.join(removed)}",
                  file=sys.stderr)
        raise
    print(report.summary(r, stats, verbose=args.verbose))
    print(f"wrote {', '.join(written[:-1])} and {written[-1]}")
    if args.strict and r.overloads:
        return EXIT_OVERLOAD
    return EXIT_OK


def _run_into(out: OutputSet, args):
    """Compile, run with the trace streamed into ``out``, commit; (Run, LabelStats, paths)."""
    model = compile_patch(args.patch, case=args.case, set=args.set, until=args.until,
                          words=CLI_WORDS)
    for d in model.diagnostics:
        if d.severity == "warning":
            print(d, file=sys.stderr)
    report.disk_check(model, os.path.dirname(out.path(report.TRACE_FILE)) or ".")
    writer = report.TraceWriter(out.open(report.TRACE_FILE))
    progress = RunProgress()
    try:
        r = run(model, sink=writer, progress=progress)
    except OSError as exc:
        raise UsageError(f"{out.path(report.TRACE_FILE)}: cannot write: "
                         f"{exc.strerror or exc}") from None
    finally:
        progress.done()
    out.write(report.UNITS_FILE, report.units_csv(writer.layout))
    out.write(report.OVERLOADS_FILE, report.overloads_csv(r))
    out.write(report.RUN_FILE, report.run_csv(model, args.set or (), __version__))
    return r, writer.stats, out.commit()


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
