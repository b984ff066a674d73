"""The strip-chart recorder's view of any run: one channel a variable, over problem time.

Channels are the labelled variables in problem units; where an amplifier carrying a
variable (an amplifier labelled with that name, of either sign) overloaded, the
intervals where its |output| exceeded the threshold are shaded on that channel. The
same chart comes from a finished run in Python (``Run.plot()``) or from a folder
written by ``eai680 run`` (``eai680 plot``). The recorder's paper, inks and grid are
the thesis figures' (``eai680.thesis.plot``): one home for the strip-chart style.
matplotlib is the optional ``plot`` extra, imported only to draw.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..blocks.base import FieldSpec, FieldParseError, parse_field
from ..emulator import settings
from ..emulator.report import TRACE_FIXED, TraceLayout
from ..errors import UsageError
from ..thesis import plot as style

OVERLOAD_FILL = "#f4b6ae"
_ELEMENT_COLUMN = re.compile(r"^[A-Z][A-Z_]*[0-9][A-Z0-9_]*$")   # A012, S34B, M01
_LABEL_SPEC = FieldSpec("label", "label")


@dataclass
class Channel:
    name: str
    values: np.ndarray                 # problem units
    unit: str = ""
    overloads: list = field(default_factory=list)   # [(element, [(t0, t1), ...])]


def intervals(t, mu, threshold) -> list:
    """[(t0, t1)] of the samples where |mu| > threshold (a lone sample: a zero-width span)."""
    over = np.abs(mu) > threshold
    if not over.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], over.astype(np.int8), [0]))))
    return [(float(t[a]), float(t[b - 1])) for a, b in zip(edges[::2], edges[1::2])]


def label_name(text: str):
    """The variable a label such as ``[e/s_e]`` names, or None."""
    try:
        return parse_field(_LABEL_SPEC, text, 1).name
    except FieldParseError:
        return None


def _pick(available, names, where):
    if not names:
        return list(available)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise UsageError(f"--vars {','.join(unknown)}: not a variable of {where} (variables: "
                         f"{', '.join(available) or 'none'})")
    return list(names)


def from_run(run, names=None):
    """(t, channels) of an api.Run."""
    model = run.model
    thr = model.values.machine["overload"]
    over = {}
    for o in run.overloads:
        name = label_name(o.label) if o.label else None
        if name:
            over.setdefault(name, []).append((o.element, intervals(run.t, run.mu(o.element), thr)))
    units = TraceLayout(model).label_units        # the trace's own units, one home
    chans = [Channel(n, run.trace(n), units.get(n, ""), over.get(n, []))
             for n in _pick(run.labels, names, model.patch.path)]
    return run.t, chans


def from_dir(rd, names=None):
    """(t, channels) of a rundir.RunDir; overloads shaded past the threshold the run used
    (its run.csv; the default threshold for a folder written before run.csv existed)."""
    labels = rd.labels
    if labels is None:      # no trace.units.csv: the columns before the first element output
        labels = []
        for n in (n for n in rd.names if n not in TRACE_FIXED):
            if _ELEMENT_COLUMN.match(n):
                break
            labels.append(n)
    thr = rd.machine("overload", settings.DEFAULTS["overload"])
    t = rd.columns["t"]
    over = {}
    for o in rd.overloads:
        name = label_name(o["label"]) if o["label"] else None
        if name and o["element"] in rd.columns:
            over.setdefault(name, []).append(
                (o["element"], intervals(t, rd.columns[o["element"]], thr)))
    chans = [Channel(n, rd.columns[n], rd.units.get(n, ""),
                     over.get(n, []))
             for n in _pick(labels, names, rd.path)]
    return t, chans


def plot(t, channels, path=None, title=""):
    """Draw the channels as a strip chart; save to ``path`` (.png or .svg) if given.

    Returns the matplotlib Figure (a notebook shows it).
    """
    if path is not None and not str(path).lower().endswith((".png", ".svg")):
        raise UsageError(f"--out {path}: expected a file name ending in .png or .svg")
    if not style.available():
        raise UsageError("a strip chart needs matplotlib, the optional 'plot' extra "
                         "(pip install -e '.[plot]')")
    if not channels:
        raise UsageError("nothing to plot: the run has no labelled variables")
    from matplotlib.figure import Figure   # no pyplot: no global state, no backend to pick

    n = len(channels)
    fig = Figure(figsize=(8.5, 1.0 + 1.45 * n), layout="constrained")
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    for ax, ch in zip(axes[:, 0], channels):
        style.paper(ax)
        for element, spans in ch.overloads:
            for a, b in spans:
                ax.axvspan(a, b, color=OVERLOAD_FILL, alpha=0.7, lw=0)
        ax.plot(t, ch.values, color=style.INKS[0], lw=1.1)
        unit = f" ({ch.unit})" if ch.unit else ""
        ax.set_ylabel(f"{ch.name}{unit}", fontsize=8)
        if ch.overloads:
            ax.text(0.99, 0.04, "overload: " + ", ".join(e for e, _ in ch.overloads),
                    transform=ax.transAxes, ha="right", va="bottom", fontsize=6.5,
                    color="#b22222")
    axes[-1, 0].set_xlabel("t, problem time (s)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    if path is not None:
        try:
            fig.savefig(path, dpi=110, facecolor="white")
        except OSError as exc:
            raise UsageError(f"--out {path}: cannot write: {exc.strerror or exc}") from None
    return fig


def title(model) -> str:
    import os
    return f"{os.path.basename(model.patch.path)}, case {model.values.case or '(none)'}"
