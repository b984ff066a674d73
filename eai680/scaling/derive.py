"""The derivation a teacher writes on the board, from a scaling plan and its patch.

In the thesis's notation: a computer variable is [x/max] (1 MU at the estimated
maximum), computer time is T = B_s t, and a scaled equation is written with the
amplifier's inversion, -{ ... }, each input a grouping (a pot) times a computer variable,
a gain-10 input written as 10 (grouping). Numbers are the case's; scales are written as
numbers, as Appendix C writes them.
"""
from __future__ import annotations

from ..emulator.sheets import substitute_scales
from ..blocks.pot import POT_POOR_ACCURACY
from .algebra import Mono, nice_below, nice_number
from .emit import Emitted, fmt_num
from .mechanize import Plan, demands, primary

TEXT, MD = "text", "md"


class Doc:
    """Headings, paragraphs and equation lines, rendered as plain text or Markdown."""

    def __init__(self):
        self.items: list = []

    def h(self, text):
        self.items.append(("h", text))

    def p(self, text):
        self.items.append(("p", text))

    def eq(self, text):
        self.items.append(("eq", text))

    def render(self, fmt: str) -> str:
        out, in_code = [], False
        for kind, text in self.items:
            if fmt == MD and kind == "eq" and not in_code:
                out.append("```")
                in_code = True
            if fmt == MD and kind != "eq" and in_code:
                out += ["```", ""]
                in_code = False
            if kind == "h":
                out += ["", f"## {text}", ""] if fmt == MD else ["", text, "-" * len(text)]
            elif kind == "p":
                out += ([text.replace("\n", " "), ""] if fmt == MD
                        else [f"  {line}" for line in text.split("\n")])
            else:
                out.append(f"    {text}")
        if in_code:
            out.append("```")
        return "\n".join(out).strip("\n") + "\n"


