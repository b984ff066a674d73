"""D/A (electronic) switch: out = in while its logic ctl is true, else alt (open: 0)."""
from __future__ import annotations

from dataclasses import dataclass

from .base import LABEL, FieldSpec
from .kind import ONE, Element


@dataclass(eq=False)
class Switch(Element):
    keyword, prefix = "switch", "S"
    icon, icon_dot = "M-14,-6 h7 l12,-6 M7,-6 h7", (-7, -6)   # an open contact
    syntax = "S### switch in=SRC [alt=SRC] ctl=[!]C## [label=[...]]"
    doc = "D/A (electronic) switch: out = in while ctl is true, else alt (default open: 0)."
    fields = (FieldSpec("in", "src", True), FieldSpec("alt", "src", False),
              FieldSpec("ctl", "logic", True), LABEL)

    alt: int | None = None      # signal of the alternative input
    alt_sign: float = 1.0
    ctl: object = None          # LogicIn

    def connect(self, ctx):
        f = self.decl.fields
        self.wire(ctx, "in")
        if "alt" in f:
            s2, sign2 = ctx.source(self, f["alt"], "alt")
            if s2 is not None:
                self.alt, self.alt_sign = s2, sign2
        self.ctl = ctx.logic(self, "ctl")

    def deps(self):
        deps = super().deps()
        return deps + [self.alt] if self.alt not in (None, ONE) else deps

    def row(self, bits):
        if self.ctl.on(bits):
            return [self.ins[0]]
        return [(self.alt, self.alt_sign)] if self.alt is not None else []
