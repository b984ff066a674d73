"""Write the patch of a scaling plan: elements, pots with their groupings, labels, equations.

Element ids are numbered in the order the equations are written (amplifiers A001..,
pots P001.., multipliers M01.., comparators C01.., switches S001..). Every pot's ``k=``
is its grouping with the scale parameters s_* by name, so that a case or ``eai680
rescale`` changes a maximum and every setting follows; its comment is the grouping with
the scales' numbers, as Appendix C writes it.
"""
from __future__ import annotations

import ast
import copy
from dataclasses import dataclass

from .algebra import AlgebraError, Expander, paren
from .mechanize import Plan, Pot

WIDTH = {"A": 3, "P": 3, "S": 3, "M": 2, "C": 2}


@dataclass
class Line:
    id: str
    kind: str
    fields: list
    comment: str = ""


@dataclass
class Emitted:
    lines: list
    main: dict                      # variable -> id of the amplifier carrying it
    inverters: dict                 # signal key -> inverter id
    sine_names: dict                # omega text -> (sin name, cos name)
    comparators: dict               # variable -> comparator id of its sign


def fmt_num(x: float) -> str:
    """0.6 -> .6, 600 -> 600, 0.02 -> .02 (the thesis's way of writing a scale)."""
    s = f"{x:.6g}"
    if s.startswith("0."):
        s = s[1:]
    return s


