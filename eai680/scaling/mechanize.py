"""From a parsed problem to a scaling plan: blocks, pot groupings, gains and signs.

Each equation becomes one block, the amplifier that produces its variable:

* ``d(v)/dt = sum of terms``  an integrator (``int``);
* ``v = sum of terms``        a summer (``sum``), or a pot-feedback amplifier (``potfb``)
                              when every input has the same grouping and it is above 1,
                              as Appendix C patches [e/.020];
* ``v = c*u*w`` or ``c*u*u``  a multiplier (``mul``), with a feedback pot when the scales
                              ask for one ([Q_L/4] = ([gamma1/800] x [e/.020]) (1/4));
* ``v = c*sqrt(u)``           a high-gain amplifier with a squaring multiplier in its
                              feedback, then a pot and a summer (``sqrt``);
* ``v = c*sqrt(abs(u))*sgn(u)``  the same after an absolute value, with a switch on the
                              sign of u (``ssqrt``);
* ``v = c*u/w`` or ``c/w``    a high-gain amplifier with a multiplier of its output and
                              -w in its feedback (``div``; w must stay positive);
* a template input            the thesis's ramp/step/sawtooth circuit (``template``).

A term of a sum reads a signal: the reference, a variable, abs(u), sgn(w)*u (a D/A switch
on a comparator), sgn(w), sin or cos of omega*t (a sine generator) or a limiter
max(L, 0) / min(L, 0). Its grouping, the pot setting, is coefficient * (input scale) /
(output scale) [/ B_s for an integrator]; above 1 it is divided by ten into a gain-10
input. Every amplifier inverts, so the sign of each variable's output is chosen to need
the fewest inverters (an exhaustive search over the free signs; a local search when there
are many).
"""
from __future__ import annotations

import ast
import itertools
from dataclasses import dataclass, field

from ..blocks.pot import POT_POOR_ACCURACY
from ..expr import parse_expr
from ..emulator.sheets import substitute_scales
from ..errors import Diagnostic, PatchErrors
from .algebra import AlgebraError, Expander, Mono, Term, is_symbolic_one, paren
from .problem import Problem
from .timescale import suggest

EXHAUSTIVE_SIGNS = 14        # free signs searched exhaustively up to this many (16384 tries)
GAIN = 10                    # the larger input network (docs/PATCH_FORMAT.md: gains 1, 10)


@dataclass
class Pot:
    """One pot: its grouping (scales, B_s and the /10 included), gain and settings."""

    mono: Mono
    gain: str                        # "1", "10", "fb", "ic"
    values: dict                     # case -> setting
    undivided: dict                  # case -> the grouping before a division by ten
    why: str = ""
    negate: bool = False             # the grouping is negative where evaluated
    flags: list = field(default_factory=list)
    id: str = ""
    levers: tuple = ()               # (scale or "B_s", exponent): the setting ~ scale**exponent

    def formula(self) -> str:
        t = self.mono.text()
        return f"-({t})" if self.negate else t

    def scaled(self, params: dict) -> str:
        return substitute_scales(self.formula(), params)

    @property
    def top(self) -> float:
        return max(self.values.values())


@dataclass
class In:
    """One input of a block: a signal (``src``), its coefficient's sign and its pot."""

    src: tuple
    csign: int
    pot: Pot | None
    term: Term | None = None


@dataclass
class Block:
    var: str
    kind: str
    scale: str
    eq: object = None
    ins: list = field(default_factory=list)
    fb: Pot | None = None
    ic: Pot | None = None
    ic_sign: int = 1
    op: str = ""                      # limit: max or min
    csign: int = 1                    # mul, sqrt, ssqrt: sign of the coefficient
    factors: tuple = ()               # mul: the two variables
    arg: str = ""                     # sqrt, ssqrt: the variable under the root
    pot: Pot | None = None            # sqrt, ssqrt: the coefficient pot
    template: dict = field(default_factory=dict)


