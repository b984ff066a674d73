"""Diode function generator: straight segments between breakpoints, end segments extended.

Every interior breakpoint x_j is a switching surface on the input ("bp1", "bp2", ...,
bit set while the input is above x_j), as a limiter corner is: the segment in use is
latched between located events, so within a step the output is the straight line
y_s + slope_s * (x - x_s) and the stepper keeps its full order through every corner.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..expr import ExprError
from .base import LABEL, FieldSpec
from .kind import Element, Group

MAX_SEGMENTS = 10   # the diode function generator's segments (11 breakpoints)


class FnGroup(Group):
    """Function generators of one level: the latched segment of each, as one operation."""

    VARIANT = ("x_s", "y_s", "slope")
    TAPE = (("mul", "t0", "gi", "u0"), ("sub", "t1", "t0", "x_s"), ("mul", "t2", "slope", "t1"),
            ("add", "t3", "y_s", "t2"))

    def __init__(self, els, n_sig, machine):
        super().__init__(els, n_sig, machine)
        n, nb = len(els), max(len(e.points) for e in els)
        X, Y, B = np.zeros((n, nb)), np.zeros((n, nb)), np.zeros((n, nb))
        BP = np.zeros((n, max(nb - 2, 1)), dtype=int)
        self.mask = np.zeros(BP.shape, dtype=bool)
        for i, e in enumerate(els):
            xs, ys = np.array([p[0] for p in e.points]), np.array([p[1] for p in e.points])
            X[i, :len(xs)], Y[i, :len(ys)] = xs, ys
            B[i, :len(xs) - 1] = np.diff(ys) / np.diff(xs)
            bp = [e.surf[f"bp{j}"] for j in range(1, len(xs) - 1)]
            BP[i, :len(bp)] = bp
            self.mask[i, :len(bp)] = True
        self.X, self.Y, self.B, self.BP = X, Y, B, BP
        self.gi = np.array([e.ins[0][1] for e in els])
        self.rows = np.arange(n)
        self.set_bits(np.zeros(0, dtype=bool))

    def set_bits(self, bits):
        seg = (bits[self.BP] & self.mask).sum(axis=1) if len(bits) else 0
        r = self.rows
        self.x_s, self.y_s, self.slope = self.X[r, seg], self.Y[r, seg], self.B[r, seg]

    def ports(self):
        return [[[(e.ins[0][0], 1.0)] for e in self.els]]

    def law(self, x, out=None):
        return np.add(self.y_s, self.slope * (self.gi * x - self.x_s), out=out)


@dataclass(eq=False)
class FunctionGen(Element):
    keyword, prefix, amplifier = "fn", "F", True
    icon = "M-13,-3 l6,-3 l6,-5 l6,-2 l7,-4"  # a broken line
    syntax = "F## fn in=SRC points=x0:y0, x1:y1, ... [label=[...]]"
    doc = ("Diode function generator: straight segments between breakpoints (at most 10 "
           "segments), the end segments extended.")
    fields = (FieldSpec("in", "src", True), FieldSpec("points", "points", True), LABEL)

    linear: bool = False
    points: list = field(default_factory=list)    # [(x, y)] in MU, x increasing

    def connect(self, ctx):
        self.wire(ctx, "in")

    def numbers(self, ctx):
        d = self.decl
        col = d.field_cols["points"]
        pts = []
        for xe, ye in d.fields["points"].pts:
            try:
                pts.append((xe.evaluate(ctx.values.params), ye.evaluate(ctx.values.params)))
            except ExprError as exc:
                self.err(ctx, col, f"{d.id} points: {exc}")
                return
        xs = [q[0] for q in pts]
        if any(b <= a for a, b in zip(xs, xs[1:])):
            self.err(ctx, col, f"{d.id}: breakpoints must have increasing x")
        if len(pts) > MAX_SEGMENTS + 1:
            self.err(ctx, col, f"{d.id}: at most {MAX_SEGMENTS} segments ({MAX_SEGMENTS + 1} "
                               f"breakpoints), found {len(pts) - 1}")
        self.points = pts

    @property
    def group(self):
        return FnGroup

    def surfaces(self, ctx):
        if not self.ins or len(self.points) < 2:
            return self.clip_surfaces(ctx)
        bps = [(f"bp{j}", [self.ins[0]], -x, -x) for j, (x, _) in enumerate(self.points[1:-1], 1)]
        return bps + self.clip_surfaces(ctx)
