"""The static check: integrators held, outputs and integrator inputs against the equations.

The copying system's [equations] state the unscaled equation behind each integrator and
the algebraic variables. At the IC nearly everything is zero, so a check there is weak;
the default holds every integrator at a distinct non-zero test value, and each planted
patching error (a wrong pot setting, a wrong input gain, a missing inversion, a wrong
source) shows in the equation it breaks, with or without hand-chosen --ic values.
"""
from __future__ import annotations

from pathlib import Path

import pytest

import eai680
from eai680.emulator import static
from eai680.emulator.compile import build_model
from eai680.emulator.patchfile import parse_text
from eai680.emulator.resolve import parse_overrides
from eai680.errors import PatchErrors, UsageError

CASE = "appendix-c"
# nonzero test values: Ydot_c = 1.2 in/s, P_L = 300 psi, Y_c = 0.1 in, and the template
# ramp A035 at 0.25 MU (X_c = 0.15 in), so e = (0.15 - 0.1)/4 > 0 and every path carries
# a signal; all outputs stay within 1 MU.
TEST_IC = ["Ydot_c=1.2", "P_L=300", "Y_c=0.1", "A035=0.25"]


@pytest.fixture(scope="module")
def source():
    return (Path(__file__).resolve().parent.parent / "patches" / "copying_system.patch").read_text()


def _check(text, ic=TEST_IC, sets=(), tol=static.DEFAULT_TOL, at_ic=False):
    model = build_model(parse_text(text, "cs.patch"), CASE, parse_overrides(list(sets)))
    return static.static_check(model, static.parse_ic(ic), tol, at_ic=at_ic)


def _failing(res):
    return {(r.element, r.label) for r in res.failures}


def _replace_once(text, old, new):
    assert text.count(old) == 1, old
    return text.replace(old, new)


def test_at_ic_is_nearly_all_zero(source):
    res = _check(source, ic=[], at_ic=True)
    assert res.held == "at IC"
    assert not res.failures
    eqs = res.equations
    assert len(eqs) == len(parse_text(source).equations)
    # at the default IC only the cutting force (Theta1 = F_dyn = F1), Theta2 = 1, the
    # valve's supply-pressure terms (gamma2 = P_s, gamma1) and the oscillator's cos = 1
    # are nonzero: every other checked quantity is 0 on both sides
    nonzero = {r.label for r in eqs if abs(r.expected) > 1e-12}
    assert nonzero == {"[-F_dyn/s_F]", "d(Ydot_c)/dt", "d(sin_wt)/dt", "[Theta1/s_T1]",
                       "[Theta2/s_T2]", "[gamma2/s_g2]", "[gamma1/s_g1]"}
    # ... so a wrong P021 (it multiplies P_L, which is 0 at IC) goes unseen there
    assert not _check(source, ic=[], sets=["P021=0.5"], at_ic=True).failures
    # and the untested paths are named
    assert "A030 held at 0: terms through it are not tested" in res.untested


def test_clean_patch_agrees_at_test_values(source):
    res = _check(source)
    assert not res.failures
    assert res.worst.diff_mu < 1e-12                    # exact arithmetic both ways
    by = {(r.element, r.quantity): r for r in res.rows}
    # the test values landed where they were asked, converted by each label's scale
    assert by["A020", "out"].mu == pytest.approx(-0.12)           # [-Ydot_c/10]
    assert by["A030", "out"].mu == pytest.approx(-0.5)            # [-P_L/600]
    assert by["A024", "out"].problem == pytest.approx(0.1)
    assert by["A012", "out"].problem == pytest.approx((0.15 - 0.1) / 4)   # e
    # d(Y_c)/dt = Ydot_c: the inferred integrator 024, through B_s and the scales
    assert by["A024", "in"].problem == pytest.approx(1.2)
    assert not res.overloaded