@dataclass
class Plan:
    problem: Problem
    cases: list
    values: dict                      # case -> {name: value} incl. B_s
    bs_given: bool
    bs_text: str
    blocks: dict                      # var -> Block
    limits: list                      # limiter Blocks (src ('limit', i))
    sines: dict                       # omega text -> (Mono, Pot)
    sigma: dict = field(default_factory=dict)
    inverters: set = field(default_factory=set)
    definitions: dict = field(default_factory=dict)
    nominal: object = None
    suggestion: object = None

    def all_pots(self) -> list:
        """Every pot of the plan (the sine generator's first, which its second repeats)."""
        out = []
        for b in list(self.blocks.values()) + self.limits:
            out += [i.pot for i in b.ins if i.pot is not None]
            out += [pot for pot in (b.fb, b.ic, b.pot) if pot is not None]
            out += [b.template[k] for k in ("rate", "reverse", "step", "total")
                    if k in b.template]
        return out + [pot for _, pot in self.sines.values()]


def _sign_over_cases(mono: Mono, values: dict, where) -> tuple:
    """(sign, {case: |value|}); a coefficient that changes sign between cases is an error."""
    vals = {c: mono.value(v) for c, v in values.items()}
    signs = {1 if x > 0 else -1 for x in vals.values() if x != 0}
    if len(signs) > 1:
        raise AlgebraError(f"the coefficient {mono.text(True)} changes sign between cases "
                           "(a pot cannot): split the cases into two problems", where)
    s = signs.pop() if signs else mono.sign
    return s, {c: abs(x) for c, x in vals.items()}


def make_pot(mono: Mono, values: dict, gain_ok=True, kind="input") -> Pot:
    """The pot of a grouping: divided by ten into a gain-10 input when it exceeds 1."""
    mono = Mono(1, mono.num, mono.den).cancel()
    raw = {c: mono.value(v) for c, v in values.items()}
    negate = any(x < 0 for x in raw.values())
    raw = {c: abs(x) for c, x in raw.items()}
    top = max(raw.values())
    gain, why, divided = "1", "", raw
    if gain_ok and top > 1.0:
        gain = "10"
        mono = Mono(1, mono.num, ("10",) + mono.den)
        divided = {c: x / GAIN for c, x in raw.items()}
        why = (f"the grouping reaches {top:.4g} > 1, so it is divided by ten and patched "
               "into a gain-10 input")
    elif not gain_ok:
        gain = kind
    pot = Pot(mono, gain, divided, raw, why, negate)
    _flag(pot)
    return pot


def _flag(pot: Pot) -> None:
    top = pot.top
    low = min((x for x in pot.values.values() if x > 0), default=0.0)
    if top > 1.0:
        pot.flags.append(f"impossible: {top:.4g} > 1")
    if 0 < low < POT_POOR_ACCURACY:
        pot.flags.append(f"poor accuracy: {low:.4g} < {POT_POOR_ACCURACY:g}")


class Planner:
    def __init__(self, problem: Problem):
        self.p = problem
        self.diags: list = []
        params = {a.name for a in problem.parameters} | set(problem.scales()) | {"B_s"}
        self.ex = Expander(params, set(problem.variables))

    def err(self, q, col, msg):
        self.diags.append(Diagnostic(self.p.path, q.loc.line, col, msg))

    def scale(self, src) -> str | None:
        kind = src[0]
        if kind in ("var", "abs"):
            return self.p.variables[src[1]].scale
        if kind == "sgnvar":
            return self.p.variables[src[2]].scale
        return None

    def grouping(self, term: Term, src, out_scale: str, integrate: bool) -> Mono:
        c = term.coef
        s_in = self.scale(src)
        num = ((s_in,) if s_in else ()) + c.num
        den = c.den + (("B_s",) if integrate else ()) + (out_scale,)
        return Mono(1, num, den).cancel()

    def source(self, sig_factors, q, col):
        """The signal key of a term's factors (a sum input)."""
        f = sig_factors
        kinds = sorted(s.kind for s in f)
        if not f:
            return ("ref",)
        if len(f) == 1:
            s = f[0]
            if s.kind == "var":
                return ("var", s.name)
            if s.kind in ("abs", "sgn"):
                return (s.kind, s.name)
            if s.kind in ("sin", "cos"):
                return (s.kind, s.omega.text())
            if s.kind == "limit":
                return ("limit", s)
        if kinds == ["sgn", "var"]:
            w = next(s for s in f if s.kind == "sgn").name
            u = next(s for s in f if s.kind == "var").name
            return ("sgnvar", w, u)
        raise AlgebraError(f"the term {'*'.join(s.text() for s in f)} needs a multiplier, a "
                           "square root or a function of its own: write it as its own variable "
                           "(with a maximum) and use that variable here", col)


