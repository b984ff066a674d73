"""Split an unscaled equation into terms: a coefficient grouping times a signal factor.

The right-hand side of every problem equation (a syntax tree from emulator/expr.py) is
expanded into a sum of Terms. A term's coefficient is a Mono, a product and quotient of
parameter atoms (names, numbers, or a parameter-only sub-expression such as sqrt(rho)
kept whole), which is what becomes a pot grouping; its factor is the signal part, a
tuple of Sig: a variable, sgn/abs/sqrt of a variable, 1/variable, sin or cos of
omega*t, or a limiter max(L, 0) / min(L, 0). Only what the EAI 680's elements can mechanize is
accepted; anything else is an AlgebraError naming the column and the reason.

Own code rather than a computer-algebra package: the equations are sums of monomial
terms, and the groupings must keep the factors the way a person (and Appendix C)
writes them, 600*A/(10*m*B_s*10), which a general simplifier would rearrange.
"""
from __future__ import annotations

import ast
import math
from collections import Counter
from dataclasses import dataclass

from ..expr import parse_expr


class AlgebraError(ValueError):
    """An expression the scaler cannot mechanize; ``col`` is the offset in its text."""

    def __init__(self, message: str, col: int = 0):
        super().__init__(message)
        self.col = col


@dataclass(frozen=True)
class Mono:
    """sign * prod(num) / prod(den): each atom is the text of a parameter-only factor."""

    sign: int = 1
    num: tuple = ()
    den: tuple = ()

    def times(self, other: "Mono") -> "Mono":
        return Mono(self.sign * other.sign, self.num + other.num, self.den + other.den)

    def over(self, other: "Mono") -> "Mono":
        return Mono(self.sign * other.sign, self.num + other.den, self.den + other.num)

    def neg(self) -> "Mono":
        return Mono(-self.sign, self.num, self.den)

    def cancel(self) -> "Mono":
        """Remove atoms that stand in both numerator and denominator, and 1s."""
        n, d = Counter(a for a in self.num if a != "1"), Counter(a for a in self.den if a != "1")
        common = n & d
        keep_n, keep_d = list(self.num), list(self.den)
        for atom, k in common.items():
            for _ in range(k):
                keep_n.remove(atom)
                keep_d.remove(atom)
        return Mono(self.sign, tuple(a for a in keep_n if a != "1"),
                    tuple(a for a in keep_d if a != "1"))

    @property
    def is_one(self) -> bool:
        c = self.cancel()
        return not c.num and not c.den

    def text(self, sign: bool = False) -> str:
        """``600*A/(10*m*B_s*10)``; the sign only when ``sign``."""
        num = "*".join(self.num) or "1"
        out = num
        if self.den:
            den = "*".join(self.den)
            out += f"/({den})" if len(self.den) > 1 else f"/{den}"
        return ("-" if sign and self.sign < 0 else "") + out

    def value(self, values: dict) -> float:
        """The signed value under ``values`` (every atom evaluated by the safe parser)."""
        v = float(self.sign)
        for a in self.num:
            v *= atom_value(a, values)
        for a in self.den:
            v /= atom_value(a, values)
        return v


def atom_value(atom: str, values: dict) -> float:
    return parse_expr(atom).evaluate(values)


@dataclass(frozen=True)
class Sig:
    """A signal factor. kind: var, sgn, abs, sqrt, sqrtabs, inv (1/``name``); sin, cos (of
    ``omega`` * t, omega a Mono); limit (``op`` max or min of ``terms`` and 0)."""

    kind: str
    name: str = ""
    omega: Mono | None = None
    op: str = ""
    terms: tuple = ()

    def text(self) -> str:
        if self.kind == "var":
            return self.name
        if self.kind in ("sin", "cos"):
            return f"{self.kind}({self.omega.text()}*t)"
        if self.kind == "inv":
            return f"(1/{self.name})"
        if self.kind == "sqrtabs":
            return f"sqrt(abs({self.name}))"
        if self.kind == "limit":
            return f"{self.op}({terms_text(self.terms)}, 0)"
        return f"{self.kind}({self.name})"


