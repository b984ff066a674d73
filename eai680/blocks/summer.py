"""Inverting summer, out = -(sum g_i x_i) / (g_fb k_fb), with an optional feedback limiter.

With max=/min= (or the machine's clip) the output is held at the level while the
unlimited output is beyond it; each level is a switching surface on the unlimited
output, so the corner is a located event.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import LABEL, INVERTING, FieldSpec
from .kind import ONE, Element
from .pot import pot_feedback


@dataclass(eq=False)
class Summer(Element):
    keyword, prefix, amplifier = "sum", "A", True
    equation, symbol = "sum", "triangle"
    syntax = "A### sum in=SRC[:GAIN], ... [fb=P###] [max=LEVEL] [min=LEVEL] [label=[...]]"
    doc = ("Inverting summer: out = -(sum g_i x_i); with a feedback pot fb=P, out is divided "
           "by its setting; max=/min= are feedback-limiter levels in MU.")
    fields = (FieldSpec("in", "srclist", True, "inputs with gains 1 or 10"),
              FieldSpec("fb", "ref", False, "a pot in the feedback path (divides by its setting)"),
              FieldSpec("max", "expr", False, "upper limiter level, MU"),
              FieldSpec("min", "expr", False, "lower limiter level, MU"),
              LABEL)

    fb: str | None = None       # id of the element in the feedback path
    fb_gain: float = 1.0        # gain of the feedback input
    fb_k: float = 1.0           # setting of the feedback pot
    hi: float | None = None     # limiter levels, MU (None: no limit)
    lo: float | None = None

    def connect(self, ctx):
        self.ins = ctx.summing_inputs(self)
        self.fb, self.fb_gain = ctx.feedback_ref(self)

    def numbers(self, ctx):
        hi, lo = ctx.ev(self.decl, "max"), ctx.ev(self.decl, "min")
        clip = ctx.machine["clip"]
        if clip > 0:
            hi = clip if hi is None else min(hi, clip)
            lo = -clip if lo is None else max(lo, -clip)
        self.hi, self.lo = hi, lo
        if hi is not None and lo is not None and lo > hi:
            self.err(ctx, self.decl.loc.col, f"{self.id}: limiter min {lo:g} above max {hi:g}")

    def feedback(self, ctx):
        k = pot_feedback(ctx, self)
        if k is not None:
            self.fb_k = k

    def raw_row(self):
        """The unlimited output: INVERTING * (sum g_i x_i) / (g_fb k_fb)."""
        div = self.fb_gain * self.fb_k
        return [(s, INVERTING * g / div) for s, g in self.ins]

    def row(self, bits):
        s = self.surf
        if "hi" in s and bits[s["hi"]]:
            return [(ONE, self.hi)]
        if "lo" in s and not bits[s["lo"]]:
            return [(ONE, self.lo)]
        return self.raw_row()

    def surfaces(self, ctx):
        out = []
        if self.hi is not None:
            out.append(("hi", self.raw_row(), -self.hi, -self.hi))
        if self.lo is not None:
            out.append(("lo", self.raw_row(), -self.lo, -self.lo))
        return out