MAX_BS_RAISES = 3            # a suggested B_s is raised at most 1000-fold to fit the pots


def build_plan(problem: Problem) -> Plan:
    """Analyse every equation; raise PatchErrors naming what cannot be mechanized.

    With no B_s given, the suggestion from the fastest rate is raised by tens while an
    integrator's grouping would exceed 1 even into a gain-10 input (a fast variable
    over a slow one's scale, which the linearised rate does not see).
    """
    cases = problem.case_names()
    values, bs_given, bs_text = _case_values(problem, cases)
    suggestion = None
    if not bs_given:
        for v in values.values():
            v["B_s"] = 1.0
        _plan(problem, cases, values, bs_given, "1")     # what cannot be mechanized first
        pl = Planner(problem)
        nominal = _nominal_case(problem)
        suggestion = suggest(problem, values[nominal], _omegas(pl, values[nominal]))
    for attempt in range(MAX_BS_RAISES + 1):
        if suggestion is not None:
            bs = suggestion.B_s * 10 ** attempt
            bs_text = f"{bs:g}"
            for v in values.values():
                v["B_s"] = bs
        plan = _plan(problem, cases, values, bs_given, bs_text)
        plan.suggestion = suggestion
        if suggestion is None or not _integrator_overflow(plan):
            break
        suggestion.raised += 1
    choose_signs(plan)
    return plan


def _integrator_overflow(plan: Plan) -> bool:
    return any(i.pot is not None and i.pot.top > 1.0
               for b in plan.blocks.values() if b.kind == "int" for i in b.ins)


def _plan(problem, cases, values, bs_given, bs_text) -> Plan:
    pl = Planner(problem)
    plan = Plan(problem, cases, values, bs_given, bs_text, {}, [], {})
    plan.nominal = _nominal_case(problem)
    plan.definitions = _definitions(problem, pl.ex)
    for q in problem.equations:
        try:
            _block(pl, plan, q)
        except AlgebraError as exc:
            pl.err(q, q.value.col + exc.col, str(exc))
    for name, inp in problem.inputs.items():
        plan.blocks[name] = _template(problem, plan, inp)
    for name, v in problem.variables.items():
        b = plan.blocks.get(name)
        if v.sign and b is not None and b.kind not in FREE_KINDS:
            pl.diags.append(Diagnostic(problem.path, v.loc.line, v.loc.col,
                                       f"sign= of '{name}': the output sign of a {b.kind} "
                                       "follows from its inputs; choose the signs of a summer, "
                                       "an integrator or a signed square root"))
    if not pl.diags:
        _check_loops(pl, plan)
    if pl.diags:
        raise PatchErrors(pl.diags)
    return plan


def _omegas(pl: Planner, params: dict) -> list:
    out = []
    for q in pl.p.equations:
        for n in ast.walk(q.value.expr.tree):
            if isinstance(n, ast.Call) and n.func.id in ("sin", "cos") and n.args:
                try:
                    out.append(pl.ex.omega(n.args[0]).value(params))
                except (AlgebraError, ValueError):
                    pass
    return out


def _nominal_case(problem):
    dc = problem.machine_value("default_case")
    return dc.text if dc is not None else None


def _case_values(problem, cases):
    params = {a.name for a in problem.parameters}
    ts = problem.machine_value("time_scale")
    if "B_s" in params:
        bs_given, bs_text = True, "B_s"
        if ts is not None and ts.text != "B_s":
            raise PatchErrors([Diagnostic(problem.path, ts.loc.line, ts.loc.col,
                                          "the problem has a parameter B_s: write time_scale "
                                          "= B_s (or leave it out)")])
    elif ts is not None:
        bs_given, bs_text = True, ts.text
    else:
        bs_given, bs_text = False, ""
    values = {}
    for c in cases:
        v = problem.values(c)
        if "B_s" not in v:
            v["B_s"] = ts.value.expr.evaluate(v) if ts is not None else 1.0
        values[c] = v
    return values, bs_given, bs_text


def _definitions(problem, ex) -> dict:
    """Derived scales (a maximum that is a product/quotient of other scales) as Monos."""
    scales = problem.scales()
    out = {}
    for s, v in scales.items():
        names = v.max.expr.names
        if names and names <= set(scales):
            out[s] = ex.mono(v.max.expr.tree)
    return out


