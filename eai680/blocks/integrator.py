"""Inverting integrator in computer time, with its modes and its IC input.

OP: d(out)/dT = INVERTING * rate * sum g_i x_i; IC: out = IC_SIGN * ic (also while ic
changes: a "tracking" integrator is placed in the evaluation order after its IC input);
HOLD: frozen. hold=/reset= switch to HOLD / IC while a comparator's logic is true.

A feedback limiter (max=/min=, and the machine's clip) stops the output at its levels:
surfaces hi/lo on the output and rd on the raw input (which way it pushes) latch
whether it is integrating, so it holds the level and leaves it the moment its input
turns back (an integrator followed by a limiter would wind up beyond it instead).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import LABEL, IC_SIGN, INVERTING, Conn, ExprField, FieldSpec
from .kind import ONE, Element, Group


class TrackGroup(Group):
    """Integrators in IC whose output follows their (changing) IC input, at one level."""

    def __init__(self, els, n_sig, machine):
        self.els = els
        self.state = np.array([e.state for e in els], dtype=int)
        self.idx = np.array([e.sig for e in els], dtype=int)
        self.ic = np.array([e.ic_sig for e in els], dtype=int)
        self.sign = np.array([e.ic_sign for e in els])

    def evaluate(self, y, aux, circ):
        on = circ.ic_active[self.state]
        if on.any():
            y[self.idx] = np.where(on, IC_SIGN * self.sign * y[self.ic], y[self.idx])

    def latched_rows(self, regime):
        """While in IC an output is its IC input's row; otherwise it stays the state."""
        on = regime.ic_active[self.state]
        return {int(s): [(int(i), IC_SIGN * g)]
                for s, i, g in zip(self.idx[on], self.ic[on], self.sign[on])}


