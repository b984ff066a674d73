"""Independent reference solution of the UNSCALED copying-system equations.

This module is a yardstick for the emulator's test suite.  It deliberately
shares no code with the package ``eai680`` (nothing from it is imported) and
works directly in problem units (in, lb, s, psi) and problem time t (seconds).

Equations (thesis Chapter 3 / Appendix C, with the readings of ERRATA.md):

    X_c(t)   linkage input: ramp (default), step or triangle ("sawtooth")
    e        = (X_c - Y_c) / G_m                                   (3.14)
    e_eff    = e - e_o (e > e_o),  e + e_o (e < -e_o),  0 otherwise (3.10)
    Q_L      = C_d G_a e_eff / sqrt(rho) * sqrt(P_s - sgn(e) P_L)  (3.9)
               (a negative radicand gives Q_L = 0 and sets the flag
               ``radicand_negative``)
    Q_h      = sqrt(2/rho) C_d A_h sqrt(|P_L|) sgn(P_L)            (3.13)
    F_dyn    = (F1 + F2 Ydot_c)(1 + eps sin(omega t))              (3.18)
    m Yddot  = P_L A - B Ydot_c - F_dyn                            (3.15)
    dP_L/dt  = (2 beta_e / V_o)(Q_L - A Ydot_c - L_t P_L - Q_h)    (3.12)
    dCTN/dt  = |G_ctn e sin(gamma)|

All states (Y_c, Ydot_c, P_L, CTN) are 0 at t = 0 and the load acts from
t = 0.

Numerical method
----------------
The right-hand side is continuous everywhere but not smooth: its derivative
jumps where e = 0 (sgn e in the radicand, |e| in the criterion), where
e = +/-e_o (dead zone), where the radicand P_s - sgn(e) P_L crosses 0 and at
the corners of the input X_c(t); sqrt|P_L| (hole) and sqrt(radicand) have
an infinite slope where their argument is 0.  The integration is piecewise:

* it is split at the input corners (ramp end, triangle corners), each piece
  having X_c(t) = X_a + r (t - t_a) exactly;
* inside a piece the branch of every switch (sign of e, valve region, valve
  cut off by a negative radicand) is FROZEN, so the right-hand side the
  solver sees is the smooth continuation of the current branch and no step
  straddles a kink.  Terminal events locate the switching surfaces (brentq
  on the step's interpolant, ~1 ulp in t) and the integration restarts
  there with the new branch;
* a surface crossed and re-crossed inside ONE step is invisible to events
  (sign test at step ends only) and would leave the wrong branch frozen
  for that step.  Every step is therefore checked at 3 interior points;
  a step whose indicator dips below -1e-12 in (-1e-9 psi) is redone with
  max_step = 1/8 of it (``info["retries"]``);
* P_L = 0 is a terminal event too (Q_h itself uses the true odd function
  sgn(P) sqrt|P|, continuous, so there is no branch to freeze), with
  hysteresis: after a crossing it re-arms only once |P_L| > 1e-4 psi, or a
  P_L creeping through 0 at the noise level would restart thousands of
  times;
* event functions are  s*g + 1e-300  with direction -1 (s = sign of g on
  the branch), masked to |g| for 1e-13 s after a restart: an indicator
  that is identically 0 never fires, and a restart on its own surface can
  neither re-fire nor return a spurious root one ulp later.  Consecutive
  zero-length segments are counted and escaped (``info["nudges"]``), and
  the number of segments is capped, so nothing can loop forever.

Methods.  Default DOP853 (explicit, order 8).  Its dense output is ~10x less
accurate than its step points, so every sample and every restart state is
computed by one fresh DOP853 step from the start of the accepted step that
contains it (see ``_refined``): samples are then as accurate as step points
and independent of which other samples were requested.  Where P_L creeps
at ~0 psi (closed valve, no load, large hole) or sits at P_s, the sqrt
terms make the P_L equation stiff; a monitor then hands the next 50 ms to
Radau with the true Jacobian (see ``_make_stiffness_monitor``).
method="Radau" (analytic Jacobian, |P_L| and the radicand floored at
1e-2 psi in it) and method="LSODA" are cross-checks; both can be very slow
in the creeping regime.  Measured at rtol = 1e-10 against DOP853 at
rtol = 1e-13 on the Appendix C and Section 4.1 sets and ~200 variants
(step, triangle, retraction, overlap, no load, radicand < 0, unstable
limit cycles): DOP853 <= ~1e-8 (typ. 1e-9) of each trace's range, Radau
~1e-10..6e-8, LSODA ~1e-9..3e-8 (worse in creeping).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["solve", "integrate", "linkage_input", "REQUIRED_KEYS"]

REQUIRED_KEYS = (
    "A", "A_h", "B", "C_d", "F1", "F2", "G_a", "G_m", "L_t", "m", "P_s",
    "V_o", "beta_e", "eps", "gamma", "rho", "omega", "e_o", "Xdot_c",
    "X_total",
)

_TINY = 1e-300            # bias of every event function (see module doc)
_PJ = 1e-2                # [psi] floor of |P_L| and of the radicand in the Jacobian:
                          # the true d sqrt(x)/dx is infinite at x = 0, and an
                          # implicit method fed that "stiffness" pins the state to
                          # the singular point and filters out its own error
                          # estimate (seen: P_L stuck at exactly P_s under Radau)
_PJ_STIFF = 1e-14         # [psi] the same floor inside a stiffness window (true Jacobian)
_STIFF_N = 1000            # stiffness monitor: this many DOP853 steps ...
_STIFF_H = 2e-5            # [s] ... at a mean step below this -> Radau window
_STIFF_WINDOW = 0.05       # [s] length of a Radau window
_CHECK_FRACS = np.array([0.25, 0.5, 0.75])   # interior points checked per step
_MASK = 1e-13            # [s, relative to max(1, t)] event mask after a restart
_P_ARM = 1e-4            # [psi] re-arming level of the P_L = 0 event
_THR_IN = 1e-12           # [in]  depth of a missed e-surface crossing that triggers a redo
_THR_PSI = 1e-9           # [psi] same for the radicand surface
_JAC_METHODS = ("Radau", "BDF", "LSODA")
DEFAULT_METHOD = "DOP853"
_MAX_SEGMENTS = 200_000   # hard stop: never loop forever
_MAX_ZERO_PROGRESS = 8    # consecutive zero-length segments before nudging

DEFAULT_ATOL = (1e-13, 1e-11, 1e-8, 1e-14)   # Y_c [in], Ydot_c [in/s], P_L [psi], CTN [in s]


def _sgn(x: float) -> int:
    return (x > 0) - (x < 0)


# ---------------------------------------------------------------------------
# parameters and input
# ---------------------------------------------------------------------------

class _Par:
    """Plain float copy of the parameters, plus derived constants."""

    def __init__(self, params: dict):
        missing = [k for k in REQUIRED_KEYS if k not in params]
        if missing:
            raise KeyError(f"missing parameters: {missing}")
        g = {k: float(params[k]) for k in REQUIRED_KEYS}
        self.__dict__.update(g)
        self.G_ctn = float(params.get("G_ctn", g["G_m"]))
        self.step = bool(int(params.get("step", 0)))
        self.sawtooth = bool(int(params.get("sawtooth", 0)))
        if self.step and self.sawtooth:
            raise ValueError("step=1 and sawtooth=1 are exclusive")
        if self.m <= 0 or self.V_o <= 0 or self.beta_e <= 0 or self.rho <= 0:
            raise ValueError("m, V_o, beta_e and rho must be > 0")
        if self.G_m == 0:
            raise ValueError("G_m must be non-zero")
        if self.e_o < 0:
            raise ValueError("e_o must be >= 0")
        if self.X_total < 0:
            raise ValueError("X_total must be >= 0 (the sign comes from Xdot_c)")
        # derived constants
        self.Kv = self.C_d * self.G_a / math.sqrt(self.rho)          # Q_L = Kv e_eff sqrt(rad)
        self.Kh = math.sqrt(2.0 / self.rho) * self.C_d * self.A_h    # Q_h = Kh sqrt|P| sgn P
        self.k = 2.0 * self.beta_e / self.V_o
        self.gc = abs(self.G_ctn * math.sin(math.radians(self.gamma)))


def _pieces(p: _Par, t_end: float):
    """Input X_c(t) as a list of exact linear pieces (t_a, t_b, X_a, rate).

    Each piece holds X_c(t) = X_a + rate*(t - t_a) for t_a <= t <= t_b.
    A last piece shorter than 1e-12 t_end (a corner at t_end up to
    round-off) is merged into the one before.
    """
    out = _raw_pieces(p, t_end)
    while len(out) > 1 and out[-1][1] - out[-1][0] <= 1e-12 * t_end:
        last = out.pop()
        ta, _, Xa, r = out.pop()
        out.append((ta, last[1], Xa, r))
    return out


def _raw_pieces(p: _Par, t_end: float):
    xd, xt = p.Xdot_c, p.X_total
    if p.step:
        s = -1.0 if xd < 0 else 1.0
        return [(0.0, t_end, s * xt, 0.0)]
    if xd == 0.0 or xt == 0.0:
        return [(0.0, t_end, 0.0, 0.0)]
    s = 1.0 if xd > 0 else -1.0
    r = abs(xd)
    T = xt / r                              # duration of one ramp
    if not p.sawtooth:
        if T >= t_end:
            return [(0.0, t_end, 0.0, s * r)]
        # (a ramp end within round-off of t_end is merged by _pieces)
        return [(0.0, T, 0.0, s * r), (T, t_end, s * xt, 0.0)]
    out = []
    kk = 0
    while kk * T < t_end:
        ta = kk * T
        tb = min((kk + 1) * T, t_end)
        if kk % 2 == 0:
            out.append((ta, tb, 0.0, s * r))        # rising 0 -> X_total
        else:
            out.append((ta, tb, s * xt, -s * r))    # falling X_total -> 0
        kk += 1
        if kk > 10_000_000:
            raise ValueError("too many triangle corners")
    return out


def linkage_input(params: dict, t) -> np.ndarray:
    """X_c(t) of the definition (vectorised).

    ramp:     sgn(Xdot_c) min(|Xdot_c| t, X_total)
    step:     +/-X_total for t > 0 (0 at t = 0 exactly; + when Xdot_c >= 0)
    sawtooth: triangle of slope |Xdot_c| between 0 and X_total, corners at
              k X_total/|Xdot_c|, sign of Xdot_c (a retraction triangle
              goes from 0 to -X_total).
    """
    p = _Par(params)
    t = np.asarray(t, dtype=float)
    xd, xt = p.Xdot_c, p.X_total
    if p.step:
        s = -1.0 if xd < 0 else 1.0
        return np.where(t > 0, s * xt, 0.0)
    if xd == 0.0 or xt == 0.0:
        return np.zeros_like(t)
    s = 1.0 if xd > 0 else -1.0
    r = abs(xd)
    if not p.sawtooth:
        return s * np.minimum(r * t, xt)
    T = xt / r
    kk = np.floor(t / T)
    tau = t - kk * T
    rising = (kk % 2) == 0
    return s * np.where(rising, r * tau, xt - r * tau)


# ---------------------------------------------------------------------------
# branch (mode) bookkeeping
# ---------------------------------------------------------------------------
#
# mode = (se, q, cav, sp)
#   se  : +1/-1, sign of e (radicand sgn e, criterion |e|)
#   q   : valve region, +1 (e > e_o), 0 (|e| < e_o), -1 (e < -e_o);
#         when e_o == 0 the region is tied to se (q == se)
#   cav : 1 when the radicand P_s - se*P_L is negative (Q_L = 0)
#   sp  : +1/-1, sign of P_L (only drives the P_L = 0 event), or 0 while
#         the P_L = 0 event is disarmed: after a zero crossing (and at
#         t = 0, where P_L = 0) the P_L = 0 event is re-armed only once
#         |P_L| has reached _P_ARM.  Without this hysteresis a P_L that
#         creeps through 0 at the 1e-8 psi noise level (no-load settling,
#         where the sqrt|P_L| hole flow dominates) produces thousands of
#         meaningless restarts.
#
# An indicator is (name, g) with g(e, P_L) > 0 while the branch holds; the
# same lambdas work on floats (events) and on numpy arrays (step checks).

def _indicators(p: _Par, mode):
    se, q, cav, sp = mode
    eo = p.e_o
    ind = []
    ind.append(("se", lambda e, P: se * e))
    if eo > 0.0:
        if q == 1:
            ind.append(("q+0", lambda e, P: e - eo))          # leaves e > e_o
        elif q == -1:
            ind.append(("q-0", lambda e, P: -(e + eo)))       # leaves e < -e_o
        else:
            ind.append(("q0+", lambda e, P: eo - e))          # reaches +e_o
            ind.append(("q0-", lambda e, P: e + eo))          # reaches -e_o
    rad_sign = -1.0 if cav else 1.0
    ind.append(("cav", lambda e, P: rad_sign * (p.P_s - se * P)))
    if sp:
        ind.append(("sp", lambda e, P: sp * P))
    else:
        ind.append(("arm", lambda e, P: _P_ARM - abs(P)))
    return ind


def _apply(p: _Par, mode, name, P):
    """Mode after the indicator `name` crossed zero (P: P_L there)."""
    se, q, cav, sp = mode
    if name == "se":
        se = -se
        if p.e_o == 0.0:
            q = se
    elif name == "q+0" or name == "q-0":
        q = 0
    elif name == "q0+":
        q = 1
    elif name == "q0-":
        q = -1
    elif name == "cav":
        cav = 1 - cav
    elif name == "sp":
        sp = 0                                    # P_L = 0 crossed: disarm
    elif name == "arm":
        sp = 1 if P > 0 else -1                   # |P_L| = _P_ARM: arm
    return (se, q, cav, sp)


def _initial_mode(p: _Par, X0: float, rate: float):
    """Branches at t = 0 (all states 0).  Where an indicator is exactly 0 at
    t = 0 the branch is the side the trajectory leaves to, from the lowest
    non-vanishing time derivative (worked out by hand for the zero state)."""
    F0 = p.F1                                     # F_dyn(0) = F1 (sin 0 = 0)
    e0 = X0 / p.G_m
    if e0 != 0.0:
        se = _sgn(e0)
    elif rate != 0.0:
        se = _sgn(rate)                           # e' = (Xdot - V)/G_m, V = 0
    elif F0 != 0.0:
        se = _sgn(F0)                             # e'' = -V'/G_m = F/(m G_m)
    else:
        se = 1
    if p.e_o == 0.0:
        q = se
    elif e0 > p.e_o:
        q = 1
    elif e0 < -p.e_o:
        q = -1
    else:
        q = 0
    cav = 1 if p.P_s < 0.0 else 0                 # radicand is P_s at P_L = 0
    sp = 0                                        # P_L(0) = 0: event disarmed
    return (se, q, cav, sp)


# ---------------------------------------------------------------------------
# frozen-branch right-hand side and Jacobian
# ---------------------------------------------------------------------------

def _make_rhs(p: _Par, mode, Xa: float, ta: float, rate: float, pj: float = None):
    """Frozen-branch f(t, y), its Jacobian, and a vectorised f.  pj is the
    floor of |P_L| and of the radicand in the Jacobian (default _PJ)."""
    if pj is None:
        pj = _PJ
    se, q, cav, sp = mode
    A, B, m, F1, F2, eps, om = p.A, p.B, p.m, p.F1, p.F2, p.eps, p.omega
    Gm, eo, Ps, Kv, Kh, k, Lt, gc = p.G_m, p.e_o, p.P_s, p.Kv, p.Kh, p.k, p.L_t, p.gc
    open_ = (q != 0) and not cav
    shift = q * eo                    # e_eff = e - q e_o on an open branch
    sqrt, sin, fabs = math.sqrt, math.sin, math.fabs

    def rhs(t, y):
        Y, V, P, _ = y.tolist()
        e = (Xa + rate * (t - ta) - Y) / Gm
        if open_:
            rad = Ps - se * P
            QL = Kv * (e - shift) * sqrt(rad if rad > 0.0 else 0.0)
        else:
            QL = 0.0
        Qh = Kh * sqrt(fabs(P)) * ((P > 0.0) - (P < 0.0))
        phi = 1.0 + eps * sin(om * t)
        return np.array((
            V,
            (P * A - B * V - (F1 + F2 * V) * phi) / m,
            k * (QL - A * V - Lt * P - Qh),
            gc * se * e,
        ))

    def jac(t, y):
        Y, V, P, _ = y.tolist()
        e = (Xa + rate * (t - ta) - Y) / Gm
        dQdY = dQdP = 0.0
        if open_:
            rad = Ps - se * P
            sr = sqrt(rad if rad > pj else pj)
            dQdY = -Kv * sr / Gm
            dQdP = -Kv * (e - shift) * se / (2.0 * sr)
        aP = fabs(P)
        dQh = Kh / (2.0 * sqrt(aP if aP > pj else pj))
        phi = 1.0 + eps * sin(om * t)
        J = np.zeros((4, 4))
        J[0, 1] = 1.0
        J[1, 1] = -(B + F2 * phi) / m
        J[1, 2] = A / m
        J[2, 0] = k * dQdY
        J[2, 1] = -k * A
        J[2, 2] = k * (dQdP - Lt - dQh)
        J[3, 0] = -gc * se / Gm
        return J

    def rhs_vec(t, y):
        """rhs for many (t, y) at once: t (n,), y (4, n) -> (4, n)."""
        Y, V, P = y[0], y[1], y[2]
        e = (Xa + rate * (t - ta) - Y) / Gm
        if open_:
            rad = Ps - se * P
            QL = Kv * (e - shift) * np.sqrt(np.maximum(rad, 0.0))
        else:
            QL = 0.0
        Qh = Kh * np.sqrt(np.abs(P)) * np.sign(P)
        phi = 1.0 + eps * np.sin(om * t)
        return np.stack((
            V,
            (P * A - B * V - (F1 + F2 * V) * phi) / m,
            k * (QL - A * V - Lt * P - Qh),
            gc * se * e,
        ))

    return rhs, jac, rhs_vec


# ---------------------------------------------------------------------------
# exact sampling for DOP853
# ---------------------------------------------------------------------------
#
# The 7th-order dense output of DOP853 is about ten times less accurate than
# the solution at the solver's own step points.  For DOP853 every sample
# (and every event state used as a restart point) is therefore computed by
# one fresh DOP853 step of length t - t_i from the start t_i of the accepted
# step containing t, with the frozen right-hand side of that step.  That
# step is shorter than the accepted one, so its local error is smaller, and
# the sample is as accurate as the step points; it also makes every sample
# independent of which other samples were requested.

try:                                   # private but stable since scipy 1.4
    from scipy.integrate._ivp import dop853_coefficients as _D853
    _RK_NS = int(_D853.N_STAGES)
    _RK_A = np.array(_D853.A[:_RK_NS, :_RK_NS], dtype=float)
    _RK_B = np.array(_D853.B, dtype=float)
    _RK_C = np.array(_D853.C[:_RK_NS], dtype=float)
except Exception:                      # pragma: no cover - fall back to dense output
    _RK_A = None


def _rk_step_vec(fvec, t, y, h):
    """One DOP853 step (8th-order solution) for many start points at once."""
    K = np.empty((_RK_NS,) + y.shape)
    K[0] = fvec(t, y)
    for s in range(1, _RK_NS):
        dy = np.tensordot(_RK_A[s, :s], K[:s], axes=(0, 0)) * h
        K[s] = fvec(t + _RK_C[s] * h, y + dy)
    return y + h * np.tensordot(_RK_B, K, axes=(0, 0))


def _refined(sol, fvec, tt):
    """Solution of one DOP853 solve_ivp run at times tt (within its span)."""
    tt = np.atleast_1d(np.asarray(tt, dtype=float))
    ts = np.asarray(sol.ts)
    i = np.clip(np.searchsorted(ts, tt, side="left") - 1, 0, ts.size - 2)
    y0 = np.stack([sol.interpolants[k].y_old for k in i], axis=1)
    return _rk_step_vec(fvec, ts[i], y0, tt - ts[i])


def _make_events(p: _Par, mode, Xa, ta, rate, t0):
    """Terminal event functions  s*g + tiny  (direction -1) of the branch.

    Within _MASK of the restart time t0 the function returns |g| + tiny:
    the branch holds there by construction (the surface just crossed sits
    at t0 up to a few ulps, and g may have either sign there), so the root
    finder can neither return a spurious root at t0 + 1 ulp nor get an
    inconsistent bracket from solvers whose interpolant does not reproduce
    the step's start point exactly (LSODA).  A genuine re-crossing less
    than _MASK after t0 is a graze of no consequence."""
    Gm = p.G_m
    tm = t0 + _MASK * max(1.0, abs(t0))
    evs, names = [], []
    for name, g in _indicators(p, mode):
        def ev(t, y, g=g):
            v = g((Xa + rate * (t - ta) - float(y[0])) / Gm, float(y[2]))
            return (v if t > tm else abs(v)) + _TINY
        ev.terminal = True
        ev.direction = -1.0
        evs.append(ev)
        names.append(name)
    return evs, names


def _violation(p: _Par, mode, sol, Xa, ta, rate):
    """Index of the first solver step inside which a branch indicator went
    clearly negative although no event was detected at the step ends (a
    surface crossed twice within one step), or None.

    'sp'/'arm' are not checked: Q_h is not frozen, so a missed sign change
    of P_L only costs the courtesy restart, never a wrong branch."""
    ts = np.asarray(sol.ts)
    if ts.size < 2:
        return None
    h = np.diff(ts)
    tt = (ts[:-1, None] + _CHECK_FRACS[None, :] * h[:, None]).ravel()
    yy = sol(tt)
    e = (Xa + rate * (tt - ta) - yy[0]) / p.G_m
    P = yy[2]
    bad = np.zeros(tt.size, dtype=bool)
    for name, g in _indicators(p, mode):
        if name == "sp" or name == "arm":
            continue
        thr = _THR_PSI if name == "cav" else _THR_IN
        bad |= g(e, P) < -thr
    if not bad.any():
        return None
    return int(np.argmax(bad) // _CHECK_FRACS.size)


def _reconcile(p: _Par, mode, t, y, Xa, ta, rate, skip=()):
    """After a restart, flip any branch whose indicator is already negative
    (two surfaces crossed in the same instant).  Indicators in `skip` (the
    one that just fired) are trusted."""
    e = (Xa + rate * (t - ta) - y[0]) / p.G_m
    for _ in range(8):
        changed = False
        for name, g in _indicators(p, mode):
            if name in skip:
                continue
            if g(e, y[2]) + _TINY < 0.0:
                mode = _apply(p, mode, name, float(y[2]))
                skip = tuple(skip) + (_counterpart(name),)
                changed = True
                break
        if not changed:
            return mode
    return mode


def _counterpart(name):
    return {"q+0": "q0+", "q-0": "q0-", "q0+": "q+0", "q0-": "q-0"}.get(name, name)


# ---------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------

class _Segment:
    __slots__ = ("t0", "t1", "sol", "y1", "fvec")

    def __init__(self, t0, t1, sol, y1, fvec=None):
        self.t0, self.t1, self.sol, self.y1 = t0, t1, sol, y1
        self.fvec = fvec          # set when samples are refined (DOP853)

    def at(self, tt):
        """States (4, n) at times tt in [t0, t1]."""
        tt = np.clip(np.asarray(tt, dtype=float), self.t0, self.t1)
        if self.sol is None or self.t1 <= self.t0:
            return np.repeat(self.y1[:, None], tt.size, axis=1)
        if self.fvec is not None:
            vals = _refined(self.sol, self.fvec, tt)
        else:
            vals = np.atleast_2d(self.sol(tt))
            if vals.shape[0] != 4:
                vals = vals.T
        on_end = tt == self.t1
        if np.any(on_end):
            vals[:, on_end] = self.y1[:, None]
        return vals


def _make_stiffness_monitor(t0):
    """Terminal pseudo-event for DOP853 runs: fires when the last
    _STIFF_N accepted steps advanced less than _STIFF_N * _STIFF_H in t.

    That happens when the hole flow sqrt|P_L| makes the P_L equation stiff
    (P_L creeping at ~0 psi with a large hole or a closed valve: the
    eigenvalue is ~ (beta_e/V_o) C_d A_h sqrt(2/rho) / sqrt|P_L|), or when
    P_L sits at the radicand's sqrt point P_s.  The driver then continues
    with Radau (true Jacobian) for _STIFF_WINDOW seconds.  It is called at
    every accepted step end (t increasing); calls from the root finder
    inside a step do not count.  Once triggered at t_x it is the step
    function +1 (t < t_x) / -1 (t >= t_x), so the root finder returns t_x."""
    st = {"last": t0, "times": [], "tx": None}

    def ev(t, y):
        tx = st["tx"]
        if tx is not None:
            return -1.0 if t >= tx else 1.0
        if t > st["last"]:
            st["last"] = t
            times = st["times"]
            times.append(t)
            if len(times) > _STIFF_N:
                t_old = times.pop(0)
                if t - t_old < _STIFF_N * _STIFF_H:
                    st["tx"] = t
                    return -1.0
        return 1.0

    ev.terminal = True
    ev.direction = -1.0
    return ev


def integrate(params: dict, t_end: float, *, rtol=1e-10, atol=None,
              method: str = DEFAULT_METHOD):
    """Integrate to t_end; returns (segments, info).  See ``solve``.

    info: n_events, events [(t, name)], n_segments, nfev, retries (steps
    redone with a smaller max_step because a surface was crossed twice
    inside one step), nudges (zero-progress escapes; should be 0),
    stiff_switches (DOP853 -> Radau windows), radicand_negative."""
    p = _Par(params)
    t_end = float(t_end)
    if not t_end > 0.0:
        raise ValueError("t_end must be > 0")
    if atol is None:
        atol = np.array(DEFAULT_ATOL)
    pieces = _pieces(p, t_end)
    y = np.zeros(4)
    t = 0.0
    mode = _initial_mode(p, pieces[0][2], pieces[0][3])
    segments = []
    info = {"n_events": 0, "events": [], "n_segments": 0, "nfev": 0,
            "radicand_negative": bool(mode[2]), "nudges": 0, "retries": 0,
            "stiff_switches": 0}
    zero_progress = 0
    max_step = np.inf
    stiff_until = -np.inf
    for (ta, tb, Xa, rate) in pieces:
        mode = _reconcile(p, mode, t, y, Xa, ta, rate)
        while t < tb:
            if len(segments) >= _MAX_SEGMENTS:
                raise RuntimeError("too many segments: switching loop?")
            # method of this run: the requested one, or Radau with the true
            # Jacobian inside a stiffness window of a DOP853 integration
            stiff = method == "DOP853" and t < stiff_until
            meth = "Radau" if stiff else method
            rhs, jac, rhs_vec = _make_rhs(p, mode, Xa, ta, rate,
                                          _PJ_STIFF if stiff else _PJ)
            refine = meth == "DOP853" and _RK_A is not None
            fvec = rhs_vec if refine else None
            t_stop = min(tb, stiff_until) if stiff else tb
            if t_stop - t <= 1e-14 * max(1.0, abs(t_stop)):
                # remainder of ~1 ulp (an event on a piece end): one Euler
                # step, far below any tolerance
                y = y + (t_stop - t) * rhs(t, y)
                segments.append(_Segment(t, t_stop, None, y.copy()))
                t = t_stop
                continue
            kw = {"max_step": max_step} if np.isfinite(max_step) else {}
            if meth in _JAC_METHODS:
                kw["jac"] = jac
            if zero_progress >= _MAX_ZERO_PROGRESS:
                # pathological grazing: a tiny step with no events, then
                # re-read every branch from the state (never reached in the
                # tests; counted in info["nudges"]).
                h = min(1e-12 * max(1.0, abs(t)), t_stop - t)
                sol = solve_ivp(rhs, (t, t + h), y, method=meth, rtol=rtol,
                                atol=atol, dense_output=True, **kw)
                segments.append(_Segment(t, t + h, sol.sol, sol.y[:, -1].copy()))
                t, y = t + h, sol.y[:, -1].copy()
                mode = _reconcile(p, mode, t, y, Xa, ta, rate)
                info["nudges"] += 1
                zero_progress = 0
                continue
            evs, names = _make_events(p, mode, Xa, ta, rate, t)
            if meth == "DOP853" and method == "DOP853":
                evs.append(_make_stiffness_monitor(t))
                names.append("stiff")
            sol = solve_ivp(rhs, (t, t_stop), y, method=meth, rtol=rtol, atol=atol,
                            events=evs, dense_output=True, **kw)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed at t={t}: {sol.message}")
            info["nfev"] += sol.nfev
            bad = _violation(p, mode, sol.sol, Xa, ta, rate)
            if bad is not None:
                # a switching surface was crossed and re-crossed inside one
                # step: keep the steps before it, redo it with smaller steps
                ts = np.asarray(sol.sol.ts)
                tr = float(ts[bad])
                h_bad = float(ts[bad + 1] - ts[bad])
                if tr > t:
                    if refine:
                        yr = _refined(sol.sol, fvec, [tr])[:, 0]
                    else:
                        yr = np.asarray(sol.sol(tr), dtype=float).copy()
                    segments.append(_Segment(t, tr, sol.sol, yr, fvec))
                    t, y = tr, yr
                max_step = h_bad / 8.0
                info["retries"] += 1
                if max_step < 1e-13 * max(1.0, abs(t)):
                    raise RuntimeError(f"cannot resolve a grazing switch at t={t}")
                continue
            max_step = np.inf
            if sol.status != 1:
                y = sol.y[:, -1].copy()
                segments.append(_Segment(t, t_stop, sol.sol, y, fvec))
                t = t_stop
                zero_progress = 0
                continue
            fired = [k for k, tk in enumerate(sol.t_events) if len(tk)]
            i = fired[0]
            te = float(sol.t_events[i][-1])
            if refine:
                ye = _refined(sol.sol, fvec, [te])[:, 0]
            else:
                ye = np.array(sol.y_events[i][-1], dtype=float)
            segments.append(_Segment(t, te, sol.sol, ye, fvec))
            name = names[i]
            if name == "stiff":
                t, y = te, ye
                stiff_until = te + _STIFF_WINDOW
                info["stiff_switches"] += 1
                zero_progress = 0
                continue
            zero_progress = (zero_progress + 1
                             if te <= t + 2 * _MASK * max(1.0, abs(t)) else 0)
            if name in ("sp", "cav"):
                # the restart sits on a sqrt point (P_L = 0 or radicand = 0),
                # where a Radau run with the true (infinite) Jacobian would
                # filter away its own error estimate: back to DOP853
                stiff_until = -np.inf
            mode = _apply(p, mode, name, float(ye[2]))
            info["n_events"] += 1
            info["events"].append((te, name))
            if mode[2]:
                info["radicand_negative"] = True
            t, y = te, ye
            mode = _reconcile(p, mode, t, y, Xa, ta, rate,
                              skip=(name, _counterpart(name)))
            if mode[2]:
                info["radicand_negative"] = True
        t = tb
    info["n_segments"] = len(segments)
    return segments, info


def _sample(segments, t_eval):
    t_eval = np.asarray(t_eval, dtype=float)
    out = np.empty((4, t_eval.size))
    ends = np.array([s.t1 for s in segments])
    idx = np.searchsorted(ends, t_eval, side="left")
    idx = np.minimum(idx, len(segments) - 1)
    for j in np.unique(idx):
        sel = np.nonzero(idx == j)[0]
        out[:, sel] = segments[j].at(t_eval[sel])
    out[:, t_eval == 0.0] = 0.0
    return out


def solve(params: dict, t_end: float, t_eval: np.ndarray, *, rtol=1e-10,
          atol=None, method: str = DEFAULT_METHOD) -> dict:
    """Reference solution sampled at t_eval (0 <= t_eval <= t_end).

    params: floats in problem units (in, lb, s, psi; gamma in degrees):
        A, A_h, B, C_d, F1, F2, G_a, G_m, L_t, m, P_s, V_o, beta_e, eps,
        gamma, rho, omega, e_o, Xdot_c, X_total; optional G_ctn (default
        G_m), step (0/1), sawtooth (0/1).  Other keys are ignored.
    rtol: relative tolerance (default 1e-10).
    atol: None -> per state (1e-13 in, 1e-11 in/s, 1e-8 psi, 1e-14 in s);
        a scalar or a 4-vector is passed to solve_ivp as is.
    method: "DOP853" (default), or "Radau" / "LSODA" for cross-checks.

    Returns numpy arrays 't', 'X_c', 'Y_c', 'Ydot_c', 'P_L', 'e', 'Q_L',
    'Q_h', 'F_dyn', 'CTN' sampled at t_eval, and 'radicand_negative'
    (bool: the valve radicand P_s - sgn(e) P_L went negative, with e != 0,
    somewhere in [0, t_end]; Q_L was then taken as 0).
    For step=1 the sample at t = 0 exactly shows the pre-step X_c = 0.
    """
    t_eval = np.asarray(t_eval, dtype=float).ravel()
    t_end = float(t_end)
    if t_eval.size and (t_eval.min() < 0.0 or t_eval.max() > t_end * (1 + 1e-12)):
        raise ValueError("t_eval must lie in [0, t_end]")
    p = _Par(params)
    segments, info = integrate(params, t_end, rtol=rtol, atol=atol, method=method)
    st = _sample(segments, t_eval)
    Y, V, P, C = st
    X = linkage_input(params, t_eval)
    e = (X - Y) / p.G_m
    if p.e_o > 0.0:
        eeff = np.where(e > p.e_o, e - p.e_o, np.where(e < -p.e_o, e + p.e_o, 0.0))
    else:
        eeff = e.copy()
    rad = p.P_s - np.sign(e) * P
    neg = (rad < 0.0) & (e != 0.0)
    QL = p.Kv * eeff * np.sqrt(np.where(rad > 0.0, rad, 0.0))
    Qh = p.Kh * np.sqrt(np.abs(P)) * np.sign(P)
    F = (p.F1 + p.F2 * V) * (1.0 + p.eps * np.sin(p.omega * t_eval))
    return {
        "t": t_eval.copy(),
        "X_c": X,
        "Y_c": Y.copy(),
        "Ydot_c": V.copy(),
        "P_L": P.copy(),
        "e": e,
        "Q_L": QL,
        "Q_h": Qh,
        "F_dyn": F,
        "CTN": C.copy(),
        "radicand_negative": bool(info["radicand_negative"] or np.any(neg)),
    }