def _block(pl: Planner, plan: Plan, q) -> None:
    problem = pl.p
    v = problem.variables[q.target]
    terms = pl.ex.expand(q.value.expr.tree)
    col = q.value.col
    special = [t for t in terms if any(s.kind in ("sqrt", "sqrtabs", "inv") for s in t.factors)
               or sum(s.kind == "var" for s in t.factors) == 2]
    if special:
        if q.derivative or len(terms) != 1:
            raise AlgebraError("a product, square root or quotient must be the whole "
                               "right-hand side of its own algebraic equation (give it a "
                               "variable with a maximum)", 0)
        _special_block(pl, plan, q, v, terms[0])
        return
    kind = "int" if q.derivative else "sum"
    b = Block(q.target, kind, v.scale, q)
    for t in terms:
        src = pl.source(t.factors, q, 0)
        b.ins.append(_input(pl, plan, t, src, v.scale, q.derivative, col))
    if kind == "sum":
        _maybe_potfb(plan, b)
    if q.derivative and v.init is not None:
        mono = pl.ex.mono(v.init.expr.tree)
        sign, vals = _sign_over_cases(mono, plan.values, 0)
        if any(x != 0 for x in vals.values()):
            b.ic = make_pot(Mono(1, mono.num, mono.den + (v.scale,)), plan.values, False, "ic")
            b.ic.levers = ((v.scale, -1),)
            b.ic_sign = sign
            if b.ic.top > 1:
                b.ic.flags.append(f"the initial value is {b.ic.top:.4g} MU: raise the maximum "
                                  f"of {v.name}")
    plan.blocks[q.target] = b


def _input(pl, plan, t: Term, src, out_scale, integrate, col) -> In:
    sign, _ = _sign_over_cases(t.coef, plan.values, 0)
    if src[0] == "limit":
        lim = src[1]
        lb = Block(f"limit{len(plan.limits)}", "limit", out_scale, op=lim.op)
        for it in lim.terms:
            isrc = pl.source(it.factors, None, 0)
            lb.ins.append(_input(pl, plan, it, isrc, out_scale, False, col))
        plan.limits.append(lb)
        src = ("limit", len(plan.limits) - 1)
        mono = Mono(1, t.coef.num, t.coef.den).cancel()
    else:
        mono = pl.grouping(t, src, out_scale, integrate)
    if src[0] in ("sin", "cos"):
        _sine(plan, next(s for s in t.factors if s.kind in ("sin", "cos")).omega)
    if is_symbolic_one(mono, plan.definitions):
        return In(src, sign, None, t)
    pot = make_pot(mono, plan.values)
    s_in = pl.scale(src)
    pot.levers = (((s_in, 1),) if s_in else ()) + ((out_scale, -1),) + \
        ((("B_s", -1),) if integrate else ())
    return In(src, sign, pot, t)


def _maybe_potfb(plan: Plan, b: Block) -> None:
    """Appendix C's pot-feedback amplifier: every input the same grouping, above 1."""
    if len(b.ins) < 2 or any(i.pot is None or i.src[0] == "ref" for i in b.ins):
        return
    groupings = set()
    for i in b.ins:
        den = i.pot.mono.den[1:] if i.pot.gain == "10" else i.pot.mono.den
        groupings.add((tuple(sorted(i.pot.mono.num)), tuple(sorted(den))))
    if len(groupings) != 1:
        return
    i0 = b.ins[0].pot
    g = Mono(1, i0.mono.num, i0.mono.den[1:] if i0.gain == "10" else i0.mono.den)
    if min(g.value(v) for v in plan.values.values()) <= 1:
        return
    b.kind = "potfb"
    b.fb = make_pot(Mono(1, g.den, g.num), plan.values, False, "fb")
    b.fb.levers = tuple((s, -e) for s, e in b.ins[0].pot.levers)
    b.fb.why = (f"every input has the same grouping {g.text()}, above 1 in every case: the "
                f"inputs go in at gain 1 and one feedback pot of {b.fb.mono.text()} divides "
                "the sum (a pot-feedback amplifier)")
    for i in b.ins:
        i.pot = None


