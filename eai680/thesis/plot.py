"""Strip charts of a figure's runs, drawn the way a pen recorder would have them.

Traces are stacked over problem time like the channels of a recorder; a figure's panels
are columns sharing each channel's scale (layout "panels") or one column with the
variants overlaid (layout "overlay"). matplotlib is an optional extra ("plot"): this
module imports it only when asked to draw.
"""
from __future__ import annotations

import importlib.util
import textwrap

from .figures import Figure, Variant, series

#: channel -> axis label with units
CHANNELS = {
    "e": "e, spool displacement (in)",
    "e_eff": "e_eff, spool opening past the overlap (in)",
    "E": "E, workpiece radial error (in)",
    "CTN": "CTN, criterion (in-sec)",
    "X_c": "X_c, linkage input (in)",
    "Y_c": "Y_c, actuator displacement (in)",
    "Ydot_c": "Ydot_c, actuator velocity (in/sec)",
    "P_L": "P_L, load pressure (psi)",
    "Q_L": "Q_L, load flow (in^3/sec)",
    "F_dyn": "F_dyn, cutting force (lb)",
}
#: parameter -> (symbol, unit) for panel labels
SYMBOLS = {
    "omega": ("ω", "rad/s"), "eps": ("ε", ""), "e_o": ("e_o", "in"), "G_a": ("G_a", "in²/in"),
    "P_s": ("P_s", "psi"), "A_h": ("A_h", "in²"), "L_t": ("L_t", "in³/s/psi"),
    "m": ("m", "lb-s²/in"), "beta_e": ("β_e", "psi"), "Xdot_c": ("Ẋ_c", "in/s"),
    "G_m": ("G_m", ""), "G_ctn": ("G_ctn", ""), "F1": ("F1", "lb/rev"),
}
INKS = ("#1f3a93", "#b22222", "#1e7b34", "#7b3294", "#c76b00")
STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1)))
PAPER = "#fbfaf0"
GRID_MAJOR = "#b9d3b0"
GRID_MINOR = "#e2ede0"
REF_INK = "#8c8c8c"


def available() -> bool:
    return importlib.util.find_spec("matplotlib") is not None


def filename(fig: Figure) -> str:
    """fig-4-02.png: zero-padded so the files sort in the thesis's order."""
    a, _, b = fig.number.partition("-")
    return f"fig-{a}-{int(b):02d}.png" if b.isdigit() else f"fig-{fig.number}.png"


def variant_label(fig: Figure, v: Variant) -> str:
    if v.label:
        text = v.label
    else:
        parts = []
        for k, val in v.set.items():
            sym, unit = SYMBOLS.get(k, (k, ""))
            parts.append(f"{sym} = {val:g}" + (f" {unit}" if unit else ""))
        text = ", ".join(parts) or "as Sec. 4.1"
    if v.inferred:
        text += " (inferred)"
    return f"({v.panel}) {text}" if v.panel else text


def paper(ax):
    """The recorder's paper: tinted, with a major and a minor grid."""
    ax.set_facecolor(PAPER)
    ax.minorticks_on()
    ax.grid(True, which="major", color=GRID_MAJOR, lw=0.8)
    ax.grid(True, which="minor", color=GRID_MINOR, lw=0.5)
    ax.set_axisbelow(True)
    ax.tick_params(labelsize=7)


def _series(rec, name):
    return rec.run.t, series(rec.run, name)


def _overload_text(rec) -> str:
    if rec.run is None:
        return "RUN FAULT"
    if not rec.run.overloads:
        return ""
    return "overload: " + ", ".join(o.element for o in rec.run.overloads)


def plot_figure(fig: Figure, recs: dict, path: str) -> str:
    """Draw ``fig`` from its records (key -> Record) into a PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [(v, recs.get(fig.key(v))) for v in fig.shown]
    shown = [(v, r) for v, r in shown if r is not None]
    ncols = len(shown) if fig.layout == "panels" else 1
    nrows = len(fig.traces)
    w = 8.5 if ncols == 1 else min(17.0, 2.2 + 3.4 * ncols)
    h = 1.2 + 2.0 * nrows + (0.35 if fig.layout == "overlay" else 0)
    f, axes = plt.subplots(nrows, ncols, figsize=(w, h + 1.0), sharex=True, sharey="row",
                           squeeze=False, layout="constrained")
    for j, (v, rec) in enumerate(shown):
        col = j if ncols > 1 else 0
        ink = INKS[0] if ncols > 1 else INKS[j % len(INKS)]
        style = "-" if ncols > 1 else STYLES[j % len(STYLES)]
        for i, name in enumerate(fig.traces):
            ax = axes[i][col]
            ref = fig.ref.get(name)
            if rec.run is not None and ref and (ncols > 1 or j == 0):
                t, y = _series(rec, ref)
                ax.plot(t, y, color=REF_INK, lw=0.9)
            if rec.run is not None:
                t, y = _series(rec, name)
                ax.plot(t, y, color=ink, ls=style, lw=1.1,
                        label=variant_label(fig, v) if (i == 0 and ncols == 1) else None)
        if ncols > 1:
            axes[0][col].set_title(variant_label(fig, v), fontsize=8)
            note = _overload_text(rec)
            if note:
                axes[0][col].text(0.99, 0.03, note, transform=axes[0][col].transAxes,
                                  ha="right", va="bottom", fontsize=6.5, color="#b22222")
    for i, name in enumerate(fig.traces):
        for col in range(ncols):
            ax = axes[i][col]
            paper(ax)
            if col == 0:
                text = CHANNELS.get(name, name)
                if name in fig.ref:
                    text += f"; grey: {fig.ref[name]}"
                ax.set_ylabel(textwrap.fill(text, 24), fontsize=8)
    for col in range(ncols):
        axes[-1][col].set_xlabel("t, problem time (s)", fontsize=8)
    if ncols == 1 and shown:
        axes[0][0].legend(fontsize=7, loc="best", framealpha=0.85)
        notes = [f"{v.panel or fig.number}: {_overload_text(r)}" for v, r in shown
                 if _overload_text(r)]
        if notes:
            axes[-1][0].text(0.99, 0.03, "; ".join(notes), transform=axes[-1][0].transAxes,
                             ha="right", va="bottom", fontsize=6.5, color="#b22222")
    head = f"FIGURE {fig.number}. " if fig.number.startswith("4-") else ""
    title = textwrap.fill(head + fig.caption, int(w * 12))
    common = ", ".join(f"{SYMBOLS.get(k, (k,))[0]} = {val:g}" for k, val in fig.common.items())
    sub = f"emulated: case {fig.case}" + (f"; {common}" if common else "")
    if fig.annotation:
        sub += f"   |   thesis annotation: {fig.annotation}"
    f.suptitle(title + "\n" + textwrap.fill(sub, int(w * 14)), fontsize=9)
    f.savefig(path, dpi=110, facecolor="white")
    plt.close(f)
    return path

