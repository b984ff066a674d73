"""eai680 reproduce: rerun the Chapter 4 experiments, plot them, compare with the thesis.

    eai680 reproduce [PATCH] [--out DIR] [--figures 4-2,4-11] [--no-plots | --plots]
                     [--table [PATH]]

Runs every variant of every figure in figures.py (a progress line per run on stderr),
draws one strip-chart PNG per figure into DIR (default out/reproduce), and writes
DIR/comparison.csv and the markdown table (DIR/THESIS_COMPARISON.md, or PATH with
--table; --table alone writes docs/THESIS_COMPARISON.md).

Plots need matplotlib (the optional extra "plot"). Without it the default is to say so
in one line and still write the tables (exit 0); with --plots, a missing matplotlib is
bad input (exit 2) and nothing runs. Exit 1 when a run faulted (its rows read "nan";
the tables are still written), 0 otherwise. Overloads are findings, listed in the
table, and never change the exit code.
"""
from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..emulator.api import Run, compile_patch, load, run
from ..emulator.report import _atomic_write
from ..errors import RunFault, UsageError
from . import plot
from .common import EXIT_BAD_INPUT, EXIT_FINDINGS, EXIT_OK
from .figures import ALL_FIGURES, PARAMETERS, QUANTITIES, Figure, Variant
from .figures import series as trace

DEFAULT_PATCH = os.path.join("patches", "copying_system.patch")
#: the repository's copy, used when the default is not found from the current folder
_REPO_PATCH = os.path.join(os.path.dirname(__file__), "..", "..", DEFAULT_PATCH)
DEFAULT_OUT = os.path.join("out", "reproduce")
DEFAULT_TABLE = os.path.join("docs", "THESIS_COMPARISON.md")
CSV_COLUMNS = ("quantity", "figure", "kind", "thesis", "emulated", "unit", "difference",
               "difference_pct", "agrees", "note")
TAIL = 0.1          # s: "after the stroke" window, the last TAIL seconds of a run
PLATEAU_FRAC = 0.95  # the plateau starts where |e| first reaches this share of its max
AGREE_PCT = 10.0     # |difference| <= 10% of the thesis value: "yes"
CLOSE_PCT = 25.0     # <= 25%: "close"; more: "no"
NULL_POINTS = 5.0    # a "no change" (thesis 0 %) statement agrees within 5 points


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
@dataclass
class Record:
    """One finished (or faulted) variant run."""

    fig: Figure
    variant: Variant
    key: str
    run: Run | None
    seconds: float
    fault: str = ""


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


# ------------------------------------------------------------------ measures
class Missing(Exception):
    """A measure needs a run that was not made (figure not selected) or faulted."""


def ramp_end(r: Run) -> float:
    """End of the template ramp (problem s): X_total/|Xdot_c|, 0 for a step input."""
    p = r.model.values.params
    if p.get("step"):
        return 0.0
    return p["X_total"] / abs(p["Xdot_c"])


def _first(t, y, level, above=True, start=0.0):
    """First time >= start where y reaches ``level`` (from below if ``above``), linearly
    interpolated between samples; nan if never."""
    ok = ((y >= level) if above else (y <= level)) & (t >= start)
    if not ok.any():
        return math.nan
    i = int(np.argmax(ok))
    if i == 0 or t[i - 1] < start or y[i] == y[i - 1]:
        return float(t[i])
    return float(t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1]))


def window(r: Run, w) -> tuple:
    t = r.t
    te = ramp_end(r)
    if w is None:
        return t[0], t[-1]
    if isinstance(w, tuple):
        return w
    if w == "stroke":
        return 0.0, te if te > 0 else t[-1]
    if w == "late":
        return te / 2, te
    if w == "tail":
        return t[-1] - TAIL, t[-1]
    if w == "plateau":
        return t_reach(r, "e", PLATEAU_FRAC), te
    raise ValueError(f"unknown window {w!r}")


def _cut(r, tr, w):
    t0, t1 = window(r, w)
    t = r.t
    sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    return t[sel], trace(r, tr)[sel]