class Deriver:
    def __init__(self, plan: Plan, em: Emitted, case):
        self.plan, self.em, self.case = plan, em, case
        self.p = plan.problem
        self.v = plan.values[case]

    def s(self, var: str) -> str:
        return fmt_num(self.v[self.p.variables[var].scale])

    def cv(self, var: str, sign: int = 1) -> str:
        return f"[{'-' if sign < 0 else ''}{var}/{self.s(var)}]"

    def src_text(self, src, d: int) -> str:
        k = src[0]
        if k == "ref":
            return "[+1]" if d > 0 else "[-1]"
        if k == "var":
            return self.cv(src[1], d)
        if k == "abs":
            return f"[{'-' if d < 0 else ''}|{src[1]}|/{self.s(src[1])}]"
        if k == "sgnvar":
            return f"{self.cv(src[2], d)} sgn {src[1]}"
        if k == "sgn":
            return f"[{'+' if d > 0 else '-'}1] sgn {src[1]}"
        if k in ("sin", "cos"):
            return f"[{'-' if d < 0 else ''}{k}({src[1]} t)/1]"
        lim = self.plan.limits[src[1]]
        return f"[{'-' if d < 0 else ''}{lim.op}(...,0)/{fmt_num(self.v[lim.scale])}]"

    def grouping_text(self, pot) -> str:
        return pot.scaled(self.v)

    def pot_line(self, pot, role=""):
        val = pot.values[self.case]
        line = f"{pot.id} = {self.grouping_text(pot)} = {val:.4f}"
        if pot.gain == "10":
            here = pot.undivided[self.case]
            top_case = max(pot.undivided, key=lambda c: pot.undivided[c])
            top = pot.undivided[top_case]
            where = "" if top == here else (f", and {top:.4g} in case "
                                            f"{top_case or '(none)'}")
            line += (f"   (the grouping is {here:.4g}{where}: above 1, so divided by ten, "
                     "into a gain-10 input)")
        elif pot.gain in ("fb", "ic"):
            line += f"   ({role or pot.gain})"
        return line

    # ------------------------------------------------------------------
    def build(self) -> Doc:
        d = Doc()
        plan, p = self.plan, self.p
        d.h(f"Scaling {p.path}" + (f", case {self.case}" if self.case else ""))
        if p.header:
            d.p("\n".join(p.header))
        self.variables(d)
        self.time(d)
        d.h("Equations in computer variables and computer time")
        d.p("Each variable is written x = x_max [x/x_max]; an integrator integrates in T, so "
            "d[x/x_max]/dT = (1/(B_s x_max)) dx/dt. Every summer and integrator inverts: "
            "output = -{ sum of gain x setting x input }.")
        for var in p.variables:
            b = plan.blocks.get(var)
            if b is not None:
                self.block(d, b)
        self.signs(d)
        self.flags(d)
        d.h("Next")
        d.p("eai680 check, eai680 static and eai680 pots on the written patch: the pot sheet "
            "lists every grouping above with its setting; eai680 rescale after a run.")
        return d

    def variables(self, d: Doc):
        d.h("Computer variables")
        d.p("Each problem variable over its estimated maximum, so that it reads 1 MU there.")
        defs = self.plan.definitions
        for var, v in self.p.variables.items():
            src = self.p.scales()[v.scale]
            how = f"maximum {src.max.text}" if src.name == var else f"the scale of {src.name}"
            if v.scale in defs:
                how += f" = {fmt_num(self.v[v.scale])} (a product of scales: no feedback pot)"
            d.eq(f"{self.cv(var):<18} {var} in {v.unit}: {how} ({v.scale})")

    def time(self, d: Doc):
        plan = self.plan
        d.h("Computer time")
        bs = self.v["B_s"]
        if plan.bs_given:
            d.p(f"T = B_s t with B_s = {bs:g} (given): the computer runs {bs:g} times "
                "slower than the problem. A problem derivative dx/dt enters an integrator as "
                "(1/B_s) dx/dT.")
            return
        sg = plan.suggestion
        what = ("the largest eigenvalue magnitude" if sg.source == "eigenvalue"
                else "a sine generator frequency")
        eig = ", ".join(f"{complex(e):.3g}" for e in sg.eigenvalues) or "none"
        d.p(f"No B_s given. Linearised at the initial state, the problem's fastest rate is "
            f"{sg.rate:.4g} rad/s ({what}; eigenvalues {eig}).")
        d.p(f"B_s = {sg.B_s:g} is the power of ten that brings that rate to at most "
            f"10 rad/s of computer time ({sg.rate / sg.B_s:.3g} rad/s, a period of "
            f"{6.283 * sg.B_s / sg.rate if sg.rate else float('inf'):.3g} computer seconds), "
            "slow enough to watch and plot, fast enough to finish.")
        if sg.raised:
            d.p(f"With it an integrator's grouping exceeds 1 even into a gain-10 input in some "
                f"case (a fast variable over a slow one's scale), so B_s is raised "
                f"{10 ** sg.raised:g}-fold.")
        d.p(f"Suggested B_s = {sg.final:g}.")

    def block(self, d: Doc, b):
        v = self.v
        q = b.eq
        sig = self.plan.sigma[b.var]
        out = self.cv(b.var, sig)
        aid = self.em.main[b.var]
        if b.kind == "template":
            f = b.template["fields"]
            d.p(f"{b.var}: the template input (rate {f['rate']}, total {f['total']}, step "
                f"{f['step']}, sawtooth {f['sawtooth']}): integrator ramp at the rate pot, "
                f"stopped by a comparator at the total; output {out} on {aid}.")
            for key in ("rate", "reverse", "step", "total"):
                if key in b.template:
                    d.eq(self.pot_line(b.template[key]) + f"   ({key})")
            return
        d.p(f"{q.lhs} = {q.value.text}" + (f"   ({q.comment})" if q.comment else ""))
        if b.kind in ("sum", "int", "potfb"):
            self.linear(d, b, sig, out, aid)
        elif b.kind == "mul":
            x, y = b.factors
            sx, sy = self.plan.sigma[x], self.plan.sigma[y]
            d.eq(f"{self.cv(b.var)} = {b.var}/{self.s(b.var)} = "
                 f"({self.s(x)}*{self.s(y)}/{self.s(b.var)}) {self.cv(x)} x {self.cv(y)}")
            tail = f" / ({b.fb.scaled(v)})" if b.fb is not None else ""
            d.eq(f"{out} = -{{ {self.cv(x, sx)} x {self.cv(y, sy)} }}{tail}     multiplier "
                 f"{aid} (a multiplier gives -x*y)")
            if b.fb is not None:
                d.eq(self.pot_line(b.fb, "the multiplier's feedback pot"))
                d.p(b.fb.why)
            else:
                d.p("The maximum is the product of the two scales: no feedback pot.")
        elif b.kind == "div":
            w = b.arg
            num = self.cv(b.factors[0], -sig * b.csign) if b.factors else \
                ("[+1]" if -sig * b.csign > 0 else "[-1]")
            d.eq(f"{out} = -{{ ({b.pot.scaled(v)}) {num} }} / {self.cv(w, -1)}     high-gain "
                 f"amplifier {aid} with a multiplier of its output and {self.cv(w, -1)} in "
                 "its feedback")
            d.eq(self.pot_line(b.pot))
            d.p(f"The divisor's computer variable must stay negative: {w} must stay positive.")
        else:
            u = b.arg
            what = f"|{u}|" if b.kind == "ssqrt" else u
            d.eq(f"[-sqrt({what}/{self.s(u)})] from a high-gain amplifier with a multiplier "
                 "squaring its output in the feedback")
            if b.kind == "ssqrt":
                d.eq(f"[sqrt({what}/{self.s(u)}) sgn {u}] through a D/A switch on a comparator "
                     f"of {u}")
            src = f"[sqrt({what}/{self.s(u)})" + (f" sgn {u}]" if b.kind == "ssqrt" else "]")
            d.eq(f"{out} = ({b.pot.scaled(v)}) {src}   summer {aid}")
            d.eq(self.pot_line(b.pot))

    def linear(self, d: Doc, b, sig, out, aid):
        v = self.v
        scale = self.s(b.var)
        lhs = f"d{self.cv(b.var)}/dT" if b.kind == "int" else self.cv(b.var)
        free = []
        for i in b.ins:
            g = self._undivided(i, b)
            free.append(f"{'-' if i.csign < 0 else '+'} ({g}) {self.src_text(i.src, 1)}")
        rhs = " ".join(free)
        rhs = rhs[2:] if rhs.startswith("+ ") else "-" + rhs[2:] if rhs.startswith("- ") else rhs
        if b.kind == "int":
            d.eq(f"{lhs} = (1/(B_s*{scale})) d{b.var}/dt = {rhs}")
        else:
            d.eq(f"{lhs} = {b.var}/{scale} = {rhs}")
        parts = []
        for i in b.ins:
            dsign = -sig * i.csign
            s = self.src_text(i.src, dsign)
            if i.pot is None:
                parts.append(s)
            elif i.pot.gain == "10":
                parts.append(f"10 ({i.pot.scaled(v)}) {s}")
            else:
                parts.append(f"({i.pot.scaled(v)}) {s}")
        body = " + ".join(parts) if parts else "0"
        lhs2 = f"d{out}/dT" if b.kind == "int" else out
        kind = {"int": "integrator", "sum": "summer", "potfb": "pot-feedback amplifier"}[b.kind]
        if b.kind == "potfb":
            d.eq(f"{lhs2} = -{{ {body} }} / ({b.fb.scaled(v)})     {kind} {aid}")
            d.p(b.fb.why + ".")
            d.eq(self.pot_line(b.fb, "feedback pot"))
        else:
            d.eq(f"{lhs2} = -{{ {body} }}     {kind} {aid}")
        for i in b.ins:
            if i.pot is not None:
                d.eq(self.pot_line(i.pot))
        for w in sorted({i.src[1] for i in b.ins if i.src[0] in ("sgn", "sgnvar")}):
            d.eq(self.comparator_line(w))
        if b.ic is not None:
            d.eq(self.pot_line(b.ic, "initial condition: the integrator starts at minus its "
                                     "IC input"))

    def comparator_line(self, w: str) -> str:
        """sgn w: a comparator on w's computer variable, with its hysteresis in MU."""
        cid = self.em.comparators.get(w, "?")
        var = self.p.variables[w]
        line = f"{cid}: comparator on {self.cv(w, self.plan.sigma[w])}, sgn {w} by a D/A switch"
        if var.hysteresis is not None:
            h = var.hysteresis.expr.evaluate(self.v)
            line += (f"; hysteresis {var.hysteresis.text} = {h:.4g} {var.unit}, "
                     f"{h / self.v[var.scale]:.4g} MU")
        return line

    def _undivided(self, i, b) -> str:
        if b.kind == "potfb":
            return substitute_scales(Mono(1, b.fb.mono.den, b.fb.mono.num).text(), self.v)
        if i.pot is None:
            return "1"
        pot = i.pot
        if pot.gain == "10":
            m = Mono(1, pot.mono.num, pot.mono.den[1:])
            return substitute_scales(m.text(), self.v)
        return pot.scaled(self.v)

    def signs(self, d: Doc):
        plan = self.plan
        d.h("Signs and inverters")
        d.p("Every summer and integrator inverts and a multiplier gives -x*y; the sign of "
            "each output was chosen so that as few inverters as possible are needed.")
        for var in self.p.variables:
            if var in plan.blocks:
                d.eq(f"{self.em.main[var]:<5} {self.cv(var, plan.sigma[var])}")
        wanted = {}
        for key, sign, who in demands(plan, plan.sigma):
            if sign != primary(plan, plan.sigma, key):
                wanted.setdefault(key, set()).add(who)
        if not wanted:
            d.p("No inverter is needed.")
        for key, who in wanted.items():
            iid = self.em.inverters.get(key, "?")
            name = key[1]
            lhs = [self.plan.blocks[w].eq.lhs for w in sorted(who)]
            both = any(self._sgn_use(w, name) for w in who)
            d.p(f"Inverter {iid}: {self._neg(key)}, because {' and '.join(lhs)} "
                f"need{'s' if len(lhs) == 1 else ''} the other sign"
                + (" (a switch on a sign needs both)" if both else ""))

    def _neg(self, key) -> str:
        if key[0] == "var":
            return self.cv(key[1], -self.plan.sigma[key[1]])
        if key[0] == "abs":
            return f"[-|{key[1]}|/{self.s(key[1])}]"
        return f"[-cos {key[1]}t/1]"

    def _sgn_use(self, who, name) -> bool:
        b = self.plan.blocks[who]
        return any(i.src[0] == "sgnvar" and i.src[2] == name for i in b.ins)

    def flags(self, d: Doc):
        d.h("Settings to watch")
        found = False
        for pot in self.all_pots():
            for c, val in pot.values.items():
                fix = self.fix(pot, val, c)
                if fix:
                    found = True
                    d.p(f"{pot.id} = {pot.formula()} is {val:.4g} in case {c or '(none)'}: "
                        f"{fix}")
                    break
        if not found:
            d.p("Every setting lies between .01 and 1 in every case.")

    def fix(self, pot, val, case) -> str:
        """What the setting is, and the changes of one maximum (or B_s) that bring it into
        .01..1: the setting goes as scale**exponent, so scale * f**(1/exponent)."""
        if val > 1:
            f, what = 1.0 / val, "above 1"
        elif 0 < val < POT_POOR_ACCURACY:
            f, what = POT_POOR_ACCURACY / val, "below .01 (poor accuracy)"
        else:
            return ""
        vals = self.plan.values[case]
        options, powers = [], {}
        for name, e in pot.levers:
            powers[name] = powers.get(name, 0) + e
        for name, e in powers.items():
            if e == 0 or name in self.plan.definitions:
                continue
            old = vals[name]
            want = old * f ** (1.0 / e)
            new = nice_number(want) if want > old else nice_below(want)
            options.append(f"{name} {fmt_num(old)} -> {fmt_num(new)}")
        fix = "; or ".join(options) or "regroup the equation"
        extra = ", or a gain-10 input with ten times the setting" if f > 1 else ""
        return (f"{what}. Rescale ({'x' if f > 1 else '/'}{max(f, 1 / f):.3g} on the setting): "
                f"{fix}{extra}; then check the other settings that scale is in")

    def all_pots(self):
        return [p for p in self.plan.all_pots() if p.id]


def derivation(plan: Plan, em: Emitted, case, fmt: str = TEXT) -> str:
    return Deriver(plan, em, case).build().render(fmt)
