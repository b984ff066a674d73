"""Property-based tests (hypothesis): random and corrupted patch files never give a
traceback, and every error names a line.

The examples are derandomized so the suite gives the same result on every run. For an
exploratory run with fresh random examples, set EAI680_FUZZ to a number of examples:

    EAI680_FUZZ=2000 python -m pytest tests/test_fuzz.py
"""
from __future__ import annotations

import contextlib
import io
import os
import re
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis.errors import NoSuchExample
from hypothesis import strategies as st

from eai680.blocks import KINDS
from eai680.emulator.compile import build_model
from eai680.expr import ExprError, FUNCTIONS, parse_expr
from eai680.emulator.patchfile import parse_text
from eai680.emulator.settings import BY_NAME as MACHINE_SETTINGS
from eai680.emulator.solver import simulate
from eai680.errors import EmulatorError, PatchErrors
from eai680.tools.cli import main

_EXPLORE = int(os.environ.get("EAI680_FUZZ", "0") or 0)


def fuzz(examples, shrink=True):
    """Settings: deterministic by default, random with EAI680_FUZZ=N examples. No example
    database and no 'explain' phase, so nothing is written into the tree."""
    phases = [Phase.explicit, Phase.generate] + ([Phase.shrink] if shrink else [])
    return settings(max_examples=_EXPLORE or examples, derandomize=not _EXPLORE, database=None,
                    deadline=None, phases=phases,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


PATCHES = Path(__file__).resolve().parent.parent / "patches"
SHIPPED = sorted(p.name for p in PATCHES.glob("*.patch"))
SMALL = [n for n in SHIPPED if n != "copying_system.patch"]
TEXTS = {n: (PATCHES / n).read_text() for n in SHIPPED}


# ----------------------------------------------------------------- strategies
IDS = ["A001", "A002", "A003", "P001", "P002", "P003", "M01", "M02", "C01", "C02", "S01",
       "F01"]
SOURCES = IDS + ["+1", "-1", "+REF", "-REF", "A099", "a01", "", "C01:10"]
NUMBERS = ["0", "0.5", "1", "-1", "10", "2", "1e-3", "0.0099", "1e400", "-0", "1/0", "pi",
           "a", "b", "sqrt(a)", "a if a > 0 else b", "(", "x.y", "__import__('os')"]
NAMES = ["a", "b", "zz"] + list(MACHINE_SETTINGS)


def _value(ftype):
    if ftype == "src":
        return st.sampled_from(SOURCES)
    if ftype in ("srclist", "ref"):
        item = st.builds(lambda s, g: s + g, st.sampled_from(SOURCES),
                         st.sampled_from(["", "", ":10", ":1", ":5", ":x"]))
        return st.lists(item, min_size=0, max_size=3).map(", ".join)
    if ftype == "icin":
        return st.one_of(st.sampled_from(SOURCES), st.sampled_from(NUMBERS))
    if ftype == "logic":
        return st.sampled_from(["C01", "!C01", "C02", "!C9", "P001", "c1", "!"])
    if ftype == "label":
        return st.sampled_from(["[x/1]", "[-y/a]", "[|z|/2]", "[q/zz]", "x/1", "[", "[v/0]"])
    if ftype == "points":
        return st.sampled_from(["0:0, 1:1", "-1:0.5, 0:0, 1:1", "0:0", "1:0, 0:1", "0:0, 1",
                                ", ".join(f"{i}:0" for i in range(12))])
    if ftype == "choice":
        return st.sampled_from(["OP", "IC", "HOLD", "RUN"])
    return st.sampled_from(NUMBERS)


@st.composite
def element_line(draw):
    kw = draw(st.sampled_from(list(KINDS) + ["potx"]))
    kind = KINDS.get(kw, KINDS["pot"])
    eid = draw(st.sampled_from([i for i in IDS if i.startswith(kind.prefix)] + ["X1", "p1"]))
    fields = draw(st.lists(st.sampled_from([f for f in kind.fields] + [None]), max_size=5))
    parts = [eid, kw]
    for f in fields:
        if f is None:
            parts.append(draw(st.sampled_from(["gain=2", "k", "=1", "in="])))
        else:
            parts.append(f"{f.name}={draw(_value(f.type))}")
    return " ".join(parts)


LINE = st.one_of(
    st.sampled_from(["[machine]", "[parameters]", "[elements]", "[equations]", "[case c]",
                     "[case d]", "[case]", "[case a/b]", "[foo]", "[", "", "# comment"]),
    st.builds("{} = {}".format, st.sampled_from(NAMES), st.sampled_from(NUMBERS + ["c", "d"])),
    st.builds("d({})/dt = {}".format, st.sampled_from(["x", "y", "1"]), st.sampled_from(NUMBERS)),
    element_line(), element_line(), element_line(),
    st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=30),
)


