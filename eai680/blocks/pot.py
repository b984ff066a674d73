"""Grounded coefficient potentiometer: out = k * in, 0 <= k <= 1.

The pot setting has one home, ``Pot.setting``: the value of ``k=`` (or the value a
case or --set forces), rounded to the machine's pot_resolution. The compiler and the
pot sheet both ask it, so the sheet shows the setting the run uses.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..expr import ExprError
from .base import LABEL, FieldSpec
from .kind import Element

#: Below this a pot setting loses relative accuracy (a warning, a flag on the sheet).
POT_POOR_ACCURACY = 0.01
#: Settings are rounded to pot_resolution only below this (k / 1e-9 stays finite); a
#: larger one is out of 0..1 anyway.
POT_ROUND_LIMIT = 1e6


@dataclass(eq=False)
class Pot(Element):
    keyword, prefix, on_pot_sheet = "pot", "P", True
    setting_field, feedback_element, symbol = "k", True, "circle"
    syntax = "P### pot in=SOURCE k=SETTING [label=[...]]"
    doc = "Grounded coefficient potentiometer: out = k * in, 0 <= k <= 1."
    fields = (FieldSpec("in", "src", True, "the signal across the pot"),
              FieldSpec("k", "expr", True, "setting 0..1, a number or an expression of parameters"),
              LABEL)

    k: float = 0.0      # the setting, rounded to pot_resolution

    @staticmethod
    def setting(decl, values):
        """(k, set_by, error) of a pot declaration under one case's resolved values.

        k is None when ``k=`` cannot be evaluated (error says why); set_by names what
        forced the value ("case" or "--set"), else "". The value is rounded to the
        machine's pot_resolution (0: exact).
        """
        if decl.id in values.set_pots:
            k, by = values.set_pots[decl.id], values.set_pot_src[decl.id]
        else:
            try:
                k, by = decl.fields["k"].expr.evaluate(values.params), ""
            except ExprError as exc:
                return None, "", str(exc)
        res = values.machine["pot_resolution"]
        if res > 0 and abs(k) < POT_ROUND_LIMIT:
            k = round(k / res) * res
        return k, by, ""

    @staticmethod
    def flag(k) -> str:
        """'impossible' outside 0..1, 'poor accuracy' in (0, POT_POOR_ACCURACY), else ''."""
        if not 0.0 <= k <= 1.0:
            return "impossible"
        return "poor accuracy" if 0.0 < k < POT_POOR_ACCURACY else ""

    def connect(self, ctx):
        self.wire(ctx, "in")

    def numbers(self, ctx):
        d, values = self.decl, ctx.values
        where = d.field_cols["k"]
        if d.id not in values.set_pots and d.fields["k"].expr.names & values.bad_params:
            k, why = 0.0, ""        # the parameter's own error is reported already
        else:
            k, by, error = self.setting(d, values)
            why = f" (set by {by})" if by else values.overridden_note(d.fields["k"].expr.names)
            if error:
                self.err(ctx, where, f"{d.id} k: {error}{ctx.case_tag}")
                k = 0.0
        self.k = k
        flag = self.flag(k)
        if flag == "impossible":
            feeds_ic = any(spec.type == "icin" for _, spec in ctx.consumers(self.id))
            advice = ("a pot cannot change sign; feed it from the opposite reference or "
                      "through an inverter" if k < 0.0 else
                      "an IC input takes no gain: rescale the variable so that its initial "
                      "value is at most 1 MU" if feeds_ic else
                      "divide the grouping by 10 and use a gain-10 input")
            self.err(ctx, where, f"pot {d.id} setting {k:.6g} is outside 0..1{why}"
                                 f"{ctx.case_tag}: {advice}")
        elif flag:
            self.err(ctx, where, f"pot {d.id} setting {k:.6g} is below {POT_POOR_ACCURACY} "
                                 f"(poor accuracy){why}{ctx.case_tag}", "warning")

    def row(self, bits):
        s, g = self.ins[0]
        return [(s, g * self.k)]

    def feedback_setting(self, ctx, amp):
        """This pot's setting as the feedback of amplifier ``amp``, or None (reported)."""
        d, col = amp.decl, amp.decl.field_cols["fb"]
        if not self.ins or self.ins[0][0] != amp.sig:
            amp.err(ctx, col, f"{amp.id} fb: pot {self.id} is in the feedback path, so its "
                              f"input must be {amp.id} (found in={self.decl.fields['in'].src})")
            return None
        if self.k <= 0:
            self.err(ctx, self.decl.field_cols["k"], f"feedback pot {self.id} of {d.id} is set "
                     f"to {self.k:g}: the amplifier would divide by zero{ctx.case_tag}")
            return None
        return self.k


def pot_feedback(ctx, amp):
    """The setting of the pot in ``amp``'s feedback path (amp.fb), for kinds that take
    only a pot there; None when there is none or it is reported."""
    if amp.fb is None:
        return None
    fbel = ctx.element(amp.fb)
    if isinstance(fbel, Pot):
        return fbel.feedback_setting(ctx, amp)
    amp.err(ctx, amp.decl.field_cols["fb"], f"{amp.id} fb: a {amp.keyword} takes a pot in its "
            f"feedback path, found {fbel.id} ({fbel.keyword}); use an hg amplifier for other "
            "forms")
    return None
