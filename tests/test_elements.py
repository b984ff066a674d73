"""Each element kind on its own, against its formula, plus the sign conventions.

Driving signals are chosen so the reference is exact or nearly so:

* RAMP: an integrator of a constant. DOPRI5 and its dense output reproduce
  polynomials of degree <= 4 exactly, so a ramp is exact to rounding (~1e-15 MU).
* OSC: sin T and cos T from the two-integrator loop, at rtol 1e-10 in the patch;
  over a few radians the global error is ~3e-10 MU (measured), so comparisons
  against math.sin use 2e-9 MU and event times 1e-8 s.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from eai680.blocks import integrator, multiplier, summer
from eai680.emulator.patchfile import parse_file
from eai680.emulator.sheets import pot_sheet
from eai680.errors import RunFault

EXACT = 1e-13   # MU: algebraic outputs of exact (polynomial) signals, rounding only
OSC_TOL = 2e-9  # MU: outputs of OSC signals (global error ~3e-10 at rtol 1e-10)
EVENT_TOL = 1e-8  # computer seconds: events on OSC signals

RAMP = "A090 int in=-1 label=[ramp/1]\n"           # out = T
OSC = ("A081 int in=A083        label=[s/1]\n"      # sin T
       "A082 int in=A081 ic=-1  label=[c/1]\n"      # cos T
       "A083 sum in=A082\n")                         # -cos T


def patch(elements, until=1.0, sample=0.1, machine=""):
    return (f"[machine]\nuntil = {until}\nsample = {sample}\nrtol = 1e-10\n{machine}\n"
            f"[elements]\n{elements}")


def events(run, element):
    """[(T, new bit)] of one element's surfaces."""
    return [(float(T), bit) for T, el, _, bit in run.events if el == element]


# ------------------------------------------------------------------ conventions
# Each convention is checked twice: the output has the machine's sign (a literal here,
# so a wrong constant fails), and the output follows the named constant (flipping it
# where the kind applies the sign flips the output, so a literal sign in the code fails).
def test_summers_invert(run_text):
    """Convention: a summer outputs -(sum of gain_i * x_i)."""
    r = run_text(patch("P001 pot in=+1 k=0.25\nA001 sum in=P001\n", until=0.1))
    assert r.mu("A001")[0] == -0.25


def test_integrators_invert(run_text):
    """Convention: d(out)/dT = -(sum of gain_i * x_i): integrating +1 gives -T."""
    r = run_text(patch("A001 int in=+1\n"))
    assert_allclose(r.mu("A001"), -r.T, rtol=0, atol=EXACT)


def test_integrator_in_ic_outputs_minus_its_ic_input(run_text):
    """Convention: in IC an integrator outputs minus its IC input."""
    r = run_text(patch("P001 pot in=+1 k=0.3\nA001 int in=-1 ic=P001 mode=IC\n"))
    assert_allclose(r.mu("A001"), -0.3, rtol=0, atol=0)


def test_multiplier_sign(run_text):
    """Convention: a multiplier outputs -x*y (EAI quarter-square)."""
    r = run_text(patch("P001 pot in=+1 k=0.5\nP002 pot in=+1 k=0.6\nM01 mul x=P001 y=P002\n",
                       until=0.1))
    assert_allclose(r.mu("M01"), -0.5 * 0.6, rtol=0, atol=EXACT)


CONVENTIONS = [   # (module applying it, constant, patch, element, output with the constant at +1)
    (summer, "INVERTING", "P001 pot in=+1 k=0.25\nA001 sum in=P001\n", "A001", 0.25),
    (integrator, "INVERTING", "A001 int in=+1 label=[x/1]\n", "A001", "T"),
    (integrator, "IC_SIGN", "P001 pot in=+1 k=0.3\nA001 int in=-1 ic=P001 mode=IC\n", "A001", 0.3),
    (integrator, "IC_SIGN", "P001 pot in=+1 k=0.3\nA001 int in=-1 ic=P001 label=[x/1]\n", "A001",
     "0.3+T"),
    (multiplier, "MULTIPLIER_SIGN", "P001 pot in=+1 k=0.5\nP002 pot in=+1 k=0.6\n"
                                    "M01 mul x=P001 y=P002\n", "M01", 0.3),
]