def assert_has_lines(exc_or_diags, n_lines):
    diags = exc_or_diags.diagnostics if isinstance(exc_or_diags, PatchErrors) else exc_or_diags
    for d in diags:
        assert 1 <= d.line <= max(n_lines, 1), str(d)
        assert d.col >= 1, str(d)
        assert d.message and "\n" not in d.message, str(d)
    if isinstance(exc_or_diags, PatchErrors):
        assert exc_or_diags.errors


def check_text(text):
    """Parse and compile every configuration (no case, each case), as 'eai680 check' would;
    only PatchErrors come out, and each diagnostic names a line of the file."""
    n = len(text.splitlines())
    try:
        patch = parse_text(text, "f.patch")
    except PatchErrors as exc:
        assert_has_lines(exc, n)
        return
    for case in [None] + list(patch.cases):
        try:
            model = build_model(patch, case)
        except PatchErrors as exc:
            assert_has_lines(exc, n)
        else:
            assert_has_lines(model.diagnostics, n)


@fuzz(400)
@given(st.lists(LINE, max_size=25))
def test_random_patch_lines_give_only_located_errors(lines):
    check_text("\n".join(lines) + "\n")


# -------------------------------------------------------------- random circuits
# Well-formed patches of random elements: every source is declared, and a non-integrator
# takes only earlier elements or integrators, so most compile and run. They reach the
# compile-time checks (feedback forms, IC, logic, numbers) and the solver.
CIRCUIT_IDS = ["A001", "P001", "A002", "P002", "M01", "C01", "A003", "S01", "P003", "F01",
               "A004", "M02", "C02", "P004"]
NUM = st.sampled_from(["0", "0.1", "0.5", "1", "-0.3", "a", "b", "0.25*a", "0.005", "2"])
SETTING = st.sampled_from(["0.1", "0.5", "0.9", "1", "a", "0.25*a", "0.005", "0", "1.5"])


# Runs are bounded by a stated budget, so that a circuit the solver cannot finish (stiff,
# chattering with a tiny hysteresis) ends in a RunFault within a fraction of a second.
FUZZ_MAX_STEPS = 500
STIFF_RATE = st.sampled_from(["1e4", "1e6", "1e9", "1e15"])
EXTREME_SETTINGS = [
    ("rtol", ["1e-3", "1e-12", "0.5"]), ("atol", ["1e-300", "1", "1e-15"]),
    ("max_step", ["1e-3", "1e300", "1e-300"]), ("clip", ["1.1", "1e308", "1e-300"]),
    ("overload", ["1e-300", "1e308", "1"]), ("hysteresis", ["1e-300", "0.01", "1e308"]),
    ("time_scale", ["1e-6", "1e6", "1e-300", "1e300"]), ("sample", ["1e-3", "1e300", "2"]),
    ("pot_resolution", ["0.0001", "1e-300", "0.5"]), ("overload_tol", ["0", "0.1"]),
    ("switch_time", ["1e-300", "1"]), ("halt", ["1"]), ("sqrt_negative", ["1"]),
]


