"""Safe arithmetic expressions for pot settings, parameters and machine settings.

A patch is data: an expression may use numbers, parameter names, + - * / **,
parentheses, comparisons (true = 1.0, false = 0.0), ``a if cond else b`` and the
functions in FUNCTIONS. Nothing else is accepted (no attributes, no subscripts,
no other calls), so evaluating a patch can never run code.
"""
from __future__ import annotations

import ast
import math
import re
import warnings
from dataclasses import dataclass, field
from functools import cached_property

_NOT_ASCII = re.compile(r"[^\x00-\x7f]")
MAX_EXPR_CHARS = 500  # longer than any real pot grouping; bounds parse cost on junk


def _sgn(x: float) -> float:
    return float(x > 0) - float(x < 0)


FUNCTIONS = {
    "abs": abs, "sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "tan": math.tan,
    "exp": math.exp, "log": math.log, "log10": math.log10, "radians": math.radians,
    "degrees": math.degrees, "min": min, "max": max, "sgn": _sgn,
}
CONSTANTS = {"pi": math.pi}
#: how many arguments each function takes: (fewest, most)
ARITY = {name: (1, 1) for name in FUNCTIONS}
ARITY.update({"min": (2, 8), "max": (2, 8)})

_BINOPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
           ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
           ast.Pow: lambda a, b: a ** b}
_CMPOPS = {ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b,
           ast.Gt: lambda a, b: a > b, ast.GtE: lambda a, b: a >= b,
           ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b}


class ExprError(ValueError):
    """A bad expression; ``col`` is the 0-based offset inside the expression text."""

    def __init__(self, message: str, col: int = 0):
        super().__init__(message)
        self.col = col


@dataclass(frozen=True)
class Expr:
    """A checked expression: its text, the names it reads, and its syntax tree."""

    text: str
    names: frozenset = field(default_factory=frozenset)
    tree: object = None

    @cached_property
    def _fn(self):
        """The tree as one function of the values (made on first use, kept)."""
        return _compile(self.tree)

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_fn"}  # (closures do not pickle)

    def evaluate(self, values: dict) -> float:
        try:
            v = self._fn(values)
        except ExprError:
            raise
        except ZeroDivisionError:
            raise ExprError(f"division by zero in '{self.text}'") from None
        except OverflowError:
            raise ExprError(f"'{self.text}' is too large to evaluate") from None
        except ValueError as exc:
            raise ExprError(f"'{self.text}' cannot be evaluated: {exc}") from None
        except TypeError:
            raise ExprError(f"'{self.text}' cannot be evaluated to a real number") from None
        if isinstance(v, complex):
            raise ExprError(f"'{self.text}' is not a real number (a negative number to a "
                            "fractional power?)")
        v = float(v)
        if not math.isfinite(v):
            raise ExprError(f"'{self.text}' is not a finite number")
        return v

    @property
    def is_constant(self) -> bool:
        return not self.names

    @property
    def calls_function(self) -> bool:
        """True when the expression applies a function (sqrt, abs, ...), not just arithmetic."""
        return any(isinstance(n, ast.Call) for n in ast.walk(self.tree))


def parse_expr(text: str) -> Expr:
    """Check ``text`` and return an Expr; raise ExprError naming the column."""
    src = text.strip()
    lead = len(text) - len(text.lstrip())
    bad = _NOT_ASCII.search(text)
    if bad:  # Python would read a full-width 'Ｖ' as 'V' (NFKC): refuse, showing it as written
        ch = bad.group()
        shown = f"'{ch}' " if ch.isprintable() else ""
        raise ExprError(f"unexpected character {shown}(U+{ord(ch):04X}): names and numbers "
                        "are ASCII (letters, digits and _)", bad.start())
    if not src:
        raise ExprError("expected an expression, found nothing", lead)
    if len(src) > MAX_EXPR_CHARS:
        raise ExprError(f"expression longer than {MAX_EXPR_CHARS} characters", lead)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. SyntaxWarning for '1if'; we judge it ourselves
            tree = ast.parse(src, mode="eval").body
    except SyntaxError as exc:
        col = (exc.offset or 1) - 1
        raise ExprError(f"expected an arithmetic expression, could not read '{src}'",
                        lead + max(col, 0)) from None
    except (ValueError, RecursionError, MemoryError):
        raise ExprError(f"expected an arithmetic expression, could not read '{src}'", lead) from None
    names: set = set()
    _check(tree, names, lead)
    return Expr(src, frozenset(names), tree)


