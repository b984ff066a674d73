"""How each linear element kind stamps its output row, and which switching surfaces
each kind has. Called at compile time and whenever a latched regime bit changes
(a located event), never per integration step.

A row is a list of (signal index, coefficient): out = sum coeff * signal. Signal 0
is the +1 MU reference, so a constant c is (0, c). A surface is a tuple
(name, row over the extended vector [signals, raw nonlinear outputs, raw integrator
inputs], offset while the bit is clear, offset while the bit is set); its latched
bit is "g > 0".
"""
from __future__ import annotations

ONE = 0  # signal index of the +1 MU reference


def raw_row(el):
    """Unlimited output of a summer / pot-feedback amplifier: -(sum g_i x_i) / (g_fb k_fb)."""
    div = el.p.get("fb_gain", 1.0) * el.p.get("fb_k", 1.0)
    return [(s, -g / div) for s, g in el.ins]


def limited(el, bits, row):
    s = el.surf
    if "hi" in s and bits[s["hi"]]:
        return [(ONE, el.p["hi"])]
    if "lo" in s and not bits[s["lo"]]:
        return [(ONE, el.p["lo"])]
    return row


def row_pot(el, bits):
    s, g = el.ins[0]
    return [(s, g * el.p["k"])]


def row_sum(el, bits):
    return limited(el, bits, raw_row(el))


def row_switch(el, bits):
    on = bool(bits[el.surf["ctl"]]) != el.p["ctl_negate"]
    if on:
        return [el.ins[0]]
    alt = el.p.get("alt")
    return [(alt, el.p["alt_sign"])] if alt is not None else []


def row_abs(el, bits):
    s, g = el.ins[0]
    return [(s, g if bits[el.surf["sign"]] else -g)]


def row_dz(el, bits):
    (x, g), d = el.ins[0], el.p["width"]
    if bits[el.surf["hi"]]:
        return [(x, g), (ONE, -d)]
    if not bits[el.surf["lo"]]:
        return [(x, g), (ONE, d)]
    return []


ROWS = {"pot": row_pot, "sum": row_sum, "hg": row_sum, "switch": row_switch,
        "abs": row_abs, "dz": row_dz}


def surfaces(el, n_sig):
    """The switching surfaces an element owns (before clipping surfaces)."""
    k, p = el.kind.keyword, el.p
    if k in ("sum", "hg") and el.linear:
        out = []
        if "hi" in p:
            out.append(("hi", raw_row(el), -p["hi"], -p["hi"]))
        if "lo" in p:
            out.append(("lo", raw_row(el), -p["lo"], -p["lo"]))
        return out
    if k == "cmp":
        h = p["hyst"] / 2.0
        return [("logic", list(el.ins), -h, h)]
    if k == "abs":
        return [("sign", [el.ins[0]], 0.0, 0.0)]
    if k == "dz":
        d = p["width"]
        return [("hi", [el.ins[0]], -d, -d), ("lo", [el.ins[0]], d, d)]
    return []
