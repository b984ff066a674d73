"""The static check: integrators held, outputs and integrator inputs against the equations.

The copying system's [equations] state the unscaled equation behind each integrator and
the algebraic variables. At the default IC nearly everything is zero, so the check is
weak; with test values planted in the integrators, each planted patching error (a wrong
pot setting, a wrong input gain, a missing inversion) shows in the equation it breaks.
"""
from __future__ import annotations

from pathlib import Path

import pytest

import eai680
from eai680.emulator import static
from eai680.emulator.compile import compile_patch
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


def _check(text, ic=TEST_IC, sets=(), tol=static.DEFAULT_TOL):
    model = compile_patch(parse_text(text, "cs.patch"), CASE, parse_overrides(list(sets)))
    return static.static_check(model, static.parse_ic(ic), tol)


def _failing(res):
    return {(r.element, r.label) for r in res.failures}


def _replace_once(text, old, new):
    assert text.count(old) == 1, old
    return text.replace(old, new)


def test_default_ic_is_trivially_zero(source):
    res = _check(source, ic=[])
    assert not res.failures
    eqs = res.equations
    assert len(eqs) == len(parse_text(source).equations)
    # at the default IC only the cutting force (Theta1 = F_dyn = F1), Theta2 = 1, the
    # valve's supply-pressure terms (gamma2 = P_s, gamma1) and the oscillator's cos = 1
    # are nonzero: every other checked quantity is 0 on both sides
    nonzero = {r.label for r in eqs if abs(r.expected) > 1e-12}
    assert nonzero == {"[-F_dyn/s_F]", "d(Ydot_c)/dt", "d(sin_wt)/dt", "[Theta1/s_T1]",
                       "[Theta2/s_T2]", "[gamma2/s_g2]", "[gamma1/s_g1]"}
    # ... so a wrong P021 (it multiplies P_L, which is 0 at IC) goes unseen
    assert not _check(source, ic=[], sets=["P021=0.5"]).failures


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
    F_dyn = 17 + 155.5 * 1.2                             # F1 + F2 Ydot_c, sin(0) = 0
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
    # with e > 0 needed: at the default IC e = 0 and the error is invisible
    assert not _check(bad, ic=[]).failures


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
    res = static.static_check(model)
    r = next(r for r in res.rows if r.quantity == "in")
    assert r.problem == pytest.approx(-2 * 0.5 * 4) and r.status == "ok"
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