@dataclass(frozen=True)
class Term:
    coef: Mono
    factors: tuple = ()

    def text(self) -> str:
        c = self.coef.cancel()
        parts = ([] if c.is_one else [c.text()]) + [f.text() for f in self.factors]
        return "*".join(parts) or "1"


def terms_text(terms) -> str:
    out = ""
    for i, t in enumerate(terms):
        s = t.text()
        if t.coef.sign < 0:
            out += f" - {s}" if i else f"-{s}"
        else:
            out += f" + {s}" if i else s
    return out or "0"


_OPAQUE_PARENS = (ast.BinOp, ast.IfExp, ast.Compare, ast.UnaryOp)


class Expander:
    """Expand syntax trees over a set of parameter names and a set of variable names."""

    def __init__(self, params: set, variables: set):
        self.params = set(params) | {"pi"}
        self.variables = set(variables)

    def param_only(self, node) -> bool:
        funcs = {id(n.func) for n in ast.walk(node) if isinstance(n, ast.Call)}
        names = {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and id(n) not in funcs}
        return names <= self.params

    def mono(self, node) -> Mono:
        """A parameter-only tree as a Mono, keeping products and quotients apart."""
        if isinstance(node, ast.Constant):
            v = float(node.value)
            return Mono(1 if v >= 0 else -1, () if v == 1 else (ast.unparse(node).lstrip("-"),))
        if isinstance(node, ast.Name):
            return Mono(1, (node.id,))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            return self.mono(node.left).times(self.mono(node.right))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            return self.mono(node.left).over(self.mono(node.right))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return self.mono(node.operand).neg()
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.UAdd):
            return self.mono(node.operand)
        text = ast.unparse(node)
        return Mono(1, (f"({text})" if isinstance(node, _OPAQUE_PARENS) else text,))

    def expand(self, node) -> list:
        """The list of Terms of ``node``; raises AlgebraError."""
        col = getattr(node, "col_offset", 0)
        if self.param_only(node):
            return [Term(self.mono(node))]
        if isinstance(node, ast.Name):
            if node.id == "t":
                raise AlgebraError("time t can appear only as sin(omega*t) or cos(omega*t); "
                                   "declare a ramp, step or sawtooth in [inputs] for other "
                                   "functions of time", col)
            return [Term(Mono(), (Sig("var", node.id),))]
        if isinstance(node, ast.BinOp):
            op = type(node.op)
            if op in (ast.Add, ast.Sub):
                right = self.expand(node.right)
                if op is ast.Sub:
                    right = [Term(t.coef.neg(), t.factors) for t in right]
                return self.expand(node.left) + right
            if op is ast.Mult:
                return [Term(a.coef.times(b.coef), a.factors + b.factors)
                        for a in self.expand(node.left) for b in self.expand(node.right)]
            if op is ast.Div:
                if isinstance(node.right, ast.Name) and node.right.id in self.variables:
                    inv = Sig("inv", node.right.id)
                    return [Term(t.coef, t.factors + (inv,)) for t in self.expand(node.left)]
                if not self.param_only(node.right):
                    raise AlgebraError("a divisor must be a parameter expression or one "
                                       "variable (give the divisor its own variable)",
                                       node.right.col_offset)
                d = self.mono(node.right)
                return [Term(t.coef.over(d), t.factors) for t in self.expand(node.left)]
            if op is ast.Pow:
                n = node.right.value if isinstance(node.right, ast.Constant) else None
                if n in (2, 3, 4):
                    out = self.expand(node.left)
                    base = out
                    for _ in range(int(n) - 1):
                        out = [Term(a.coef.times(b.coef), a.factors + b.factors)
                               for a in out for b in base]
                    return out
                raise AlgebraError("a power of a variable must be a whole number 2 to 4 (a "
                                   "product of multipliers)", col)
        if isinstance(node, ast.UnaryOp):
            terms = self.expand(node.operand)
            if isinstance(node.op, ast.USub):
                terms = [Term(t.coef.neg(), t.factors) for t in terms]
            return terms
        if isinstance(node, ast.Call):
            return [Term(Mono(), (self.call(node),))]
        raise AlgebraError("a condition on a variable cannot be patched as written: use "
                           "sgn(), abs(), min(..., 0) or max(..., 0)", col)

    def _var_arg(self, node, fname):
        a = node.args[0] if len(node.args) == 1 else None
        if isinstance(a, ast.Name) and a.id in self.variables:
            return a.id
        raise AlgebraError(f"{fname}() of an expression: give its argument its own variable "
                           "(with a maximum) in [variables] and an equation", node.col_offset)

    def call(self, node) -> Sig:
        f, col = node.func.id, node.col_offset
        if f == "sqrt":
            a = node.args[0]
            if isinstance(a, ast.Call) and a.func.id == "abs":
                return Sig("sqrtabs", self._var_arg(a, "abs"))
            return Sig("sqrt", self._var_arg(node, "sqrt"))
        if f in ("abs", "sgn"):
            return Sig(f, self._var_arg(node, f))
        if f in ("sin", "cos"):
            return Sig(f, omega=self.omega(node.args[0]))
        if f in ("max", "min") and len(node.args) == 2:
            zero = [i for i, a in enumerate(node.args)
                    if isinstance(a, ast.Constant) and float(a.value) == 0]
            if zero:
                inner = self.expand(node.args[1 - zero[0]])
                for t in inner:
                    if any(s.kind != "var" for s in t.factors) or len(t.factors) > 1:
                        raise AlgebraError(f"{f}(L, 0) needs L a sum of variables and "
                                           "constants (a limiter summer)", col)
                return Sig("limit", op=f, terms=tuple(inner))
            raise AlgebraError(f"{f}() of two signals: only {f}(expression, 0) is a limiter "
                               "the elements provide", col)
        raise AlgebraError(f"{f}() of a variable has no element on the EAI 680 (use a diode "
                           "function generator by hand, or sqrt, abs, sgn, min/max with 0)", col)

    def omega(self, node) -> Mono:
        """sin/cos argument ``omega*t`` (or ``t*omega``, ``t``) -> the Mono omega."""
        if isinstance(node, ast.Name) and node.id == "t":
            return Mono()
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            for a, b in ((node.left, node.right), (node.right, node.left)):
                if isinstance(b, ast.Name) and b.id == "t" and self.param_only(a):
                    return self.mono(a)
        raise AlgebraError("sin and cos take omega*t (omega a parameter expression): a sine "
                           "generator of that frequency", getattr(node, "col_offset", 0))


