"""High-gain amplifier: the feedback element is driven so the summing junction is zero.

Three forms, chosen by what is in the feedback path (``form``):

* a pot of its own output: out = -S / (g_fb k), linear, as a pot-feedback summer;
* a multiplier of (out, out): square root, out = -sqrt(S k_m / g_fb), needs S >= 0;
* a multiplier of (out, v): division, out = S k_m / (g_fb v), needs v < 0;

with S = sum g_i x_i and k_m the multiplier's own feedback-pot setting (1 without). A
sign fault of the square-root input or the divisor is where the real circuit latches
up: it is reported at IC by the compiler and located during a run by the stepper
(``Group.domain_margins``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import LABEL, FieldSpec
from .kind import ONE, Group
from .multiplier import Multiplier
from .pot import Pot
from .summer import Summer

DOMAIN_TOL = 1e-9  # MU: a square-root input this far below 0 is a real sign fault, not rounding


class _Forms(Group):
    """Square-root and division forms: S = W @ y, scaled by c = k_m / g_fb."""

    VARIANT = ("c",)

    def __init__(self, els, n_sig, machine):
        super().__init__(els, n_sig, machine)
        self.c = np.array([e.mul_k / e.fb_gain for e in els])

    def ports(self):
        return [[list(e.ins) for e in self.els]]


class SqrtGroup(_Forms):
    FAULT = "square-root form with input {:.6g} MU (needs >= 0)"
    TAPE = (("mul", "t0", "c", "u0"), ("max", "t1", "t0", 0.0), ("sqrt", "t2", "t1", None),
            ("neg", "t3", "t2", None))
    DOMAIN, DOMAIN_IS_SQRT = (0, "c", -1.0, -DOMAIN_TOL), True

    def law(self, s, out=None):
        return np.negative(np.sqrt(np.maximum(self.c * s, 0.0)), out=out)


class DivGroup(_Forms):
    FAULT = "division form with divisor {:.6g} MU (needs < 0)"

    def ports(self):
        return super().ports() + [[[(e.divisor, 1.0)] for e in self.els]]

    TAPE = (("mul", "t0", "c", "u0"), ("div", "t1", "t0", "u1"))
    DOMAIN = (1, 1.0, 1.0, 0.0)

    def law(self, s, v, out=None):
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.divide(self.c * s, v, out=out)


@dataclass(eq=False)
class HighGain(Summer):
    keyword, prefix, amplifier = "hg", "A", True
    mark = "HG"
    syntax = "A### hg in=SRC[:GAIN], ... fb=P###|M##[:GAIN] [label=[...]]"
    doc = ("High-gain amplifier: the feedback element fb is driven so that the summing "
           "junction sums to zero. fb=pot: out = -S/k. fb=multiplier of (out, out): square "
           "root, out = -sqrt(S) (needs S >= 0). fb=multiplier of (out, v): division, "
           "out = S/v (needs v < 0).")
    fields = (FieldSpec("in", "srclist", True, "inputs with gains 1 or 10"),
              FieldSpec("fb", "ref", True, "feedback element: a pot or a multiplier"),
              LABEL)

    linear: bool = False        # until a pot feedback makes it the linear form
    form: str = ""              # pot | sqrt | div
    mul_k: float = 1.0          # the feedback multiplier's own feedback-pot setting
    divisor: int | None = None  # signal of the divisor v (division form)

    def numbers(self, ctx):
        clip = ctx.machine["clip"]
        if clip > 0:
            self.hi, self.lo = clip, -clip

    def feedback(self, ctx):
        if self.fb is None:
            return
        fbel, col = ctx.element(self.fb), self.decl.field_cols["fb"]
        if isinstance(fbel, Pot):
            k = fbel.feedback_setting(ctx, self)
            if k is not None:
                self.fb_k, self.form, self.linear = k, "pot", True
            return
        if not isinstance(fbel, Multiplier):
            self.err(ctx, col, f"{self.id} fb: expected a pot or a multiplier, found "
                               f"{fbel.id} ({fbel.keyword})")
            return
        srcs = [s for s, _ in fbel.ins]
        self.mul_k = fbel.fb_k
        if len(srcs) == 2 and srcs[0] == self.sig and srcs[1] == self.sig:
            self.form = "sqrt"
        elif len(srcs) == 2 and self.sig in srcs:
            self.form = "div"
            self.divisor = srcs[1] if srcs[0] == self.sig else srcs[0]
        else:
            self.err(ctx, col, f"{self.id} fb: multiplier {fbel.id} must take {self.id} on x "
                               f"and y (square root) or on one input (division)")

    def deps(self):
        deps = super().deps()
        return deps + [self.divisor] if self.form == "div" and self.divisor != ONE else deps

    @property
    def group(self):
        return {"sqrt": SqrtGroup, "div": DivGroup}.get(self.form)

    def surfaces(self, ctx):
        return super().surfaces(ctx) if self.linear else self.clip_surfaces(ctx)
