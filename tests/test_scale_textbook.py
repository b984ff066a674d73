"""Textbook problems scaled by eai680 scale, run, and checked against scipy.

Each problem file in patches/ is scaled into a patch, which must pass the checks, agree
with its [equations] statically and run without overload. Its labelled traces are then
compared with scipy's solve_ivp (rtol 1e-11) of the unscaled equations written out here
by hand, so the check shares no code with the scaler or the emulator. Tolerance:
TOL of each variable's full scale (its maximum): the emulator steps at rtol 1e-8 and
locates comparator switchings as events, so its error stays near 1e-7 of full scale
over these runs (measured: at most 1.1e-7, Van der Pol), and 1e-6 leaves room for the
solver path on another machine.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import eai680
from eai680.emulator.compile import build_model
from eai680.emulator.static import static_check
from eai680.scaling.scale import scale_file

TOL = 1e-6


def mass_spring(p):
    def f(t, y):
        x, v = y
        return [v, -(p["c"] * v + p["k"] * x) / p["m"]]
    return f, [p["x0"], 0.0], ["x", "v"], None


def van_der_pol(p):
    def f(t, y):
        x, v = y
        return [v, p["mu"] * p["w0"] * (1 - x * x) * v - p["w0"] ** 2 * x]
    return f, [p["x0"], 0.0], ["x", "v"], None


def draining_tank(p):
    def f(t, y):
        return [(p["q_in"] - p["k"] * math.sqrt(y[0])) / p["A_t"]]
    return f, [p["h0"]], ["h"], None


def dilution(p):
    def f(t, y):
        V, c = y
        return [p["q_f"], -p["q_f"] * c / V]
    return f, [p["V0"], p["c0"]], ["V", "c"], None


def relaxation(p):
    """dv/dt = -(Vs y + v)/tau, y the Schmitt trigger: +1 above +beta Vs, -1 below it."""
    def solve(t_eval):
        th = p["beta"] * p["Vs"]
        t0, v, y = 0.0, p["v0"], 1.0 if p["v0"] > 0 else -1.0
        ts, vs = [], []
        end = t_eval[-1]
        while t0 < end:
            target = -th if y > 0 else th

            def ev(t, s, target=target):
                return s[0] - target
            ev.terminal = True
            sol = solve_ivp(lambda t, s: [-(p["Vs"] * y + s[0]) / p["tau"]], (t0, end), [v],
                            events=ev, rtol=1e-11, atol=1e-12, dense_output=True)
            t1 = sol.t_events[0][0] if sol.t_events[0].size else end
            pick = (t_eval >= t0) & (t_eval <= t1)
            ts.append(t_eval[pick])
            vs.append(sol.sol(t_eval[pick])[0])
            t0, v, y = t1, target, -y
        t = np.concatenate(ts)
        _, idx = np.unique(t, return_index=True)
        return {"v": np.concatenate(vs)[idx]}
    return None, None, ["v"], solve


PROBLEMS = [
    ("mass_spring_damped", mass_spring, None),
    ("mass_spring_damped", mass_spring, "stiff"),
    ("van_der_pol", van_der_pol, None),
    ("relaxation_oscillator", relaxation, None),
    ("draining_tank", draining_tank, None),
    ("dilution", dilution, None),
]


@pytest.mark.parametrize("name, reference, case", PROBLEMS,
                         ids=[f"{n}-{c or 'base'}" for n, _, c in PROBLEMS])
def test_scaled_textbook_problem_matches_scipy(tmp_path, patches_dir, name, reference, case):
    sc = scale_file(str(patches_dir / f"{name}.problem"))
    assert not sc.impossible
    path = tmp_path / f"{name}.patch"
    path.write_text(sc.patch, encoding="utf-8")
    patch = eai680.load(str(path))
    model = build_model(patch, case)
    assert not [d for d in model.diagnostics if d.severity == "error"]
    res = static_check(model)
    assert res.equations and not res.failures
    run = eai680.run(model)
    assert run.overloads == [], run.overloads
    p = model.values.params
    f, y0, names, custom = reference(p)
    t = run.t
    if custom is not None:
        ref = custom(t)
    else:
        sol = solve_ivp(f, (0, t[-1]), y0, t_eval=t, rtol=1e-11, atol=1e-12, method="DOP853")
        ref = dict(zip(names, sol.y))
    scales = {n: abs(fac) for n, _, fac in model.label_columns()}
    for n in names:
        err = np.max(np.abs(run.trace(n) - ref[n])) / scales[n]
        assert err < TOL, (name, n, err)


def test_dilution_follows_the_closed_form(tmp_path, patches_dir):
    """c = c0 V0 / (V0 + q_f t): the division circuit against the exact answer."""
    sc = scale_file(str(patches_dir / "dilution.problem"))
    path = tmp_path / "d.patch"
    path.write_text(sc.patch, encoding="utf-8")
    assert " hg " in sc.patch and "division by V" in sc.patch
    run = eai680.run(str(path))
    exact = 50 * 2 / (2 + 0.4 * run.t)
    assert np.max(np.abs(run.trace("c") - exact)) / 60 < TOL


def test_relaxation_period_is_the_textbook_one(tmp_path, patches_dir):
    """Period 2 tau ln((1 + beta)/(1 - beta)) from the switching events of the run."""
    sc = scale_file(str(patches_dir / "relaxation_oscillator.problem"))
    path = tmp_path / "r.patch"
    path.write_text(sc.patch, encoding="utf-8")
    run = eai680.run(str(path))
    v = run.trace("v")
    up = np.where((v[:-1] < 0) & (v[1:] >= 0))[0]
    times = run.t[up] - v[up] * (run.t[up + 1] - run.t[up]) / (v[up + 1] - v[up])
    period = np.diff(times).mean()
    want = 2 * 1e-3 * math.log(1.5 / 0.5)
    assert period == pytest.approx(want, rel=1e-4)
