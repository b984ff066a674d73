"""Comparator: logic true while a + b > 0, with hysteresis H (true above +H/2, false
below -H/2). Its bit is the latched bit of its one switching surface, "logic"; the
kinds it drives read it through a LogicIn.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import FieldSpec
from .kind import Element


@dataclass(eq=False)
class Comparator(Element):
    keyword, prefix, analog_output, logic_output = "cmp", "C", False, True
    icon = "M-12,-2 h10 v-10 h14"             # a step
    syntax = "C## cmp a=SRC [b=SRC] [hyst=H]"
    doc = ("Comparator: logic true when a + b > 0 (with hysteresis H: goes true above +H/2, "
           "false below -H/2). Drives D/A switches (ctl=) and integrator modes.")
    fields = (FieldSpec("a", "src", True), FieldSpec("b", "src", False),
              FieldSpec("hyst", "expr", False, "hysteresis band, MU"))

    hyst: float = 0.0

    def connect(self, ctx):
        for name in ("a", "b"):
            if name in self.decl.fields:
                self.wire(ctx, name, name)

    def numbers(self, ctx):
        d = self.decl
        h = ctx.ev(d, "hyst", None)
        self.hyst = ctx.machine["hysteresis"] if h is None else h
        if self.hyst < 0:
            self.err(ctx, d.field_cols.get("hyst", d.loc.col), f"{d.id}: hysteresis must be >= 0")

    def surfaces(self, ctx):
        h = self.hyst / 2.0
        return [("logic", list(self.ins), -h, h)]
