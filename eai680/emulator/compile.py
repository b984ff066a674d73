"""Compile a parsed patch, for one case, into arrays. Every check happens here.

Checks (all collected, reported together as file:line:col: message): unknown ids,
inputs that are not connected or shorted together, unused outputs (warning), gains the
machine does not offer, pots out of 0..1 (below 0.01: warning), feedback forms that
are not of a supported shape, algebraic loops no element resolves, square-root and
division forms whose input has the sign that latches the circuit up at IC.

The result, CompiledModel, is plain arrays and small records: signal indices, the
integrator input matrix, per-level element groups, switching surfaces. Its evaluation
lives in circuit.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..blocks import KINDS
from ..blocks.base import IC_SIGN, REFERENCES, Conn, ExprField, Label
from ..blocks.stamps import ONE, surfaces
from ..errors import Diagnostic, PatchErrors
from .circuit import Circuit
from ..expr import ExprError
from .patchfile import Patch
from .resolve import Values, resolve

POT_POOR_ACCURACY = 0.01  # below this a pot setting loses relative accuracy (warning)
POT_ROUND_LIMIT = 1e6     # settings rounded to pot_resolution (k / 1e-9 stays finite)


@dataclass
class CEl:
    """One compiled element: resolved inputs (signal index, gain) and evaluated numbers."""

    id: str
    kind: type
    decl: object
    sig: int | None
    ins: list = field(default_factory=list)
    p: dict = field(default_factory=dict)
    surf: dict = field(default_factory=dict)
    linear: bool = True
    level: int = 0
    form: str = ""          # hg feedback form: pot | sqrt | div
    label: Label | None = None
    label_scale: float | None = None


@dataclass
class Surface:
    owner: str
    name: str
    row: list
    off0: float
    off1: float


@dataclass
class CompiledModel:
    """A patch compiled for one case: structure and numbers as arrays."""

    patch: Patch
    values: Values
    signals: list                 # signal names; signals[0] == "+1"
    sig_index: dict
    elements: dict                # id -> CEl (file order)
    integrators: list             # CEl of integrators, state order
    levels: list                  # per level: (linear CEl list, {kind: nonlinear CEl list})
    surfaces: list
    D: np.ndarray                 # raw integrator inputs: rawdot = D @ y
    x0: np.ndarray                # initial state (IC)
    amplifiers: np.ndarray        # signal indices checked for overload
    diagnostics: list
    time_scale: float
    until_T: float
    sample_T: float

    @property
    def n_sig(self):
        return len(self.signals)

    def label_columns(self):
        """[(name, signal index, factor)]: problem value = factor * MU, one per name."""
        out, seen = [], set()
        for el in self.elements.values():
            if el.label is not None and el.label.name and el.label_scale is not None \
                    and el.sig is not None and el.label.name not in seen:
                seen.add(el.label.name)
                out.append((el.label.name, el.sig, el.label.sign * el.label_scale))
        return out


def compile_patch(patch: Patch, case: str | None = None, overrides: dict | None = None,
                  warnings_as_list: list | None = None) -> CompiledModel:
    """Compile ``patch`` for ``case`` (None: its default_case); raise PatchErrors."""
    values, diags = resolve(patch, case, overrides)
    c = _Compiler(patch, values, diags)
    model = c.build()
    if any(d.severity == "error" for d in c.diags):
        raise PatchErrors(c.diags)
    return model


class _Compiler:
    def __init__(self, patch, values, diags):
        self.patch, self.values, self.diags = patch, values, list(patch.warnings) + diags
        self.case_tag = f" (case '{values.case}')" if values.case else ""

    def err(self, line, col, msg, sev="error"):
        self.diags.append(Diagnostic(self.patch.path, line, col, msg, sev))

    def ev(self, decl, name, default=None):
        f = decl.fields.get(name)
        if f is None:
            return default
        if f.expr.names & self.values.bad_params:
            return default  # the parameter's own error is reported already
        try:
            return f.expr.evaluate(self.values.params)
        except ExprError as exc:
            self.err(decl.loc.line, f.col, f"{decl.id} {name}: {exc}{self.case_tag}")
            return default

    # ------------------------------------------------------------------ build
    def build(self) -> CompiledModel:
        patch, m = self.patch, self.values.machine
        decls = {e.id: e for e in patch.elements}
        signals = ["+1"] + [e.id for e in patch.elements if KINDS[e.kind].analog_output]
        sig = {s: i for i, s in enumerate(signals)}
        self.decls, self.sig = decls, sig
        self.ic_pots = {e.fields["ic"].src for e in patch.elements
                        if isinstance(e.fields.get("ic"), Conn)}   # pots that feed an IC
        els = {}
        used: set = set()
        for d in patch.elements:
            kind = KINDS[d.kind]
            el = CEl(d.id, kind, d, sig.get(d.id), linear=kind.linear)
            els[d.id] = el
        self.els = els
        for el in els.values():
            self._connect(el, used)
        for el in els.values():
            self._numbers(el)
        for el in els.values():
            self._feedback(el)
        self._labels(els)
        # unused outputs
        for el in els.values():
            if el.kind.analog_output and el.id not in used and el.label is None:
                self.err(el.decl.loc.line, el.decl.loc.col,
                         f"output of {el.id} is not used (not an input anywhere and no label)",
                         "warning")
        levels = self._levels(els)
        surfs = self._surfaces(els)
        ints = [e for e in els.values() if e.kind.keyword == "int"]
        D = np.zeros((len(ints), len(signals)))
        for i, el in enumerate(ints):
            el.p["state"] = i
            for s, g in el.ins:
                D[i, s] += -el.p["rate"] * g
        amps = np.array([el.sig for el in els.values() if el.kind.amplifier], dtype=int)
        ts = m["time_scale"]
        model = CompiledModel(patch, self.values, signals, sig, els, ints, levels, surfs, D,
                              np.zeros(len(ints)), amps, self.diags, ts,
                              m["until"] * ts, m["sample"] * ts)
        if not any(d.severity == "error" for d in self.diags):
            self._initial_state(model)
        return model

    def _src(self, el, conn: Conn, used, what="input"):
        if conn.is_reference:
            return ONE, REFERENCES[conn.src]
        d = self.decls.get(conn.src)
        if d is None:
            self.err(el.decl.loc.line, conn.col, f"{el.id} {what}: unknown element "
                     f"'{conn.src}' (expected an id declared in [elements], or +1 / -1)")
            return None, 0.0
        if not KINDS[d.kind].analog_output:
            self.err(el.decl.loc.line, conn.col, f"{el.id} {what}: {conn.src} is a "
                     "comparator; its logic output drives ctl=, hold= or reset=, not an "
                     "analog input")
            return None, 0.0
        used.add(conn.src)
        return self.sig[conn.src], 1.0

    def _gain_ok(self, el, conn):
        if conn.gain not in self.values.gains:
            self.err(el.decl.loc.line, conn.col, f"{el.id}: input gain {conn.gain:g} is not "
                     f"offered (expected one of {', '.join(f'{g:g}' for g in self.values.gains)})")

    def _connect(self, el, used):
        d, k = el.decl, el.kind.keyword
        f = d.fields
        if k in ("sum", "hg", "int"):
            counts: dict = {}
            for conn in f.get("in", ()):
                self._gain_ok(el, conn)
                counts[conn.gain] = counts.get(conn.gain, 0) + 1
                s, sign = self._src(el, conn, used)
                if s is not None:
                    el.ins.append((s, sign * conn.gain))
            cap = int(self.values.machine["inputs_per_gain"])
            for g, n in counts.items():
                if n > cap:
                    self.err(d.loc.line, d.field_cols["in"], f"{el.id}: {n} inputs of gain {g:g}, "
                             f"the machine offers {cap} (machine setting inputs_per_gain)")
        elif k in ("pot", "abs", "dz", "fn", "switch"):
            s, sign = self._src(el, f["in"], used)
            if s is not None:
                el.ins.append((s, sign))
            if k == "switch":
                if "alt" in f:
                    s2, sign2 = self._src(el, f["alt"], used, "alt")
                    if s2 is not None:
                        el.p["alt"] = s2
                        el.p["alt_sign"] = sign2
                self._logic(el, "ctl", used)
        elif k == "mul":
            for name in ("x", "y"):
                s, sign = self._src(el, f[name], used, name)
                if s is not None:
                    el.ins.append((s, sign))
        elif k == "cmp":
            for name in ("a", "b"):
                if name in f:
                    s, sign = self._src(el, f[name], used, name)
                    if s is not None:
                        el.ins.append((s, sign))
        if k == "int":
            for name in ("hold", "reset"):
                if name in f:
                    self._logic(el, name, used)
            ic = f.get("ic")
            if isinstance(ic, Conn):
                s, sign = self._src(el, ic, used, "ic")
                el.p["ic_sig"] = s
                el.p["ic_sign"] = sign
        fb = f.get("fb")
        if fb is not None:
            if fb.is_reference:
                self.err(d.loc.line, fb.col, f"{el.id} fb: a reference ({fb.src}) cannot be a "
                         "feedback element (expected the id of a pot or multiplier)")
            elif fb.src not in self.decls:
                self.err(d.loc.line, fb.col, f"{el.id} fb: unknown element '{fb.src}' "
                         "(expected the id of the pot or multiplier in the feedback path)")
            else:
                self._gain_ok(el, fb)
                el.p["fb"] = fb.src
                el.p["fb_gain"] = fb.gain
                used.add(fb.src)

    def _logic(self, el, name, used):
        ref = el.decl.fields[name]
        d = self.decls.get(ref.src)
        if d is None or d.kind != "cmp":
            self.err(el.decl.loc.line, ref.col, f"{el.id} {name}: expected a comparator id "
                     f"such as C34, found '{ref.src}'")
            return
        el.p[name] = ref.src
        el.p[name + "_negate"] = ref.negate

    def _numbers(self, el):
        d, k, p = el.decl, el.kind.keyword, el.p
        res = self.values.machine["pot_resolution"]
        if k == "pot":
            if d.id in self.values.set_pots:
                kval = self.values.set_pots[d.id]
                where = d.field_cols["k"]
                why = f" (set by {self.values.set_pot_src[d.id]})"
            else:
                kval = self.ev(d, "k", 0.0)
                where = d.field_cols["k"]
                why = self.values.overridden_note(d.fields["k"].expr.names)
            if res > 0 and abs(kval) < POT_ROUND_LIMIT:   # beyond it: out of 0..1 anyway
                kval = round(kval / res) * res
            p["k"] = kval
            if kval > 1.0:
                fix = ("an IC input takes no gain: rescale the variable so that its initial "
                       "value is at most 1 MU" if d.id in self.ic_pots else
                       "divide the grouping by 10 and use a gain-10 input")
                self.err(d.loc.line, where, f"pot {d.id} setting {kval:.6g} is outside 0..1"
                         f"{why}{self.case_tag}: {fix}")
            elif kval < 0.0:
                self.err(d.loc.line, where, f"pot {d.id} setting {kval:.6g} is outside 0..1"
                         f"{why}{self.case_tag}: a pot cannot change sign; feed it from the "
                         "opposite reference or through an inverter")
            elif 0.0 < kval < POT_POOR_ACCURACY:
                self.err(d.loc.line, where, f"pot {d.id} setting {kval:.6g} is below "
                         f"{POT_POOR_ACCURACY} (poor accuracy){why}{self.case_tag}", "warning")
        if k == "sum":
            clip = self.values.machine["clip"]
            hi, lo = self.ev(d, "max"), self.ev(d, "min")
            if clip > 0:
                hi = clip if hi is None else min(hi, clip)
                lo = -clip if lo is None else max(lo, -clip)
            if hi is not None:
                p["hi"] = hi
            if lo is not None:
                p["lo"] = lo
            if hi is not None and lo is not None and lo > hi:
                self.err(d.loc.line, d.loc.col, f"{d.id}: limiter min {lo:g} above max {hi:g}")
        if k == "hg" and self.values.machine["clip"] > 0:
            p["hi"], p["lo"] = self.values.machine["clip"], -self.values.machine["clip"]
        if k == "int":
            p["rate"] = self.ev(d, "rate", 1.0)
            if p["rate"] <= 0:
                self.err(d.loc.line, d.field_cols["rate"], f"{d.id}: rate must be > 0")
            ic = d.fields.get("ic")
            if isinstance(ic, ExprField):
                p["ic_const"] = self.ev(d, "ic", 0.0)
            elif ic is None:
                p["ic_const"] = 0.0
            p["mode"] = d.fields["mode"].value if "mode" in d.fields else "OP"
        if k == "dz":
            p["width"] = self.ev(d, "width", 0.0)
            if p["width"] < 0:
                self.err(d.loc.line, d.field_cols["width"], f"{d.id}: dead-zone width must be >= 0")
        if k == "cmp":
            h = self.ev(d, "hyst", None)
            p["hyst"] = self.values.machine["hysteresis"] if h is None else h
            if p["hyst"] < 0:
                self.err(d.loc.line, d.field_cols.get("hyst", d.loc.col), f"{d.id}: hysteresis must be >= 0")
        if k == "fn":
            pts = []
            for xe, ye in d.fields["points"].pts:
                try:
                    pts.append((xe.evaluate(self.values.params), ye.evaluate(self.values.params)))
                except ExprError as exc:
                    self.err(d.loc.line, d.field_cols["points"], f"{d.id} points: {exc}")
                    return
            xs = [q[0] for q in pts]
            if any(b <= a for a, b in zip(xs, xs[1:])):
                self.err(d.loc.line, d.field_cols["points"], f"{d.id}: breakpoints must have "
                         "increasing x")
            if len(pts) > 11:
                self.err(d.loc.line, d.field_cols["points"], f"{d.id}: at most 10 segments "
                         f"(11 breakpoints), found {len(pts) - 1}")
            p["points"] = pts

    def _feedback(self, el):
        p, d, k = el.p, el.decl, el.kind.keyword
        if "fb" not in p:
            if k == "hg":
                el.form = ""
            return
        fbd = self.decls[p["fb"]]
        fbel = self.els[p["fb"]]
        col = d.field_cols["fb"]
        if fbd.kind == "pot":
            if not fbel.ins or fbel.ins[0][0] != el.sig:
                self.err(d.loc.line, col, f"{el.id} fb: pot {fbd.id} is in the feedback path, so "
                         f"its input must be {el.id} (found in={fbd.fields['in'].src})")
                return
            kf = fbel.p.get("k", 1.0)
            if kf <= 0:
                self.err(fbd.loc.line, fbd.field_cols["k"], f"feedback pot {fbd.id} of {el.id} is "
                         f"set to {kf:g}: the amplifier would divide by zero{self.case_tag}")
                return
            p["fb_k"] = kf
            fbel.p["is_feedback"] = el.id
            if k == "hg":
                el.form, el.linear = "pot", True
            elif k == "mul":
                p["mul_k"] = kf
            return
        if k in ("sum", "mul"):
            self.err(d.loc.line, col, f"{el.id} fb: a {k} takes a pot in its feedback path, "
                     f"found {fbd.id} ({fbd.kind}); use an hg amplifier for other forms")
            return
        if fbd.kind != "mul":
            self.err(d.loc.line, col, f"{el.id} fb: expected a pot or a multiplier, found "
                     f"{fbd.id} ({fbd.kind})")
            return
        srcs = [s for s, _ in fbel.ins]
        fbel.p["is_feedback"] = el.id
        p["mul_k"] = fbel.p.get("mul_k", 1.0)
        if len(srcs) == 2 and srcs[0] == el.sig and srcs[1] == el.sig:
            el.form = "sqrt"
        elif len(srcs) == 2 and el.sig in srcs:
            el.form = "div"
            p["divisor"] = srcs[1] if srcs[0] == el.sig else srcs[0]
        else:
            self.err(d.loc.line, col, f"{el.id} fb: multiplier {fbd.id} must take {el.id} on x "
                     f"and y (square root) or on one input (division)")

    def _labels(self, els):
        for el in els.values():
            lab = el.decl.fields.get("label")
            if lab is None:
                continue
            el.label = lab
            if lab.name is not None and lab.name in self.decls:
                self.err(el.decl.loc.line, lab.col, f"{el.id} label {lab.text}: '{lab.name}' is "
                         "also an element id; a trace column would be ambiguous")
                continue
            if lab.scale is not None:
                try:
                    el.label_scale = lab.scale.evaluate(self.values.params)
                except ExprError as exc:
                    self.err(el.decl.loc.line, lab.col, f"{el.id} label {lab.text}: {exc}")

    # ------------------------------------------------------------- ordering
    @staticmethod
    def _tracks(el):
        """An integrator that can be in IC with a signal (not a reference) as IC input:
        while in IC its output follows minus that input, so it is placed after it."""
        return (el.kind.keyword == "int" and el.p.get("ic_sig") not in (None, ONE)
                and (el.p.get("mode") == "IC" or "reset" in el.p))

    def _deps(self, el):
        """Signals this element's output depends on algebraically (this instant)."""
        k = el.kind.keyword
        if k == "int":
            return [el.p["ic_sig"]] if self._tracks(el) else []
        deps = [s for s, _ in el.ins]
        if k == "switch" and el.p.get("alt") is not None:
            deps.append(el.p["alt"])
        if k == "hg" and el.form == "div":
            deps.append(el.p["divisor"])
        return [s for s in deps if s != ONE]

    def _levels(self, els):
        by_sig = {el.sig: el for el in els.values() if el.sig is not None}
        order, state = [], {}
        loops = []

        def visit(el, stack):
            st = state.get(el.id)
            if st == "done":
                return
            if st == "busy":
                cyc = stack[stack.index(el.id):] + [el.id]
                loops.append(cyc)
                return
            state[el.id] = "busy"
            for s in self._deps(el):
                dep = by_sig.get(s)
                if dep is not None and (dep.kind.keyword != "int" or self._tracks(dep)):
                    visit(dep, stack + [el.id])
            state[el.id] = "done"
            order.append(el)

        for el in els.values():
            if el.kind.analog_output:
                visit(el, [])
        reported = set()
        for cyc in loops:
            key = frozenset(cyc)
            if key in reported:
                continue
            reported.add(key)
            first = els[cyc[0]]
            hint = ""
            if any(els[c].kind.keyword == "pot" for c in cyc):
                hint = "; a pot in an amplifier's feedback path is declared with fb="
            self.err(first.decl.loc.line, first.decl.loc.col, "algebraic loop that no element "
                     f"resolves: {' -> '.join(cyc)}{hint}")
        if loops:
            return []
        lev = {}
        for el in order:
            L = 0
            if el.kind.keyword == "int" and not self._tracks(el):
                lev[el.id] = 0
                continue
            for s in self._deps(el):
                dep = by_sig.get(s)
                if dep is None or (dep.kind.keyword == "int" and not self._tracks(dep)):
                    continue
                # a tracking integrator is set at the end of its level: read it one later
                after = 1 if (not dep.linear or self._tracks(dep)) else 0
                L = max(L, lev[dep.id] + after)
            lev[el.id] = L
            el.level = L
            if el.kind.keyword == "int":
                el.p["track"] = True
        nlev = max(lev.values(), default=0) + 1
        levels = [([], {}) for _ in range(nlev)]
        for el in order:
            if el.kind.keyword == "int" or el.sig is None:
                continue
            lin, nl = levels[el.level]
            if el.linear:
                lin.append(el)
            else:
                key = el.form if el.kind.keyword == "hg" else el.kind.keyword
                nl.setdefault(key, []).append(el)
        return levels

    def _surfaces(self, els):
        surfs = []
        n_sig = len(self.sig)
        clip = self.values.machine["clip"]
        for el in els.values():
            if el.kind.keyword in ("abs", "dz") and not el.ins:
                continue  # its input is unknown: already reported
            for name, row, o0, o1 in surfaces(el, n_sig):
                el.surf[name] = len(surfs)
                surfs.append(Surface(el.id, name, row, o0, o1))
            if clip > 0 and not el.linear:
                row = [(n_sig + el.sig, 1.0)]
                for name, off in (("hi", -clip), ("lo", clip)):
                    el.surf[name] = len(surfs)
                    surfs.append(Surface(el.id, name, row, off, off))
            if clip > 0 and el.kind.keyword == "int":
                row = [(el.sig, 1.0)]
                for name, off in (("hi", -clip), ("lo", clip)):
                    el.surf[name] = len(surfs)
                    surfs.append(Surface(el.id, name, row, off, off))
        ints = [e for e in els.values() if e.kind.keyword == "int"]
        if clip > 0:
            for i, el in enumerate(ints):
                el.surf["rd"] = len(surfs)
                surfs.append(Surface(el.id, "rd", [(2 * n_sig + i, 1.0)], 0.0, 0.0))
        # logic consumers point at their comparator's surface
        for el in els.values():
            for name in ("ctl", "hold", "reset"):
                if name in el.p:
                    el.surf[name] = els[el.p[name]].surf["logic"]
        return surfs

    # ------------------------------------------------------------ initial state
    def _initial_state(self, model):
        with np.errstate(all="ignore"):   # a zero divisor is reported below, not warned
            self._initial_state_quiet(model)

    def _initial_state_quiet(self, model):
        circ = Circuit(model)
        x = np.zeros(len(model.integrators))
        for _ in range(3):
            y = circ.settle(x)
            for i, el in enumerate(model.integrators):
                if "ic_sig" in el.p and el.p["ic_sig"] is not None:
                    x[i] = IC_SIGN * el.p["ic_sign"] * y[el.p["ic_sig"]]
                else:
                    x[i] = IC_SIGN * el.p.get("ic_const", 0.0)
        y2 = circ.settle(x)
        for i, el in enumerate(model.integrators):
            if el.p.get("ic_sig") is not None:
                if not math.isclose(x[i], IC_SIGN * el.p["ic_sign"] * y2[el.p["ic_sig"]],
                                    rel_tol=1e-12, abs_tol=1e-15):
                    self.err(el.decl.loc.line, el.decl.field_cols["ic"], f"{el.id} ic: its IC input "
                             "depends on integrator outputs, so the IC is not defined")
        model.x0 = x
        for fault in circ.domain_faults(y2, sqrt=self.values.machine["sqrt_negative"] == 0):
            el = model.elements[fault[0]]
            self.err(el.decl.loc.line, el.decl.loc.col, f"{fault[0]}: {fault[1]} at IC (the real "
                     f"circuit latches up){self.case_tag}")
