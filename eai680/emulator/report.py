"""Reports: pure functions of a finished run (traces, overload table, summary)."""
from __future__ import annotations

import csv
import io
import os

from .files import atomic_write

TRACE_FIXED = ("T", "t")
OVERLOAD_COLUMNS = ("element", "label", "first_T", "first_t", "peak_MU", "time_over")


def trace_columns(run):
    """(names, columns): T, t, each label in problem units, then every output in MU."""
    names = list(TRACE_FIXED)
    cols = [run.T, run.t]
    for name in run.labels:
        names.append(name)
        cols.append(run.trace(name))
    for sig, sname in enumerate(run.model.signals):
        if sig == 0:
            continue
        names.append(sname)
        cols.append(run.result.Y[:, sig])
    return names, cols


def trace_csv(run) -> str:
    names, cols = trace_columns(run)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for i in range(len(run.T)):
        w.writerow([f"{c[i] + 0.0:.10g}" for c in cols])
    return buf.getvalue()


def overloads_csv(run) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(OVERLOAD_COLUMNS)
    for o in run.overloads:
        w.writerow([o.element, o.label, f"{o.first_T:.8g}", f"{o.first_t:.8g}",
                    f"{o.peak_MU:.6g}", f"{o.time_over:.8g}"])
    return buf.getvalue()


def write_run(run, out_dir: str) -> tuple[str, str]:
    os.makedirs(out_dir, exist_ok=True)
    tp = os.path.join(out_dir, "trace.csv")
    op = os.path.join(out_dir, "overloads.csv")
    atomic_write(tp, trace_csv(run))
    atomic_write(op, overloads_csv(run))
    return tp, op


def summary(run) -> str:
    m = run.model
    lines = [f"patch {m.patch.path}, case {m.values.case or '(none)'}: "
             f"t = 0..{run.t[-1]:.6g} s problem time, T = 0..{run.T[-1]:.6g} s computer time "
             f"(B_s = {m.time_scale:g})"]
    st = run.result.stats
    lines.append(f"solver: {st['steps']} steps, {st['rejected']} rejected, {st['events']} events, "
                 f"{st['rhs_evaluations']} circuit evaluations")
    for name in run.labels:
        v = run.trace(name)
        lines.append(f"  {name:>10s}: final {v[-1] + 0.0: .6g}   min {v.min() + 0.0: .6g}   "
                     f"max {v.max() + 0.0: .6g}")
    if run.halted:
        lines.append(f"HALTED to HOLD at the first overload: {run.halted[0]} at T={run.halted[1]:.6g} s")
    if run.overloads:
        thr = m.values.machine["overload"]
        lines.append(f"OVERLOAD (|out| > {thr:g} MU) on {len(run.overloads)} amplifier(s):")
        for o in run.overloads:
            lines.append(f"  {o.element} {o.label}: first at T={o.first_T:.6g} s (t={o.first_t:.6g} s), "
                         f"peak {o.peak_MU:.4g} MU, {o.time_over:.6g} s over")
    else:
        lines.append("no overloads")
    return "\n".join(lines)
