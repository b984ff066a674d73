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
the corners of the input X_c(t); sqrt|P_L| has an infinite slope at P_L = 0.
The integration is therefore done piecewise:

* it is split at the input corners (ramp end, triangle corners), each piece
  having X_c(t) = X_a + r (t - t_a) exactly;
* inside a piece the branch of every switch (sign of e, valve region, valve
  cut off by a negative radicand) is FROZEN, so the right-hand side used by
  the solver is the smooth (polynomial / analytic) continuation of the
  current branch.  No step ever sees a kink: terminal events locate the
  switching surfaces (to ~machine precision on the dense output) and the
  integration restarts there with the new branch;
* P_L = 0 is a terminal event too, so the sqrt singularity of Q_h always
  sits at the start of a fresh integration, where the solver's own step
  control starts from a tiny step.  (Q_h itself uses the true odd function
  sgn(P) sqrt|P|: it is continuous, so there is no branch to freeze.)

Every event function is written as  s * g(t, y) + tiny  with direction -1,
where s is the sign of g on the current branch; "tiny" (1e-300) means an
indicator that is identically 0 (e.g. e = 0 when nothing moves) never
fires, and an event restarted exactly on its own surface cannot re-fire at
the restart point.  A counter of consecutive zero-length segments stops any
possible chattering loop (see ``_MAX_ZERO_PROGRESS``).

Default method: Radau with an analytic Jacobian (see README notes in
``solve``); LSODA and DOP853 are available for cross-checking.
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

# indices of the state vector
_Y, _V, _P, _C = 0, 1, 2, 3