@pytest.mark.parametrize("module, name, text, element, flipped", CONVENTIONS)
def test_conventions_are_applied_by_their_constants(run_text, monkeypatch, module, name, text,
                                                     element, flipped):
    monkeypatch.setattr(module, name, +1.0)
    r = run_text(patch(text, until=0.5))
    T = r.T
    expected = {"T": T, "0.3+T": 0.3 + T}.get(flipped, flipped)
    assert_allclose(r.mu(element), expected * np.ones_like(T), rtol=0, atol=EXACT)


# ------------------------------------------------------------- references, pots
@pytest.mark.parametrize("src, value", [("+1", 1.0), ("-1", -1.0), ("+REF", 1.0), ("-REF", -1.0)])
def test_reference_sources(run_text, src, value):
    r = run_text(patch(f"P001 pot in={src} k=1\nA001 sum in={src}\n", until=0.1))
    assert r.mu("P001")[0] == value
    assert r.mu("A001")[0] == -value


def test_pot_output_is_setting_times_input(run_text):
    r = run_text(patch(RAMP + "P001 pot in=A090 k=0.37\n"))
    assert_allclose(r.mu("P001"), 0.37 * r.T, rtol=0, atol=EXACT)


@pytest.mark.parametrize("k, resolution, expected", [
    ("0.12346", "0.0001", 0.1235),
    ("0.12344", "0.0001", 0.1234),
    ("0.99996", "0.0001", 1.0),
    ("0.00004", "0.0001", 0.0),
    ("1.00004", "0.0001", 1.0),      # rounded first, so within range after rounding
    ("0.12346", "0", 0.12346),       # 0 = exact settings (the default)
])
def test_pot_resolution_rounds_the_setting(run_text, k, resolution, expected):
    r = run_text(patch(f"P001 pot in=+1 k={k}\n", until=0.1,
                       machine=f"pot_resolution = {resolution}"))
    # the rounded setting is a multiple of 0.0001 up to one float rounding (1e-16)
    assert_allclose(r.mu("P001")[0], expected, rtol=0, atol=1e-15)


def test_pot_sheet_shows_the_setting_the_run_uses(run_text, write_patch):
    """One home for the pot setting: with pot_resolution, the sheet's value is the
    rounded setting the run multiplies by, not the grouping's exact value."""
    text = patch("P001 pot in=+1 k=0.12346\nP002 pot in=+1 k=0.00996\n", until=0.1,
                 machine="pot_resolution = 0.0001")
    rows, _ = pot_sheet(parse_file(write_patch(text)))
    r = run_text(text)
    assert [(row.id, row.value) for row in rows] == [("P001", r.mu("P001")[0]),
                                                     ("P002", r.mu("P002")[0])]
    assert_allclose([row.value for row in rows], [0.1235, 0.01], rtol=0, atol=1e-15)
    assert rows[1].flags == ["unused"]      # 0.01 after rounding: not "poor accuracy"


ABOVE_ONE = "divide the grouping by 10 and use a gain-10 input"
BELOW_ZERO = "a pot cannot change sign; feed it from the opposite reference or through an inverter"


@pytest.mark.parametrize("k, shown, advice", [("1.2", "1.2", ABOVE_ONE), ("-0.1", "-0.1", BELOW_ZERO),
                                              ("1.00006", "1.0001", ABOVE_ONE)])
def test_pot_setting_outside_0_to_1_is_an_error(diagnostics_of, k, shown, advice):
    text = patch(f"P001 pot in=+1 k={k}\n", machine="pot_resolution = 0.0001")
    # line 7 of the patch() text; the column is the value after k=
    assert diagnostics_of(text) == [(7, 18, f"pot P001 setting {shown} is outside 0..1: {advice}")]


def test_pot_below_one_hundredth_warns(diagnostics_of):
    text = patch("P001 pot in=+1 k=0.0099\nP002 pot in=+1 k=0.01\nP003 pot in=+1 k=0\n"
                 "A001 sum in=P001, P002, P003\n")
    warnings = [d for d in diagnostics_of(text, severity="warning") if "pot" in d[2]]
    assert warnings == [(7, 18, "pot P001 setting 0.0099 is below 0.01 (poor accuracy)")]


# ------------------------------------------------------------------- summers
def test_summer_gains_1_and_10(run_text):
    r = run_text(patch(RAMP + "P001 pot in=+1 k=0.02\nP002 pot in=A090 k=0.03\n"
                              "A001 sum in=P001, P002:10, A090:1\n"))
    assert_allclose(r.mu("A001"), -(0.02 + 10 * 0.03 * r.T + r.T), rtol=0, atol=EXACT)


