"""Quarter-square multiplier: out = MULTIPLIER_SIGN * x * y / k_fb (MU)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import LABEL, MULTIPLIER_SIGN, FieldSpec
from .kind import Element, Group
from .pot import pot_feedback


class MultiplierGroup(Group):
    VARIANT = ("c",)
    TAPE = (("mul", "t0", "c", "u0"), ("mul", "t1", "t0", "u1"))

    def __init__(self, els, n_sig, machine):
        super().__init__(els, n_sig, machine)
        self.c = np.array([MULTIPLIER_SIGN * (e.ins[0][1] * e.ins[1][1] / e.fb_k) for e in els])

    def ports(self):
        return [[[(e.ins[k][0], 1.0)] for e in self.els] for k in (0, 1)]

    def law(self, x, y, out=None):
        return np.multiply(self.c * x, y, out=out)


@dataclass(eq=False)
class Multiplier(Element):
    keyword, prefix, amplifier = "mul", "M", True
    feedback_element, equation = True, "product"
    icon = "M-6,-13 l12,12 M6,-13 l-12,12"     # a cross
    syntax = "M## mul x=SRC y=SRC [fb=P###] [label=[...]]"
    doc = "Quarter-square multiplier: out = -x*y (MU); a feedback pot divides by its setting."
    fields = (FieldSpec("x", "src", True), FieldSpec("y", "src", True),
              FieldSpec("fb", "ref", False, "a pot in the output amplifier's feedback"),
              LABEL)

    linear: bool = False
    fb: str | None = None
    fb_gain: float = 1.0
    fb_k: float = 1.0           # setting of the feedback pot (divides the product)

    def connect(self, ctx):
        self.wire(ctx, "x", "x")
        self.wire(ctx, "y", "y")
        self.fb, self.fb_gain = ctx.feedback_ref(self)

    def feedback(self, ctx):
        k = pot_feedback(ctx, self)
        if k is not None:
            self.fb_k = k

    @property
    def group(self):
        return MultiplierGroup

    def surfaces(self, ctx):
        return self.clip_surfaces(ctx)