@st.composite
def circuit(draw, unknown_sources=False):
    ids = [i for i in CIRCUIT_IDS if draw(st.booleans())] or ["A001"]
    weight = {"sum": 3, "int": 3}       # fewer hg, abs, dz than summers and integrators
    kinds = {i: draw(st.sampled_from([k for k in KINDS.values() if i.startswith(k.prefix)
                                      for _ in range(weight.get(k.keyword, 1))]))
             for i in ids}
    if any(k.keyword == "cmp" for k in kinds.values()) or not draw(st.integers(0, 3)):
        pass
    else:
        ids.append("C09")               # so that ctl=, hold= and reset= usually resolve
        kinds["C09"] = KINDS["cmp"]
    ints = [i for i in ids if kinds[i].keyword == "int"]
    lines = ["[machine]", "until = 2", "sample = 0.1", f"max_steps = {FUZZ_MAX_STEPS}"]
    for name, values in EXTREME_SETTINGS:   # now and then a setting at an extreme
        if not draw(st.integers(0, 7)):
            lines.append(f"{name} = {draw(st.sampled_from(values))}")
    lines += ["[parameters]", "a = 0.5", "b = -0.2", "[elements]"]
    for n, i in enumerate(ids):
        earlier = [j for j in ids[:n] if kinds[j].analog_output]
        pool = ["+1", "-1"] + ints + earlier + (["A099"] if unknown_sources else [])
        src = st.sampled_from(pool)

        def value(f):
            if f.name == "a" and ints:      # comparators mostly watch integrators
                return st.sampled_from(ints)
            if f.type == "src":
                return src
            if f.type == "srclist":
                return st.lists(st.builds(str.__add__, src, st.sampled_from(["", ":10"])),
                                min_size=1, max_size=3).map(", ".join)
            if f.type == "ref":
                return st.sampled_from([j for j in ids if j[0] in "PM"] or ["P001"])
            if f.type == "icin":
                return st.one_of(src, NUM)
            if f.type == "logic":
                cmps = [j for j in ids if kinds[j].keyword == "cmp"] or ["C01"]
                return st.builds(str.__add__, st.sampled_from(["", "!"]), st.sampled_from(cmps))
            if f.type == "label":
                return st.sampled_from(["[x/1]", "[y/a]", "[-z/2]"])
            if f.type == "points":
                return st.sampled_from(["-1:0, 1:1", "-1:1, 0:0, 0.5:0.2, 1:1"])
            if f.type == "choice":
                return st.sampled_from(f.choices)
            return SETTING if f.name in ("k", "width", "hyst", "rate") else NUM
        parts = [i, kinds[i].keyword]
        for f in kinds[i].fields:    # an optional field one time in three, fb= one in six
            if f.required or draw(st.integers(0, 5)) < (1 if f.name == "fb" else 2):
                parts.append(f"{f.name}={draw(value(f))}")
        lines.append(" ".join(parts))
    if ints and not draw(st.integers(0, 3)):        # a bang-bang loop (it may chatter)
        other = draw(st.sampled_from(ints))
        watch = draw(st.sampled_from(["A011", "A011", other]))
        extra = draw(st.sampled_from(["", "", f", {other}", ", A011:10"]))
        lines += [f"C11 cmp a={watch} hyst={draw(st.sampled_from(['0', '0', '1e-9', '0.01']))}",
                  f"P011 pot in=+1 k={draw(SETTING)}", f"P012 pot in=-1 k={draw(SETTING)}",
                  "S11 switch in=P011 alt=P012 ctl=C11",
                  f"A011 int in=S11{extra} ic=-0.5 label=[w/1]"]
    if ints and not draw(st.integers(0, 3)):        # a stiff integrator beside the others
        slow = draw(st.sampled_from(ints))
        lines.append(f"A013 int in=A013, {slow} rate={draw(STIFF_RATE)} label=[f/1]")
    return "\n".join(lines) + "\n"


def compile_and_run(text):
    """None when fine; else a description of what escaped."""
    n = len(text.splitlines())
    patch = parse_text(text, "f.patch")
    try:
        model = build_model(patch)
    except PatchErrors as exc:
        assert_has_lines(exc, n)
        return
    try:
        simulate(model)
    except EmulatorError:          # a RunFault names the element and the time
        pass


@fuzz(300)
@given(circuit())
def test_random_circuits_compile_and_run_or_give_located_errors(text):
    compile_and_run(text)


def test_a_comparator_chattering_with_no_integrator_runs_or_faults():
    """Found by EAI680_FUZZ=5000: a switch and the comparator that controls it, in a
    circuit with no integrator, reached the sliding check with an empty state
    (ValueError from numpy's max of an empty array)."""
    compile_and_run("[machine]\nuntil = 2\nsample = 0.1\nmax_steps = 500\nhalt = 1\n"
                    "sqrt_negative = 1\n[parameters]\na = 0.5\nb = -0.2\n[elements]\n"
                    "P001 pot in=+1 k=0.1 label=[x/1]\nA003 abs in=+1 label=[x/1]\n"
                    "S01 switch in=+1 ctl=!C02 label=[x/1]\nP003 pot in=+1 k=0.1\n"
                    "F01 fn in=S01 points=-1:1, 0:0, 0.5:0.2, 1:1\n"
                    "A004 sum in=+1 max=0 min=0\nC02 cmp a=S01\n")


def _crashes(text):
    try:
        compile_and_run(text)
    except AssertionError:
        raise
    except Exception:      # noqa: BLE001 - anything else is the finding
        return True
    return False


