"""Whole textbook patches (patches/*.patch) against their analytic answers.

Each tolerance says what it rests on. The solver's defaults are rtol 1e-8 and atol
1e-10 MU; several tests are parametrised over rtol through a machine-setting override
(``eai680.run(path, set={"rtol": ...})``), with a bound per setting.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

import eai680
from eai680.emulator.api import check

TEXTBOOK = ["integrator_chain", "sine_generator", "first_order_decay", "mass_spring",
            "bouncing_ball"]


@pytest.mark.parametrize("name", TEXTBOOK)
def test_textbook_patch_checks_clean(patches_dir, name):
    """No errors and no warnings in any case (unused outputs, low pots, ...)."""
    assert [str(d) for d in check(str(patches_dir / f"{name}.patch"))[1]] == []


STATIC_POINTS = {   # integrators held at test values (problem units), besides the IC
    "integrator_chain": ["y1=0.5", "y2=-0.25", "y3=0.1", "y4=0.7", "y5=-0.3", "y6=0.2"],
    "sine_generator": ["sin_wt=0.6", "cos_wt=-0.8"],
    "first_order_decay": ["v=-35"],
    "mass_spring": ["x=-0.013", "xdot=0.4"],
    "bouncing_ball": ["y=-0.05", "v=-2"],          # in contact: the floor spring acts
}


@pytest.mark.parametrize("name", TEXTBOOK)
@pytest.mark.parametrize("at", ["ic", "test-values"])
def test_textbook_patch_passes_the_static_check(cli, patches_dir, name, at):
    """Every [equations] line agrees with the circuit, to the static check's default 1e-6
    MU (exact arithmetic through two routes), at the IC and with the integrators held
    elsewhere; the light mass-spring case is the default, the others are checked too."""
    ics = [a for v in STATIC_POINTS[name] for a in ("--ic", v)] if at == "test-values" else []
    cases = ["light", "medium", "critical", "heavy"] if name == "mass_spring" else [None]
    for case in cases:
        extra = ["--case", case] if case else []
        rc, out, err = cli("static", patches_dir / f"{name}.patch", *ics, *extra)
        assert (rc, err) == (0, ""), out
        n = {"integrator_chain": 6, "sine_generator": 2, "first_order_decay": 1,
             "mass_spring": 2, "bouncing_ball": 3}[name]
        assert re.search(rf"^0 of {n} equations disagree beyond 1e-06 MU", out, re.M), out


def test_static_check_sees_a_wrong_pot(cli, patches_dir):
    """The static check can fail: the spring pot at 0.25 instead of 0.2, on a gain-10
    input, is 10 * 0.05 * |x| MU off: 0.4 MU at the IC (x = 0.8 MU), 0.171 MU at the
    default test value of A002 (the second of the sequence, -0.3416 MU)."""
    patch = patches_dir / "mass_spring.patch"
    rc, out, _ = cli("static", patch, "--set", "P002=0.25", "--at-ic")
    assert rc == 1
    assert "1 of 2 equations disagree beyond 1e-06 MU; largest difference 0.4 MU at A001 " \
           "d(xdot)/dt" in out
    rc, out, _ = cli("static", patch, "--set", "P002=0.25")
    assert rc == 1
    assert "1 of 2 equations disagree beyond 1e-06 MU; largest difference 0.171 MU at A001 " \
           "d(xdot)/dt" in out


# ------------------------------------------------------------ integrator chain
@pytest.mark.parametrize("rtol", [1e-6, 1e-8, 1e-10])
@pytest.mark.parametrize("max_step", [0, 0.05])
def test_integrator_chain_gives_t_to_the_k_over_k_factorial(patches_dir, rtol, max_step):
    r = eai680.run(str(patches_dir / "integrator_chain.patch"),
                   set={"rtol": rtol, "max_step": max_step})
    for k in range(1, 7):
        exact = r.t ** k / math.factorial(k)
        # DOPRI5 integrates polynomials of degree <= 5 exactly and its dense output
        # (used for the samples) reproduces degree <= 4 exactly, whatever the tolerance:
        # y1..y4 are exact to rounding; y5, y6 carry the interpolant's 5th-order error,
        # measured <= 5.2e-10 MU. Neither depends on rtol, so one bound fits all.
        tol = 1e-14 if k <= 4 else 2e-9
        assert_allclose(r.trace(f"y{k}"), exact, rtol=0, atol=tol, err_msg=f"y{k}")
    assert r.overloads == []          # y1 ends at exactly 1.0 MU: not over the threshold
    assert r.t[-1] == pytest.approx(1.0, abs=1e-12)


# -------------------------------------------------------------- sine generator
# Bounds per rtol (atol 1e-10 MU): (amplitude, period, zero-crossing time), the last two
# as fractions of a period. The oscillator is neutrally stable, so its error grows about
# linearly over the run. Measured after 100 cycles at rtol 1e-6 / 1e-8 / 1e-10:
# amplitude 7.3e-5 / 7.9e-7 / 2.6e-8; each period (and their mean: the drift is
# systematic) 6.1e-8 / 2.2e-10 / 1.1e-11; the 100th zero crossing 6.0e-6 / 1.9e-8 /
# 9.9e-10. Bounds are 3-5x the measurements.
SINE_BOUNDS = {1e-6: (2e-4, 2e-7, 2e-5), 1e-8: (2e-6, 1e-9, 1e-7), 1e-10: (1e-7, 5e-11, 5e-9)}


@pytest.fixture(scope="module", params=sorted(SINE_BOUNDS), ids=lambda r: f"rtol={r:g}")
def sine_run(request, patches_dir):
    path = patches_dir / "sine_generator.patch"
    return request.param, eai680.run(str(path), set={"rtol": request.param})


def test_sine_generator_holds_its_amplitude_over_100_cycles(sine_run):
    rtol, r = sine_run
    amp_bound = SINE_BOUNDS[rtol][0]
    s, c = r.trace("sin_wt"), r.trace("cos_wt")
    assert r.t[-1] == pytest.approx(100 * 2 * math.pi / 10, rel=1e-12)
    # sin^2 + cos^2 is the amplitude at every sample, with no sampling error
    amplitude = np.sqrt(s ** 2 + c ** 2)
    assert np.max(np.abs(amplitude - 1.0)) < amp_bound
    assert_allclose(s, np.sin(10 * r.t), rtol=0, atol=2 * amp_bound)  # phase, too
    assert r.overloads == []


def test_sine_generator_holds_its_period_over_100_cycles(sine_run):
    rtol, r = sine_run
    _, per_bound, crossing_bound = SINE_BOUNDS[rtol]
    period = 2 * math.pi / 10
    # comparator C47 marks each zero crossing; the event times are located on the dense
    # output to 1e-13 of a step. The first "crossing" is the start at sin = 0; the run
    # ends on the 100th upward crossing, which may or may not be seen, so it is dropped.
    ups = np.array([T for T, el, _, bit in r.events if el == "C47" and bit]) / 100
    downs = np.array([T for T, el, _, bit in r.events if el == "C47" and not bit]) / 100
    assert len(ups) in (100, 101) and len(downs) == 100
    ups = ups[:100]
    assert ups[0] < 1e-12
    assert np.max(np.abs(np.diff(ups) - period)) / period < per_bound
    assert abs((ups[-1] - ups[0]) / 99 - period) / period < per_bound
    assert np.max(np.abs(downs - (np.arange(100) + 0.5) * period)) / period < crossing_bound


def test_sine_generator_pots_are_appendix_c_settings(patches_dir):
    model = eai680.compile_patch(str(patches_dir / "sine_generator.patch"))
    for pot in ("P045", "P015"):
        assert model.elements[pot].k == pytest.approx(0.01, rel=1e-15)


# ----------------------------------------------------------- first-order decay
@pytest.mark.parametrize("rtol", [1e-6, 1e-8, 1e-10])
@pytest.mark.parametrize("case, tau", [(None, 0.02), ("slow", 0.05)])
def test_first_order_decay(patches_dir, rtol, case, tau):
    r = eai680.run(str(patches_dir / "first_order_decay.patch"), case=case, set={"rtol": rtol})
    exact = 80.0 * np.exp(-r.t / tau)               # volts
    assert r.t[-1] == pytest.approx(5 * tau, rel=1e-12)
    # The error stays below ~1.5 rtol of the value (measured 1.3e-6, 1.5e-8, 3.6e-9
    # relative) plus atol 1e-10 MU = 1e-8 V; the bound is 3 rtol + 2 atol.
    assert_allclose(r.trace("v"), exact, rtol=3 * rtol, atol=2e-8)
    assert r.model.elements["P001"].k == pytest.approx(1 / (100 * tau), rel=1e-15)


# ------------------------------------------------------------------ mass-spring
def mass_spring_exact(t, zeta, x0=0.04, wn=20.0):
    """x(t), x'(t) of m x'' + c x' + K x = 0 from rest at x0 (any zeta)."""
    if zeta == 1.0:
        e = np.exp(-wn * t)
        return x0 * (1 + wn * t) * e, -x0 * wn ** 2 * t * e
    s = np.sqrt(complex(zeta ** 2 - 1))
    r1, r2 = -wn * (zeta - s), -wn * (zeta + s)
    x = x0 * (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1)
    v = x0 * r1 * r2 * (np.exp(r1 * t) - np.exp(r2 * t)) / (r2 - r1)
    return x.real, v.real


@pytest.mark.parametrize("rtol", [1e-6, 1e-8])
@pytest.mark.parametrize("case, zeta", [("light", 0.1), ("medium", 0.5), ("critical", 1.0),
                                        ("heavy", 2.0)])
def test_damped_mass_spring(patches_dir, rtol, case, zeta):
    r = eai680.run(str(patches_dir / "mass_spring.patch"), case=case, set={"rtol": rtol})
    x, v = mass_spring_exact(r.t, zeta)
    # The oscillation decays, so the global error stays about half an rtol in MU (light
    # case, the worst: x 2.1e-8 m = 4.3e-7 MU at rtol 1e-6 and 4.2e-9 MU at 1e-8;
    # velocity 4.3e-7 and 4.2e-9 MU): bound 2 rtol MU, in problem units via the scales
    # [x/.05] and [-xdot/1].
    tol_mu = 2 * rtol
    assert_allclose(r.trace("x"), x, rtol=0, atol=tol_mu * 0.05)
    assert_allclose(r.trace("xdot"), v, rtol=0, atol=tol_mu * 1.0)
    assert r.overloads == []


def test_mass_spring_default_case_is_light(patches_dir):
    r = eai680.run(str(patches_dir / "mass_spring.patch"), until=0.2)
    assert r.model.values.case == "light"
    assert r.model.elements["P001"].k == pytest.approx(8 / (10 * 2 * 10), rel=1e-15)


# ---------------------------------------------------------------- bouncing ball
def bounce_times(n, g=9.81, h=0.8, wc=50.0):
    """Landing and lift-off times of the lossless ball on the spring floor, closed form."""
    v0 = math.sqrt(2 * g * h)
    t = math.sqrt(2 * h / g)
    contact = 2 * (math.pi - math.atan2(v0 / wc, g / wc ** 2)) / wc
    flight = 2 * v0 / g
    out = []
    for i in range(n):
        out.append(t)
        t += contact if i % 2 == 0 else flight
    return np.array(out)


# Event-time errors grow with the number of bounces (each contact adds an energy error):
# measured after 10 events 3.2e-6, 3.8e-8, 3.2e-9 s at rtol 1e-6, 1e-8, 1e-10, and
# 3.6e-12 s at rtol 1e-12, atol 1e-14 (so event location itself is exact to ~1e-12).
BALL_BOUNDS = {1e-6: 1e-5, 1e-8: 1e-7, 1e-10: 1e-8}


@pytest.mark.parametrize("rtol", sorted(BALL_BOUNDS))
def test_bouncing_ball_event_times(patches_dir, rtol):
    r = eai680.run(str(patches_dir / "bouncing_ball.patch"), set={"rtol": rtol})
    ev = [(float(T) / 10, bit) for T, el, _, bit in r.events if el == "C01"]
    assert [bit for _, bit in ev] == [False, True] * 5       # land, lift off, five times
    assert_allclose([t for t, _ in ev], bounce_times(10), rtol=0, atol=BALL_BOUNDS[rtol])
    assert r.overloads == []


def test_bouncing_ball_is_lossless_and_floor_only_acts_in_contact(patches_dir):
    r = eai680.run(str(patches_dir / "bouncing_ball.patch"))
    y, a = r.trace("y"), r.trace("a_c")
    assert np.all(a[y > 0] == 0.0)                          # switch open in flight
    assert_allclose(a[y < 0], -50.0 ** 2 * y[y < 0], rtol=1e-12, atol=1e-9)
    t_top = bounce_times(2)[1] + math.sqrt(2 * 9.81 * 0.8) / 9.81   # apex after 1st bounce
    i = int(np.argmin(np.abs(r.t - t_top)))
    # sampled within 1 ms of the apex: height error <= g/2 (1e-3)^2 = 5e-6 m
    assert y[i] == pytest.approx(0.8, abs=1e-5)
