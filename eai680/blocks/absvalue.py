"""Absolute value (diode circuit round an amplifier): out = |in|.

The sign of the input is a switching surface; with it latched the output is +-in.
"""
from __future__ import annotations

from dataclasses import dataclass

from .base import LABEL, FieldSpec
from .kind import Element


@dataclass(eq=False)
class AbsValue(Element):
    keyword, prefix, amplifier = "abs", "A", True
    icon = "M-10,-14 l10,10 l10,-10"          # a V
    syntax = "A### abs in=SRC [label=[...]]"
    doc = "Absolute value (diode circuit round an amplifier): out = |in|."
    fields = (FieldSpec("in", "src", True), LABEL)

    def connect(self, ctx):
        self.wire(ctx, "in")

    def row(self, bits):
        s, g = self.ins[0]
        return [(s, g if bits[self.surf["sign"]] else -g)]

    def surfaces(self, ctx):
        return [("sign", [self.ins[0]], 0.0, 0.0)] if self.ins else []