def test_random_circuits_with_unknown_sources_give_located_errors():
    """As above, with an undeclared source in the pool (find(), not @given, so an expected
    failure writes nothing into .hypothesis/)."""
    try:
        found = find(circuit(unknown_sources=True), _crashes, settings=fuzz(300, shrink=False))
    except NoSuchExample:
        return
    pytest.fail(f"compile or run raised something other than PatchErrors/RunFault:\n{found}")


# ------------------------------------------------------------------ corruption
@st.composite
def corrupted(draw, names):
    name = draw(st.sampled_from(names))
    text = TEXTS[name]
    for _ in range(draw(st.integers(1, 3))):
        lines = text.splitlines(keepends=True) or [""]
        op = draw(st.sampled_from(["delete", "insert", "replace", "drop-line", "dup-line",
                                   "swap-lines", "truncate"]))
        i = draw(st.integers(0, max(len(text) - 1, 0)))
        if op == "delete":
            text = text[:i] + text[i + draw(st.integers(1, 12)):]
        elif op == "insert":
            junk = draw(st.text(st.sampled_from("[]=:,!#+-*/().0123456789 \nAPMCSFkxe_"),
                                min_size=1, max_size=6))
            text = text[:i] + junk + text[i:]
        elif op == "replace":
            text = text[:i] + draw(st.sampled_from("=:,[]!#(0A9 ")) + text[i + 1:]
        elif op == "truncate":
            text = text[:i]
        else:
            j, k = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            if op == "drop-line":
                del lines[j]
            elif op == "dup-line":
                lines.insert(k, lines[j])
            else:
                lines[j], lines[k] = lines[k], lines[j]
            text = "".join(lines)
    return text


LOCATED = re.compile(r"^(?P<path>.+?):(?P<line>\d+):(?P<col>\d+): ")


def cli_in_process(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def assert_cli_output_located(rc, out, err, path, n_lines):
    assert "Traceback" not in err
    for ln in (out + err).splitlines():
        m = LOCATED.match(ln)
        if m and m.group("path") == path:
            assert 1 <= int(m.group("line")) <= max(n_lines, 1), ln
    if rc == 2:
        reasons = [ln for ln in err.splitlines() if ln.strip()]
        assert reasons, "exit 2 without a reason"
        for ln in reasons:
            assert (LOCATED.match(ln) or re.match(r"^\d+ errors?$", ln)
                    or ln.startswith(f"error: {path}") or ln.startswith("run fault: ")
                    or ln.startswith("error: --")), ln


@fuzz(150)
@given(corrupted(SHIPPED))
def test_corrupted_patches_check_without_traceback(text):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "c.patch")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        rc, out, err = cli_in_process(["check", path])
        assert rc in (0, 2), (rc, err)
        assert_cli_output_located(rc, out, err, path, len(text.splitlines()))
        if rc == 0:
            assert out.splitlines()[-1].startswith(f"{path}: ok (")


@fuzz(80)
@given(corrupted(SMALL))
def test_corrupted_patches_run_without_traceback(text):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "c.patch")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        # a short run with coarse samples bounds the cost of whatever the corruption made
        rc, out, err = cli_in_process(["run", path, "--until", "0.05", "--set", "sample=0.01",
                                       "--out", os.path.join(d, "out")])
        assert rc in (0, 2), (rc, err)
        assert_cli_output_located(rc, out, err, path, len(text.splitlines()))
        if rc == 0:
            assert os.path.exists(os.path.join(d, "out", "trace.csv"))


@fuzz(50)
@given(st.binary(max_size=300))
def test_random_bytes_are_refused_in_one_line(data):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "b.patch")
        with open(path, "wb") as fh:
            fh.write(data)
        rc, out, err = cli_in_process(["check", path])
        assert rc in (0, 2)
        assert "Traceback" not in err
        n = len(data.decode("utf-8", "replace").splitlines())
        assert_cli_output_located(rc, out, err, path, n)


# ----------------------------------------------------------------- expressions
TOKENS = ["1", "0", "2.5", "1e3", "a", "b", "pi", "+", "-", "*", "/", "**", "(", ")", " ",
          "<", "==", "if", "else", "abs(", "exp(", "log(", "max(", "[", "]", ".", "'", "_",
          "__class__", "lambda", ":", "not", "%"]


