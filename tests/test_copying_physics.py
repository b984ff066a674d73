"""The Fig. A3-1 patch against an independent solution of the unscaled equations.

tests/reference/physics.py integrates equations 3.9-3.18 in problem units with scipy
(tight tolerance, every kink and input corner located), sharing no code with the
emulator. The emulator's traces, unscaled through their labels, must agree.

Tolerance: 1e-6 of each variable's full scale (its computer-variable scale), at the
default solver setting (rtol 1e-8). Measured differences are 1e-10..1e-7 FS
(docs/ACCURACY.md); a modelling error (a wrong pot, gain or sign) moves a variable by
more than 1e-3 FS, so 1e-6 separates them by three orders of magnitude either way.
With rtol 1e-6 the solver error grows about 100 times, so the tolerance is 1e-4 FS.
Q_h = k*sqrt(|P_L|) sgn P_L is ill-conditioned where P_L passes through 0 (its slope is
infinite there): a 2e-5 psi difference in P_L near 0 becomes ~3e-6 FS in Q_h, so Q_h
gets 10 times the tolerance of the other variables.
"""
from __future__ import annotations

import numpy as np
import pytest

import eai680
from reference import physics

PATCH = "patches/copying_system.patch"
VARIABLES = ("e", "Y_c", "Ydot_c", "P_L", "Q_L", "Q_h", "F_dyn", "CTN", "X_c")
# full scale of each trace: the scale parameter of its computer variable
SCALES = {"e": "s_e", "Y_c": "s_X", "X_c": "s_X", "Ydot_c": "s_Yd", "P_L": "s_PL",
          "Q_L": "s_Q", "Q_h": "s_Qh", "F_dyn": "s_F", "CTN": "s_CTN"}

QH_FACTOR = 10.0  # see the module docstring: sqrt near P_L = 0

CASES = [
    ("B-extension", {}),                                   # extension
    ("B-retraction", {}),                                  # retraction
    ("B-retraction", {"e_o": 0.001}),                      # overlap (Fig. 4-6)
    ("B-extension", {"e_o": 0.001, "omega": 300, "eps": 0.4}),  # overlap + fluctuating force
    ("appendix-c", {}),                                    # App. C list, omega = 10
    ("C-retraction", {"omega": 300}),                      # heavy load aiding the motion
    ("D-sawtooth-rescaled", {}),                           # reversals at 6 in/s
    ("step-noload", {}),                                   # .06 in step, no load
    ("step-A", {"P_s": 500}),                              # .03 in step under load
    ("noload-ramp", {}),
    ("noload-ramp", {"P_s": 1000}),   # at rest P_L within 1e-12 MU of 0: the implicit steps
                                      # overshot across it (solver._overshoots)
]


def _compare(case, extra, rtol_setting=None, tol=1e-6):
    settings = dict(extra)
    if rtol_setting is not None:
        settings.update({"rtol": rtol_setting, "atol": rtol_setting * 1e-2})
    r = eai680.run(PATCH, case=case, set=settings)
    p = r.model.values.params
    ref = physics.solve(dict(p), float(r.t[-1]), r.t)
    # a step is applied at t = 0+: the emulator's t = 0 row already holds it, the
    # reference's does not, so compare from the first sample after 0
    first = 1 if p["step"] else 0
    worst = {}
    for name in VARIABLES:
        fs = p[SCALES[name]]
        diff = np.max(np.abs(r.trace(name)[first:] - ref[name][first:])) / fs
        worst[name] = diff / (QH_FACTOR if name == "Q_h" else 1.0)
    assert not ref["radicand_negative"]
    bad = {k: v for k, v in worst.items() if not v <= tol}
    assert not bad, f"{case} {extra}: differences / full scale above {tol:g}: {bad}"
    return worst, r


@pytest.mark.parametrize("case,extra", CASES, ids=[f"{c}{'-' + '-'.join(f'{k}{v}' for k, v in e.items()) if e else ''}" for c, e in CASES])
def test_emulator_matches_unscaled_physics(case, extra):
    _compare(case, extra)


@pytest.mark.parametrize("rtol,tol", [(1e-6, 1e-4), (1e-10, 1e-7)])
def test_agreement_follows_solver_tolerance(rtol, tol):
    worst, _ = _compare("B-retraction", {"e_o": 0.001, "omega": 300}, rtol_setting=rtol,
                        tol=tol)
    assert max(worst.values()) > 0  # the two solutions are genuinely independent