def test_derivative_conversion_by_hand(source):
    """d(Ydot_c)/dt = (P_L A - B Ydot_c - F_dyn)/m from the thesis numbers, not the patch."""
    res = _check(source)
    r = next(r for r in res.rows if r.element == "A020" and r.quantity == "in")
    # the oscillator is held at its test value: A046 [-sin_wt/1]
    sin_wt = -next(r.mu for r in res.rows if r.element == "A046" and r.quantity == "out")
    assert sin_wt != 0
    F_dyn = (17 + 155.5 * 1.2) * (1 + 0.05 * sin_wt)     # (F1 + F2 Ydot_c)(1 + eps sin)
    want = (300 * 1 - 0.20 * 1.2 - F_dyn) / 0.065
    assert r.problem == pytest.approx(want, rel=1e-12)
    # rawdot is MU per computer second: d[-Ydot_c/10]/dT = -want/(10 B_s)
    assert r.mu == pytest.approx(-want / (10 * 100), rel=1e-12)


def test_wrong_pot_setting_is_caught(source):
    res = _check(source, sets=["P021=0.5"])
    assert _failing(res) == {("A020", "d(Ydot_c)/dt")}
    # and by editing the text instead of --set
    bad = _replace_once(source, "k=s_PL*A/(10*m*B_s*s_Yd)", "k=0.5")
    assert _failing(_check(bad)) == {("A020", "d(Ydot_c)/dt")}


def test_wrong_input_gain_is_caught(source):
    bad = _replace_once(source, "P023:10", "P023")
    res = _check(bad)
    assert _failing(res) == {("A020", "d(Ydot_c)/dt")}
    assert res.worst.diff_mu > 1.0                      # a factor of ten on F_dyn's term


def test_missing_inversion_into_the_valve_is_caught(source):
    """P032 wired from A030 [-P_L/600] instead of S032 ([P_L/600] sgn e): gamma2 is wrong."""
    bad = _replace_once(source, "P032  pot    in=S032", "P032  pot    in=A030")
    # caught where it is made, at gamma2 (A033), and downstream at Q_L (M03)
    assert _failing(_check(bad)) == {("A033", "[gamma2/s_g2]"), ("M03", "[-Q_L/s_Q]")}
    # with e > 0 needed: at the IC e = 0 and the error is invisible
    assert not _check(bad, ic=[], at_ic=True).failures


def test_missing_inversion_into_the_velocity_is_caught(source):
    bad = _replace_once(source, "P021  pot    in=A031", "P021  pot    in=A030")
    assert _failing(_check(bad)) == {("A020", "d(Ydot_c)/dt")}


def test_dropped_inverter_031_is_caught(source):
    """Amplifier 031 removed and its loads patched to 030 directly: P_L's sign is lost."""
    lines = [ln for ln in source.splitlines() if not ln.startswith("A031 ")]
    bad = "\n".join(lines) + "\n"
    bad = _replace_once(bad, "P021  pot    in=A031", "P021  pot    in=A030")
    bad = _replace_once(bad, "S032  switch in=A031", "S032  switch in=A030")
    bad = _replace_once(bad, "C31   cmp    a=A031", "C31   cmp    a=A030")
    failing = _failing(_check(bad))
    assert ("A020", "d(Ydot_c)/dt") in failing
    assert ("A050", "[-Q_h/s_Qh]") in failing          # sgn P_L through comparator 31


def test_tolerance_separates_rounding_from_errors(source):
    """P022 set to its 4-decimal dial value: 3e-5 off, about 4e-6 MU/s at Ydot_c = 1.2."""
    res = _check(source, sets=["P022=0.0308"])
    assert _failing(res) == {("A020", "d(Ydot_c)/dt")}
    assert 1e-6 < res.worst.diff_mu < 1e-5
    assert not _check(source, sets=["P022=0.0308"], tol=1e-3).failures   # console tolerance


def test_cli_exit_codes(cli, patches_dir, tmp_path, source):
    patch = patches_dir / "copying_system.patch"
    args = ["static", patch, "--case", CASE] + [a for v in TEST_IC for a in ("--ic", v)]
    rc, out, err = cli(*args)
    assert rc == 0, err
    assert "0 of 15 equations disagree" in out and "DIFFERS" not in out
    rc, out, err = cli(*args, "--set", "P021=0.5")
    assert rc == 1
    assert "A020 d(Ydot_c)/dt" in err and "DIFFERS" in err
    bad = tmp_path / "bad.patch"
    bad.write_text(_replace_once(source, "P023:10", "P023"))
    rc, out, err = cli("static", bad, "--case", CASE, *args[4:])
    assert rc == 1
    rc, out, _ = cli(*args, "--format", "csv")
    assert rc == 0 and out.startswith("element,kind,quantity,label,MU")
    rc, _, err = cli(*args, "--tol", "0")
    assert rc == 2 and "tolerance" in err


