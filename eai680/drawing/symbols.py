"""The analog programmer's symbols: each kind's outline, its ports, and its SVG.

Which symbol a kind has is the kind's own answer (its ``symbol``, ``mark``, ``icon``
and ``icon_dot``, blocks/kind.py); how each symbol is drawn is decided here.

Sizes and port offsets are multiples of the routing grid ``GRID`` so that every port
lies on a grid point and every wire can leave or enter it straight. Inputs are on the
left (on the right of a mirrored feedback element), the output on the right, IC and
feedback inputs on top, logic inputs (ctl, hold, reset) underneath.

The ports themselves are the wires' (``Patch.wires()``, read from the kinds' declared
fields); only where each sits is decided here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from html import escape

from ..blocks import KINDS

GRID = 10
FONT = "DejaVu Sans Mono, Menlo, Consolas, monospace"
CHAR_W = 0.61          # advance of a monospace character, in font sizes
TOP_PORTS = ("ic", "fb")
BOTTOM_PORTS = ("ctl", "hold", "reset")
TRIANGLES = ("triangle", "integrator")    # the symbols drawn as an amplifier's triangle
NUMBERED_PREFIXES = ("A", "P")            # amplifiers and pots are known by their number


def text_width(text: str, size: float) -> float:
    return len(text) * CHAR_W * size


@dataclass
class Shape:
    """An outline of w x h with its ports at offsets from the top-left corner.

    ``ports`` maps (port, index) -> (dx, dy, side), side the direction a wire leaves
    the port in: "W", "E", "N" or "S". ``out`` is the output port, or None.
    """

    kind: str
    w: int
    h: int
    ports: dict = field(default_factory=dict)
    out: tuple | None = None
    mirrored: bool = False
    limiter: bool = False


def _round_up(v, step):
    return int(-(-v // step) * step)


def shape(decl, ports, mirrored: bool = False) -> Shape:
    """The outline of one element with its connected input ``ports`` [(port, index)]
    (from the patch's wire list); mirrored: a feedback element, drawn right to left."""
    kind = KINDS[decl.kind]
    left = [p for p in ports if p[0] not in TOP_PORTS + BOTTOM_PORTS]
    top = [p for p in ports if p[0] in TOP_PORTS]
    bottom = [p for p in ports if p[0] in BOTTOM_PORTS]
    limiter = "max" in decl.fields or "min" in decl.fields      # a feedback limiter
    n = len(left)
    if kind.symbol == "circle":
        w, h = 30, 4 * GRID
    else:
        w = 60 if kind.symbol == "integrator" else 50
        h = max(4 * GRID, _round_up(GRID * (n + 2), 2 * GRID))
    head = _head(decl, limiter)
    body_top, body_h = head, h
    h += head
    s = Shape(decl.kind, w, h, mirrored=mirrored, limiter=limiter)
    centre = body_top + body_h // 2          # a grid point: body_h is a multiple of 2 GRID
    for i, p in enumerate(left):
        # symmetric about the output; with an even count the centre point stays free
        k = i - (n - 1) / 2 if n % 2 else (i - n // 2 + (1 if i >= n // 2 else 0))
        s.ports[p] = (0, int(centre + GRID * k), "W")
    for p in top:
        dx = GRID if p[0] == "fb" else 2 * GRID
        s.ports[p] = (dx, 0, "N")
    for i, p in enumerate(bottom):
        s.ports[p] = (GRID * (1 + i if kind.symbol == "integrator" else 2 + i), h, "S")
    if kind.analog_output or kind.logic_output:
        s.out = (w, centre, "E")
    if mirrored:
        s.ports = {k: (w - dx, dy, {"W": "E", "E": "W"}.get(side, side))
                   for k, (dx, dy, side) in s.ports.items()}
        if s.out is not None:
            s.out = (0, s.out[1], "W")
    return s


def _head(decl, limiter: bool) -> int:
    """The room above the body: for the limiter's mark, or for the IC value's stub."""
    return 2 * GRID if limiter or "ic" in decl.fields else 0


def _t(x, y, text, size=10, anchor="middle", cls="", fill="#111"):
    c = f' class="{cls}"' if cls else ""
    return (f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
            f'fill="{fill}"{c}>{escape(text)}</text>')


def number(decl) -> str:
    """What is written inside the symbol: the number, without the prefix the shape shows."""
    if KINDS[decl.kind].prefix in NUMBERED_PREFIXES:
        return decl.id[1:]
    return decl.id


def draw(decl, x, y, s: Shape, marked: bool = False) -> str:
    """SVG of one element's symbol with its top-left corner at (x, y)."""
    stroke = "#c0392b" if marked else "#111"
    fill = "#fde2de" if marked else "#fff"
    st = f'stroke="{stroke}" stroke-width="1.4" fill="{fill}"'
    w, h = s.w, s.h
    out = []
    kind = KINDS[decl.kind]
    body_top = y + _head(decl, s.limiter)
    bh = y + h - body_top
    if kind.symbol == "circle":
        cx, cy = x + w / 2, y + h / 2
        out.append(f'<circle cx="{cx}" cy="{cy}" r="{w / 2 - 1}" {st}/>')
        out.append(_t(cx, cy + 3.5, number(decl), 10))
    elif kind.symbol in TRIANGLES:
        x0 = x + (GRID if kind.symbol == "integrator" else 0)
        if kind.symbol == "integrator":
            out.append(f'<rect x="{x}" y="{body_top + 4}" width="{GRID}" height="{bh - 8}" {st}/>')
        out.append(f'<polygon points="{x0},{body_top} {x + w},{body_top + bh / 2} '
                   f'{x0},{body_top + bh}" {st}/>')
        out.append(_t(x0 + (x + w - x0) * 0.45, body_top + bh / 2 + 3.5, number(decl), 10))
        for (port, _), (dx, dy, side) in s.ports.items():
            if side == "N":                                  # a stub down to the outline
                edge = body_top + (x + dx - x0) / (x + w - x0) * bh / 2
                out.append(f'<line x1="{x + dx}" y1="{y}" x2="{x + dx}" y2="{edge:.1f}" '
                           f'stroke="{stroke}" stroke-width="1.2"/>')
        if kind.mark:
            out.append(_t(x0 + 13, body_top + bh / 2 + 12, kind.mark, 6, anchor="start"))
        if s.limiter:
            lo, hi = decl.fields.get("min"), decl.fields.get("max")
            mx = x + w / 2
            out.append(f'<path d="M{x0 + 4},{body_top + 2} V{y + 6} H{x + w - 6} '
                       f'V{body_top + bh / 2 - 4}" fill="none" stroke="{stroke}" stroke-width="1"/>')
            out.append(f'<polygon points="{mx - 5},{y + 1} {mx - 5},{y + 11} {mx + 4},{y + 6}" '
                       f'fill="{stroke}"/>')
            out.append(f'<line x1="{mx + 4}" y1="{y}" x2="{mx + 4}" y2="{y + 12}" '
                       f'stroke="{stroke}" stroke-width="1.2"/>')
            text = " ".join(t for t in (f"≥{lo.expr.text}" if lo else "",
                                        f"≤{hi.expr.text}" if hi else "") if t)
            out.append(_t(x0 + 9, y + 17, text, 7, anchor="start", cls="limit"))
    else:
        out.append(f'<rect x="{x}" y="{body_top}" width="{w}" height="{bh}" rx="2" {st}/>')
        cx, cy = x + w / 2, body_top + bh / 2
        out.append(_icon(kind, cx, cy, stroke))
        out.append(_t(cx, body_top + bh - 4, number(decl), 8))
    return "\n".join(out)


def _icon(kind, cx, cy, ink) -> str:
    """A boxed kind's icon (its ``icon`` path, M points moved to the centre cx, cy)."""
    if not kind.icon:
        return ""
    d = " ".join(_moved(step, cx, cy) if step.startswith("M") else step
                 for step in kind.icon.split())
    out = f'<path d="{d}" fill="none" stroke="{ink}" stroke-width="1.2"/>'
    if kind.icon_dot is not None:
        dx, dy = kind.icon_dot
        out += f'<circle cx="{cx + dx}" cy="{cy + dy}" r="1.8" fill="{ink}"/>'
    return out


def _moved(step: str, cx, cy) -> str:
    """An icon's move ``M-6,-13`` made absolute: ``M{cx - 6},{cy - 13}``."""
    dx, dy = (int(v) for v in step[1:].split(","))
    return f"M{cx + dx},{cy + dy}"
