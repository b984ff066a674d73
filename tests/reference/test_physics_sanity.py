"""Sanity checks of the reference solution against answers worked out by hand.

Every check here could fail: steady states are solved in closed form from
the force balance and the flow balance, the small-signal response is
compared with the matrix exponential of the linearised equations, and the
integrator is compared with itself (other method, other sampling, mirrored
input).  Run from the checkout:  python -m pytest -q tests/reference
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from . import physics
from .physics import integrate, linkage_input, solve

# Appendix C parameter list (m = .065, G_a = .05, F1 = 17, F2 = 155.5, omega = 10)
APPC = dict(A=1.0, A_h=3.25e-5, B=0.20, C_d=0.61, F1=17.0, F2=155.5, G_a=0.05,
            G_m=4.0, L_t=5e-3, m=0.065, P_s=1500.0, V_o=7.0, beta_e=1e5,
            eps=0.05, gamma=45.0, rho=0.78e-4, omega=10.0, e_o=0.0,
            Xdot_c=1.5, X_total=0.5)
# Section 4.1 "normal" system, load condition B of Table 4.1
S41 = dict(APPC, m=0.13, G_a=0.14, omega=0.0, eps=0.05, F1=5.0, F2=47.0)

STATES = ("Y_c", "Ydot_c", "P_L", "e", "CTN")


def kv(p):
    return p["C_d"] * p["G_a"] / math.sqrt(p["rho"])


def kh(p):
    return math.sqrt(2.0 / p["rho"]) * p["C_d"] * p["A_h"]


def rel(a, b):
    """max |a - b| relative to max |b| (the scale of the trace)."""
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) /
                 max(float(np.max(np.abs(b))), 1e-300))


def steady_state(p, V):
    """Closed-form steady state with eps = 0 moving at constant V = Ydot_c:
    force balance  P_L A = B V + F1 + F2 V,
    flow balance   Q_L(e, P_L) = A V + L_t P_L + Q_h(P_L),
    solved for e (the sign of e is the sign of the flow the valve must pass)."""
    P = (p["B"] * V + p["F1"] + p["F2"] * V) / p["A"]
    Q = p["A"] * V + p["L_t"] * P + kh(p) * math.sqrt(abs(P)) * np.sign(P)
    s = float(np.sign(Q))
    e = Q / (kv(p) * math.sqrt(p["P_s"] - s * P)) + s * p["e_o"]
    return P, e, Q


# ---------------------------------------------------------------------------
# (1) steady ramp following
# ---------------------------------------------------------------------------

def test_no_load_ramp_steady_state():
    """F1 = F2 = 0, L_t = 0, A_h = 0, B = 0: P_L -> 0, Ydot_c -> Xdot_c and
    e -> A Xdot_c sqrt(rho) / (C_d G_a sqrt(P_s)).

    With the thesis oil volume and bulk modulus this undamped servo is
    unstable on the ramp (Routh: it needs Q_L/(2 P_s) > C_d G_a sqrt(P_s/rho)
    / (A G_m 2 beta_e / V_o)); a stiffer oil column (V_o = .7, beta_e = 2e5)
    and condition D's 6 in/s make it settle within .3 s."""
    p = dict(S41, F1=0.0, F2=0.0, eps=0.0, L_t=0.0, A_h=0.0, B=0.0,
             V_o=0.7, beta_e=2e5, Xdot_c=6.0, X_total=6.0)
    e_ss = p["A"] * p["Xdot_c"] * math.sqrt(p["rho"]) / (p["C_d"] * p["G_a"] * math.sqrt(p["P_s"]))
    t = np.linspace(0.4, 0.9, 11)
    r = solve(p, 1.0, t)
    assert np.max(np.abs(r["e"] / e_ss - 1.0)) < 1e-9
    assert np.max(np.abs(r["Ydot_c"] / p["Xdot_c"] - 1.0)) < 1e-9
    assert np.max(np.abs(r["P_L"])) < 1e-6
    assert np.max(np.abs(r["Q_L"] / (p["A"] * p["Xdot_c"]) - 1.0)) < 1e-9
    assert np.allclose(r["Y_c"], r["X_c"] - p["G_m"] * e_ss, rtol=0, atol=1e-11)
    assert not r["radicand_negative"]