def t_reach(r, tr, frac):
    t, y = _cut(r, tr, "stroke")
    m = np.abs(y).max()
    return _first(t, np.abs(y), frac * m)


def t_return_abs(r, tr, frac):
    te = ramp_end(r)
    y = trace(r, tr)
    m = np.abs(y).max()
    return _first(r.t, np.abs(y), frac * m, above=False, start=te)


def rise(r, tr, lo, hi):
    t, y = r.t, trace(r, tr)
    n = max(1, len(t) // 10)
    final = float(np.mean(y[-n:]))
    s = np.sign(final) or 1.0
    t_lo = 0.0 if lo == 0 else _first(t, s * y, lo * abs(final))
    t_hi = _first(t, s * y, hi * abs(final))
    return t_hi - t_lo


def settle(r, tr, band):
    t, y = r.t, trace(r, tr)
    n = max(1, len(t) // 10)
    final = float(np.mean(y[-n:]))
    out = np.abs(y - final) > band * abs(final)
    if not out.any():
        return 0.0
    return float(t[len(t) - 1 - int(np.argmax(out[::-1]))])


def fall(r, tr):
    t, y = r.t, np.abs(trace(r, tr))
    m, tm = y.max(), float(t[np.argmax(y)])
    return (_first(t, y, 0.1 * m, above=False, start=tm)
            - _first(t, y, 0.9 * m, above=False, start=tm))


def _extrema(t, y):
    """Indices of the local maxima and minima of y (sign changes of its slope)."""
    d = np.sign(np.diff(y))
    d[d == 0] = 1
    turn = np.flatnonzero(d[1:] != d[:-1]) + 1
    return [i for i in turn if d[i - 1] > 0], [i for i in turn if d[i - 1] < 0]


def first_max(r, tr, w):
    """(time after the window's start, value) of the first local maximum in the window."""
    t, y = _cut(r, tr, w)
    maxima, _ = _extrema(t, y)
    if not maxima:
        return math.nan, math.nan
    return float(t[maxima[0]] - t[0]), float(y[maxima[0]])


def swing(r, tr, w):
    """First local maximum in the window minus the local minimum that follows it."""
    t, y = _cut(r, tr, w)
    maxima, minima = _extrema(t, y)
    after = [i for i in minima if maxima and i > maxima[0]]
    if not after:
        return math.nan
    return float(y[maxima[0]] - y[after[0]])


def evaluate(m, recs: dict) -> float:
    """The value of a measure tuple (figures.py helpers) on the runs in ``recs``."""
    op = m[0]
    if op == "const":
        return float(m[1])
    if op in ("ratio", "pct", "reduction", "share", "minus"):
        a, b = evaluate(m[1], recs), evaluate(m[2], recs)
        return {"ratio": lambda: a / b, "pct": lambda: (a / b - 1) * 100,
                "reduction": lambda: (1 - a / b) * 100, "share": lambda: a / b * 100,
                "minus": lambda: a - b}[op]()
    if op == "spread":
        vals = np.array([evaluate(x, recs) for x in m[1:]])
        return float((vals.max() - vals.min()) / np.mean(vals) * 100)
    if op == "maxdiff":
        r1, r2 = _get(recs, m[1]), _get(recs, m[2])
        y1, y2 = trace(r1, m[3]), trace(r2, m[3])
        n = min(len(y1), len(y2))
        return float(np.abs(y1[:n] - y2[:n]).max() / np.abs(y2).max() * 100)
    if op == "ripple":
        _, key, ref, tr, w = m
        r, r0 = _get(recs, key), _get(recs, ref)
        t0, t1 = window(r, w)
        sel = (r.t >= t0) & (r.t <= t1)
        d = trace(r, tr) - np.interp(r.t, r0.t, trace(r0, tr))
        return float(d[sel].max() - d[sel].min())
    _, key, tr, arg = m
    r = _get(recs, key)
    if op == "param":
        return float(r.model.values.params[tr])
    if op == "maxabs":
        return float(np.abs(_cut(r, tr, arg)[1]).max())
    if op == "meanabs":
        return float(np.mean(np.abs(_cut(r, tr, arg)[1])))
    if op == "p2p":
        y = _cut(r, tr, arg)[1]
        return float(y.max() - y.min())
    if op == "final":
        return float(abs(trace(r, tr)[-1]))
    if op == "at":
        return float(np.interp(arg, r.t, trace(r, tr)))
    if op == "after_ramp":
        return float(abs(np.interp(ramp_end(r) + arg, r.t, trace(r, tr))))
    if op == "first_max_t":
        return first_max(r, tr, arg)[0]
    if op == "swing":
        return swing(r, tr, arg)
    if op == "slope":
        t, y = _cut(r, tr, arg)
        return float(np.polyfit(t, y, 1)[0])
    if op == "t_reach":
        return t_reach(r, tr, arg)
    if op == "t_return":
        return t_return_abs(r, tr, arg) - ramp_end(r)
    if op == "ctn_at_return":
        return float(np.interp(t_return_abs(r, tr, arg), r.t, r.trace("CTN")))
    if op == "rise":
        return rise(r, tr, *arg)
    if op == "settle":
        return settle(r, tr, arg)
    if op == "fall":
        return fall(r, tr)
    if op == "xmy":
        return float(np.mean(_cut(r, "xmy", arg)[1]))
    if op == "maxxmy":
        return float(np.abs(trace(r, "xmy")).max())
    raise ValueError(f"unknown measure {op!r}")


def _get(recs, key) -> Run:
    rec = recs.get(key)
    if rec is None:
        raise Missing(f"run {key} not made")
    if rec.run is None:
        raise Missing(f"run {key} faulted: {rec.fault}")
    return rec.run


# ------------------------------------------------------------------ the table
def _verdict(q, v) -> str:
    if not np.isfinite(v):
        return ""
    if q.kind == "claim":
        if not q.expect:
            return ""
        op, x = q.expect
        return "yes" if (v < x if op == "<" else v > x) else "no"
    if q.thesis == 0:
        return "yes" if abs(v) <= NULL_POINTS else "no"
    d = abs(v - q.thesis) / abs(q.thesis) * 100
    return "yes" if d <= AGREE_PCT + 1e-9 else "close" if d <= CLOSE_PCT else "no"


def rows(recs: dict, quantities=None) -> list:
    """One dict per quantity whose runs were made (CSV_COLUMNS keys)."""
    out = []
    for q in (QUANTITIES + PARAMETERS) if quantities is None else quantities:
        try:
            v = evaluate(q.measure, recs)
        except Missing as exc:
            if "faulted" not in str(exc):
                continue
            v, fault = math.nan, str(exc)
        else:
            fault = ""
        note = q.note
        extras = []
        for label, m in q.also:
            try:
                extras.append(f"{label}: {_fmt(evaluate(m, recs))}")
            except Missing:
                pass
        if extras:
            note = (note + "; " if note else "") + "; ".join(extras)
        if fault:
            note = (note + "; " if note else "") + fault
        diff = v - q.thesis if q.thesis is not None else math.nan
        if abs(diff) <= 1e-12 * max(1.0, abs(q.thesis or 0)):
            diff = 0.0                                   # float noise of read-back inputs
        dpct = diff / abs(q.thesis) * 100 if q.thesis not in (None, 0) else math.nan
        out.append({"quantity": q.quantity, "figure": q.figure, "kind": q.kind,
                    "thesis": q.thesis, "thesis_text": q.thesis_text, "emulated": v,
                    "unit": q.unit, "difference": diff, "difference_pct": dpct,
                    "agrees": _verdict(q, v), "note": note})
    return out


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "" if x is None else "nan"
    if x == 0:
        return "0"
    return f"{x:.4g}" if abs(x) >= 1e-3 else f"{x:.3g}"


def comparison_csv(table: list) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in table:
        w.writerow([r["quantity"], r["figure"], r["kind"],
                    "" if r["thesis"] is None else repr(r["thesis"]),
                    f"{r['emulated']:.6g}", r["unit"],
                    "" if not np.isfinite(r["difference"]) else f"{r['difference']:.6g}",
                    "" if not np.isfinite(r["difference_pct"]) else f"{r['difference_pct']:.3g}",
                    r["agrees"], r["note"]])
    return buf.getvalue()


def _md_cell(s) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def comparison_markdown(table: list, recs: dict, patch_path: str, figs: list) -> str:
    """The markdown tables; deterministic (no timings), so the committed copy diffs cleanly."""
    L = ["# Thesis comparison: Chapters 4 and 5 against the emulator", "",
         "Generated by `eai680 reproduce --table` from `" + patch_path + "` (do not edit by "
         "hand; the figure data and the measure definitions are in "
         "`eai680/tools/figures.py`). Every emulated value is measured on a run of the "
         "patch. Difference = emulated - thesis. *Agrees*: `yes` within "
         f"{AGREE_PCT:g}% of the thesis value (about what a strip chart reads), `close` within "
         f"{CLOSE_PCT:g}%, else `no`; a 'no change' statement (thesis 0 %) agrees within "
         f"{NULL_POINTS:g} points; a statement agrees when its measure has the sign it implies.",
         "", "Figures run: " + ", ".join(f.number for f in figs) +
         f" ({len(recs)} runs). See docs/FIGURES.md for each figure's parameters and what "
         "is inferred; runs marked (extra) are alternative readings tried for the notes, "
         "not panels of the thesis's figures.", ""]
    sections = (("Numbers the thesis states", ("number", "derived")),
                ("Statements the thesis makes, measured", ("claim",)),
                ("Inputs the thesis prints, as the runs used them", ("parameter",)))
    for title, kinds in sections:
        sel = [r for r in table if r["kind"] in kinds]
        if not sel:
            continue
        L += [f"## {title}", "",
              "| quantity | figure | thesis | emulated | unit | difference | diff % | agrees | note |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in sel:
            th = _fmt(r["thesis"]) if r["thesis"] is not None else ""
            if r["thesis_text"]:
                th = f"{th} ({r['thesis_text']})" if th else r["thesis_text"]
            L.append("| " + " | ".join(_md_cell(c) for c in (
                r["quantity"], r["figure"], th, _fmt(r["emulated"]), r["unit"],
                _fmt(r["difference"]) if np.isfinite(r["difference"]) else "",
                f"{r['difference_pct']:+.0f}" if np.isfinite(r["difference_pct"]) else "",
                r["agrees"], r["note"])) + " |")
        L.append("")
    L += ["## Runs", "", "Overloads (|output| > 1 MU) are findings of the patch's scaling; "
          "the emulator does not clip, so they do not change the values above.", "",
          "| run | case | overrides | solver steps | overloads |", "|---|---|---|---|---|"]
    for key, rec in recs.items():
        ov = {**rec.fig.common, **rec.variant.set}
        sets = ", ".join(f"{k}={v:g}" for k, v in ov.items()) or "-"
        if rec.run is None:
            steps, ovl = "-", "RUN FAULT: " + rec.fault
        else:
            steps = str(rec.run.result.stats["steps"])
            ovl = ", ".join(f"{o.element} {o.label} {o.peak_MU:.3g} MU"
                            for o in rec.run.overloads) or "none"
        tag = " (extra)" if rec.variant.extra else ""
        L.append(f"| {key}{tag} | {rec.fig.case} | {_md_cell(sets)} | {steps} | "
                 f"{_md_cell(ovl)} |")
    L.append("")
    return "\n".join(L)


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
    _atomic_write(csv_path, comparison_csv(table))
    md_path = args.table or os.path.join(args.out, "THESIS_COMPARISON.md")
    if os.path.dirname(md_path):
        os.makedirs(os.path.dirname(md_path), exist_ok=True)
    _atomic_write(md_path, comparison_markdown(table, recs, args.patch, figs))
    n_ok = sum(1 for r in table if r["agrees"] == "yes")
    n_judged = sum(1 for r in table if r["agrees"])
    print(f"wrote {csv_path} and {md_path}: {len(table)} rows, {n_ok} of {n_judged} "
          f"judged rows agree ({seconds:.1f} s of runs)")
    faulted = [k for k, r in recs.items() if r.run is None]
    return EXIT_FINDINGS if faulted else EXIT_OK
