"""Safe expressions (expr.py): what evaluates, what is refused and where."""
from __future__ import annotations

import math
import warnings

import pytest

from eai680.expr import (FUNCTIONS, MAX_EXPR_CHARS, ExprError, evaluate_all,
                                  parse_expr)

NOT_ALLOWED = ("only numbers, parameter names, + - * / **, comparisons, 'a if c else b' "
               "and simple functions are allowed here")


def ev(text, **values):
    return parse_expr(text).evaluate(values)


@pytest.mark.parametrize("text, value", [
    ("1 + 2*3", 7.0), ("(1 + 2)*3", 9.0), ("7 - 2 - 1", 4.0), ("1/4", 0.25),
    ("2**3**2", 512.0), ("-2**2", -4.0), ("+3", 3.0), ("1.5e-3*2", 0.003),
    ("2 < 3", 1.0), ("2 > 3", 0.0), ("3 <= 3", 1.0), ("3 >= 4", 0.0), ("2 == 2.0", 1.0),
    ("2 != 2", 0.0), ("1 < 2 < 3", 1.0), ("1 < 3 < 2", 0.0),
    ("5 if 1 < 2 else 6", 5.0), ("5 if 0 else 6", 6.0),
    ("pi", math.pi), ("abs(-2)", 2.0), ("sqrt(9)", 3.0), ("sin(pi/2)", 1.0),
    ("cos(0)", 1.0), ("tan(0)", 0.0), ("exp(0)", 1.0), ("log(exp(2))", 2.0),
    ("log10(1000)", 3.0), ("radians(180)", math.pi), ("degrees(pi)", 180.0),
    ("min(3, 1, 2)", 1.0), ("max(3, 1, 2)", 3.0), ("sgn(-0.5)", -1.0), ("sgn(0)", 0.0),
    ("sgn(2)", 1.0),
])
def test_evaluates(text, value):
    assert ev(text) == pytest.approx(value, rel=1e-15, abs=1e-15)


def test_every_function_is_tested():
    tested = {"abs", "sqrt", "sin", "cos", "tan", "exp", "log", "log10", "radians", "degrees",
              "min", "max", "sgn"}
    assert set(FUNCTIONS) == tested


def test_names_are_collected_and_evaluated():
    e = parse_expr(" 2*beta_e*L_t/(B_s*10*V_o) + sqrt(pi) ")
    assert e.names == frozenset({"beta_e", "L_t", "B_s", "V_o"})   # not pi, not sqrt
    assert e.text == "2*beta_e*L_t/(B_s*10*V_o) + sqrt(pi)"
    assert not e.is_constant and parse_expr("2*pi").is_constant
    v = e.evaluate({"beta_e": 1e5, "L_t": 5e-3, "B_s": 100, "V_o": 7})
    assert v == pytest.approx(2 * 1e5 * 5e-3 / (100 * 10 * 7) + math.sqrt(math.pi), rel=1e-15)


# (text, 0-based column of the refused part, message)
REFUSED = [
    ("().__class__", 0, "attribute access ('.__class__') is not allowed: only numbers, "
                        "parameter names, + - * / **, comparisons, 'a if c else b' and simple "
                        "functions"),
    ("2 * a.b", 4, "attribute access ('.b') is not allowed: only numbers, parameter names, "
                    "+ - * / **, comparisons, 'a if c else b' and simple functions"),
    ("x[0]", 0, NOT_ALLOWED),
    ("[1, 2]", 0, NOT_ALLOWED),
    ("{1: 2}", 0, NOT_ALLOWED),
    ("[x for x in y]", 0, NOT_ALLOWED),
    ("(a := 1)", 1, NOT_ALLOWED),
    ("1 and 2", 0, NOT_ALLOWED),
    ("not 1", 0, NOT_ALLOWED),
    ("7 // 2", 0, NOT_ALLOWED),
    ("7 % 2", 0, NOT_ALLOWED),
    ("1 << 2", 0, NOT_ALLOWED),
    ("1 in b", 0, NOT_ALLOWED),
    ("max(*b)", 4, NOT_ALLOWED),
    ("f'{1}'", 0, NOT_ALLOWED),
    ("'x'", 0, "expected a number, found 'x'"),
    ("True", 0, "expected a number, found True"),
    ("None", 0, "expected a number, found None"),
    ("1j", 0, "expected a number, found 1j"),
    ("open('f')", 0, "unknown function 'open' (expected one of abs, cos, degrees, exp, log, "
                     "log10, max, min, radians, sgn, sin, sqrt, tan)"),
    ("1 + __import__('os')", 4, "unknown function '__import__' (expected one of abs, cos, "
                                "degrees, exp, log, log10, max, min, radians, sgn, sin, sqrt, "
                                "tan)"),
    ("max(1, key=2)", 0, "'max' takes 2 to 8 plain arguments, found 1"),
    ("sqrt()", 0, "'sqrt' takes 1 plain argument, found 0"),
    ("1 +* 2", 3, "expected an arithmetic expression, could not read '1 +* 2'"),
    ("", 0, "expected an expression, found nothing"),
    ("1+" * 250 + "1", 0, f"expression longer than {MAX_EXPR_CHARS} characters"),
]