@pytest.mark.parametrize("e_o", [0.0, 0.001])
def test_loaded_ramp_steady_state(e_o):
    """Condition B load, eps = 0, a 1 s ramp: while the ramp lasts Ydot_c =
    Xdot_c, P_L = (B + F2) Xdot_c/A + F1/A and the valve passes A Xdot_c +
    L_t P_L + Q_h(P_L) (with the overlap added to e)."""
    p = dict(S41, eps=0.0, X_total=1.5, e_o=e_o)
    P_ss, e_ss, Q_ss = steady_state(p, p["Xdot_c"])
    t = np.linspace(0.5, 0.95, 10)
    r = solve(p, 1.0, t)
    assert np.max(np.abs(r["P_L"] / P_ss - 1.0)) < 1e-9
    assert np.max(np.abs(r["e"] / e_ss - 1.0)) < 1e-9
    assert np.max(np.abs(r["Ydot_c"] / p["Xdot_c"] - 1.0)) < 1e-9
    assert np.max(np.abs(r["Q_L"] / Q_ss - 1.0)) < 1e-9
    assert np.max(np.abs(r["Q_h"] / (kh(p) * math.sqrt(P_ss)) - 1.0)) < 1e-9
    assert np.max(np.abs(r["F_dyn"] / (p["F1"] + p["F2"] * p["Xdot_c"]) - 1.0)) < 1e-9
    # criterion grows at |G_m e sin(gamma)| per second
    slope = np.diff(r["CTN"]) / np.diff(t)
    assert np.max(np.abs(slope / (p["G_m"] * e_ss * math.sin(math.radians(45.0))) - 1.0)) < 1e-8


# ---------------------------------------------------------------------------
# (2) constant load, input at rest: the valve stays open for the leakage
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["ramp_ended", "step", "overlap"])
def test_static_load_holds_with_open_valve(case):
    """F2 = eps = 0, input at rest: Ydot_c = 0, P_L = F1/A, and the spool stays
    open by e with Q_L(e, P_L) = L_t P_L + Q_h(P_L) > 0; Y_c = X_total - G_m e."""
    p = dict(S41, F1=17.0, F2=0.0, eps=0.0, X_total=0.15)
    if case == "step":
        p["step"] = 1
    if case == "overlap":
        p["e_o"] = 0.001
    P_ss, e_ss, Q_ss = steady_state(p, 0.0)
    assert abs(P_ss - 17.0) < 1e-12 and Q_ss > 0
    t = np.linspace(0.9, 1.0, 5)          # (the F2 = 0 transient decays by ~.85 s)
    r = solve(p, 1.0, t)
    assert np.max(np.abs(r["P_L"] / P_ss - 1.0)) < 1e-8
    assert np.max(np.abs(r["e"] / e_ss - 1.0)) < 1e-8
    assert np.max(np.abs(r["Ydot_c"])) < 1e-9
    assert np.max(np.abs(r["Q_L"] - (p["L_t"] * r["P_L"] + r["Q_h"]))) < 1e-9 * Q_ss
    assert np.allclose(r["Y_c"], p["X_total"] - p["G_m"] * e_ss, rtol=0, atol=1e-10)
    assert np.all(r["X_c"] == p["X_total"])


# ---------------------------------------------------------------------------
# (3) method against method, (4) sampling independence
# ---------------------------------------------------------------------------

def test_methods_agree_appendix_c():
    """DOP853 (explicit, default) and Radau (implicit, analytic Jacobian)
    agree to 1e-7 of each trace's range on the loaded Appendix C case."""
    t = np.linspace(0.0, 0.5, 501)
    a = solve(APPC, 0.5, t, method="DOP853")
    b = solve(APPC, 0.5, t, method="Radau")
    for k in STATES + ("Q_L", "Q_h", "F_dyn"):
        assert rel(a[k], b[k]) < 1e-7, k
    assert a["radicand_negative"] is False and b["radicand_negative"] is False


def test_methods_agree_overlap_retraction():
    """A run with many switchings (overlap, retraction, P_L sign changes):
    DOP853 against LSODA."""
    p = dict(APPC, e_o=0.001, Xdot_c=-1.5)
    t = np.linspace(0.0, 0.5, 501)
    a = solve(p, 0.5, t, method="DOP853")
    b = solve(p, 0.5, t, method="LSODA")
    for k in STATES:
        assert rel(a[k], b[k]) < 1e-7, k
    assert np.min(a["P_L"]) < 0 < np.max(a["P_L"])      # P_L = 0 really is crossed


def test_stiffness_windows_change_nothing(monkeypatch):
    """The DOP853 -> Radau (true Jacobian) windows, meant for P_L creeping at
    ~0 psi, forced here on every run after 50 steps: same answer."""
    t = np.linspace(0.0, 0.5, 201)
    a = solve(APPC, 0.5, t)
    monkeypatch.setattr(physics, "_STIFF_N", 50)
    monkeypatch.setattr(physics, "_STIFF_H", 1.0)
    monkeypatch.setattr(physics, "_STIFF_WINDOW", 0.02)
    b = solve(APPC, 0.5, t)
    assert integrate(APPC, 0.5)[1]["stiff_switches"] >= 5
    for k in STATES:
        assert rel(a[k], b[k]) < 1e-7, k


