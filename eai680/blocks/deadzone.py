"""Dead zone of width D: out = in - D above D, in + D below -D, 0 between.

Each corner (+D, -D) is a switching surface on the input.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import LABEL, FieldSpec
from .kind import ONE, Element


@dataclass(eq=False)
class DeadZone(Element):
    keyword, prefix, amplifier = "dz", "A", True
    icon = "M-13,-13 l7,5 h12 l7,-5"          # flat about zero
    syntax = "A### dz in=SRC width=D [label=[...]]"
    doc = "Dead zone: out = in - D above D, in + D below -D, 0 between (D in MU)."
    fields = (FieldSpec("in", "src", True), FieldSpec("width", "expr", True), LABEL)

    width: float = 0.0

    def connect(self, ctx):
        self.wire(ctx, "in")

    def numbers(self, ctx):
        self.width = ctx.ev(self.decl, "width", 0.0)
        if self.width < 0:
            self.err(ctx, self.decl.field_cols["width"], f"{self.id}: dead-zone width must be >= 0")

    def row(self, bits):
        (x, g), d = self.ins[0], self.width
        if bits[self.surf["hi"]]:
            return [(x, g), (ONE, -d)]
        if not bits[self.surf["lo"]]:
            return [(x, g), (ONE, d)]
        return []

    def surfaces(self, ctx):
        if not self.ins:
            return []   # its input is unknown: already reported
        d = self.width
        return [("hi", [self.ins[0]], -d, -d), ("lo", [self.ins[0]], d, d)]
