"""The circuit diagram of a patch: what is written beside each element, then layout,
routing and SVG (or PNG through the optional ``draw`` extra).

The case decides the pot settings written under the pots (the pot sheet's setting, one
home for it) and the scales in the labels (``[-Ydot_c/s_Yd]`` is written
``[-Ydot_c/10]``). A run folder adds each amplifier's peak |MU| and marks the
overloaded ones. A patch that does not compile for the case is refused with its errors.
"""
from __future__ import annotations

import importlib.util
import os

from ..blocks import KINDS
from ..blocks.base import Label
from ..emulator.compile import build_model
from ..emulator.sheets import pot_sheet, substitute_scales
from ..errors import UsageError
from .layout import layout
from .route import route_all
from .svg import render


def png_available() -> bool:
    return importlib.util.find_spec("cairosvg") is not None


def diagram(patch, case=None, overrides=None, run=None):
    """(Layout, SVG text) of ``patch`` for ``case``; ``run`` is a rundir.RunDir or None."""
    model = build_model(patch, case, overrides)      # refuses a patch with errors
    if not patch.elements:
        raise UsageError(f"{patch.path}: nothing to draw: the patch has no [elements]")
    rows, values = pot_sheet(patch, case, overrides)
    settings = {r.id: r.setting for r in rows}
    threshold = model.values.machine["overload"]
    marked = run.overloaded if run is not None else set()
    if run is not None:
        amps = [d.id for d in patch.elements if KINDS[d.kind].amplifier]
        missing = [a for a in amps if a not in run.columns]
        if missing:
            raise UsageError(f"{run.path}: trace.csv has no column for {', '.join(missing)}: "
                             f"not a run of {patch.path}?")

    def texts_for(decl):
        out = []
        if KINDS[decl.kind].on_pot_sheet:
            out.append((settings.get(decl.id, "?"), "setting"))
        lab = decl.fields.get("label")
        if isinstance(lab, Label):
            out.append((substitute_scales(lab.text, values.params), "label"))
        if run is not None and KINDS[decl.kind].amplifier:
            peak = run.peak(decl.id)
            if peak is not None:
                over = decl.id in marked or peak > threshold
                out.append((f"peak {peak:.3f} MU" + (" OVER" if over else ""),
                            "peak overload" if over else "peak"))
        return out

    title = f"{os.path.basename(patch.path)}, case {values.case or '(none)'}"
    if run is not None:
        title += f", peaks of the run in {run.path}"
    lay = layout(patch, texts_for, title)
    route_all(lay)
    if run is not None:
        marked = marked | {d.id for d in patch.elements if KINDS[d.kind].amplifier
                           and (run.peak(d.id) or 0) > threshold}
    return lay, render(lay, marked, title)


def write(svg_text: str, out: str) -> None:
    """Write the SVG, or a PNG of it when ``out`` ends in .png (needs cairosvg)."""
    from ..emulator.files import atomic_write

    if out.lower().endswith(".svg"):
        atomic_write(out, svg_text)
        return
    if not out.lower().endswith(".png"):
        raise UsageError(f"--out {out}: expected a file name ending in .svg or .png")
    if not png_available():
        raise UsageError("a PNG needs the optional 'draw' extra (pip install -e '.[draw]'); "
                         "write an .svg instead")
    try:
        import cairosvg
    except OSError as exc:      # the package is there but the cairo library is not
        raise UsageError(f"a PNG needs the cairo library, which cairosvg cannot load ({exc}); "
                         "write an .svg instead") from None
    try:
        cairosvg.svg2png(bytestring=svg_text.encode("utf-8"), write_to=out, scale=1.5,
                         background_color="white")
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write: {exc.strerror or exc}") from None
