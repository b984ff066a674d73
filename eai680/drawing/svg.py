"""Write a placed and routed layout as SVG.

Every element is a ``<g class="element" id="ID">`` with a ``<title>``; every wire is a
``<path class="wire">`` carrying ``data-src``, ``data-dst``, ``data-port`` and
``data-index``, so a reader (or a test) finds each connection of the patch in the file.
"""
from __future__ import annotations

from html import escape

from ..blocks import KINDS
from .symbols import FONT, GRID, TRIANGLES, draw

INK, LOGIC_INK, GROUP_FILL = "#1d2b3a", "#6b4c9a", "#f4f7fb"


def _path(points):
    return "M" + " L".join(f"{x:g},{y:g}" for x, y in points)


def _negated(lay, r) -> bool:
    ref = lay.nodes[r.wire.dst].decl.fields.get(r.wire.port)
    return bool(getattr(ref, "negate", False))


def render(lay, marked=(), title="") -> str:
    """The SVG document of ``lay``; ``marked`` ids are drawn as overloaded."""
    w, h = lay.width, lay.height
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:g}" height="{h:g}" '
           f'viewBox="0 0 {w:g} {h:g}" font-family="{FONT}">',
           f"<title>{escape(title)}</title>",
           '<defs><marker id="arrow" viewBox="0 0 8 8" refX="7" refY="4" markerWidth="6" '
           'markerHeight="6" orient="auto-start-reverse"><path d="M0,0 L8,4 L0,8 z" '
           f'fill="{INK}"/></marker></defs>',
           f'<rect width="{w:g}" height="{h:g}" fill="#fff"/>']
    if lay.heading is not None:
        t = lay.heading
        out.append(f'<text class="heading" x="{t.x:g}" y="{t.y:g}" font-size="{t.size}" '
                   f'font-weight="bold" fill="#1d2b3a">{escape(t.text)}</text>')
    for g in lay.groups:
        b = g.box
        out.append(f'<rect class="group" x="{b.x:g}" y="{b.y:g}" width="{b.w:g}" '
                   f'height="{b.h:g}" rx="6" fill="{GROUP_FILL}" stroke="#c9d3df"/>')
        if g.title_text is not None:
            t = g.title_text
            out.append(f'<text class="group-title" x="{t.x:g}" y="{t.y:g}" '
                       f'font-size="{t.size}" font-weight="bold" fill="#34495e">'
                       f'{escape(t.text)}</text>')
    for k, r in enumerate(lay.routes):
        wv = r.wire
        src = lay.nodes[r.src]
        arrow = "" if _negated(lay, r) else ' marker-end="url(#arrow)"'
        what = " ".join([wv.src] + [t.text for t in src.texts if t.cls == "label"])
        ink = LOGIC_INK if wv.logic else INK
        dash = ' stroke-dasharray="5,3"' if wv.logic else ""
        out.append(f'<path class="wire{" logic" if wv.logic else ""}" id="wire-{k}" '
                   f'data-src="{escape(wv.src)}" data-dst="{wv.dst}" data-port="{wv.port}" '
                   f'data-index="{wv.index}" d="{_path(r.points)}" fill="none" '
                   f'stroke="{ink}" stroke-width="1.1"{dash}{arrow}>'
                   f'<title>{escape(what)} to {wv.dst}.{wv.port}</title></path>')
    for r in lay.routes:
        if _negated(lay, r):                  # !C34: the inversion bubble at the input
            (x0, y0), (x1, y1) = r.points[-2], r.points[-1]
            ux = (x1 > x0) - (x1 < x0)
            uy = (y1 > y0) - (y1 < y0)
            out.append(f'<circle class="negate" cx="{x1 - 4 * ux:g}" cy="{y1 - 4 * uy:g}" '
                       f'r="3.2" fill="#fff" stroke="{LOGIC_INK}" stroke-width="1.1"/>')
        if r.junction is not None:
            x, y = r.junction
            out.append(f'<circle class="junction" cx="{x:g}" cy="{y:g}" r="2.6" fill="{INK}"/>')
    gains = {}
    for wv, _ in lay.wires:
        gains[(wv.dst, wv.port, wv.index)] = wv.gain
    for node in lay.nodes.values():
        out.append(_node(node, node.id in marked, gains))
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _node(node, marked, gains) -> str:
    x, y, s = node.x, node.y, node.shape
    if node.kind == "ref":
        sign = {"+REF": "+1", "-REF": "-1"}.get(node.id[3:].split(":")[0], node.id[3:5])
        return (f'<g class="reference" id="{escape(node.id)}"><rect x="{x}" y="{y + 12}" '
                f'width="{s.w}" height="{s.h - 24}" rx="3" fill="#fff7d6" stroke="#a0862c"/>'
                f'<text x="{x + s.w / 2}" y="{y + s.h / 2 + 3}" font-size="9" '
                f'text-anchor="middle" fill="#5a4a10">{sign}</text></g>')
    d = node.decl
    cls = f"element kind-{d.kind}" + (" overloaded" if marked else "")
    tip = f"{d.id} {d.kind}" + (f": {d.comment}" if d.comment else "")
    out = [f'<g class="{cls}" id="{d.id}"><title>{escape(tip)}</title>', draw(d, x, y, s, marked)]
    symbol = KINDS[d.kind].symbol
    if symbol in TRIANGLES:
        for (port, i), (dx, dy, _) in s.ports.items():
            if port == "in":
                g = gains.get((d.id, port, i), 1.0)
                gx = x + dx + (GRID + 2 if symbol == "integrator" else 2)
                out.append(f'<text x="{gx}" y="{y + dy + 2.5}" font-size="7" '
                           f'fill="#555">{g:g}</text>')
    ic = d.fields.get("ic")
    if ic is not None and hasattr(ic, "expr"):    # an IC value: written where a wire would enter
        sx = x + 2 * GRID
        out.append(f'<line x1="{sx}" y1="{y + 4}" x2="{sx}" y2="{y + 2 * GRID + 2}" '
                   f'stroke="#111" stroke-width="1.2"/>')
        out.append(f'<text x="{sx + 3}" y="{y + 9}" font-size="7" fill="#333">'
                   f'IC {escape(ic.expr.text)}</text>')
    mode = d.fields.get("mode")
    if mode is not None:
        out.append(f'<text x="{x + s.w - 2}" y="{y + s.h - 1}" font-size="7" '
                   f'text-anchor="end" fill="#333">{mode.value}</text>')
    for t in node.texts:
        fill = {"peak overload": "#c0392b", "peak": "#2c7a3f", "setting": "#1d4f91"}.get(
            t.cls, "#111")
        weight = ' font-weight="bold"' if "overload" in t.cls else ""
        out.append(f'<text class="{t.cls}" x="{t.x:.1f}" y="{t.y:.1f}" font-size="{t.size}" '
                   f'fill="{fill}"{weight}>{escape(t.text)}</text>')
    out.append("</g>")
    return "\n".join(out)