@pytest.mark.parametrize("item, why", [
    ("X_c=0.1", "labels A066, not an integrator"),
    ("A012=0.1", "not an integrator"),
    ("nothing=1", "not an integrator id or the label of one"),
    ("Ydot_c", "expected NAME=VALUE"),
    ("Ydot_c=fast", "expected a number"),
])
def test_bad_ic_is_a_one_line_error(cli, patches_dir, item, why):
    rc, out, err = cli("static", patches_dir / "copying_system.patch", "--ic", item)
    assert rc == 2
    assert why in err and len(err.strip().splitlines()) == 1


DECAY = """
[machine]
time_scale = B_s
[parameters]
B_s = 10
a   = 2
s_x = 4
[elements]
P001 pot  in=A001 k=a/B_s
A001 int  in=P001 ic=-0.5 label=[x/s_x]
A002 sum  in=A001 label=[-x/s_x]
[equations]
d(x)/dt = -a*x
"""


def test_small_patch_and_equation_errors(write_patch, cli):
    path = write_patch(DECAY)
    model = eai680.compile_patch(path)
    res = static.static_check(model, at_ic=True)
    r = next(r for r in res.rows if r.quantity == "in")
    assert r.problem == pytest.approx(-2 * 0.5 * 4) and r.status == "ok"
    # by default at the first test value, 0.2 + 0.6 frac(golden ratio) of full scale
    res = static.static_check(model)
    r = next(r for r in res.rows if r.quantity == "in")
    assert r.problem == pytest.approx(-2 * (0.2 + 0.6 * 0.6180339887498949) * 4, rel=1e-12)
    # a second output labelled x: read and compared as x (advisory, it agrees here)
    a2 = next(r for r in res.rows if r.element == "A002")
    assert a2.status == "ok" and a2.source == "x of A001"
    assert static.static_check(model, {"x": 3.0}).x[0] == pytest.approx(0.75)
    # an equation for a variable nobody labels cannot be checked: bad input, exit 2
    path = write_patch(DECAY + "d(z)/dt = 1\n", "z.patch")
    with pytest.raises(PatchErrors):
        static.static_check(eai680.compile_patch(path))
    rc, _, err = cli("static", path)
    assert rc == 2 and "z.patch:13:1:" in err and "'z' is not an integrator's label" in err
    # an equation that cannot be evaluated at the test values fails the check
    path = write_patch(DECAY.replace("d(x)/dt = -a*x", "d(x)/dt = -a*sqrt(x)"), "s.patch")
    rc, out, err = cli("static", path, "--ic", "x=-1")
    assert rc == 1 and "NOT EVALUATED" in out and "cannot be evaluated" in err
    with pytest.raises(UsageError):
        static.parse_ic(["=1"])


def test_equations_from_another_file(write_patch, cli):
    path = write_patch(DECAY)
    eqs = write_patch("[equations]\nd(x)/dt = -2*a*x\n", "problem.patch")
    rc, out, err = cli("static", path, "--equations", eqs)
    assert rc == 1 and "d(x)/dt = -2*a*x" in out


# ------------------------------------------------------------ default test values
def test_test_values_are_distinct_nonzero_and_legal(source):
    """The rule of docs/SHEETS_AND_STATIC.md: value i of the fixed sequence, all halved
    together until nothing overloads (the copying patch needs 2^-3 under Appendix C:
    [e/.020] is 7.5 times the difference of the X_c and Y_c integrators)."""
    model = build_model(parse_text(source, "cs.patch"), CASE)
    res = static.static_check(model)
    seq = static.test_values(len(model.integrators))
    assert res.held == "at test values, scaled by 2^-3"
    assert list(res.x) == list(seq / 8)
    assert len(set(abs(res.x))) == len(res.x) and all(abs(res.x) > 0.01)
    assert not res.overloaded and not res.failures
    # 2^-2 would overload (so the halving stops at the first legal state)
    from eai680.emulator.circuit import Circuit
    circ = Circuit(model)
    y = circ.settle(seq / 4)
    assert max(abs(y[model.amplifiers])) > model.values.machine["overload"]