def test_tolerance_convergence_section_41():
    t = np.linspace(0.0, 0.5, 201)
    a = solve(S41, 0.5, t)
    b = solve(S41, 0.5, t, rtol=1e-13)
    for k in STATES:
        assert rel(a[k], b[k]) < 1e-8, k


def test_sampling_density_does_not_matter():
    coarse = np.linspace(0.0, 0.5, 11)
    fine = np.linspace(0.0, 0.5, 5001)
    a = solve(APPC, 0.5, coarse)
    b = solve(APPC, 0.5, fine)
    for k in STATES + ("X_c", "Q_L"):
        assert np.max(np.abs(a[k] - b[k][::500])) <= 1e-12 * np.max(np.abs(b[k])), k
    # arbitrary order and repeated times are fine too
    odd = np.array([0.5, 0.1, 0.3333333333333333, 0.1, 0.0])
    c = solve(APPC, 0.5, odd)
    d = solve(APPC, 0.5, np.sort(odd))
    assert np.allclose(c["Y_c"][np.argsort(odd, kind="stable")], d["Y_c"], rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------
# small-signal response against the linearised equations
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("forced", [False, True])
def test_small_signals_match_linear_model(forced):
    """Small signals (no hole, A_h = 0): the response must match the linear
    model integrated with the matrix exponential,
        Y' = V,   m V' = A P - B V - F_dyn,
        P' = (2 beta_e/V_o)(K_q (X - Y)/G_m - A V - L_t P),
        K_q = C_d G_a sqrt(P_s/rho)
    (the valve's pressure sensitivity is of relative size P_L/(2 P_s) ~ 1e-8).
    forced=False: a 1e-8 in step, F_dyn = F2 Ydot_c (eps = 0).
    forced=True:  the same step plus F_dyn = F1 (1 + eps sin(omega t)) with
    F1 = 1e-5 lb, eps = .5, omega = 300 rad/s (F2 = 0 keeps it time-invariant);
    sin(omega t) comes from an oscillator state, as on the analog computer."""
    d = 1e-8
    p = dict(S41, F1=0.0, eps=0.0, A_h=0.0, step=1, X_total=d, Xdot_c=0.0)
    if forced:
        p.update(F1=1e-5, F2=0.0, eps=0.5, omega=300.0)
    k = 2 * p["beta_e"] / p["V_o"]
    Kq = kv(p) * math.sqrt(p["P_s"])
    w = p["omega"]
    M = np.zeros((6, 6))                # z = (Y, V, P, sin wt, cos wt, 1)
    M[0, 1] = 1.0
    M[1, 1] = -(p["B"] + p["F2"]) / p["m"]
    M[1, 2] = p["A"] / p["m"]
    M[1, 3] = -p["F1"] * p["eps"] / p["m"]
    M[1, 5] = -p["F1"] / p["m"]
    M[2, 0] = -k * Kq / p["G_m"]
    M[2, 1] = -k * p["A"]
    M[2, 2] = -k * p["L_t"]
    M[2, 5] = k * Kq * d / p["G_m"]
    M[3, 4] = w
    M[4, 3] = -w
    z0 = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
    t = np.linspace(0.0, 0.1, 101)
    lin = np.array([expm(M * ti) @ z0 for ti in t]).T
    r = solve(p, 0.1, t, atol=[1e-21, 1e-19, 1e-16, 1e-22])
    assert rel(r["Y_c"], lin[0]) < 1e-6
    assert rel(r["Ydot_c"], lin[1]) < 1e-6
    assert rel(r["P_L"], lin[2]) < 1e-6
    if forced:
        # the load really acts: compare with the unforced response
        r0 = solve(dict(p, F1=0.0), 0.1, t, atol=[1e-21, 1e-19, 1e-16, 1e-22])
        assert rel(r["P_L"], r0["P_L"]) > 1e-3
    else:
        assert abs(r["Y_c"][-1] / d - 1.0) < 1e-3       # it has settled near the step


# ---------------------------------------------------------------------------
# symmetry, bookkeeping identities, flags and inputs
# ---------------------------------------------------------------------------

def test_retraction_mirrors_extension_without_static_load():
    """With F1 = 0 every term is odd in (X_c, Y_c, P_L): a retraction is the
    mirror image of the extension (F2 Ydot_c and the hole flow included)."""
    p = dict(S41, F1=0.0, omega=10.0, e_o=0.001)
    t = np.linspace(0.0, 0.3, 301)
    a = solve(p, 0.3, t)
    b = solve(dict(p, Xdot_c=-p["Xdot_c"]), 0.3, t)
    for k in ("X_c", "Y_c", "Ydot_c", "P_L", "e", "Q_L", "Q_h"):
        assert rel(-b[k], a[k]) < 1e-9, k
    assert rel(b["CTN"], a["CTN"]) < 1e-9
    assert rel(b["F_dyn"], -a["F_dyn"]) < 1e-9


def test_reported_flows_and_forces_integrate_to_the_states():
    """Trapezoid integrals of the reported right-hand sides reproduce the
    reported states (catches an output formula that differs from the one
    integrated)."""
    p = dict(APPC, e_o=0.0005)
    t = np.linspace(0.0, 0.5, 20001)
    r = solve(p, 0.5, t)

    def cum(f):
        return np.concatenate(([0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))))

    k = 2 * p["beta_e"] / p["V_o"]
    dP = k * (r["Q_L"] - p["A"] * r["Ydot_c"] - p["L_t"] * r["P_L"] - r["Q_h"])
    acc = (r["P_L"] * p["A"] - p["B"] * r["Ydot_c"] - r["F_dyn"]) / p["m"]
    ctn = np.abs(p["G_m"] * r["e"] * math.sin(math.radians(p["gamma"])))
    # (trapezoid error with dt = 25 us is ~1e-5 on these traces; a wrong
    # factor or sign in an output formula gives O(1))
    assert rel(cum(dP), r["P_L"]) < 1e-4
    assert rel(cum(acc), r["Ydot_c"]) < 1e-4
    assert rel(cum(r["Ydot_c"]), r["Y_c"]) < 1e-5
    assert rel(cum(ctn), r["CTN"]) < 1e-4
    assert np.all(r["Q_L"][np.abs(r["e"]) <= p["e_o"]] == 0.0)
    assert np.allclose(r["e"], (r["X_c"] - r["Y_c"]) / p["G_m"], rtol=0, atol=1e-15)