@pytest.mark.filterwarnings("ignore::SyntaxWarning")   # '1if': see test_expr.py
@fuzz(500)
@given(st.lists(st.sampled_from(TOKENS), max_size=12).map("".join),
       st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_expression_token_soup_gives_only_expression_errors(text, a, b):
    try:
        e = parse_expr(text)
    except ExprError as exc:
        assert 0 <= exc.col <= len(text)
        return
    try:
        v = e.evaluate({"a": a, "b": b})
    except ExprError:
        return
    assert isinstance(v, float)


def _expr_tree(max_leaves=12):
    leaf = st.sampled_from(["0", "1", "2.5", "-3", "a", "b", "pi", "1e300"])

    def extend(inner):
        call = st.builds(lambda f, args: f"{f}({', '.join(args)})",
                         st.sampled_from(sorted(FUNCTIONS)), st.lists(inner, min_size=1,
                                                                     max_size=3))
        binop = st.builds(lambda x, o, y: f"({x} {o} {y})", inner,
                          st.sampled_from(["+", "-", "*", "/", "**", "<", "=="]), inner)
        cond = st.builds("({} if {} else {})".format, inner, inner, inner)
        return st.one_of(call, binop, cond, inner.map(lambda x: f"-{x}"))
    return st.recursive(leaf, extend, max_leaves=max_leaves)


def _escapes(args):
    """True when parsing or evaluating raises anything but ExprError."""
    text, a, b = args
    try:
        parse_expr(text).evaluate({"a": a, "b": b})
    except ExprError:
        return False
    except Exception:      # noqa: BLE001 - anything else is the finding
        return True
    return False


def test_well_formed_expressions_evaluate_or_give_expression_errors():
    """Arithmetic built from the allowed grammar (functions with 1 to 3 arguments): the
    search for an expression that escapes ExprError must come back empty. (find(), not
    @given, so an expected failure writes no example patch into .hypothesis/.)"""
    args = st.tuples(_expr_tree(), st.floats(-10, 10), st.floats(-10, 10))
    try:
        found = find(args, _escapes, settings=fuzz(300, shrink=False))
    except NoSuchExample:
        return
    pytest.fail(f"{found[0]!r} with a={found[1]!r}, b={found[2]!r} raised something other "
                "than ExprError")


# ------------------------------------------------------ machine settings and --set values
SETTING_VALUES = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.sampled_from(["0", "-0", "1", "-1", "1e-320", "1e308", "-1e308", "5e-324", "1e400",
                     "0.5", "2", "1e-9", "1e9", "a", "1/a", "10**308", "sqrt(-1)", "(",
                     "1, 10", "0, 10", "1e-320, 1", "x", ""]))
#: settings whose allowed extremes make a run long (the solver's budget, not a range): they
#: are fuzzed by compiling only
_SLOW_TO_RUN = {"max_step", "rtol", "atol", "sample", "until", "time_scale"}
FUZZ_PATCH = ("[machine]\nuntil = 0.02\nsample = 0.005\n{line}\n[parameters]\na = 0.5\n"
              "[case c]\na = 0.25\n[elements]\nP001 pot in=+1 k=a\n"
              "A001 int in=P001 label=[x/1]\nC01 cmp a=A001 b=-1\n")


@fuzz(80)
@given(st.sampled_from(list(MACHINE_SETTINGS)), SETTING_VALUES)
def test_random_machine_settings_give_located_errors(name, value):
    """Every setting at random values, written in [machine] and in a case: check gives
    exit 0 or located errors, never a traceback."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "s.patch")
        for line in (f"{name} = {value}", f"default_case = c\n[case c]\n{name} = {value}"):
            text = FUZZ_PATCH.format(line=line)
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(text)
            rc, out, err = cli_in_process(["check", path])
            assert rc in (0, 2), (rc, err)
            assert_cli_output_located(rc, out, err, path, len(text.splitlines()))


@fuzz(80)
@given(st.sampled_from(list(MACHINE_SETTINGS) + ["a", "P001", "zz"]), SETTING_VALUES)
def test_random_set_values_give_one_line_reasons(name, value):
    """--set NAME=VALUE at random: compiled by `pots` (no run), and run by `run` where a
    run stays short whatever the value; exit 0 or 2 with a one-line reason."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "s.patch")
        text = FUZZ_PATCH.format(line="")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        argvs = [["pots", path, "--set", f"{name}={value}"]]
        if name not in _SLOW_TO_RUN:
            argvs.append(["run", path, "--set", f"{name}={value}", "--out",
                          os.path.join(d, "out")])
        for argv in argvs:
            rc, out, err = cli_in_process(argv)
            assert rc in (0, 1, 2), (argv, rc, err)
            assert "Traceback" not in err
            if rc == 2:
                assert all(LOCATED.match(ln) or re.match(r"^\d+ errors?$", ln)
                           or ln.startswith("error: ") or ln.startswith("run fault: ")
                           for ln in err.splitlines() if ln), err   # (max_steps=1: a fault)
