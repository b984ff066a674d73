"""Measures of the Chapter 4 runs: the thesis quantities evaluated on them, and a verdict.

A quantity's measure is a tuple tree (built by the helpers in figures.py); evaluate()
computes it from the runs, and rows() turns every quantity into a comparison row with the
difference from the thesis value and whether they agree. Pure functions of the runs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..emulator.api import Run
from .figures import PARAMETERS, QUANTITIES, Figure, Variant
from .figures import series as trace

TAIL = 0.1          # s: "after the stroke" window, the last TAIL seconds of a run
PLATEAU_FRAC = 0.95  # the plateau starts where |e| first reaches this share of its max
AGREE_PCT = 10.0     # |difference| <= 10% of the thesis value: "yes"
CLOSE_PCT = 25.0     # <= 25%: "close"; more: "no"
NULL_POINTS = 5.0    # a "no change" (thesis 0 %) statement agrees within 5 points


@dataclass
class Record:
    """One finished (or faulted) variant run."""

    fig: Figure
    variant: Variant
    key: str
    run: Run | None
    seconds: float
    fault: str = ""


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



# ------------------------------------------------------------------ rows and verdicts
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
    """One dict per quantity whose runs were made (the keys of table.CSV_COLUMNS)."""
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
                extras.append(f"{label}: {fmt(evaluate(m, recs))}")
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


def fmt(x) -> str:
    """A number as the tables print it: 4 significant digits (3 below 1e-3)."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "" if x is None else "nan"
    if x == 0:
        return "0"
    return f"{x:.4g}" if abs(x) >= 1e-3 else f"{x:.3g}"