class Emitter:
    def __init__(self, plan: Plan):
        self.plan = plan
        self.p = plan.problem
        self.nom = plan.values[plan.nominal]
        self.count = {k: 0 for k in WIDTH}
        self.lines: list = []
        self.main: dict = {}
        self.inv: dict = {}
        self.abs_id: dict = {}
        self.cmp_id: dict = {}
        self.sine: dict = {}
        self.sine_names: dict = {}

    def new(self, prefix: str) -> str:
        self.count[prefix] += 1
        return f"{prefix}{self.count[prefix]:0{WIDTH[prefix]}d}"

    def add(self, eid, kind, fields, comment=""):
        self.lines.append(Line(eid, kind, [f for f in fields if f], comment))

    def section(self, text):
        self.lines.append(Line("", "#", [], text))

    # -------------------------------------------------------------- pots
    def pot(self, pot: Pot, src: str, why: str = "") -> str:
        pot.id = self.new("P")
        val = pot.values[self.plan.nominal]
        note = f"{pot.scaled(self.nom)} = {val:.4f}"
        if pot.gain == "10":
            note += ", into a gain-10 input"
        if why and not pot.why:
            note += f"; {why}"
        self.add(pot.id, "pot", [f"in={src}", f"k={pot.formula()}"], note)
        return pot.id + (":10" if pot.gain == "10" else "")

    # -------------------------------------------------------------- signals
    def label(self, var: str, sign: int) -> str:
        return f"label=[{'-' if sign < 0 else ''}{var}/{self.p.variables[var].scale}]"

    def var(self, u: str, sign: int) -> str:
        if sign == self.plan.sigma[u]:
            return self.main[u]
        return self.inv[("var", u)]

    def comparator(self, w: str) -> str:
        """The ctl text that is true while w > 0."""
        if w not in self.cmp_id:
            cid = self.new("C")
            v = self.p.variables[w]
            hyst = f"hyst={paren(v.hysteresis.text)}/{v.scale}" if v.hysteresis else ""
            self.add(cid, "cmp", [f"a={self.main[w]}", hyst], f"sgn {w}")
            self.cmp_id[w] = cid
        cid = self.cmp_id[w]
        return cid if self.plan.sigma[w] > 0 else f"!{cid}"

    def absval(self, u: str, sign: int) -> str:
        if u not in self.abs_id:
            aid = self.new("A")
            s = self.p.variables[u].scale
            self.add(aid, "abs", [f"in={self.main[u]}", f"label=[|{u}|/{s}]"])
            self.abs_id[u] = aid
        if sign > 0:
            return self.abs_id[u]
        key = ("abs", u)
        if key not in self.inv:
            self.inv[key] = self.new("A")
            self.add(self.inv[key], "sum", [f"in={self.abs_id[u]}"], f"inverter: -|{u}|")
        return self.inv[key]

    def resolve(self, src, d: int) -> str:
        k = src[0]
        if k == "ref":
            return "+1" if d > 0 else "-1"
        if k == "var":
            return self.var(src[1], d)
        if k == "abs":
            return self.absval(src[1], d)
        if k == "sgnvar":
            w, u = src[1], src[2]
            sid = self.new("S")
            self.add(sid, "switch", [f"in={self.var(u, d)}", f"alt={self.var(u, -d)}",
                                     f"ctl={self.comparator(w)}"], f"sgn({w})*{u}")
            return sid
        if k == "sgn":
            sid = self.new("S")
            self.add(sid, "switch", [f"in={'+1' if d > 0 else '-1'}",
                                     f"alt={'-1' if d > 0 else '+1'}",
                                     f"ctl={self.comparator(src[1])}"], f"sgn({src[1]})")
            return sid
        if k in ("sin", "cos"):
            ids = self.sine_gen(src[1])
            if k == "sin":
                return ids["sin"] if d > 0 else ids["msin"]
            if d > 0:
                return ids["cos"]
            key = ("cos", src[1])
            if key not in self.inv:
                self.inv[key] = self.new("A")
                self.add(self.inv[key], "sum", [f"in={ids['cos']}"], "inverter: -cos")
            return self.inv[key]
        if k == "limit":
            return self.limiter(self.plan.limits[src[1]], d)
        raise AssertionError(src)

    def inputs(self, block, out_sign: int) -> str:
        parts = []
        for i in block.ins:
            d = -out_sign * i.csign
            s = self.resolve(i.src, d)
            parts.append(self.pot(i.pot, s, i.pot.why) if i.pot else s)
        return ", ".join(parts)

    def limiter(self, b, sign: int) -> str:
        ins = self.inputs(b, sign)
        lid = self.new("A")
        keep_positive = (b.op == "max") == (sign > 0)
        self.add(lid, "sum", [f"in={ins}", "min=0" if keep_positive else "max=0"],
                 f"limiter: {'-' if sign < 0 else ''}{b.op}(..., 0)")
        return lid

    def sine_gen(self, key: str) -> dict:
        if key in self.sine:
            return self.sine[key]
        omega, pot = self.plan.sines[key]
        n = len(self.sine) + 1
        sn, cn = ("sin_wt", "cos_wt") if n == 1 else (f"sin_wt{n}", f"cos_wt{n}")
        while sn in self.p.variables or cn in self.p.variables:
            sn, cn = sn + "_", cn + "_"
        ids = {"msin": self.new("A"), "cos": self.new("A"), "sin": self.new("A")}
        self.sine[key] = ids
        self.sine_names[key] = (sn, cn)
        self.section(f"sin({key}*t) from y'' + ({key})^2 y = 0, y(0) = 0, y'(0) = 1")
        p1 = self.pot(pot, ids["cos"])
        self.add(ids["msin"], "int", [f"in={p1}", f"label=[-{sn}/1]"])
        p2 = self.pot(Pot(pot.mono, pot.gain, pot.values, pot.undivided, pot.why, pot.negate,
                          list(pot.flags)), ids["sin"])
        self.add(ids["cos"], "int", [f"in={p2}", "ic=-1", f"label=[{cn}/1]"])
        self.add(ids["sin"], "sum", [f"in={ids['msin']}", f"label=[{sn}/1]"])
        return ids

    # -------------------------------------------------------------- blocks
    def emit(self) -> Emitted:
        plan = self.plan
        order = [v for v in self.p.variables if v in plan.blocks]
        for v in order:
            b = plan.blocks[v]
            self.main[v] = self.new("M" if b.kind == "mul" else "A")
            if ("var", v) in plan.inverters:
                self.inv[("var", v)] = self.new("A")
        for v in order:
            b = plan.blocks[v]
            head = (f"{b.eq.lhs} = {b.eq.value.text}" if b.eq
                    else f"{v}: {self.p.inputs[v].kind} input")
            self.section(head + (f"    ({b.eq.comment})" if b.eq and b.eq.comment else ""))
            getattr(self, f"block_{b.kind}")(b)
            if ("var", v) in plan.inverters:
                s = plan.sigma[v]
                self.add(self.inv[("var", v)], "sum", [f"in={self.main[v]}", self.label(v, -s)],
                         "inverter")
        return Emitted(self.lines, self.main, self.inv, self.sine_names, self.cmp_id)

    def block_sum(self, b):
        s = self.plan.sigma[b.var]
        self.add(self.main[b.var], "sum", [f"in={self.inputs(b, s)}", self.label(b.var, s)])

    def block_potfb(self, b):
        s = self.plan.sigma[b.var]
        aid = self.main[b.var]
        ins = self.inputs(b, s)
        b.fb.id = self.new("P")
        self.add(b.fb.id, "pot", [f"in={aid}", f"k={b.fb.formula()}"],
                 f"feedback: {b.fb.scaled(self.nom)} = {b.fb.values[self.plan.nominal]:.4f}")
        self.add(aid, "sum", [f"in={ins}", f"fb={b.fb.id}", self.label(b.var, s)])

    def block_int(self, b):
        s = self.plan.sigma[b.var]
        ins = self.inputs(b, s)
        ic = ""
        if b.ic is not None:
            ref = "+1" if -s * b.ic_sign > 0 else "-1"
            ic = "ic=" + self.pot(b.ic, ref, "initial condition")
        self.add(self.main[b.var], "int", [f"in={ins}" if ins else "", ic,
                                           self.label(b.var, s)])

    def block_mul(self, b):
        x, y = b.factors
        mid = self.main[b.var]
        fb = ""
        if b.fb is not None:
            b.fb.id = self.new("P")
            fb = f"fb={b.fb.id}"
        self.add(mid, "mul", [f"x={self.main[x]}", f"y={self.main[y]}", fb,
                              self.label(b.var, self.plan.sigma[b.var])])
        if b.fb is not None:
            self.add(b.fb.id, "pot", [f"in={mid}", f"k={b.fb.formula()}"],
                     f"feedback: {b.fb.scaled(self.nom)} = {b.fb.values[self.plan.nominal]:.4f}")

    def _root(self, b, radicand: str) -> str:
        """hg amplifier with a squaring multiplier in its feedback: -sqrt(radicand)."""
        hid, mid = self.new("A"), self.new("M")
        su = self.p.variables[b.arg].scale
        what = f"|{b.arg}|" if b.kind == "ssqrt" else b.arg
        self.add(hid, "hg", [f"in={radicand}", f"fb={mid}", f"label=[-sqrt({what}/{su})]"],
                 "square root")
        self.add(mid, "mul", [f"x={hid}", f"y={hid}"])
        return hid

    def _final(self, b, src: str):
        s = self.plan.sigma[b.var]
        ins = self.pot(b.pot, src, b.pot.why) if b.pot is not None else src
        self.add(self.main[b.var], "sum", [f"in={ins}", self.label(b.var, s)])

    def block_sqrt(self, b):
        self._final(b, self._root(b, self.var(b.arg, 1)))

    def block_ssqrt(self, b):
        hid = self._root(b, self.absval(b.arg, 1))
        iid = self.new("A")
        self.add(iid, "sum", [f"in={hid}"], f"+sqrt(|{b.arg}|)")
        want = -self.plan.sigma[b.var] * b.csign
        pos, neg = (iid, hid) if want > 0 else (hid, iid)
        sid = self.new("S")
        self.add(sid, "switch", [f"in={pos}", f"alt={neg}", f"ctl={self.comparator(b.arg)}"],
                 f"sqrt(|{b.arg}|) sgn {b.arg}")
        self._final(b, sid)

    def block_div(self, b):
        """A high-gain amplifier with a multiplier in its feedback: out = S / (g v), v < 0."""
        s = self.plan.sigma[b.var]
        d = -s * b.csign
        src = self.var(b.factors[0], d) if b.factors else ("+1" if d > 0 else "-1")
        aid, mid = self.main[b.var], self.new("M")
        ins = self.pot(b.pot, src, b.pot.why) if b.pot is not None else src
        self.add(aid, "hg", [f"in={ins}", f"fb={mid}", self.label(b.var, s)],
                 f"division by {b.arg} (which must stay positive)")
        self.add(mid, "mul", [f"x={aid}", f"y={self.var(b.arg, -1)}"])

    def block_template(self, b):
        t = b.template
        f = t["fields"]
        aid = self.main[b.var]
        s = b.scale
        # the rate pots feed a switch; a gain-10 division is the ramp integrator's input gain
        rate = self.pot(t["rate"], "-1", "ramp rate").split(":")[0]
        alt = ""
        if "reverse" in t:
            alt = "alt=" + self.pot(t["reverse"], "+1", "reverse rate (sawtooth)").split(":")[0]
        cmp_id = self.new("C")
        sw = self.new("S")
        self.add(sw, "switch", [f"in={rate}", alt, f"ctl=!{cmp_id}"],
                 "the rate until the ramp is done")
        ic = ""
        if "step" in t:
            ic = "ic=" + self.pot(t["step"], "-1", "step size, as the IC")
        ramp = self.new("A")
        gain = ":10" if t["rate"].gain == "10" else ""
        self.add(ramp, "int", [f"in={sw}{gain}", ic, f"label=[|{b.var}|/{s}]"], "template ramp")
        total = self.pot(t["total"], "-1", "total input")
        hyst = f"hyst={t['hyst']}" if t["hyst"] else ""
        self.add(cmp_id, "cmp", [f"a={ramp}", f"b={total}", hyst], "ramp done")
        src = ramp
        if t["retraction"]:
            inv, sel, thr, cid, sid = (self.new("A"), self.new("P"), self.new("P"),
                                       self.new("C"), self.new("S"))
            self.add(inv, "sum", [f"in={ramp}"], "retraction inverter")
            self.add(sel, "pot", ["in=+1", f"k=({f['rate']} < 0)"], "1 for a retraction")
            self.add(thr, "pot", ["in=-1", "k=0.5"], "threshold")
            self.add(cid, "cmp", [f"a={sel}", f"b={thr}"], "retraction selected")
            self.add(sid, "switch", [f"in={inv}", f"alt={ramp}", f"ctl={cid}"])
            src = sid
        self.add(aid, "sum", [f"in={src}", self.label(b.var, -1)])


