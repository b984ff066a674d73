"""eai680 reproduce: rerun the Chapter 4 experiments, plot them, compare with the thesis.

    eai680 reproduce [PATCH] [--out DIR] [--figures 4-2,4-11] [--no-plots | --plots]
                     [--table [PATH]]

Runs every variant of every figure in eai680/thesis/figures.py (a progress line per run on
stderr), draws one strip-chart PNG per figure into DIR (default out/reproduce), and writes
DIR/comparison.csv and the markdown table (DIR/THESIS_COMPARISON.md, or PATH with
--table; --table alone writes docs/THESIS_COMPARISON.md).

Plots need matplotlib (the optional extra "plot"). Without it the default is to say so
in one line and still write the tables (exit 0); with --plots, a missing matplotlib is
bad input (exit 2) and nothing runs. Exit 1 when a run faulted (its rows read "nan";
the tables are still written), 0 otherwise. Overloads are findings, listed in the
table, and never change the exit code.

The measures, the tables and the plots are in eai680/thesis/; this module is the
command line and the runs.
"""
from __future__ import annotations

import os
import sys
import time

from ..emulator.api import compile_patch, load, run
from ..emulator.files import atomic_write
from ..errors import RunFault, UsageError
from ..thesis import plot
from ..thesis.figures import ALL_FIGURES, Figure, Variant
from ..thesis.measure import Record, rows
from ..thesis.table import comparison_csv, comparison_markdown, headline
from .common import EXIT_BAD_INPUT, EXIT_FINDINGS, EXIT_OK

DEFAULT_PATCH = os.path.join("patches", "copying_system.patch")
#: the repository's copy, used when the default is not found from the current folder
_REPO_PATCH = os.path.join(os.path.dirname(__file__), "..", "..", DEFAULT_PATCH)
DEFAULT_OUT = os.path.join("out", "reproduce")
DEFAULT_TABLE = os.path.join("docs", "THESIS_COMPARISON.md")


def add_parsers(sub):
    p = sub.add_parser("reproduce", help="rerun the thesis's Chapter 4 figures; write "
                       "strip-chart PNGs and the thesis comparison table",
                       epilog="Without matplotlib the tables are still written (exit 0) "
                       "unless --plots asks for plots (exit 2). Exit 1: a run faulted. "
                       "See docs/FIGURES.md.")
    p.add_argument("patch", nargs="?", default=DEFAULT_PATCH,
                   help=f"the copying-system patch (default: {DEFAULT_PATCH})")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--figures", metavar="LIST",
                   help="comma-separated figure numbers, e.g. 4-2,4-11 (default: all)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--no-plots", action="store_true", help="write the tables only")
    g.add_argument("--plots", action="store_true",
                   help="require plots: exit 2 if matplotlib is not installed")
    p.add_argument("--table", nargs="?", const=DEFAULT_TABLE, metavar="PATH",
                   help="write the markdown table to PATH (alone: "
                        f"{DEFAULT_TABLE}) instead of DIR/THESIS_COMPARISON.md")
    p.set_defaults(func=cmd_reproduce)


# ------------------------------------------------------------------ runs
def select(spec: str | None) -> list:
    """The figures named in ``spec`` ("4-2,4-11"), in the thesis's order."""
    if not spec:
        return list(ALL_FIGURES)
    known = {f.number: f for f in ALL_FIGURES}
    wanted = []
    for item in spec.split(","):
        name = item.strip().lower().removeprefix("fig").strip(". ")
        match = [n for n in known if n.lower() == name]
        if not match:
            raise UsageError(f"--figures {item.strip()}: no such figure (expected some of "
                             f"{', '.join(known)})")
        wanted.append(match[0])
    return [f for f in ALL_FIGURES if f.number in wanted]


def overrides(fig: Figure, v: Variant) -> dict:
    return {**fig.common, **v.set}


def describe(fig: Figure, v: Variant) -> str:
    """'Fig 4-11(b) P_s=1000' for the progress line."""
    panel = f"({v.panel})" if v.panel else ""
    sets = " ".join(f"{k}={val:g}" for k, val in v.set.items())
    return f"Fig {fig.number}{panel} {sets or '(as the case)'}".rstrip()


def run_all(patch_path: str, figs: list, stream=None) -> dict:
    """Run every variant of ``figs``; a progress line per run on ``stream``."""
    stream = stream or sys.stderr
    patch = load(patch_path)          # parsed once; each variant compiles its own numbers
    todo = [(f, v) for f in figs for v in f.variants]
    records = {}
    for i, (fig, v) in enumerate(todo, 1):
        print(f"[{i}/{len(todo)}] {describe(fig, v)} ... ", end="", file=stream, flush=True)
        t0 = time.perf_counter()
        try:
            model = compile_patch(patch, fig.case, overrides(fig, v), fig.until)
            r, fault = run(model), ""
        except RunFault as exc:
            r, fault = None, str(exc)
        dt = time.perf_counter() - t0
        extra = f"  RUN FAULT: {fault}" if fault else ""
        if r is not None and r.overloads:
            extra = "  overload " + ",".join(o.element for o in r.overloads)
        print(f"{dt:.1f} s{extra}", file=stream, flush=True)
        records[fig.key(v)] = Record(fig, v, fig.key(v), r, dt, fault)
    return records


# ------------------------------------------------------------------ command
def cmd_reproduce(args) -> int:
    figs = select(args.figures)
    want_plots = not args.no_plots
    if want_plots and not plot.available():
        if args.plots:
            print("error: --plots needs matplotlib: pip install 'eai680[plot]'", file=sys.stderr)
            return EXIT_BAD_INPUT
        print("matplotlib is not installed (pip install 'eai680[plot]'): writing the "
              "tables without plots", file=sys.stderr)
        want_plots = False
    if args.patch == DEFAULT_PATCH and not os.path.isfile(args.patch) \
            and os.path.isfile(_REPO_PATCH):
        args.patch = os.path.normpath(_REPO_PATCH)
    if not os.path.isfile(args.patch):
        raise UsageError(f"{args.patch}: no such patch file")
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    recs = run_all(args.patch, figs)
    seconds = time.perf_counter() - t0
    if want_plots:
        for f in figs:
            path = os.path.join(args.out, plot.filename(f))
            plot.plot_figure(f, {k: r for k, r in recs.items() if r.fig is f}, path)
        print(f"wrote {len(figs)} plots into {args.out}", file=sys.stderr)
    table = rows(recs)
    csv_path = os.path.join(args.out, "comparison.csv")
    atomic_write(csv_path, comparison_csv(table))
    md_path = args.table or os.path.join(args.out, "THESIS_COMPARISON.md")
    if os.path.dirname(md_path):
        os.makedirs(os.path.dirname(md_path), exist_ok=True)
    atomic_write(md_path, comparison_markdown(table, recs, args.patch, figs))
    print(f"wrote {csv_path} and {md_path}: {len(table)} rows; {headline(table)} "
          f"({seconds:.1f} s of runs)")
    faulted = [k for k, r in recs.items() if r.run is None]
    return EXIT_FINDINGS if faulted else EXIT_OK