# (steps, dips) the no-load cases took on explicit steps alone (noload-ramp also 247
# rejected steps, step-noload 311), and the bound of Q_h's difference from the physics
NO_LOAD = {"noload-ramp": (1395, 320), "step-noload": (1429, 157)}
NO_LOAD_QH = 2e-6   # full scale; explicit steps alone: 2.8e-6 and 2.6e-6, now 1.2e-6, 1.3e-6


@pytest.mark.parametrize("case", list(NO_LOAD))
def test_no_load_stiffness_takes_implicit_steps(case):
    """With no load the hole flow k sqrt|P_L| holds P_L near 0, pulling with an infinite
    slope: explicit steps were held near 0.003 s by stability there, their interpolants
    dipping across P_L = 0 at almost every step. The run detects the stiffness and takes
    RODAS4 steps (noload-ramp: 765 steps, 3 dips; step-noload: 1,221 and 2), and Q_h,
    the variable the stiffness touched, moves closer to the physics."""
    worst, r = _compare(case, {})
    st = r.result.stats
    steps, dips = NO_LOAD[case]
    assert st["steps"] <= 0.92 * steps and st["dips"] <= dips / 10
    assert st["implicit_steps"] > 0
    assert worst["Q_h"] * QH_FACTOR <= NO_LOAD_QH


@pytest.mark.parametrize("case,until", [("B-extension", 0.4), ("step-A", 0.2),
                                        ("C-retraction", None)])
def test_loaded_cases_stay_on_explicit_steps(case, until):
    """A load damps the piston and keeps P_L off 0: no implicit step. C-retraction is
    mildly stiff (its explicit stability limit, 0.43 s, is near max_step, 0.5 s), too
    little for implicit steps to pay (solver.IMPLICIT_GAIN)."""
    r = eai680.run(PATCH, case=case, until=until)
    assert r.result.stats.get("implicit_steps", 0) == 0


def test_appendix_c_scaling_overloads_the_spool_error_amplifier():
    """PERFORMANCE.md: App. C's list drives [e/.020] to ~1.16 MU for ~0.23 s."""
    r = eai680.run(PATCH, case="appendix-c")
    by_id = {o.element: o for o in r.overloads}
    o = by_id["A012"]
    assert o.label == "[e/s_e]"
    assert o.peak_MU == pytest.approx(1.157, abs=0.002)
    assert o.time_over == pytest.approx(0.2264, abs=0.001)
    # the crossing is located: [e/.020] is exactly 1 MU at first_T
    t = r.t
    e = r.mu("A012")
    i = np.searchsorted(t, o.first_t)
    assert e[i - 1] < 1.0 <= e[i]
    assert o.first_T == pytest.approx(o.first_t * 100)
    rescaled = eai680.run(PATCH, case="appendix-c-rescaled")
    assert rescaled.overloads == []
    np.testing.assert_allclose(rescaled.trace("e"), r.trace("e"), atol=1e-9)


def test_every_case_runs_and_rescaled_variants_do_not_overload():
    patch = eai680.load(PATCH)
    overloaded = {}
    for case in patch.cases:
        r = eai680.run(patch, case=case)
        overloaded[case] = sorted(o.element for o in r.overloads)
    assert overloaded["appendix-c"] == ["A011", "A012", "A016", "A036"]
    assert overloaded["C-extension"] == ["A004"]
    assert overloaded["D-sawtooth"] == ["A042", "M03"]
    for case in ("appendix-c-rescaled", "C-extension-rescaled", "D-sawtooth-rescaled",
                 "B-extension", "step-noload"):
        assert overloaded[case] == [], case


def test_default_case_is_b_extension():
    r = eai680.run(PATCH)
    assert r.model.values.case == "B-extension"


def test_time_scale_changes_computer_time_only():
    """B_s enters every integrator pot; problem-time traces must not depend on it.

    Tolerance 1e-7 FS: both runs are integrated to rtol 1e-8 in their own computer time.
    """
    a = eai680.run(PATCH, case="B-retraction", set={"e_o": 0.001})
    b = eai680.run(PATCH, case="B-retraction", set={"e_o": 0.001, "B_s": 200})
    assert b.T[-1] == pytest.approx(2 * a.T[-1])
    np.testing.assert_allclose(a.t, b.t, rtol=1e-12)
    p = a.model.values.params
    for name in ("e", "Y_c", "P_L", "CTN"):
        fs = p[SCALES[name]]
        assert np.max(np.abs(a.trace(name) - b.trace(name))) / fs < 1e-7, name