def test_summer_gain_not_offered_is_an_error(diagnostics_of):
    assert diagnostics_of("[elements]\nA001 sum in=+1:5\n") == [
        (2, 13, "A001: input gain 5 is not offered (expected one of 1, 10)")]


def test_more_inputs_of_one_gain_than_the_machine_offers(diagnostics_of):
    text = "[machine]\ninputs_per_gain = 2\n[elements]\nA001 sum in=+1, -1, +1:10, +1\n"
    assert diagnostics_of(text) == [
        (4, 13, "A001: 3 inputs of gain 1, the machine offers 2 (machine setting inputs_per_gain)")]


def test_machine_gains_setting_takes_a_list(run_text):
    r = run_text("[machine]\ngains = 1, 10, 100\n[elements]\nA001 sum in=+1:100\n")
    assert r.mu("A001")[0] == -100.0


def test_machine_gains_setting_single_value(diagnostics_of):
    assert diagnostics_of("[machine]\ngains = 1\n[elements]\nA001 sum in=+1:10\n") == [
        (4, 13, "A001: input gain 10 is not offered (expected one of 1)")]


def test_pot_feedback_summer_divides_by_the_setting(run_text):
    r = run_text(patch("P001 pot in=+1 k=0.2\n"
                       "A001 sum in=P001 fb=P002\nP002 pot in=A001 k=0.4\n"
                       "A002 sum in=P001:10 fb=P003:10\nP003 pot in=A002 k=0.5\n", until=0.1))
    assert_allclose(r.mu("A001"), -0.2 / 0.4, rtol=1e-15)
    assert_allclose(r.mu("A002"), -(10 * 0.2) / (10 * 0.5), rtol=1e-15)


def test_feedback_pot_must_take_the_amplifier_output(diagnostics_of):
    text = "[elements]\nP001 pot in=+1 k=0.5\nA001 sum in=+1 fb=P001\n"
    assert diagnostics_of(text) == [
        (3, 19, "A001 fb: pot P001 is in the feedback path, so its input must be A001 "
                "(found in=+1)")]


def test_feedback_pot_at_zero_is_an_error(diagnostics_of):
    text = "[elements]\nA001 sum in=+1 fb=P001\nP001 pot in=A001 k=0\n"
    assert diagnostics_of(text) == [
        (3, 20, "feedback pot P001 of A001 is set to 0: the amplifier would divide by zero")]


# ---------------------------------------------------------------- integrators
def test_integrator_op_starts_at_minus_ic_and_integrates(run_text):
    r = run_text(patch("A001 int in=-1 ic=0.3\nA002 int in=+1:10 ic=-0.5\n"))
    assert_allclose(r.mu("A001"), -0.3 + r.T, rtol=0, atol=EXACT)
    assert_allclose(r.mu("A002"), 0.5 - 10 * r.T, rtol=0, atol=EXACT)


def test_integrator_ic_from_a_source(run_text):
    r = run_text(patch("P001 pot in=-1 k=0.2\nA001 int in=-1 ic=P001\n"))
    assert_allclose(r.mu("A001"), 0.2 + r.T, rtol=0, atol=EXACT)


def test_integrator_hold_mode_freezes(run_text):
    r = run_text(patch("A001 int in=-1 ic=0.3 mode=HOLD\n"))
    assert_allclose(r.mu("A001"), -0.3, rtol=0, atol=0)


@pytest.mark.parametrize("rate", [10, 0.5])
def test_integrator_rate(run_text, rate):
    r = run_text(patch(f"A001 int in=-1 rate={rate}\n", until=0.09, sample=0.01))
    assert_allclose(r.mu("A001"), rate * r.T, rtol=0, atol=EXACT)


def test_integrator_rate_must_be_positive(diagnostics_of):
    assert diagnostics_of("[elements]\nA001 int in=+1 rate=0\n") == [
        (2, 21, "A001: rate must be > 0")]


# input -1 until T = 0.75, then +1: with rate 2, the integrator ramps at +2 MU/s, then -2
TURN = (RAMP + "P001 pot in=-1 k=0.75\nC01 cmp a=A090 b=P001\n"
        "S01 switch in=-1 alt=+1 ctl=!C01\n")