def equation_text(node, names: dict, ex: Expander) -> str:
    """An equation's tree with sin/cos(omega*t) replaced by the sine generator's names."""
    class Swap(ast.NodeTransformer):
        def visit_Call(self, n):
            self.generic_visit(n)
            if n.func.id in ("sin", "cos") and len(n.args) == 1:
                try:
                    key = ex.omega(n.args[0]).text()
                except AlgebraError:
                    return n
                if key in names:
                    return ast.Name(names[key][0 if n.func.id == "sin" else 1], ast.Load())
            return n

    before = ast.dump(node)
    new = Swap().visit(copy.deepcopy(node))
    return None if ast.dump(new) == before else ast.unparse(new)


def _param_line(a) -> str:
    note = "; ".join(x for x in (a.unit, a.comment) if x)
    return f"{a.name} = {a.text}" + (f"    # {note}" if note else "")


def patch_text(plan: Plan, em: Emitted, ex: Expander, source: str, bs_note: str) -> str:
    """The whole patch file."""
    p = plan.problem
    out = [f"# Scaled by `eai680 scale {source}`.",
           "# Edit the problem and scale again rather than this file by hand (eai680 set and",
           "# eai680 rescale keep it consistent).", "#"]
    out += [f"# {h}" if h else "#" for h in p.header]
    out += ["", "[machine]"]
    params = {a.name for a in p.parameters}
    out.append("time_scale = B_s")
    for a in p.machine:
        if a.name != "time_scale":
            out.append(f"{a.name} = {a.text}" + (f"    # {a.comment}" if a.comment else ""))
    out += ["", "[parameters]"]
    out += [_param_line(a) for a in p.parameters]
    if "B_s" not in params:
        out.append(f"B_s = {plan.bs_text}    # time scale: T = B_s t ({bs_note})")
    out.append("# magnitude scales: the estimated maximum of each computer variable")
    for s, v in p.scales().items():
        users = [w.name for w in p.variables.values() if w.scale == s]
        out.append(f"{s} = {v.max.text}    # [{'], ['.join(f'{u}/{s}' for u in users)}], "
                   f"{v.unit}")
    for name, (loc, assigns, doc) in p.cases.items():
        out += ["", f"[case {name}]"] + [f"# {d}" for d in doc]
        out += [f"{a.name} = {a.text}" + (f"    # {a.comment}" if a.comment else "")
                for a in assigns]
    out += ["", "[elements]"]
    width = max((len(ln.id) for ln in em.lines if ln.id), default=4)
    for ln in em.lines:
        if not ln.id:
            out.append(f"# --- {ln.comment}")
            continue
        body = f"{ln.id.ljust(width)}  {ln.kind:<6} " + "  ".join(ln.fields)
        out.append(body + (f"    # {ln.comment}" if ln.comment else ""))
    out += ["", "[equations]", "# the unscaled problem, for eai680 static"]
    for q in p.equations:
        rhs = equation_text(q.value.expr.tree, em.sine_names, ex) or q.value.text
        out.append(f"{q.lhs} = {rhs}"
                   + (f"    # {q.comment}" if q.comment else ""))
    for key, (sn, cn) in em.sine_names.items():
        out.append(f"d({sn})/dt = {key}*{cn}")
        out.append(f"d({cn})/dt = -{key}*{sn}")
    return "\n".join(out) + "\n"
