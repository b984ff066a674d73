"""The stepper and the compiled evaluation: order, dense output, located events, batches."""
from __future__ import annotations

import numpy as np
import pytest

import eai680
from eai680.emulator.circuit import Circuit
from eai680.emulator.solver import _B, _C, _E, _P, _dense

OSC = """
[machine]
until = {until}
sample = 0.05
[parameters]
w = 0.5
[elements]
P001 pot in=A002 k=w
A001 int in=P001 ic=-1 label=[c/1]
P002 pot in=A003 k=w
A002 int in=P002 label=[s/1]
A003 sum in=A001
"""  # A001 = cos(wT), A002 = sin(wT): A001' = -w A002, A002' = -w A003 = w A001


def _write(tmp_path, text, name="p.patch"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_tableau_consistency():
    """Dormand-Prince: weights sum to 1, error weights sum to 0, dense output ends at b."""
    assert _B.sum() == pytest.approx(1.0, abs=1e-15)
    assert _E.sum() == pytest.approx(0.0, abs=1e-15)
    assert np.allclose(_P.sum(axis=1), _B, atol=1e-12)  # theta = 1 reproduces x1
    assert _C[-1] == 1.0


def test_oscillator_error_follows_tolerance(tmp_path):
    """cos/sin pair over 10 periods: the error shrinks with rtol at roughly 5th order.

    Error vs the analytic solution must fall by at least 30x when rtol falls 1000x
    (a first-order method, e.g. a smeared discontinuity, would give ~1000x fewer digits
    per step count; an adaptive 5th-order method lands between 1e2 and 1e3.5 here).
    """
    path = _write(tmp_path, OSC.format(until=2 * np.pi / 0.5 * 10))
    errs = []
    for rtol in (1e-6, 1e-9):
        r = eai680.run(path, set={"rtol": rtol, "atol": rtol * 1e-3})
        T = r.T
        errs.append(max(np.max(np.abs(r.trace("c") - np.cos(0.5 * T))),
                        np.max(np.abs(r.trace("s") - np.sin(0.5 * T)))))
    assert errs[1] < 2e-8
    assert errs[0] / errs[1] > 30


def test_dense_output_between_steps(tmp_path):
    """Samples fall between steps; the 4th-order interpolant keeps them within 1e-7."""
    path = _write(tmp_path, OSC.format(until=20.0).replace("sample = 0.05", "sample = 0.0137"))
    r = eai680.run(path)
    assert r.result.stats["steps"] < len(r.T) / 3   # most samples are interpolated
    np.testing.assert_allclose(r.trace("c"), np.cos(0.5 * r.T), atol=1e-7)


def test_dense_interpolant_endpoints():
    x0 = np.array([1.0, 2.0])
    K = np.random.default_rng(0).normal(size=(7, 2))
    assert np.allclose(_dense(x0, 0.1, K, 0.0), x0)
    assert np.allclose(_dense(x0, 0.1, K, 1.0), x0 + 0.1 * (_B @ K))


def test_ramp_stop_is_located_exactly():
    """Comparator 34 ends the template ramp at X_total/|Xdot_c| * B_s, to 1e-9 s."""
    r = eai680.run("patches/copying_system.patch", case="B-extension")
    stops = [e for e in r.events if e[1] == "C34"]
    assert len(stops) == 1
    assert stops[0][0] == pytest.approx(0.5 / 1.5 * 100, abs=1e-9)
    xc = r.trace("X_c")
    assert np.max(xc) == pytest.approx(0.5, abs=1e-12)
    assert xc[-1] == pytest.approx(0.5, abs=1e-12)   # stays stopped: no re-trigger


def test_sawtooth_reverses_at_both_ends():
    r = eai680.run("patches/copying_system.patch", case="D-sawtooth-rescaled")
    corners = [e[0] / 100 for e in r.events if e[1] == "C34"]
    period = 0.15 / 6
    expect = period * np.arange(1, len(corners) + 1)
    assert len(corners) >= 10
    np.testing.assert_allclose(corners, expect, atol=1e-11)
    xc = r.trace("X_c")
    assert xc.max() <= 0.15 + 1e-12 and xc.min() >= -1e-12


def test_batched_states_match_single_evaluations():
    model = eai680.compile_patch("patches/copying_system.patch", case="appendix-c")
    circ = Circuit(model)
    X = np.random.default_rng(1).normal(size=(6, len(model.x0))) * 0.3
    circ.set_bits(circ.consistent_bits(X[0]))
    fb, yb, _, _ = circ.deriv(X)
    for i, x in enumerate(X):
        f1, y1, _, _ = circ.deriv(x)
        np.testing.assert_allclose(yb[i], y1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(fb[i], f1, rtol=0, atol=1e-15)


def test_compiled_form_is_a_few_array_operations():
    """The copying circuit compiles to a handful of levels, not one step per element."""
    model = eai680.compile_patch("patches/copying_system.patch")
    n_ops = sum((1 if lin else 0) + len(nl) for lin, nl in model.levels)
    assert len(model.elements) > 60
    assert n_ops <= 12


def test_halt_stops_at_first_overload(tmp_path):
    text = """
[machine]
until = 3
halt = 1
[elements]
A001 int in=-1 label=[x/1]
"""
    r = eai680.run(_write(tmp_path, text))
    assert r.halted[0] == "A001"
    assert r.halted[1] == pytest.approx(1.0, abs=1e-12)
    assert r.T[-1] == pytest.approx(1.0, abs=1e-12)
    assert r.trace("x")[-1] == pytest.approx(1.0, abs=1e-12)


def test_clip_holds_an_integrator_and_it_recovers(tmp_path):
    """With clip = 1.1 an integrator driven down stays at -1.1 (its input still pushing),
    then leaves the clip at once when comparator C01 reverses its input at T = 2."""
    text = """
[machine]
until = 4
sample = 0.01
clip = 1.1
[elements]
P011 pot in=-1 k=0.25
A010 int in=P011 label=[clock/1]
P010 pot in=-1 k=0.5
C01  cmp a=A010 b=P010
S01  switch in=+1 alt=-1 ctl=!C01
A001 int in=S01 label=[x/1]
"""
    r = eai680.run(_write(tmp_path, text))
    x, T = r.trace("x"), r.T
    at = lambda tt: x[np.argmin(np.abs(T - tt))]  # noqa: E731
    assert at(1.0) == pytest.approx(-1.0, abs=1e-9)
    assert at(1.5) == pytest.approx(-1.1, abs=1e-9)    # held at the clip level
    assert at(2.0) == pytest.approx(-1.1, abs=1e-9)
    assert at(3.0) == pytest.approx(-0.1, abs=1e-9)    # recovered at T = 2 exactly
    assert at(4.0) == pytest.approx(0.9, abs=1e-9)
    o = {o.element: o for o in r.overloads}["A001"]
    assert o.first_T == pytest.approx(1.0, abs=1e-9)
    assert o.peak_MU == pytest.approx(1.1, abs=1e-9)
    assert o.time_over == pytest.approx(2.1 - 1.0, abs=1e-9)


def test_integrator_in_ic_tracks_a_varying_ic_input_and_leaves_from_it(tmp_path):
    """In IC the output is minus the IC input at every instant (a static mode=IC
    integrator follows a ramp); when reset logic releases it, it integrates on from the
    value it held (A002 tracks -T until C01 turns true at T = 0.33, then rises at 1/s)."""
    text = """
[machine]
until = 1
sample = 0.01
[elements]
A090 int in=-1 label=[ramp/1]
A001 int in=+1 ic=A090 mode=IC label=[held/1]
P001 pot in=-1 k=0.33
C01  cmp a=A090 b=P001
A002 int in=-1 ic=A090 reset=!C01 label=[released/1]
"""
    r = eai680.run(_write(tmp_path, text))
    T = r.T
    np.testing.assert_allclose(r.trace("held"), -T, rtol=0, atol=1e-12)
    expect = np.where(T < 0.33, -T, -0.33 + (T - 0.33))
    np.testing.assert_allclose(r.trace("released"), expect, rtol=0, atol=1e-12)