@dataclass(eq=False)
class Integrator(Element):
    keyword, prefix, amplifier, is_state = "int", "A", True, True
    equation, symbol = "sum", "integrator"
    syntax = ("A### int in=SRC[:GAIN], ... [ic=SRC|VALUE] [mode=OP|IC|HOLD] [hold=C##] "
              "[reset=C##] [rate=1|10|...] [max=LEVEL] [min=LEVEL] [label=[...]]")
    doc = ("Inverting integrator in computer time: d(out)/dT = -rate * sum g_i x_i in OP; "
           "out = -ic in IC; frozen in HOLD. hold=/reset= switch it by comparator logic; "
           "max=/min= are feedback-limiter levels in MU.")
    fields = (FieldSpec("in", "srclist", False, "inputs with gains 1 or 10"),
              FieldSpec("ic", "icin", False, "IC input (a source or a value in MU): out(0) = -ic"),
              FieldSpec("mode", "choice", False, "static mode", ("OP", "IC", "HOLD")),
              FieldSpec("hold", "logic", False, "HOLD while this logic is true"),
              FieldSpec("reset", "logic", False, "IC while this logic is true"),
              FieldSpec("rate", "expr", False, "time-scale (capacitor) selection"),
              FieldSpec("max", "expr", False, "upper feedback-limiter level, MU"),
              FieldSpec("min", "expr", False, "lower feedback-limiter level, MU"),
              LABEL)

    rate: float = 1.0
    mode: str = "OP"
    ic_sig: int | None = None     # IC input signal (ic=SOURCE)
    ic_sign: float = 1.0
    ic_const: float = 0.0         # IC input value (ic=VALUE)
    hold: object = None           # LogicIn
    reset: object = None          # LogicIn
    hi: float | None = None       # output levels where integration stops, MU
    lo: float | None = None       # (the limiter's max=/min=, within the machine's clip)
    limits: tuple = (None, None)  # max=, min= as written (None: absent)

    def connect(self, ctx):
        f = self.decl.fields
        self.ins = ctx.summing_inputs(self)
        self.hold, self.reset = ctx.logic(self, "hold"), ctx.logic(self, "reset")
        ic = f.get("ic")
        if isinstance(ic, Conn):
            self.ic_sig, self.ic_sign = ctx.source(self, ic, "ic")

    def numbers(self, ctx):
        d = self.decl
        self.rate = ctx.ev(d, "rate", 1.0)
        if self.rate <= 0:
            self.err(ctx, d.field_cols["rate"], f"{d.id}: rate must be > 0")
        if isinstance(d.fields.get("ic"), ExprField):
            self.ic_const = ctx.ev(d, "ic", 0.0)
        self.mode = d.fields["mode"].value if "mode" in d.fields else "OP"
        hi, lo = ctx.ev(d, "max"), ctx.ev(d, "min")
        if hi is not None and lo is not None and lo > hi:
            self.err(ctx, d.loc.col, f"{d.id}: limiter min {lo:g} above max {hi:g}")
        self.limits = (hi, lo)
        clip = ctx.machine["clip"]
        if clip > 0:
            hi = clip if hi is None else min(hi, clip)
            lo = -clip if lo is None else max(lo, -clip)
        self.hi, self.lo = hi, lo

    def d_row(self):
        """Its row of the integrator input matrix D: rawdot = D @ y."""
        return [(s, INVERTING * self.rate * g) for s, g in self.ins]

    @property
    def tracks(self) -> bool:
        """In IC at times, with a signal (not a reference) as IC input: its output then
        follows that input, so it is placed after it in the evaluation order."""
        return self.ic_sig not in (None, ONE) and (self.mode == "IC" or self.reset is not None)

    def deps(self):
        return [self.ic_sig] if self.tracks else []

    @property
    def ordered(self) -> bool:
        return self.tracks

    @property
    def late(self) -> bool:
        return True     # set at the end of its level

    @property
    def group(self):
        return TrackGroup if self.tracks else None

    def surfaces(self, ctx):
        row = [(self.sig, 1.0)]
        out = []
        if self.hi is not None:
            out.append(("hi", row, -self.hi, -self.hi))
        if self.lo is not None:
            out.append(("lo", row, -self.lo, -self.lo))
        if out:
            out.append(("rd", [(2 * ctx.n_sig + self.state, 1.0)], 0.0, 0.0))
        return out

    # --------------------------------------------------------- state and modes
    def ic_output(self, y) -> float:
        """Its output in IC: IC_SIGN times the IC input (at signals y)."""
        if self.ic_sig is not None:
            return IC_SIGN * self.ic_sign * y[self.ic_sig]
        return IC_SIGN * self.ic_const

    def ic_reads(self):
        """The signals ic_output reads."""
        return [self.ic_sig] if self.ic_sig is not None else []

    def check_ic(self, ctx, x, y):
        """Report an IC input that depends on integrator outputs (x is not its IC at y),
        and an IC outside the limiter levels."""
        if self.ic_sig is not None and not math.isclose(x, self.ic_output(y), rel_tol=1e-12,
                                                        abs_tol=1e-15):
            self.err(ctx, self.decl.field_cols["ic"], f"{self.id} ic: its IC input depends on "
                     "integrator outputs, so the IC is not defined")
        hi, lo = self.limits
        if (hi is not None and x > hi) or (lo is not None and x < lo):
            col = self.decl.field_cols.get("ic", self.decl.loc.col)
            levels = " .. ".join("-" if v is None else f"{v:g}" for v in (lo, hi))
            self.err(ctx, col, f"{self.id}: IC output {x:.6g} MU is outside its limiter levels "
                               f"({levels}){ctx.case_tag}")

    def resetting(self, bits) -> bool:
        """In IC: by its static mode or while its reset logic is true."""
        return self.mode == "IC" or (self.reset is not None and self.reset.on(bits))

    def operating(self, bits) -> bool:
        """Integrating: in OP, not held or reset by logic, not stopped at a level."""
        if self.mode != "OP":
            return False
        if any(lg is not None and lg.on(bits) for lg in (self.hold, self.reset)):
            return False
        s = self.surf
        if "rd" in s:
            rd = bits[s["rd"]]
            if ("hi" in s and bits[s["hi"]] and rd) or ("lo" in s and not bits[s["lo"]] and not rd):
                return False
        return True