WRONG = {   # planted patching errors: (old text, new text, where each is caught)
    "wrong pot P005": ("k=s_Yd*F2/(s_T1*10)", "k=0.6000",             # should be .5183
                       {"A004", "M01"}),
    "wrong pot P021": ("k=s_PL*A/(10*m*B_s*s_Yd)", "k=0.5", {"A020"}),
    "wrong gain": ("in=P021:10, P022", "in=P021, P022", {"A020"}),  # P_L into A020
    "missing inversion": ("P021  pot    in=A031", "P021  pot    in=A030", {"A020"}),
    "wrong source": ("P028  pot    in=A020", "P028  pot    in=A024", {"A030"}),
    "missing inversion at the valve": ("P032  pot    in=S032", "P032  pot    in=A030",
                                       {"A033", "M03"}),
}


@pytest.mark.parametrize("what", WRONG)
def test_planted_errors_are_caught_without_ic(source, what):
    """No --ic: the default test values alone catch each error, where
    docs/SHEETS_AND_STATIC.md says (at the IC none shows: the integrators they read
    sit at 0)."""
    old, new, where = WRONG[what]
    bad = _replace_once(source, old, new)
    assert {e for e, _ in _failing(_check(bad, ic=[]))} == where
    assert not _check(bad, ic=[], at_ic=True).failures


def test_dropped_inverter_is_caught_without_ic(source):
    lines = [ln for ln in source.splitlines() if not ln.startswith("A031 ")]
    bad = "\n".join(lines) + "\n"
    for src in ("P021  pot    in=", "S032  switch in=", "C31   cmp    a="):
        bad = _replace_once(bad, src + "A031", src + "A030")
    assert {e for e, _ in _failing(_check(bad, ic=[]))} == {"A020", "A033", "A050", "M03"}
    assert not _check(bad, ic=[], at_ic=True).failures


def test_the_issue_reproducer_fails(cli, patches_dir, tmp_path):
    """`eai680 set` a copy with P005=0.6000, then `eai680 static --case appendix-c`."""
    copy = tmp_path / "cs.patch"
    copy.write_text((patches_dir / "copying_system.patch").read_text())
    assert cli("set", copy, "P005=0.6000")[0] == 0
    rc, out, err = cli("static", copy, "--case", CASE)
    assert rc == 1, out
    assert "DIFFERS: A004 [Theta1/s_T1]" in err
    assert "integrators held at test values, scaled by 2^-3 (MU): A035=0.0713525" in out
    rc, out, _ = cli("static", patches_dir / "copying_system.patch", "--case", CASE)
    assert rc == 0 and "0 of 15 equations disagree" in out


MASS_WRONG = {
    "wrong pot": ("k=c/(10*m*B_s)", "k=0.1"),                  # damping, should be 0.04
    "wrong gain": ("in=P001:10, P002:10", "in=P001, P002:10"),
    "missing inverter": ("P002  pot  in=A003", "P002  pot  in=A002"),
    "wrong source": ("P003  pot  in=A001", "P003  pot  in=P001"),
}


@pytest.mark.parametrize("what", MASS_WRONG)
def test_planted_errors_in_a_textbook_patch(cli, patches_dir, tmp_path, what):
    bad = tmp_path / "ms.patch"
    bad.write_text(_replace_once((patches_dir / "mass_spring.patch").read_text(),
                                 *MASS_WRONG[what]))
    rc, out, err = cli("static", bad)
    assert rc == 1 and "DIFFERS" in err, out


@pytest.mark.parametrize("name", ["copying_system", "mass_spring", "bouncing_ball",
                                  "integrator_chain", "sine_generator", "first_order_decay"])