def test_integrator_limiter_holds_the_level_and_leaves_when_the_input_turns(run_text):
    """Exact: 2T up to max 0.5 (T = 0.25), held to T = 0.75, down at 2 MU/s to min -0.3
    (T = 1.15), held. An integrator followed by a limiter (A002, A003) winds up to 1.5
    and comes back to the level only at T = 1.25."""
    r = run_text(patch(TURN + "A001 int in=S01 rate=2 max=0.5 min=-0.3\n"
                              "A002 int in=S01 rate=2\nA003 sum in=A002 max=0.5 min=-0.3\n",
                       until=1.5, sample=0.05))
    T = r.T
    exact = np.where(T < 0.25, 2 * T, np.where(T < 0.75, 0.5, np.maximum(0.5 - 2 * (T - 0.75),
                                                                           -0.3)))
    assert_allclose(r.mu("A001"), exact, rtol=0, atol=1e-12)
    windup = np.where(T < 0.75, 2 * T, 1.5 - 2 * (T - 0.75))
    assert_allclose(r.mu("A003"), np.clip(-windup, -0.3, 0.5), rtol=0, atol=1e-12)
    got = [(name, bit, t) for t, el, name, bit in r.events if el == "A001"]
    assert [(name, bit) for name, bit, _ in got] == [("hi", True), ("rd", False),
                                                     ("hi", False), ("lo", False)]
    assert_allclose([t for _, _, t in got], [0.25, 0.75, 0.75, 1.15], rtol=0, atol=1e-12)
    assert "A001" not in [o.element for o in r.overloads]
    assert "A002" in [o.element for o in r.overloads]      # the wound-up integrator


def test_integrator_limiter_within_the_clip_and_its_errors(run_text, diagnostics_of):
    r = run_text(patch(TURN + "A001 int in=S01 rate=2 max=1.5\n", sample=0.05,
                       machine="clip = 1.1"))
    assert r.mu("A001").max() == pytest.approx(1.1, abs=1e-12)   # the tighter level holds
    assert diagnostics_of("[elements]\nA001 int in=+1 max=0.2 min=0.5\n") == [
        (2, 1, "A001: limiter min 0.5 above max 0.2")]
    assert diagnostics_of("[elements]\nA001 int in=+1 ic=-0.8 max=0.5\n") == [
        (2, 19, "A001: IC output 0.8 MU is outside its limiter levels (- .. 0.5)")]


HOLD_RESET = RAMP + """\
P001 pot in=-1 k=0.33
C01 cmp a=A090 b=P001
P002 pot in=-1 k=0.62
C02 cmp a=A090 b=P002
"""


def test_comparator_logic_drives_hold(run_text):
    """hold=C01: integrate until C01 goes true (ramp > 0.33), then freeze; !C01 the reverse."""
    r = run_text(patch(HOLD_RESET + "A001 int in=-1 hold=C01\nA002 int in=-1 hold=!C01\n",
                       sample=0.05))
    assert_allclose(r.mu("A001"), np.minimum(r.T, 0.33), rtol=0, atol=1e-12)
    assert_allclose(r.mu("A002"), np.maximum(r.T - 0.33, 0.0), rtol=0, atol=1e-12)


def test_comparator_logic_drives_reset(run_text):
    """reset=C02: back to minus the IC when C02 goes true (T = 0.62) and held there."""
    r = run_text(patch(HOLD_RESET + "A001 int in=-1 ic=0.1 reset=C02\n"
                                    "A002 int in=-1 ic=-0.2 reset=!C01\n", sample=0.05))
    T = r.T
    assert_allclose(r.mu("A001"), np.where(T < 0.62, -0.1 + T, -0.1), rtol=0, atol=1e-12)
    assert_allclose(r.mu("A002"), np.where(T < 0.33, 0.2, 0.2 + T - 0.33), rtol=0, atol=1e-12)