def _special_block(pl: Planner, plan: Plan, q, v, t: Term) -> None:
    sign, _ = _sign_over_cases(t.coef, plan.values, 0)
    c = t.coef
    f = t.factors
    vars_ = [s.name for s in f if s.kind == "var"]
    if len(f) == 2 and len(vars_) == 2:
        su, sw = (pl.p.variables[n].scale for n in vars_)
        b = Block(q.target, "mul", v.scale, q, csign=sign, factors=tuple(vars_))
        fb = Mono(1, (v.scale,) + c.den, c.num + (su, sw)).cancel()
        if not is_symbolic_one(fb, plan.definitions):
            b.fb = make_pot(fb, plan.values, False, "fb")
            b.fb.levers = ((v.scale, 1), (su, -1), (sw, -1))
            b.fb.why = (f"the product of the computer variables is {q.target}/({su}*{sw})"
                        + ("" if c.is_one else f" times {c.text()}") + f"; a feedback pot of "
                        f"{fb.text()} makes it [{q.target}/{v.scale}]")
            if b.fb.top > 1:
                b.fb.flags.append(f"raise the maximum of {q.target} so that {fb.text()} <= 1")
        plan.blocks[q.target] = b
        return
    inv = [s for s in f if s.kind == "inv"]
    if inv:
        if len(inv) != 1 or len(vars_) > 1 or len(f) != 1 + len(vars_):
            raise AlgebraError("a quotient is mechanized as c*u/w or c/w, u and w variables "
                               "(a division circuit)", 0)
        w = inv[0].name
        su = pl.p.variables[vars_[0]].scale if vars_ else None
        sw = pl.p.variables[w].scale
        mono = Mono(1, ((su,) if su else ()) + c.num, (v.scale, sw) + c.den).cancel()
        b = Block(q.target, "div", v.scale, q, csign=sign, arg=w,
                  factors=tuple(vars_), pot=make_pot(mono, plan.values))
        b.pot.levers = (((su, 1),) if su else ()) + ((v.scale, -1), (sw, -1))
        plan.blocks[q.target] = b
        return
    roots = [s for s in f if s.kind in ("sqrt", "sqrtabs")]
    if len(roots) == 1 and len(f) == 1 and roots[0].kind == "sqrt":
        kind = "sqrt"
    elif (len(f) == 2 and roots and roots[0].kind == "sqrtabs"
          and any(s.kind == "sgn" and s.name == roots[0].name for s in f)):
        kind = "ssqrt"
    else:
        raise AlgebraError("a square root is mechanized as c*sqrt(u) or "
                           "c*sqrt(abs(u))*sgn(u), u a variable", 0)
    u = roots[0].name
    su = pl.p.variables[u].scale
    mono = Mono(1, c.num + (f"sqrt({su})",), (v.scale,) + c.den).cancel()
    b = Block(q.target, kind, v.scale, q, csign=sign, arg=u, pot=make_pot(mono, plan.values))
    b.pot.levers = ((v.scale, -1),)
    plan.blocks[q.target] = b


def _sine(plan: Plan, omega: Mono) -> None:
    key = omega.text()
    if key not in plan.sines:
        pot_mono = Mono(1, omega.num, omega.den + ("B_s",))
        pot = make_pot(pot_mono, plan.values)
        pot.levers = (("B_s", -1),)
        plan.sines[key] = (omega, pot)


def _template(problem: Problem, plan: Plan, inp) -> Block:
    """The thesis's template input (Appendix C: integrator 035, comparator 34, switch 34B)."""
    v = problem.variables[inp.name]
    f = inp.fields
    s = v.scale
    b = Block(inp.name, "template", s, None, template={})
    step, saw, rate, total = f["step"], f["sawtooth"], f["rate"], f["total"]

    def atoms(*parts):
        return tuple(a for a in parts if a)

    no_step = "" if step == "0" else f"(1 - {step})"
    pots = {
        "rate": Mono(1, atoms(no_step, f"abs({rate})"), (s, "B_s")),
        "total": Mono(1, atoms(paren(total), "" if saw == "0" else f"(1 - {saw}/2)"), (s,)),
    }
    if saw != "0":
        pots["reverse"] = Mono(1, atoms(paren(saw), no_step, f"abs({rate})"), (s, "B_s"))
    if step != "0":
        pots["step"] = Mono(1, atoms(paren(step), paren(total)), (s,))
    for key, mono in pots.items():
        b.template[key] = make_pot(mono, plan.values, key in ("rate", "reverse"))
        b.template[key].levers = ((s, -1),) + ((("B_s", -1),) if key in ("rate", "reverse")
                                                else ())
    rates = [ast_value(rate, vals) for vals in plan.values.values()]
    b.template["retraction"] = any(r < 0 for r in rates)
    b.template["hyst"] = "" if saw == "0" else f"{paren(saw)}*{paren(total)}/{s}"
    b.template["fields"] = f
    return b