def test_correct_patches_agree_at_test_values(patches_dir, name):
    """Every case of every shipped patch agrees at the default test values to 1e-12 MU
    (exact arithmetic through two routes: the largest difference measured is 1.1e-15),
    far inside the default --tol 1e-6."""
    patch = eai680.load(str(patches_dir / f"{name}.patch"))
    for case in list(patch.cases) or [None]:
        res = static.static_check(eai680.compile_patch(patch, case))
        assert res.held.startswith("at test values") and not res.failures, case
        assert res.worst.diff_mu < 1e-12 and not res.overloaded


SQRT = """
[elements]
P001 pot in=-1 k=0.5
A001 int in=P001 label=[x/1]
P002 pot in=-1 k={offset}
A002 sum in=A001, P002
A003 hg  in=A002 fb=M01 label=[-r/1]
M01  mul x=A003 y=A003
[equations]
r = sqrt({offset} - x)
d(x)/dt = 0.5
"""


def test_test_values_keep_square_root_inputs_legal(write_patch, cli):
    """A003 = -sqrt(offset - x). The first test value (+0.571) makes the input negative
    at offset 0.3: halved once it is 0.3 - 0.285 > 0. At offset 0 no halving helps, so
    the IC (x = 0) is held and the note says so."""
    res = static.static_check(eai680.compile_patch(write_patch(SQRT.format(offset=0.3))))
    assert res.held == "at test values, scaled by 2^-1" and not res.failures
    assert res.x[0] == pytest.approx((0.2 + 0.6 * 0.6180339887498949) / 2, rel=1e-15)
    path = write_patch(SQRT.format(offset=0), "zero.patch")
    res = static.static_check(eai680.compile_patch(path))
    assert res.held.startswith("at IC: no test values were legal") and list(res.x) == [0.0]
    assert "A001 held at 0: terms through it are not tested" in res.untested
    rc, out, _ = cli("static", path)
    assert rc == 0 and "note: A001 held at 0: terms through it are not tested" in out
    # an --ic value the user chose is kept even when it is not legal
    rc, out, err = cli("static", path, "--ic", "x=0.2")
    assert rc == 1 and "integrators held at --ic" in out


def test_switch_and_limiter_inputs_not_passed_are_reported(source):
    res = _check(source, ic=[])
    assert ("S032: its input from A030 is not passed at these values (switch position, "
            "limit or dead zone): not tested") in res.untested
    assert "P031 is at 0: terms through it are not tested" in res.untested   # e_o = 0


# ------------------------------------------------------------ equations as bad input
def test_check_reports_equation_errors_with_their_place(write_patch, cli):
    """`eai680 check` looks at [equations] too: every problem of the file, at its place."""
    path = write_patch(DECAY + "d(z)/dt = 1\nx = s_x*foo\n", "eq.patch")
    rc, out, err = cli("check", path)
    assert rc == 2, out
    assert ("eq.patch:13:1: equation for 'z': 'z' is not an integrator's label of the "
            "patch, so it cannot be checked") in err
    assert ("eq.patch:14:9: equation for 'x': unknown name 'foo' (expected a parameter, "
            "a labelled variable or t)") in err
    assert "2 errors" in err
    assert cli("check", write_patch(DECAY, "ok.patch"))[0] == 0


def test_unknown_name_in_an_equation_is_bad_input_for_static(write_patch, cli):
    path = write_patch(DECAY.replace("d(x)/dt = -a*x", "d(x)/dt = -a*xx"), "u.patch")
    rc, out, err = cli("static", path)
    assert rc == 2 and "DIFFERS" not in out + err
    assert err.splitlines()[0] == (f"{path}:12:14: equation for 'x': unknown name 'xx' "
                                   "(expected a parameter, a labelled variable or t)")


def test_summary_names_equations_that_cannot_be_evaluated(write_patch, cli):
    """One equation agrees, one cannot be evaluated: the summary says so, never
    "1 of 2 disagree ... largest difference 0 MU"."""
    path = write_patch(DECAY + "x = sqrt(x)\n", "ne.patch")
    rc, out, err = cli("static", path, "--ic", "x=-1")
    assert rc == 1
    summary = out.strip().splitlines()[-1]
    assert summary == ("0 of 2 equations disagree beyond 1e-06 MU, 1 cannot be evaluated at "
                       "the held values; largest difference among those evaluated 0 MU at "
                       "A001 d(x)/dt")