def test_criterion_gain_and_angle():
    t = np.linspace(0.0, 0.5, 51)
    a = solve(S41, 0.5, t)
    b = solve(dict(S41, G_ctn=8.0, unused_key=123.0), 0.5, t)
    c = solve(dict(S41, gamma=90.0), 0.5, t)
    assert rel(b["CTN"], 2.0 * a["CTN"]) < 1e-9
    assert rel(c["CTN"], math.sqrt(2.0) * a["CTN"]) < 1e-9
    for k in ("Y_c", "P_L"):                       # the criterion does not feed back
        assert rel(b[k], a[k]) < 1e-9 and rel(c[k], a[k]) < 1e-9


def test_radicand_flag():
    """A static load above P_s A cannot be held: the radicand P_s - P_L goes
    negative (flag), the valve passes nothing there, and the piston is
    pushed back."""
    t = np.linspace(0.0, 0.2, 201)
    r = solve(dict(S41, F1=2000.0), 0.2, t)
    assert r["radicand_negative"] is True
    assert r["P_L"].max() > S41["P_s"]
    assert np.all(r["Q_L"][r["P_L"] > S41["P_s"]] == 0.0)
    assert r["Y_c"][-1] < 0 and r["Ydot_c"][-1] < 0
    assert solve(S41, 0.2, t)["radicand_negative"] is False


def test_nothing_moves_without_input_or_load():
    t = np.linspace(0.0, 0.5, 11)
    r = solve(dict(S41, F1=0.0, F2=0.0, Xdot_c=0.0), 0.5, t)
    for k in STATES + ("Q_L", "Q_h", "F_dyn", "X_c"):
        assert np.all(r[k] == 0.0), k


def test_linkage_inputs():
    t = np.array([0.0, 0.1, 1 / 3, 0.4, 0.5, 2 / 3, 0.7, 1.0])
    ramp = linkage_input(APPC, t)
    assert np.allclose(ramp, np.minimum(1.5 * t, 0.5), rtol=0, atol=1e-15)
    retr = linkage_input(dict(APPC, Xdot_c=-1.5), t)
    assert np.allclose(retr, -np.minimum(1.5 * t, 0.5), rtol=0, atol=1e-15)
    step = linkage_input(dict(APPC, step=1), t)
    assert step[0] == 0.0 and np.all(step[1:] == 0.5)
    saw = linkage_input(dict(APPC, sawtooth=1), t)
    tri = np.where((t % (2 / 3)) <= 1 / 3, 1.5 * (t % (2 / 3)), 0.5 - 1.5 * ((t % (2 / 3)) - 1 / 3))
    assert np.allclose(saw, tri, rtol=0, atol=1e-14)
    # the solver's X_c is the same function, and the ramp end is a located corner
    r = solve(dict(APPC, sawtooth=1), 1.0, t)
    assert np.allclose(r["X_c"], tri, rtol=0, atol=1e-14)