def _check(node, names: set, lead: int) -> None:
    col = lead + getattr(node, "col_offset", 0)
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise ExprError(f"expected a number, found {node.value!r}", col)
        return
    if isinstance(node, ast.Name):
        if node.id not in CONSTANTS:
            names.add(node.id)
        return
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        _check(node.left, names, lead)
        _check(node.right, names, lead)
        return
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        _check(node.operand, names, lead)
        return
    if isinstance(node, ast.Compare) and all(type(o) in _CMPOPS for o in node.ops):
        _check(node.left, names, lead)
        for c in node.comparators:
            _check(c, names, lead)
        return
    if isinstance(node, ast.IfExp):
        for part in (node.test, node.body, node.orelse):
            _check(part, names, lead)
        return
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name):
            raise ExprError("only plain function calls such as sqrt(x) are allowed (expected "
                            f"one of {', '.join(sorted(FUNCTIONS))})", col)
        if node.func.id not in FUNCTIONS:
            raise ExprError(f"unknown function '{node.func.id}' (expected one of "
                            f"{', '.join(sorted(FUNCTIONS))})", col)
        for a in node.args:
            if isinstance(a, ast.Starred):
                _check(a, names, lead)   # refused below, at its own column
        lo, hi = ARITY[node.func.id]
        if node.keywords or not lo <= len(node.args) <= hi:
            want = f"{lo}" if lo == hi else f"{lo} to {hi}"
            raise ExprError(f"'{node.func.id}' takes {want} plain argument"
                            f"{'s' if hi > 1 else ''}, found {len(node.args)}", col)
        for a in node.args:
            _check(a, names, lead)
        return
    if isinstance(node, ast.Attribute):
        raise ExprError(f"attribute access ('.{node.attr}') is not allowed: only numbers, "
                        "parameter names, + - * / **, comparisons, 'a if c else b' and simple "
                        "functions", col)
    raise ExprError("only numbers, parameter names, + - * / **, comparisons, "
                    "'a if c else b' and simple functions are allowed here", col)


def _compile(node):
    """The function values -> value of a checked tree: each node's rule made once into a
    closure, so an evaluation walks no tree and asks no node its type (an expression is
    evaluated once per compile of every variant of a sweep). Its order of evaluation and
    its errors are the rules' own: operands left to right, a chained comparison and
    ``a if c else b`` evaluating only what they need."""
    if isinstance(node, ast.Constant):
        value = node.value

        def constant(values):
            return float(value)    # (per evaluation: a huge integer overflows then)
        return constant
    if isinstance(node, ast.Name):
        name = node.id
        if name in CONSTANTS:
            const = CONSTANTS[name]
            return lambda values: const
        col = getattr(node, "col_offset", 0)

        def lookup(values):
            try:
                return values[name]
            except KeyError:
                raise ExprError(f"unknown name '{name}' (expected a parameter)", col) from None
        return lookup
    if isinstance(node, ast.BinOp):
        left, right, op = _compile(node.left), _compile(node.right), _BINOPS[type(node.op)]
        if isinstance(node.op, ast.Pow):
            col = node.col_offset

            def power(values):
                a, b = left(values), right(values)
                if abs(b) > 1e3:
                    raise ExprError("exponent too large", col)
                return op(a, b)
            return power
        return lambda values: op(left(values), right(values))
    if isinstance(node, ast.UnaryOp):
        operand = _compile(node.operand)
        if isinstance(node.op, ast.USub):
            return lambda values: -operand(values)
        return operand
    if isinstance(node, ast.Compare):
        first = _compile(node.left)
        links = [(_CMPOPS[type(op)], _compile(comp))
                 for op, comp in zip(node.ops, node.comparators)]

        def compare(values):
            left = first(values)
            for op, comp in links:
                right = comp(values)
                if not op(left, right):
                    return 0.0
                left = right
            return 1.0
        return compare
    if isinstance(node, ast.IfExp):
        test, body, orelse = _compile(node.test), _compile(node.body), _compile(node.orelse)
        return lambda values: body(values) if test(values) else orelse(values)
    if isinstance(node, ast.Call):
        fn, args = FUNCTIONS[node.func.id], [_compile(a) for a in node.args]
        return lambda values: fn(*[a(values) for a in args])

    def unsupported(values):
        raise ExprError("unsupported expression")  # unreachable: _check rejects it
    return unsupported


def evaluate_all(exprs: dict, base: dict | None = None) -> tuple[dict, dict]:
    """Evaluate named expressions that may refer to each other, in dependency order.

    Returns (values, errors) where errors maps a name to an ExprError; a cycle is
    an error on every name in it.
    """
    values = dict(base or {})
    errors: dict = {}
    state: dict = {}

    path: list = []     # the names being evaluated, outermost first

    def visit(name):
        if name in values and name not in exprs:
            return True
        if state.get(name) == "done":
            return name in values
        if state.get(name) == "busy":
            cyc = path[path.index(name):] + [name]
            for n in cyc[:-1]:
                errors.setdefault(n, ExprError("parameters refer to each other in a circle: "
                                               + " -> ".join(cyc)))
            return False
        state[name] = "busy"
        ok = True
        path.append(name)
        for dep in sorted(exprs[name].names):
            if dep in exprs:
                ok = visit(dep) and ok
        path.pop()
        state[name] = "done"
        if not ok or name in errors:
            errors.setdefault(name, ExprError(f"'{name}' depends on a parameter with an error"))
            return False
        try:
            values[name] = exprs[name].evaluate(values)
        except ExprError as exc:
            errors[name] = exc
            return False
        return True

    for n in exprs:
        visit(n)
    return values, errors
