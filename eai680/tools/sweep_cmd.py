"""eai680 sweep: the cartesian product of --vary values, run as one batch."""
from __future__ import annotations

import os
import sys
import time
import warnings

from ..emulator import report
from ..emulator.api import CLI_WORDS, Run, load, sweep
from ..emulator.files import OutputSet
from ..emulator.sweep import STATUSES, VARY_FORMS
from ..errors import UsageError
from .common import EXIT_OK, add_case_arguments

PROGRESS_AFTER = 1.0   # seconds before the progress bar appears (a quick sweep shows none)
BAR_WIDTH = 30


def add_parsers(sub):
    p = sub.add_parser("sweep", help="run every combination of --vary values as one batch "
                                     "and write sweep.csv")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--vary", action="append", required=True, metavar="SPEC",
                   help=f"{VARY_FORMS}: a parameter, pot id or machine setting (repeatable; "
                        "the variants are every combination)")
    p.add_argument("--until", type=float, help="run length, problem seconds")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--traces", action="store_true",
                   help="also write each variant's trace.csv and overloads.csv")
    p.set_defaults(func=cmd_sweep)


class ProgressBar:
    """A one-line bar on a terminal's stderr, shown only once a sweep takes more than
    PROGRESS_AFTER seconds; nothing on a stream that is not a terminal."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.on = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.shown = False

    def __call__(self, frac, done, total, seconds):
        if not self.on or seconds < PROGRESS_AFTER:
            return
        n = int(round(frac * BAR_WIDTH))
        self.stream.write(f"\rsweep [{'#' * n}{'.' * (BAR_WIDTH - n)}] {100 * frac:5.1f}%  "
                          f"{done}/{total} variants done  {seconds:.0f} s")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def write_sweep(sw, out_dir: str, traces: bool) -> str:
    """DIR/sweep.csv; with traces, DIR/variant_N/ holding each variant's run outputs as
    ``eai680 run`` writes them (trace.csv, trace.units.csv, overloads.csv)."""
    out = OutputSet(out_dir, [report.SWEEP_FILE])
    out.write(report.SWEEP_FILE, report.sweep_csv(sw))
    path = out.commit()[0]
    if traces:
        width = len(str(max(len(sw) - 1, 0)))
        for v, r in enumerate(sw.runs):
            if r is None or r.T is None:
                continue
            run = Run(r.result())
            files = OutputSet(os.path.join(out_dir, f"variant_{v:0{width}d}"),
                              report.OUTPUT_FILES)
            writer = report.TraceWriter(files.open(report.TRACE_FILE))
            try:
                report.feed(writer, run.model, run.T, run.result.Y)
            except OSError as exc:
                files.discard()
                raise UsageError(f"{files.path(report.TRACE_FILE)}: cannot write: "
                                 f"{exc.strerror or exc}") from None
            files.write(report.UNITS_FILE, report.units_csv(writer.layout))
            files.write(report.OVERLOADS_FILE, report.overloads_csv(run))
            files.commit()
    return path


def cmd_sweep(args) -> int:
    patch = load(args.patch)
    bar = ProgressBar()
    t0 = time.monotonic()
    try:    # (a warning the sweep gives, e.g. variants.py's check, in the command's words)
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            sw = sweep(patch, case=args.case, vary=args.vary, set=args.set, until=args.until,
                       traces=args.traces, progress=bar, words=CLI_WORDS)
    finally:
        bar.close()
    for text in dict.fromkeys(str(w.message) for w in said):
        print(f"eai680 sweep: warning: {text}", file=sys.stderr)
    seconds = time.monotonic() - t0
    path = write_sweep(sw, args.out, args.traces)
    status = list(sw.status)
    counts = ", ".join(f"{status.count(s)} {s}" for s in STATUSES if status.count(s))
    print(f"sweep of {args.patch}: {len(sw)} variants ({' x '.join(sw.names)}) in "
          f"{seconds:.3g} s: {counts}")
    for v, s in enumerate(status):
        if s in ("fault", "error"):
            print(f"  variant {v}: {s}: {sw.message(v)}")
    print(f"wrote {path}" + (" and the variants' traces" if args.traces else ""))
    return EXIT_OK