def test_integrator_in_reset_follows_a_varying_ic_input(run_text):
    r = run_text(patch(HOLD_RESET + "A001 int in=-1 ic=A090 reset=C02\n", sample=0.05))
    T = r.T
    assert_allclose(r.mu("A001"), np.where(T < 0.62, T, -T), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- multipliers
def test_multiplier_of_signals(run_text):
    r = run_text(patch(RAMP + "P001 pot in=-1 k=0.8\nM01 mul x=A090 y=P001\n"
                              "M02 mul x=A090 y=A090\n"))
    assert_allclose(r.mu("M01"), -(r.T * -0.8), rtol=0, atol=EXACT)
    assert_allclose(r.mu("M02"), -(r.T * r.T), rtol=0, atol=EXACT)


def test_multiplier_with_feedback_pot_divides(run_text):
    r = run_text(patch(RAMP + "P001 pot in=+1 k=0.25\nM01 mul x=A090 y=P001 fb=P002\n"
                              "P002 pot in=M01 k=0.5\n"))
    assert_allclose(r.mu("M01"), -(r.T * 0.25) / 0.5, rtol=0, atol=EXACT)


# -------------------------------------------------- square root and division
SQRT = """\
P001 pot in=+1 k=0.1
P002 pot in=A090 k=0.5
A002 hg in=P001, P002 fb=M01
M01 mul x=A002 y=A002
"""


def test_square_root_form(run_text):
    """hg with a multiplier of its own output on x and y: out = -sqrt(S)."""
    r = run_text(patch(RAMP + SQRT))
    assert_allclose(r.mu("A002"), -np.sqrt(0.1 + 0.5 * r.T), rtol=0, atol=EXACT)


def test_square_root_of_negative_input_at_ic_is_a_compile_error(diagnostics_of):
    text = patch(RAMP + SQRT.replace("in=+1 k=0.1", "in=-1 k=0.1"))
    assert diagnostics_of(text) == [
        (10, 1, "A002: square-root form with input -0.1 MU (needs >= 0) at IC "
               "(the real circuit latches up)")]


NEG_RAMP = "A090 int in=+1\n"   # out = -T: S = 0.1 - 0.5 T goes negative at T = 0.2


def test_square_root_of_negative_input_at_run_time_is_a_run_fault(run_text):
    with pytest.raises(RunFault) as exc:
        run_text(patch(NEG_RAMP + SQRT))
    f = exc.value
    assert f.element == "A002"
    assert "square-root form with input -" in str(f) and "MU (needs >= 0)" in str(f)
    assert f.T > 0.2


def test_square_root_run_fault_is_located(run_text):
    with pytest.raises(RunFault) as exc:
        run_text(patch(NEG_RAMP + SQRT))
    assert abs(exc.value.T - 0.2) < 1e-6


def test_sqrt_negative_1_outputs_zero(run_text):
    r = run_text(patch(NEG_RAMP + SQRT, machine="sqrt_negative = 1"))
    assert_allclose(r.mu("A002"), -np.sqrt(np.maximum(0.1 - 0.5 * r.T, 0)), rtol=0, atol=1e-7)
    assert np.all(r.mu("A002")[r.T > 0.21] == 0.0)


DIV = """\
P001 pot in=+1 k=0.3
P002 pot in=+1 k=0.5
P003 pot in=A090 k=0.5
A002 sum in=P002, P003
A003 hg in=P001 fb=M01
M01 mul x=A003 y=A002
"""


def test_division_form(run_text):
    """hg with a multiplier of (out, v): out = S/v for v < 0; here v = -(0.5 + 0.5 T)."""
    r = run_text(patch(RAMP + DIV))
    assert_allclose(r.mu("A003"), 0.3 / -(0.5 + 0.5 * r.T), rtol=1e-14)


def test_division_needs_a_negative_divisor_at_ic(diagnostics_of):
    text = patch(RAMP + DIV.replace("P002 pot in=+1", "P002 pot in=-1"))
    assert diagnostics_of(text) == [
        (12, 1, "A003: division form with divisor 0.5 MU (needs < 0) at IC "
                "(the real circuit latches up)")]


def test_division_by_a_divisor_crossing_zero_is_a_run_fault(run_text):
    with pytest.raises(RunFault) as exc:   # v = -(0.5 - 0.5 T) reaches 0 at T = 1
        run_text(patch(NEG_RAMP + DIV, until=1.5))
    assert exc.value.element == "A003"
    assert "division form with divisor" in str(exc.value) and "(needs < 0)" in str(exc.value)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_division_through_zero_never_leaves_non_finite_samples(run_text):
    try:
        # v = -(0.2 - 0.5 T) is exactly 0 at the sample T = 0.4
        r = run_text(patch(NEG_RAMP + DIV.replace("P002 pot in=+1 k=0.5", "P002 pot in=+1 k=0.2"),
                           sample=0.1, machine="sqrt_negative = 1"))
    except RunFault:
        return
    assert np.all(np.isfinite(r.mu("A003")))


# ---------------------------------------------------------------- comparators
def test_comparator_on_the_sum_of_two_inputs(run_text):
    r = run_text(patch(RAMP + "P001 pot in=-1 k=0.45\nC01 cmp a=A090 b=P001\n"))
    assert [bit for _, bit in events(r, "C01")] == [True]
    assert events(r, "C01")[0][0] == pytest.approx(0.45, abs=1e-12)


@pytest.mark.parametrize("where", ["field", "machine"])
def test_comparator_hysteresis(run_text, where):
    """With hysteresis H: true above +H/2, false below -H/2 (sin T, H = 0.2)."""
    field = "hyst=0.2" if where == "field" else ""
    machine = "hysteresis = 0.2" if where == "machine" else ""
    r = run_text(patch(OSC + f"C01 cmp a=A081 {field}\n", until=7, machine=machine))
    a = math.asin(0.1)
    expected = [(a, True), (math.pi + a, False), (2 * math.pi + a, True)]
    got = events(r, "C01")
    assert [b for _, b in got] == [b for _, b in expected]
    assert_allclose([t for t, _ in got], [t for t, _ in expected], rtol=0, atol=EVENT_TOL)


def test_comparator_hysteresis_must_not_be_negative(diagnostics_of):
    assert diagnostics_of("[elements]\nC01 cmp a=+1 hyst=-0.1\n") == [
        (2, 19, "C01: hysteresis must be >= 0")]


def test_comparator_output_is_not_an_analog_signal(diagnostics_of):
    assert diagnostics_of("[elements]\nC01 cmp a=+1\nA001 sum in=C01\n") == [
        (3, 13, "A001 input: C01 is a comparator; its logic output drives ctl=, hold= or "
                "reset=, not an analog input")]


# ------------------------------------------------------------------ switches
def test_da_switch_with_alt_and_open(run_text):
    r = run_text(patch(RAMP + "P001 pot in=-1 k=0.5\nC01 cmp a=A090 b=P001\n"
                              "P002 pot in=+1 k=0.7\n"
                              "S01 switch in=A090 alt=P002 ctl=C01\n"
                              "S02 switch in=A090 ctl=!C01\n", sample=0.05))
    T = r.T
    assert_allclose(r.mu("S01"), np.where(T > 0.5, T, 0.7), rtol=0, atol=EXACT)
    assert_allclose(r.mu("S02"), np.where(T > 0.5, 0.0, T), rtol=0, atol=EXACT)


# ------------------------------------------------- limiters, dead zone, |x|
def test_feedback_limiter(run_text):
    r = run_text(patch(OSC + "A010 sum in=A081 max=0.5 min=-0.3\n", until=7, sample=0.01))
    assert_allclose(r.mu("A010"), np.clip(-np.sin(r.T), -0.3, 0.5), rtol=0, atol=OSC_TOL)
    first = events(r, "A010")[0]
    assert first == (pytest.approx(math.asin(0.3), abs=EVENT_TOL), False)


def test_limiter_min_above_max_is_an_error(diagnostics_of):
    assert diagnostics_of("[elements]\nA001 sum in=+1 max=0.2 min=0.5\n") == [
        (2, 1, "A001: limiter min 0.5 above max 0.2")]


def test_dead_zone(run_text):
    r = run_text(patch(OSC + "A010 dz in=A081 width=0.25\n", until=7, sample=0.01))
    x = np.sin(r.T)
    expected = np.where(x > 0.25, x - 0.25, np.where(x < -0.25, x + 0.25, 0.0))
    assert_allclose(r.mu("A010"), expected, rtol=0, atol=OSC_TOL)
    assert events(r, "A010")[0] == (pytest.approx(math.asin(0.25), abs=EVENT_TOL), True)


def test_dead_zone_width_must_not_be_negative(diagnostics_of):
    assert diagnostics_of("[elements]\nA001 dz in=+1 width=-0.1\n") == [
        (2, 21, "A001: dead-zone width must be >= 0")]


def test_absolute_value(run_text):
    r = run_text(patch(OSC + "A010 abs in=A083\n", until=7, sample=0.01))
    assert_allclose(r.mu("A010"), np.abs(np.cos(r.T)), rtol=0, atol=OSC_TOL)


# -------------------------------------------------------- function generator
def test_function_generator_breakpoints(run_text):
    r = run_text(patch(OSC + "F01 fn in=A081 points=-1:0.5, 0:0, 0.5:0.25, 1:1\n",
                       until=7, sample=0.01))
    x = np.sin(r.T)
    assert_allclose(r.mu("F01"), np.interp(x, [-1, 0, 0.5, 1], [0.5, 0, 0.25, 1]),
                    rtol=0, atol=2 * OSC_TOL)   # slopes up to 1.5


def test_function_generator_extends_its_end_segments(run_text):
    r = run_text(patch(OSC + "F01 fn in=A081 points=-0.5:0.1, 0:0, 0.5:0.4\n",
                       until=7, sample=0.01))
    x = np.sin(r.T)
    expected = np.where(x < 0, -0.2 * x, 0.8 * x)   # slope -0.2 below 0, 0.8 above
    assert_allclose(r.mu("F01"), expected, rtol=0, atol=OSC_TOL)


def test_function_generator_corners_are_located_events(run_text):
    """A ramp through three segments into an integrator: the output is piecewise
    quadratic, which the stepper reproduces to rounding only if every breakpoint is a
    located event (a corner inside a step costs ~1e-11 and rejected steps)."""
    r = run_text(patch(RAMP + "F01 fn in=A090 points=0:0, 0.3:0.3, 0.6:0, 1:0.4\n"
                              "A001 int in=F01\n", sample=0.01))
    T = r.T
    f = np.interp(T, [0, 0.3, 0.6, 1], [0, 0.3, 0, 0.4])
    area = np.where(T < 0.3, T ** 2 / 2,
                    np.where(T < 0.6, 0.045 + 0.3 * (T - 0.3) - (T - 0.3) ** 2 / 2,
                             0.09 + (T - 0.6) ** 2 / 2))
    assert_allclose(r.mu("F01"), f, rtol=0, atol=EXACT)
    assert_allclose(r.mu("A001"), -area, rtol=0, atol=EXACT)
    assert [(round(t, 12), bit) for t, bit in events(r, "F01")] == [(0.3, True), (0.6, True)]
    assert r.result.stats["rejected"] == 0


def test_function_generator_in_a_loop_follows_the_exact_piecewise_solution(run_text):
    """dx/dT = -f(x), f with slopes 0.5 on [0, 0.5] and 1.5 above, from x = 0.9:
    x = 1/3 + (0.9 - 1/3) exp(-1.5 T) down to the corner at 0.5 (T1), then
    x = 0.5 exp(-0.5 (T - T1)); the corner is one located event."""
    r = run_text(patch("A001 int in=F01 ic=-0.9\nF01 fn in=A001 points=0:0, 0.5:0.25, 1:1\n",
                       until=3, sample=0.01))
    T = r.T
    T1 = math.log((0.9 - 1 / 3) / (0.5 - 1 / 3)) / 1.5
    x = np.where(T < T1, 1 / 3 + (0.9 - 1 / 3) * np.exp(-1.5 * T), 0.5 * np.exp(-0.5 * (T - T1)))
    assert_allclose(r.mu("A001"), x, rtol=0, atol=OSC_TOL)
    ((t, bit),) = events(r, "F01")
    assert (t, bit) == (pytest.approx(T1, abs=EVENT_TOL), False)


def test_function_generator_breakpoints_must_increase(diagnostics_of):
    assert diagnostics_of("[elements]\nF01 fn in=+1 points=0:0, 0:1\n") == [
        (2, 21, "F01: breakpoints must have increasing x")]


def test_function_generator_has_at_most_10_segments(diagnostics_of):
    pts = ", ".join(f"{i / 10}:0" for i in range(12))
    assert diagnostics_of(f"[elements]\nF01 fn in=+1 points={pts}\n") == [
        (2, 21, "F01: at most 10 segments (11 breakpoints), found 11")]


# ---------------------------------------------------------------- overloads
def test_overload_first_time_and_time_over_on_a_ramp(run_text):
    """1.5 T passes 1 MU at T = 2/3 exactly and stays over until the end."""
    r = run_text(patch(RAMP + "P001 pot in=A090 k=0.15\nA001 sum in=P001:10 label=[-y/2]\n",
                       machine="time_scale = 2", until=0.5, sample=0.05))
    (o,) = r.overloads
    assert (o.element, o.label) == ("A001", "[-y/2]")
    assert o.first_T == pytest.approx(2 / 3, abs=1e-12)
    assert o.first_t == pytest.approx(1 / 3, abs=1e-12)        # problem time = T / 2
    assert o.time_over == pytest.approx((1 - 2 / 3) / 2, abs=1e-12)  # problem seconds
    assert o.peak_MU == pytest.approx(1.5, abs=1e-12)


def test_overload_on_a_sine_counts_every_interval(run_text):
    """1.5 sin T over one cycle: over 1 MU twice, first at asin(2/3)."""
    r = run_text(patch(OSC + "P001 pot in=A081 k=0.15\nA010 sum in=P001:10\n",
                       until=2 * math.pi, sample=0.01))
    (o,) = r.overloads
    a = math.asin(2 / 3)
    assert o.first_T == pytest.approx(a, abs=EVENT_TOL)
    assert o.time_over == pytest.approx(2 * (math.pi - 2 * a), abs=2 * EVENT_TOL)


def test_overload_peak_between_samples(run_text):
    r = run_text(patch(OSC + "P001 pot in=A081 k=0.15\nA010 sum in=P001:10\n",
                       until=2 * math.pi, sample=0.3))
    assert r.overloads[0].peak_MU == pytest.approx(1.5, abs=1e-8)


def test_overload_inside_one_step_is_seen(run_text):
    """x = 1.5 (2T - T^2): over 1 MU for 1 - 1/sqrt(3) < T < 1 + 1/sqrt(3)."""
    parabola = ("P089 pot in=-1 k=0.5\nA090 int in=P089\n"         # T/2
                "P090 pot in=-1 k=0.3\nP091 pot in=A090 k=0.6\n"
                "A091 int in=P090:10, P091:10\n"
                "C01 cmp a=A091 b=-1\n")                           # true while x > 1
    r = run_text(patch(parabola, until=2, sample=0.05))
    assert [o.element for o in r.overloads] == ["A091"]
    assert [bit for _, bit in events(r, "C01")] == [True, False]


def test_clip_saturates_summers_and_integrators(run_text):
    """clip=1.1: the ramp integrator stops at 1.1; the summer of 1.5 T stops at -1.1."""
    r = run_text(patch(RAMP + "P001 pot in=A090 k=0.15\nA001 sum in=P001:10\n",
                       until=1.5, sample=0.05, machine="clip = 1.1"))
    T = r.T
    assert_allclose(r.mu("A090"), np.minimum(T, 1.1), rtol=0, atol=1e-12)
    assert_allclose(r.mu("A001"), -np.minimum(1.5 * np.minimum(T, 1.1), 1.1), rtol=0, atol=1e-12)
    over = {o.element: o for o in r.overloads}
    assert over["A001"].first_T == pytest.approx(2 / 3, abs=1e-12)
    assert over["A090"].first_T == pytest.approx(1.0, abs=1e-12)
    assert over["A090"].peak_MU == pytest.approx(1.1, abs=1e-12)


def test_clip_integrator_leaves_the_limit_when_its_input_reverses(run_text):
    """2T saturates at 1.1 from T = 0.55; its input reverses at T = 0.75 and it ramps down."""
    r = run_text(patch(RAMP + "P001 pot in=-1 k=0.75\nC01 cmp a=A090 b=P001\n"
                              "S01 switch in=-1 alt=+1 ctl=!C01\n"
                              "A001 int in=S01 rate=2\n", sample=0.05, machine="clip = 1.1"))
    T = r.T
    expected = np.where(T < 0.55, 2 * T, np.where(T < 0.75, 1.1, 1.1 - 2 * (T - 0.75)))
    assert_allclose(r.mu("A001"), expected, rtol=0, atol=1e-12)


def test_halt_drops_to_hold_at_the_first_overload(run_text):
    r = run_text(patch(RAMP + "P001 pot in=A090 k=0.15\nA001 sum in=P001:10\n",
                       until=1.0, sample=0.05, machine="halt = 1"))
    element, T_halt = r.halted
    assert element == "A001"
    assert T_halt == pytest.approx(2 / 3, abs=1e-12)
    assert r.T[-1] == T_halt                    # the run ends where it halted
    assert r.mu("A090")[-1] == pytest.approx(2 / 3, abs=1e-12)
    assert r.mu("A001")[-1] == pytest.approx(-1.0, abs=1e-12)
    assert r.overloads[0].time_over == 0.0


def test_halt_peak_is_the_held_value(run_text):
    r = run_text(patch(RAMP + "P001 pot in=A090 k=0.15\nA001 sum in=P001:10\n",
                       until=1.0, sample=0.05, machine="halt = 1"))
    assert r.overloads[0].peak_MU == pytest.approx(1.0, abs=1e-12)

