"""The problem-file format: every problem reported as file:line:col, never a traceback.

Also what the scaler refuses (an operation the elements cannot mechanize, a maximum
missing) with its reason, and the B_s it suggests when none is given.
"""
from __future__ import annotations

import math
import textwrap

import pytest

from eai680.errors import PatchErrors
from eai680.scaling.problem import parse_problem
from eai680.scaling.scale import scale_file

GOOD = """
    [parameters]
    a = 2   unit=1/s
    [variables]
    x  unit=m  max=1  init=0.5
    [equations]
    d(x)/dt = -a*x
"""


def errors_of(text):
    try:
        parse_problem(textwrap.dedent(text).lstrip("\n"), "p.problem")
    except PatchErrors as exc:
        return [str(d) for d in exc.errors]
    return []


def test_a_good_problem_parses():
    assert errors_of(GOOD) == []


@pytest.mark.parametrize("text, expected", [
    ("[nonsense]\nx = 1\n", "p.problem:1:1: expected a section header"),
    ("x = 1\n", "p.problem:1:1: expected a section header ([machine]"),
    ("[parameters]\na = 2 +\n", "p.problem:2:"),
    ("[parameters]\na = __import__('os').system('x')\n",
     "p.problem:2:5: only plain function calls"),
    ("[parameters]\na = 1\na = 2\n", "p.problem:3:1: parameter 'a' defined twice"),
    ("[variables]\nx max=1\n[equations]\nd(x)/dt = 1\n",
     "p.problem:2:1: variable 'x' needs unit=UNIT"),
    ("[variables]\nx unit=m\n[equations]\nd(x)/dt = 1\n",
     "p.problem:2:1: variable 'x' has no maximum"),
    ("[variables]\nx unit=m max=1 colour=red\n[equations]\nd(x)/dt = 1\n",
     "p.problem:2:16: a variable has no field 'colour'"),
    ("[variables]\nx unit=m max=1\n[equations]\nd(x)/dt = -k*x\n",
     "p.problem:4:12: unknown name 'k'"),
    ("[variables]\nx unit=m max=1\n[equations]\nd(y)/dt = 1\nd(x)/dt = 1\n",
     "p.problem:4:1: 'y' is not a declared variable"),
    ("[variables]\nx unit=m max=1\ny unit=m max=1\n[equations]\nd(x)/dt = 1\n",
     "p.problem:3:1: variable 'y' has no equation and is not an input"),
    ("[variables]\nx unit=m max=1\n[equations]\nd(x)/dt = 1\nx = 2\n",
     "p.problem:5:1: 'x' is defined twice"),
    ("[variables]\nx unit=m max=0\n[equations]\nd(x)/dt = 1\n",
     "p.problem:2:14: the maximum of 'x' must be > 0"),
    ("[variables]\nx unit=m max=1 sign=up\n[equations]\nd(x)/dt = 1\n",
     "p.problem:2:21: sign= takes + or -"),
    ("[variables]\nx unit=m max=1 scale=X\n[equations]\nd(x)/dt = 1\n",
     "p.problem:2:22: scale= takes a parameter name starting with s_"),
    ("[variables]\nx unit=m max=1\n[inputs]\nx wobble rate=1\n[equations]\n",
     "p.problem:4:3: unknown input kind 'wobble'"),
    ("[variables]\nx unit=m max=1\n[inputs]\nx ramp rate=1\n",
     "p.problem:4:3: a ramp input needs stop="),
    ("[variables]\nx unit=m max=1\n[equations]\nd(x)/dt = 1\n[case c]\nq = 1\n",
     "p.problem:6:1: case 'c' sets 'q', which is not a parameter, a scale or a machine"),
    ("", "p.problem:1:1: empty problem"),
])
def test_errors_name_line_and_column(text, expected):
    errs = errors_of(text)
    assert any(e.startswith(expected) for e in errs), errs


def test_every_error_of_a_file_is_reported_at_once():
    errs = errors_of("[parameters]\na = 2 +\n[variables]\ny max=1\n[equations]\nd(y)/dt = 1\n")
    assert [e.split(":")[1] for e in errs] == ["2", "4"], errs


@pytest.mark.parametrize("equation, col, reason", [
    ("d(x)/dt = -x*y", 11, "must be the whole right-hand side of its own algebraic"),
    ("d(x)/dt = -x + abs(x)*y", 11, "needs a multiplier"),
    ("d(x)/dt = -sqrt(x + y)", 12, "sqrt() of an expression"),
    ("d(x)/dt = -x/y", 11, "must be the whole right-hand side of its own algebraic"),
    ("d(x)/dt = -x/(x + y)", 15, "a divisor must be a parameter expression or one variable"),
    ("d(x)/dt = -exp(x)", 12, "exp() of a variable has no element"),
    ("d(x)/dt = t", 11, "time t can appear only as sin(omega*t)"),
    ("d(x)/dt = -x if x > 0 else 0", 11, "a condition on a variable"),
])
def test_what_the_elements_cannot_mechanize_is_refused_with_a_reason(tmp_path, cli, equation,
                                                                     col, reason):
    p = tmp_path / "p.problem"
    p.write_text("[variables]\nx unit=m max=1\ny unit=m max=1\n[equations]\n"
                 f"{equation}\nd(y)/dt = x\n")
    rc, out, err = cli("scale", p)
    assert rc == 2
    assert f"p.problem:5:{col}: " in err and reason in err, err
    assert "Traceback" not in err


def test_a_product_as_its_own_variable_scales(tmp_path, cli):
    p = tmp_path / "p.problem"
    p.write_text("[variables]\nx unit=m max=1 init=0.5\ny unit=m max=1\nq unit=m2 max=1\n"
                 "[equations]\nq = x*y\nd(x)/dt = -q\nd(y)/dt = x\n")
    rc, out, err = cli("scale", p, "--out", tmp_path / "p.patch")
    assert rc == 0, err
    assert (tmp_path / "p.patch").exists()
    rc, out, err = cli("check", tmp_path / "p.patch")
    assert rc == 0, err


def test_missing_and_binary_files_are_one_line_errors(tmp_path, cli):
    rc, _, err = cli("scale", tmp_path / "none.problem")
    assert rc == 2 and err.strip() == f"error: {tmp_path / 'none.problem'}: no such file"
    b = tmp_path / "b.problem"
    b.write_bytes(b"\x00\x01")
    rc, _, err = cli("scale", b)
    assert rc == 2 and "binary" in err and len(err.strip().splitlines()) == 1


def test_suggested_time_scale_from_the_fastest_rate(tmp_path):
    """x'' = -w^2 x with w = 300 rad/s: rate 300, 300/10 = 30 -> B_s = 100."""
    p = tmp_path / "o.problem"
    p.write_text("[parameters]\nw = 300 unit=rad/s\n[variables]\nx unit=m max=1 init=0.8\n"
                 "v unit=m/s max=300\n[equations]\nd(x)/dt = v\nd(v)/dt = -w*w*x\n")
    sc = scale_file(str(p))
    sg = sc.plan.suggestion
    assert math.isclose(sg.rate, 300, rel_tol=1e-6)
    assert sg.final == 100
    text = sc.derivation()
    assert "fastest rate is 300 rad/s" in text and "Suggested B_s = 100." in text
    assert "B_s = 100    # time scale: T = B_s t (suggested" in sc.patch


def test_scale_with_an_unknown_case_is_a_usage_error(cli, patches_dir):
    rc, _, err = cli("scale", patches_dir / "copying_system.problem", "--case", "nope")
    assert rc == 2 and "no case 'nope'" in err
