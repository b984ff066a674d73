"""Rescale a patch from a run: new maxima for the scales that overloaded or sit too low.

A run of the case gives every amplifier's peak. A labelled output [±x/s_x] whose scale is
a plain parameter s_x (a number, not a product of other scales) is rescalable: its
problem-unit peak is peak_MU * s_x, and the proposed maximum is that peak over the
headroom, rounded up to a round number (algebra.nice_number). Scales whose outputs
overloaded must change; scales whose outputs stay below LOW_MU are proposed one at a time
and kept only if every pot of the case can still be set (0..1). The proposal is checked
by running the case with the new maxima (nothing may overload) and by comparing the
labelled traces with the original run in problem units. Written with ``--write``
through the API's set_values, the same locked, atomic, comment-keeping edit as
``eai680 set``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..blocks import KINDS
from ..emulator.api import CLI_WORDS, compile_patch, default_case, load, overrides, run, \
    set_values
from ..emulator.sheets import pot_sheet, substitute_scales
from ..errors import PatchErrors
from .algebra import nice_number

LOW_MU = 0.2
DEFAULT_HEADROOM = 0.8


@dataclass
class Proposal:
    scale: str
    variables: list
    unit_peak: float              # problem units
    old: float
    new: float
    why: str                      # "overloaded" or "below 0.2 MU"

    @property
    def old_mu(self):
        return self.unit_peak / self.old

    @property
    def new_mu(self):
        return self.unit_peak / self.new


@dataclass
class Rescale:
    path: str
    case: str | None
    proposals: list
    dropped: list                  # (Proposal, reason)
    untouchable: list              # (element, label) still overloaded with the new maxima
    pots: list                     # (id, old setting, new setting, scaled formula)
    lines: list                    # new scaled equation lines
    overloads_before: list
    overloads_after: list = field(default_factory=list)
    agreement: float | None = None  # worst |difference| / new full scale, labelled traces
    worst_name: str = ""
    before: object = None           # the original run

    @property
    def items(self) -> list:
        return [(p.scale, f"{p.new:g}") for p in self.proposals]


def _scales(model) -> dict:
    """Free scale parameter -> [(element id, label name)] of the outputs it scales."""
    patch = model.patch
    out: dict = {}
    for el in model.elements.values():
        lab = el.label
        if lab is None or not lab.name or lab.scale is None or el.sig is None:
            continue
        name = lab.scale.text.strip()
        a = patch.parameter(name)
        if a is None or a.expr is None or a.expr.names:
            continue
        out.setdefault(name, []).append((el.id, lab.name))
    return out


def propose(path: str, case: str | None = None, headroom: float = DEFAULT_HEADROOM,
            low: float = LOW_MU) -> Rescale:
    patch = load(path)
    case = case if case is not None else default_case(patch)
    model = compile_patch(patch, case)
    before = run(model)
    limit = model.values.machine["overload"]
    params = model.values.params
    amps = set(int(i) for i in model.amplifiers)
    over_ids = {o.element for o in before.overloads}
    scales = _scales(model)
    props = []
    for s, users in scales.items():
        peaks = [before.peak(eid) for eid, _ in users if model.elements[eid].sig in amps]
        if not peaks:
            continue
        mu = max(peaks)
        unit_peak = mu * params[s]
        names = sorted({n for _, n in users})
        if any(eid in over_ids for eid, _ in users) or mu > limit:
            why = "overloaded"
        elif 0 < mu < low:
            why = f"below {low:g} MU"
        else:
            continue
        new = nice_number(unit_peak / headroom)
        if new != params[s]:
            props.append(Proposal(s, names, unit_peak, params[s], new, why))
    must = [p for p in props if p.why == "overloaded"]
    maybe = [p for p in props if p.why != "overloaded"]
    kept, dropped = list(must), []
    if must and not _settable(patch, case, must):
        dropped += [(p, "the new maximum pushes a pot outside 0..1") for p in must]
        kept = []
    for p in maybe:
        if _settable(patch, case, kept + [p]):
            kept.append(p)
        else:
            dropped.append((p, "the new maximum would push a pot outside 0..1"))
    res = Rescale(path, case, kept, dropped, [], [], [], list(before.overloads),
                  before=before)
    if kept:
        _changes(res, patch, case, kept)
        after = run(compile_patch(patch, case, {p.scale: p.new for p in kept}))
        _compare(res, before, after)
    else:
        res.overloads_after = list(before.overloads)
    return res


def _settable(patch, case, props) -> bool:
    try:
        compile_patch(patch, case, {p.scale: p.new for p in props})
    except PatchErrors:
        return False
    return True


def _changes(res: Rescale, patch, case, props) -> None:
    rows0, v0 = pot_sheet(patch, case)
    rows1, v1 = pot_sheet(patch, case, _overrides(props))
    new = {r.id: r for r in rows1}
    changed = set()
    for r in rows0:
        n = new.get(r.id)
        if n is not None and n.setting != r.setting:
            res.pots.append((r.id, r.setting, n.setting, n.scaled))
            changed.add(r.id)
    names = {p.scale for p in props}
    for d in patch.elements:
        if KINDS[d.kind].equation and _touches(d, changed, names):
            res.lines.append(amplifier_line(patch, d, v1.params))


def _overrides(props) -> dict:
    return overrides([(p.scale, f"{p.new!r}") for p in props], words=CLI_WORDS)


def _touches(decl, pots, scales) -> bool:
    lab = decl.fields.get("label")
    if lab is not None and lab.scale is not None and lab.scale.names & scales:
        return True
    for v in decl.fields.values():
        conns = v if isinstance(v, tuple) else (v,)
        for c in conns:
            if getattr(c, "src", None) in pots:
                return True
    return False


def _label_text(patch, src, params) -> str:
    if src in ("+1", "-1"):
        return f"[{src}]"
    d = patch.element(src)
    lab = d.fields.get("label") if d is not None else None
    if lab is not None:
        return substitute_scales(lab.text, params)
    return src


def _source_text(patch, conn, params) -> str:
    d = patch.element(conn.src)
    gain = "10 " if conn.gain == 10 else ""
    if d is not None and KINDS[d.kind].setting_field:
        k = _setting_text(d, params)
        return f"{gain}({k}) {_label_text(patch, d.fields['in'].src, params)}"
    return gain + _label_text(patch, conn.src, params)


def _setting_text(d, params) -> str:
    """The setting of element ``d`` (a pot's k=) as written, its scales replaced."""
    return substitute_scales(d.fields[KINDS[d.kind].setting_field].expr.text, params)


def amplifier_line(patch, decl, params) -> str:
    """The scaled equation an amplifier mechanizes, in the thesis's bracket notation."""
    out = _label_text(patch, decl.id, params)
    if KINDS[decl.kind].equation == "product":
        x, y = (_label_text(patch, decl.fields[k].src, params) for k in ("x", "y"))
        fb = decl.fields.get("fb")
        tail = ""
        if fb is not None:
            tail = f" / ({_setting_text(patch.element(fb.src), params)})"
        return f"{decl.id}: {out} = -{{ {x} x {y} }}{tail}"
    ins = decl.fields.get("in") or ()
    body = " + ".join(_source_text(patch, c, params) for c in ins) or "0"
    lhs = f"d{out}/dT" if KINDS[decl.kind].is_state else out
    fb = decl.fields.get("fb")
    tail = ""
    fbel = patch.element(fb.src) if fb is not None else None
    if fbel is not None and KINDS[fbel.kind].setting_field:
        tail = f" / ({_setting_text(fbel, params)})"
    return f"{decl.id}: {lhs} = -{{ {body} }}{tail}"


def _compare(res: Rescale, before, after) -> None:
    res.overloads_after = list(after.overloads)
    res.untouchable = [(o.element, o.label or "(unlabelled)") for o in after.overloads]
    worst, name = 0.0, ""
    cols = {n: f for n, _, f in after.model.label_columns()}
    for n in before.labels:
        if n in after.labels and len(before.t) == len(after.t):
            d = float(np.max(np.abs(before.trace(n) - after.trace(n)))) / abs(cols[n])
            if d > worst:
                worst, name = d, n
    res.agreement, res.worst_name = worst, name


def write(res: Rescale) -> list:
    """Apply the proposal to the file (set_values), run the case of the written file
    again and compare it with the original run; returns the edit's Changes."""
    changes = set_values(res.path, res.items, res.case)
    _compare(res, res.before, run(res.path, case=res.case))
    return changes
