"""The EAI 680 element kinds: ports and parameters declared as data.

Each kind also says how it compiles: a linear kind gives the coefficients of its
output over other signals (``row``), given its latched regime bits; a kind with a
switching surface (limiter corner, comparator, absolute value...) lists its
surfaces; nonlinear kinds are evaluated by the vectorised group functions in
``eai680.blocks.nonlinear``.
"""
from __future__ import annotations

from .base import INVERTING, FieldSpec, Kind

_LABEL = FieldSpec("label", "label", doc="computer variable, e.g. [-Ydot_c/10]")


class Pot(Kind):
    keyword, prefix = "pot", "P"
    syntax = "P### pot in=SOURCE k=SETTING [label=[...]]"
    doc = "Grounded coefficient potentiometer: out = k * in, 0 <= k <= 1."
    fields = (FieldSpec("in", "src", True, "the signal across the pot"),
              FieldSpec("k", "expr", True, "setting 0..1, a number or an expression of parameters"),
              _LABEL)


class Summer(Kind):
    keyword, prefix, amplifier = "sum", "A", True
    syntax = "A### sum in=SRC[:GAIN], ... [fb=P###] [max=LEVEL] [min=LEVEL] [label=[...]]"
    doc = ("Inverting summer: out = -(sum g_i x_i); with a feedback pot fb=P, out is divided "
           "by its setting; max=/min= are feedback-limiter levels in MU.")
    fields = (FieldSpec("in", "srclist", True, "inputs with gains 1 or 10"),
              FieldSpec("fb", "ref", False, "a pot in the feedback path (divides by its setting)"),
              FieldSpec("max", "expr", False, "upper limiter level, MU"),
              FieldSpec("min", "expr", False, "lower limiter level, MU"),
              _LABEL)


class Integrator(Kind):
    keyword, prefix, amplifier = "int", "A", True
    syntax = ("A### int in=SRC[:GAIN], ... [ic=SRC|VALUE] [mode=OP|IC|HOLD] [hold=C##] "
              "[reset=C##] [rate=1|10|...] [label=[...]]")
    doc = ("Inverting integrator in computer time: d(out)/dT = -rate * sum g_i x_i in OP; "
           "out = -ic in IC; frozen in HOLD. hold=/reset= switch it by comparator logic.")
    fields = (FieldSpec("in", "srclist", False, "inputs with gains 1 or 10"),
              FieldSpec("ic", "icin", False, "IC input (a source or a value in MU): out(0) = -ic"),
              FieldSpec("mode", "choice", False, "static mode", ("OP", "IC", "HOLD")),
              FieldSpec("hold", "logic", False, "HOLD while this logic is true"),
              FieldSpec("reset", "logic", False, "IC while this logic is true"),
              FieldSpec("rate", "expr", False, "time-scale (capacitor) selection"),
              _LABEL)


class HighGain(Kind):
    keyword, prefix, amplifier = "hg", "A", True
    linear = False  # square root and division forms; a pot feedback makes it linear
    syntax = "A### hg in=SRC[:GAIN], ... fb=P###|M##[:GAIN] [label=[...]]"
    doc = ("High-gain amplifier: the feedback element fb is driven so that the summing "
           "junction sums to zero. fb=pot: out = -S/k. fb=multiplier of (out, out): square "
           "root, out = -sqrt(S) (needs S >= 0). fb=multiplier of (out, v): division, "
           "out = S/v (needs v < 0).")
    fields = (FieldSpec("in", "srclist", True, "inputs with gains 1 or 10"),
              FieldSpec("fb", "ref", True, "feedback element: a pot or a multiplier"),
              _LABEL)


class Multiplier(Kind):
    keyword, prefix, amplifier = "mul", "M", True
    linear = False
    syntax = "M## mul x=SRC y=SRC [fb=P###] [label=[...]]"
    doc = "Quarter-square multiplier: out = -x*y (MU); a feedback pot divides by its setting."
    fields = (FieldSpec("x", "src", True), FieldSpec("y", "src", True),
              FieldSpec("fb", "ref", False, "a pot in the output amplifier's feedback"),
              _LABEL)


class AbsValue(Kind):
    keyword, prefix, amplifier = "abs", "A", True
    syntax = "A### abs in=SRC [label=[...]]"
    doc = "Absolute value (diode circuit round an amplifier): out = |in|."
    fields = (FieldSpec("in", "src", True), _LABEL)


class DeadZone(Kind):
    keyword, prefix, amplifier = "dz", "A", True
    syntax = "A### dz in=SRC width=D [label=[...]]"
    doc = "Dead zone: out = in - D above D, in + D below -D, 0 between (D in MU)."
    fields = (FieldSpec("in", "src", True), FieldSpec("width", "expr", True), _LABEL)


class FunctionGen(Kind):
    keyword, prefix, amplifier = "fn", "F", True
    linear = False
    syntax = "F## fn in=SRC points=x0:y0, x1:y1, ... [label=[...]]"
    doc = ("Diode function generator: straight segments between breakpoints (at most 10 "
           "segments), the end segments extended.")
    fields = (FieldSpec("in", "src", True), FieldSpec("points", "points", True), _LABEL)


class Comparator(Kind):
    keyword, prefix, analog_output = "cmp", "C", False
    syntax = "C## cmp a=SRC [b=SRC] [hyst=H]"
    doc = ("Comparator: logic true when a + b > 0 (with hysteresis H: goes true above +H/2, "
           "false below -H/2). Drives D/A switches (ctl=) and integrator modes.")
    fields = (FieldSpec("a", "src", True), FieldSpec("b", "src", False),
              FieldSpec("hyst", "expr", False, "hysteresis band, MU"))


class Switch(Kind):
    keyword, prefix = "switch", "S"
    syntax = "S### switch in=SRC [alt=SRC] ctl=[!]C## [label=[...]]"
    doc = "D/A (electronic) switch: out = in while ctl is true, else alt (default open: 0)."
    fields = (FieldSpec("in", "src", True), FieldSpec("alt", "src", False),
              FieldSpec("ctl", "logic", True), _LABEL)


#: The registry: keyword -> kind. Explicit, no folder scanning.
KINDS = {k.keyword: k for k in (Pot, Summer, Integrator, HighGain, Multiplier, AbsValue,
                                 DeadZone, FunctionGen, Comparator, Switch)}
# INVERTING is re-exported for the compiler and tests
__all__ = ["KINDS", "INVERTING"]