@pytest.mark.parametrize("text, col, message", REFUSED, ids=[r[0][:20] for r in REFUSED])
def test_refused_with_column(text, col, message):
    with pytest.raises(ExprError) as exc:
        parse_expr(text)
    assert (exc.value.col, str(exc.value)) == (col, message)


def test_column_counts_leading_blanks():
    with pytest.raises(ExprError) as exc:
        parse_expr("   2 * a.b")
    assert exc.value.col == 7


def test_calls_of_anything_but_a_function_name_are_refused():
    for text in ("__import__('os').system('x')", "(lambda: 1)()", "().__class__.__base__()"):
        with pytest.raises(ExprError) as exc:
            parse_expr(text)
        assert str(exc.value).startswith(("only plain function calls such as sqrt(x)",
                                          "attribute access"))


def test_names_cannot_reach_python():
    """Any identifier is a parameter name looked up in the given dict, nothing more."""
    for name in ("__builtins__", "__class__", "os", "eval"):
        with pytest.raises(ExprError) as exc:
            ev(f"1 + {name}")
        assert str(exc.value) == f"unknown name '{name}' (expected a parameter)"
    assert ev("__class__ * 2", __class__=3.0) == 6.0


@pytest.mark.parametrize("text, message", [
    ("1/(2 - 2)", "division by zero in '1/(2 - 2)'"),
    ("0**-1", "division by zero in '0**-1'"),
    ("log(0)", "'log(0)' cannot be evaluated: math domain error"),
    ("sqrt(-1)", "'sqrt(-1)' cannot be evaluated: math domain error"),
    ("exp(1000)", "'exp(1000)' is too large to evaluate"),
    ("1e308*10", "'1e308*10' is not a finite number"),
    ("2**2000", "exponent too large"),
    ("zz + 1", "unknown name 'zz' (expected a parameter)"),
])
def test_evaluation_errors(text, message):
    with pytest.raises(ExprError) as exc:
        ev(text)
    assert str(exc.value) == message


def test_overflow_message_is_readable():
    with pytest.raises(ExprError) as exc:
        ev("10**400")
    assert "(34," not in str(exc.value)


@pytest.mark.parametrize("text", ["sqrt(1, 2)", "min(1)", "sgn(1, 2)", "(-8)**(1/3)"])
def test_wrong_arguments_are_an_expression_error(text):
    with pytest.raises(ExprError):
        ev(text)


def test_evaluate_all_in_dependency_order():
    exprs = {n: parse_expr(t) for n, t in [("c", "a + b"), ("a", "2"), ("b", "a*3")]}
    values, errors = evaluate_all(exprs, {"x": 1.0})
    assert errors == {}
    assert values == {"x": 1.0, "a": 2.0, "b": 6.0, "c": 8.0}


def test_evaluate_all_reports_cycles_and_their_dependents():
    exprs = {n: parse_expr(t) for n, t in [("a", "b"), ("b", "a + 1"), ("c", "a*2"), ("d", "1")]}
    values, errors = evaluate_all(exprs)
    assert values == {"d": 1.0}
    assert str(errors["a"]) == "parameters refer to each other in a circle: a -> b -> a"
    assert str(errors["b"]) == "parameters refer to each other in a circle: a -> b -> a"
    assert str(errors["c"]) == "'c' depends on a parameter with an error"


def test_parsing_prints_no_python_warnings():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert parse_expr("1if 1 else 0").evaluate({}) == 1.0
    assert [str(w.message) for w in caught] == []