def ast_value(text: str, values: dict) -> float:
    return parse_expr(text).evaluate(values)


def _check_loops(pl: Planner, plan: Plan) -> None:
    """Algebraic equations may not depend on each other in a circle (no integrator)."""
    deps = {}
    for q in pl.p.equations:
        if not q.derivative:
            deps[q.target] = {n for n in q.value.expr.names if n in pl.p.variables
                              and n in plan.blocks and plan.blocks[n].kind != "int"
                              and n not in pl.p.inputs}
    state: dict = {}

    def visit(n, path):
        if state.get(n) == 1:
            cyc = path[path.index(n):] + [n]
            q = plan.blocks[n].eq
            pl.err(q, q.loc.col, "algebraic loop " + " -> ".join(cyc) + ": an equation "
                   "depends on itself without an integrator between")
            return
        if state.get(n) == 2:
            return
        state[n] = 1
        for d in sorted(deps.get(n, ())):
            visit(d, path + [n])
        state[n] = 2

    for n in deps:
        visit(n, [])


# ------------------------------------------------------------------ signs
FREE_KINDS = ("sum", "int", "potfb", "ssqrt", "div")


def _out_sign(plan: Plan, sigma: dict, var: str) -> int:
    b = plan.blocks[var]
    if b.kind in FREE_KINDS:
        return sigma[var]
    if b.kind == "template":
        return -1
    if b.kind == "sqrt":
        return b.csign
    x, y = b.factors
    return -_out_sign(plan, sigma, x) * _out_sign(plan, sigma, y) * b.csign


def demands(plan: Plan, sigma: dict):
    """[(signal key, sign wanted, consumer)] of every input of every block, for ``sigma``."""
    out = []

    def ins(block, out_sign, who):
        for i in block.ins:
            d = -out_sign * i.csign
            k = i.src[0]
            if k in ("var", "abs", "cos"):
                out.append((i.src, d, who))
            elif k == "sgnvar":
                out.append((("var", i.src[2]), 1, who))
                out.append((("var", i.src[2]), -1, who))
            elif k == "limit":
                ins(plan.limits[i.src[1]], d, who)

    for var, b in plan.blocks.items():
        s = _out_sign(plan, sigma, var)
        if b.kind in ("sum", "int", "potfb"):
            ins(b, s, var)
        elif b.kind == "sqrt":
            out.append((("var", b.arg), 1, var))
        elif b.kind == "div":
            out.append((("var", b.arg), -1, var))          # the divisor, negative
            if b.factors:
                out.append((("var", b.factors[0]), -s * b.csign, var))
    return out


def primary(plan: Plan, sigma: dict, key) -> int:
    if key[0] == "var":
        return _out_sign(plan, sigma, key[1])
    return 1


def _cost(plan: Plan, sigma: dict):
    need = {k for k, d, _ in demands(plan, sigma) if d != primary(plan, sigma, k)}
    return len(need), sum(1 for s in sigma.values() if s < 0), need


def choose_signs(plan: Plan) -> None:
    fixed = {v: plan.problem.variables[v].sign for v, b in plan.blocks.items()
             if b.kind in FREE_KINDS and plan.problem.variables[v].sign}
    free = [v for v, b in plan.blocks.items() if b.kind in FREE_KINDS and v not in fixed]
    best = None
    if len(free) <= EXHAUSTIVE_SIGNS:
        for combo in itertools.product((1, -1), repeat=len(free)):
            sigma = {**fixed, **dict(zip(free, combo))}
            c = _cost(plan, sigma)
            if best is None or c[:2] < best[0][:2]:
                best = (c, sigma)
    else:
        sigma = {**fixed, **{v: 1 for v in free}}
        c = _cost(plan, sigma)
        improved = True
        while improved:
            improved = False
            for v in free:
                sigma[v] = -sigma[v]
                c2 = _cost(plan, sigma)
                if c2[:2] < c[:2]:
                    c, improved = c2, True
                else:
                    sigma[v] = -sigma[v]
        best = (c, dict(sigma))
    (_, _, need), sigma = best
    plan.sigma = {v: _out_sign(plan, sigma, v) for v in plan.blocks}
    plan.inverters = need