def is_symbolic_one(mono: Mono, definitions: dict) -> bool:
    """True if ``mono`` cancels to 1 once derived scales are replaced by their definition."""
    def subst(atoms):
        out_n, out_d = [], []
        for a in atoms:
            d = definitions.get(a)
            if d is not None:
                n2, d2 = subst(d.num)
                n3, d3 = subst(d.den)
                out_n += n2 + d3
                out_d += d2 + n3
            else:
                out_n.append(a)
        return out_n, out_d
    n1, d1 = subst(mono.num)
    n2, d2 = subst(mono.den)
    return Mono(mono.sign, tuple(n1 + d2), tuple(d1 + n2)).is_one


def nice_below(x: float) -> float:
    """The largest of 1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power of ten <= x."""
    if x <= 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x))
    for m in (10, 8, 6, 5, 4, 3, 2.5, 2, 1.5, 1.2, 1):
        v = m * 10.0 ** e
        if v <= x * (1 + 1e-12):
            return float(f"{v:.6g}")
    return 10.0 ** (e - 1)


def paren(text: str) -> str:
    """``text`` as one factor of a product: a name or number as it is, else in brackets."""
    return text if all(ch.isalnum() or ch in "_." for ch in text) else f"({text})"


def nice_number(x: float) -> float:
    """The smallest of 1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power of ten >= x."""
    if x <= 0 or not math.isfinite(x):
        return 1.0
    e = math.floor(math.log10(x))
    for m in (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
        v = m * 10.0 ** e
        if v >= x * (1 - 1e-12):
            return float(f"{v:.6g}")
    return 10.0 ** (e + 1)