_TINY = 1e-300            # bias of every event function (see module doc)
_PJ = 1e-2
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
    """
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
#   sp  : +1/-1, sign of P_L (only drives the P_L = 0 event)
#
# An indicator is (name, function of (t, y, X) -> float, positive while the
# branch holds).

def _e_of(p, X, Y):
    return (X - Y) / p.G_m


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
    ind.append(("sp", lambda e, P: sp * P))
    return ind


def _apply(p: _Par, mode, name):
    """Mode after the indicator `name` crossed zero."""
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
        sp = -sp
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
        eeff0 = e0
    elif e0 > p.e_o:
        q, eeff0 = 1, e0 - p.e_o
    elif e0 < -p.e_o:
        q, eeff0 = -1, e0 + p.e_o
    else:
        q, eeff0 = 0, 0.0
    cav = 1 if p.P_s < 0.0 else 0                 # radicand is P_s at P_L = 0
    # P' = k Q_L(0);  if 0:  P'' = k (dQ_L/dt - A V'),  V' = -F/m
    QL0 = p.Kv * eeff0 * math.sqrt(max(p.P_s, 0.0)) if not cav else 0.0
    if QL0 != 0.0:
        sp = _sgn(QL0)
    else:
        dQ = 0.0
        if p.e_o == 0.0 and e0 == 0.0 and not cav:
            dQ = p.Kv * math.sqrt(max(p.P_s, 0.0)) * rate / p.G_m
        d2 = dQ + p.A * F0 / p.m
        sp = _sgn(d2) or 1
    return (se, q, cav, sp)


# ---------------------------------------------------------------------------
# frozen-branch right-hand side and Jacobian
# ---------------------------------------------------------------------------

def _make_rhs(p: _Par, mode, Xa: float, ta: float, rate: float):
    se, q, cav, sp = mode
    A, B, m, F1, F2, eps, om = p.A, p.B, p.m, p.F1, p.F2, p.eps, p.omega
    Gm, eo, Ps, Kv, Kh, k, Lt, gc = p.G_m, p.e_o, p.P_s, p.Kv, p.Kh, p.k, p.L_t, p.gc
    open_ = (q != 0) and not cav
    shift = q * eo                    # e_eff = e - q e_o on an open branch
    sqrt, sin, cos, fabs = math.sqrt, math.sin, math.cos, math.fabs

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
            sr = sqrt(rad) if rad > 1e-300 else 1e-150
            dQdY = -Kv * sr / Gm
            dQdP = -Kv * (e - shift) * se / (2.0 * sr)
        aP = fabs(P)
        dQh = Kh / (2.0 * sqrt(aP if aP > _PJ else _PJ))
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

    return rhs, jac


def _make_events(p: _Par, mode, Xa, ta, rate):
    Gm = p.G_m
    evs, names = [], []
    for name, g in _indicators(p, mode):
        def ev(t, y, g=g):
            return g((Xa + rate * (t - ta) - float(y[0])) / Gm, float(y[2])) + _TINY
        ev.terminal = True
        ev.direction = -1.0
        evs.append(ev)
        names.append(name)
    return evs, names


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
                mode = _apply(p, mode, name)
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
    __slots__ = ("t0", "t1", "sol", "y1")

    def __init__(self, t0, t1, sol, y1):
        self.t0, self.t1, self.sol, self.y1 = t0, t1, sol, y1


def integrate(params: dict, t_end: float, *, rtol=1e-10, atol=None,
              method: str = "Radau", first_step=None):
    """Integrate to t_end; returns (segments, info).  See ``solve``."""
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
            "radicand_negative": bool(mode[2]), "nudges": 0}
    jac_methods = ("Radau", "BDF", "LSODA")
    zero_progress = 0
    for (ta, tb, Xa, rate) in pieces:
        mode = _reconcile(p, mode, t, y, Xa, ta, rate)
        while t < tb:
            if len(segments) >= _MAX_SEGMENTS:
                raise RuntimeError("too many segments: switching loop?")
            rhs, jac = _make_rhs(p, mode, Xa, ta, rate)
            evs, names = _make_events(p, mode, Xa, ta, rate)
            kw = {}
            if method in jac_methods:
                kw["jac"] = jac
            if first_step is not None:
                kw["first_step"] = min(first_step, tb - t)
            if zero_progress >= _MAX_ZERO_PROGRESS:
                # pathological grazing: take a tiny step with no events,
                # then re-read every branch from the state (never reached in
                # the tests; recorded in info["nudges"]).
                h = min(1e-12 * max(1.0, abs(t)), tb - t)
                sol = solve_ivp(rhs, (t, t + h), y, method=method, rtol=rtol,
                                atol=atol, dense_output=True, **kw)
                segments.append(_Segment(t, t + h, sol.sol, sol.y[:, -1].copy()))
                t, y = t + h, sol.y[:, -1].copy()
                mode = _reconcile(p, mode, t, y, Xa, ta, rate)
                info["nudges"] += 1
                zero_progress = 0
                continue
            sol = solve_ivp(rhs, (t, tb), y, method=method, rtol=rtol, atol=atol,
                            events=evs, dense_output=True, **kw)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed at t={t}: {sol.message}")
            info["nfev"] += sol.nfev
            if sol.status == 1:
                fired = [i for i, te in enumerate(sol.t_events) if len(te)]
                i = fired[0]
                te = float(sol.t_events[i][-1])
                ye = np.array(sol.y_events[i][-1], dtype=float)
                zero_progress = zero_progress + 1 if te <= t else 0
                segments.append(_Segment(t, te, sol.sol, ye))
                name = names[i]
                mode = _apply(p, mode, name)
                info["n_events"] += 1
                info["events"].append((te, name))
                if mode[2]:
                    info["radicand_negative"] = True
                t, y = te, ye
                mode = _reconcile(p, mode, t, y, Xa, ta, rate,
                                  skip=(name, _counterpart(name)))
                if mode[2]:
                    info["radicand_negative"] = True
            else:
                y = sol.y[:, -1].copy()
                segments.append(_Segment(t, tb, sol.sol, y))
                t = tb
                zero_progress = 0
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
        seg = segments[j]
        tt = t_eval[sel]
        if seg.t1 > seg.t0:
            vals = np.atleast_2d(seg.sol(np.clip(tt, seg.t0, seg.t1)))
            if vals.shape[0] != 4:
                vals = vals.T
        else:
            vals = np.repeat(seg.y1[:, None], tt.size, axis=1)
        # exact end-of-segment state where a sample sits on the boundary
        on_end = tt == seg.t1
        if np.any(on_end):
            vals[:, on_end] = seg.y1[:, None]
        out[:, sel] = vals
    out[:, t_eval == 0.0] = 0.0
    return out


def solve(params: dict, t_end: float, t_eval: np.ndarray, *, rtol=1e-10,
          atol=None, method: str = "Radau") -> dict:
    """Reference solution sampled at t_eval (0 <= t_eval <= t_end).

    params: floats in problem units (in, lb, s, psi; gamma in degrees):
        A, A_h, B, C_d, F1, F2, G_a, G_m, L_t, m, P_s, V_o, beta_e, eps,
        gamma, rho, omega, e_o, Xdot_c, X_total; optional G_ctn (default
        G_m), step (0/1), sawtooth (0/1).  Other keys are ignored.
    rtol: relative tolerance (default 1e-10).
    atol: None -> per state (1e-13 in, 1e-11 in/s, 1e-8 psi, 1e-14 in s);
        a scalar or a 4-vector is passed to solve_ivp as is.
    method: "Radau" (default), "LSODA" or "DOP853" (cross-checks).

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
