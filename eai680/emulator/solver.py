"""The stepper: Dormand-Prince 5(4) with error control, dense output and located events.

Contract of a step (``_step``): from computer time T and integrator state x with the
derivative f0 = f(T, x) under the latched regime bits, propose x1 = x(T + h) with a
5th-order formula, estimate the local error with the embedded 4th-order one, and return
the seven stages (the last is f(T + h, x1), reused as the next f0). The driver accepts
the step when the scaled RMS error is <= 1, otherwise retries with a smaller h.

After an accepted step every switching surface (comparators, limiter corners, absolute
value signs, clip levels) is evaluated at T + h. A surface whose sign disagrees with its
latched bit has been crossed: the crossing is located on the dense-output interpolant,
the step is cut there, the bit flips and integration restarts from the event. Bits are
never changed inside a step, so the right-hand side stays smooth and the method keeps
its full order. A surface that lands exactly on zero and stays there does not count as
a crossing (strict inequalities), so a stopped ramp does not retrigger forever.

Every amplifier output is checked against the overload threshold at every step end;
threshold crossings are located on the interpolant, giving first_T and time over.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import RunFault
from .circuit import Circuit

# Dormand-Prince 5(4) tableau (Dormand & Prince 1980), with its 4th-order dense output.
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
]
_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0])
_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
_P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])

SAFETY = 0.9          # step-size controller safety factor
GROW_MAX = 5.0        # largest step growth after an accepted step
SHRINK_MIN = 0.2      # largest step reduction after a rejected step
ORDER_EXP = 1 / 5     # 1/(q+1) for the 4th-order error estimate
EVENT_XTOL = 1e-13    # event location tolerance, as a fraction of the step
MAX_EVENT_CASCADE = 50  # flips at one instant before it counts as chattering
MAX_STEPS = 2_000_000


@dataclass
class Overload:
    element: str
    label: str
    first_T: float
    first_t: float
    peak_MU: float
    time_over: float    # problem seconds above the threshold


@dataclass
class RunResult:
    """What a run produced: samples of every signal, overloads, events, statistics."""

    model: object
    T: np.ndarray
    Y: np.ndarray                  # samples x signals, MU
    peaks: np.ndarray              # peak |output| per signal over the whole run, MU
    overloads: list
    events: list                   # (T, element, surface, new bit)
    stats: dict = field(default_factory=dict)
    halted: tuple | None = None    # (element, T) when halt-to-HOLD stopped the run

    @property
    def t(self):
        return self.T / self.model.time_scale


def _dense(x0, h, K, theta):
    th = np.array([theta, theta ** 2, theta ** 3, theta ** 4])
    return x0 + h * (K.T @ (_P @ th))


def _locate(fun, bit_old, h=None):
    """Find where fun leaves the side of its latched bit, for theta in (0, 1].

    bit_old True means fun >= 0 is the old side. Illinois regula falsi; returns
    theta_b, the first point found on the new side (so the flipped bit agrees there).
    """
    is_new = (lambda v: v < 0) if bit_old else (lambda v: v > 0)
    a, b = 0.0, 1.0
    fa, fb = fun(a), fun(b)
    side = 0
    for _ in range(200):
        if b - a <= EVENT_XTOL:
            break
        m = 0.5 * (a + b)
        if np.isfinite(fa) and np.isfinite(fb) and fa != fb:
            r = b - fb * (b - a) / (fb - fa)
            if a < r < b:
                m = r
        fm = fun(m)
        if is_new(fm):
            b, fb = m, fm
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            a, fa = m, fm
            if side == -1:
                fb *= 0.5
            side = -1
    return b


def simulate(model, until_T=None) -> RunResult:
    """Run a compiled model from its IC to until_T (computer seconds)."""
    m = model.values.machine
    circ = Circuit(model)
    T_end = model.until_T if until_T is None else until_T
    rtol, atol = m["rtol"], m["atol"]
    max_step = m["max_step"] if m["max_step"] > 0 else T_end
    thr = m["overload"]
    halt = m["halt"] > 0
    check_domain = m["sqrt_negative"] == 0
    ts = model.time_scale
    amps = model.amplifiers
    names = model.signals

    x = model.x0.astype(float).copy()
    T = 0.0
    bits = circ.consistent_bits(x)
    circ.set_bits(bits)
    f0, y0, aux0, rd0 = circ.deriv(x)
    nfev = 1

    n_samp = int(np.floor(T_end / model.sample_T + 1e-9)) + 1
    T_s = np.arange(n_samp) * model.sample_T
    Y = np.full((n_samp, model.n_sig), np.nan)
    Y[0] = y0
    k_next = 1
    peaks = np.abs(y0)
    over = np.abs(y0[amps]) > thr
    first_T = np.where(over, 0.0, np.nan)
    time_over = np.zeros(len(amps))
    over_since = np.where(over, 0.0, np.nan)
    events = []
    halted = None
    stats = {"steps": 0, "rejected": 0, "events": 0}

    def fault_check(Tn, y):
        bad = ~np.isfinite(y)
        if bad.any():
            j = int(np.argmax(bad))
            raise RunFault(names[j], Tn, Tn / ts, "output is not a finite number")
        if check_domain:
            faults = circ.domain_faults(y)
            if faults:
                raise RunFault(faults[0][0], Tn, Tn / ts, faults[0][1] +
                               "; the real circuit latches up (machine setting sqrt_negative=1 "
                               "outputs 0 instead)")

    if halt and over.any():
        halted = (names[amps[int(np.argmax(over))]], 0.0)
        T_end = 0.0

    # initial step: a fraction of the sample interval, refined by the controller
    h = min(max_step, model.sample_T, T_end) if T_end > 0 else 0.0
    if len(x):
        scale = atol + rtol * np.abs(x)
        d1 = np.sqrt(np.mean((f0 / scale) ** 2))
        if d1 > 0:
            h = min(h, 0.01 / d1)
    h = max(h, 1e-12 * max(T_end, 1.0))

    while T < T_end * (1 - 1e-15) and halted is None:
        if stats["steps"] + stats["rejected"] > MAX_STEPS:
            raise RunFault("solver", T, T / ts, f"more than {MAX_STEPS} steps; is the circuit "
                           "unstable or the tolerance too tight?")
        h = min(h, max_step, T_end - T)
        K = np.empty((7, len(x)))
        K[0] = f0
        for i in range(1, 6):
            xi = x + h * (np.dot(_A[i], K[:i]) if len(x) else 0.0)
            K[i] = circ.deriv(xi)[0]
        x1 = x + h * (_B[:6] @ K[:6]) if len(x) else x.copy()
        f1, y1, aux1, rd1 = circ.deriv(x1)
        K[6] = f1
        nfev += 6
        if len(x):
            err_vec = h * (_E @ K)
            scale = atol + rtol * np.maximum(np.abs(x), np.abs(x1))
            err = np.sqrt(np.mean((err_vec / scale) ** 2))
        else:
            err = 0.0
        if not np.isfinite(err) or err > 1.0:
            stats["rejected"] += 1
            fac = SHRINK_MIN if not np.isfinite(err) else max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP)
            h *= fac
            if h < 1e-14 * max(1.0, T):
                j = int(np.argmax(~np.isfinite(y1))) if not np.all(np.isfinite(y1)) else 0
                raise RunFault(names[j] if j else "solver", T, T / ts,
                               "step size underflow: the circuit cannot be integrated here")
            continue
        stats["steps"] += 1
        h_next = h * (GROW_MAX if err == 0 else min(GROW_MAX, max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP)))

        # ---- switching surfaces
        theta_end = 1.0
        crossed = []
        if len(bits):
            g1 = circ.surface_values(y1, aux1, rd1)
            cr = np.where(bits, g1 < 0, g1 > 0)
            if cr.any():
                x_0, h_0, K_0 = x, h, K

                def g_at(theta, j):
                    xs = _dense(x_0, h_0, K_0, theta)
                    _, ys, auxs, rds = circ.deriv(xs)
                    return circ.surface_values(ys, auxs, rds)[j]

                for j in np.flatnonzero(cr):
                    th = _locate(lambda t_, j=j: g_at(t_, j), bool(bits[j]), h)
                    theta_end = min(theta_end, th)
                crossed = True
        T1 = T + theta_end * h
        if theta_end < 1.0:
            x1 = _dense(x, h, K, theta_end)
            f1, y1, aux1, rd1 = circ.deriv(x1)
        fault_check(T1, y1)

        # ---- samples in (T, T1]
        while k_next < n_samp and T_s[k_next] <= T1 * (1 + 1e-14):
            th = (T_s[k_next] - T) / h
            if abs(T_s[k_next] - T1) <= 1e-14 * max(1.0, T1):
                Y[k_next] = y1
            else:
                Y[k_next] = circ.signals(_dense(x, h, K, th))[0]
            peaks = np.maximum(peaks, np.abs(Y[k_next]))
            k_next += 1
        peaks = np.maximum(peaks, np.abs(y1))

        # ---- overload check at the step end, crossings located on the interpolant
        now = np.abs(y1[amps]) > thr
        changed = np.flatnonzero(now != over)
        for j in changed:
            sj = amps[j]
            x_0, h_0, K_0, span = x, h, K, theta_end

            def a_at(theta, sj=sj):
                return abs(circ.signals(_dense(x_0, h_0, K_0, theta * span))[0][sj]) - thr

            th = _locate(a_at, bool(over[j]), h) * span
            Tc = T + th * h
            if now[j]:
                over_since[j] = Tc
                if np.isnan(first_T[j]):
                    first_T[j] = Tc
                if halt and halted is None:
                    halted = (names[sj], Tc)
            else:
                time_over[j] += Tc - over_since[j]
                over_since[j] = np.nan
        over = now
        if halted is not None:
            Tc = halted[1]
            xh = _dense(x, h, K, (Tc - T) / h)
            yh = circ.signals(xh)[0]
            T, x = Tc, xh
            keep = T_s <= Tc
            Y = Y[keep]
            T_s = T_s[keep]
            if not len(T_s) or T_s[-1] < Tc:
                T_s = np.append(T_s, Tc)
                Y = np.vstack([Y, yh])
            break

        T, x, f0 = T1, x1, f1
        # ---- regime changes at the located event
        if crossed:
            stats["events"] += 1
            for _ in range(MAX_EVENT_CASCADE):
                _, ye, auxe, rde = circ.deriv(x)
                g = circ.surface_values(ye, auxe, rde)
                flip = np.where(bits, g < 0, g > 0)
                if not flip.any():
                    break
                was_reset = circ.resetting()
                for j in np.flatnonzero(flip):
                    s = model.surfaces[j]
                    events.append((T, s.owner, s.name, not bool(bits[j])))
                bits = bits ^ flip
                circ.set_bits(bits)
                newly = circ.resetting() & ~was_reset
                if newly.any():
                    _, ye, _, _ = circ.deriv(x)
                    for i in np.flatnonzero(newly):
                        el = model.integrators[i]
                        if el.p.get("ic_sig") is not None:
                            x[i] = -el.p["ic_sign"] * ye[el.p["ic_sig"]]
                        else:
                            x[i] = -el.p.get("ic_const", 0.0)
            else:
                raise RunFault(model.surfaces[int(np.argmax(flip))].owner, T, T / ts,
                               "switching chatters: the surfaces keep flipping at one instant")
            f0, y0, _, _ = circ.deriv(x)
            h_next = max(h_next, h)
        h = h_next

    # close open overload intervals
    T_final = T
    for j in range(len(amps)):
        if over[j] and not np.isnan(over_since[j]):
            time_over[j] += T_final - over_since[j]
    overloads = []
    for j in np.flatnonzero(~np.isnan(first_T)):
        el = model.elements[names[amps[j]]]
        overloads.append(Overload(el.id, el.label.text if el.label else "", float(first_T[j]),
                                  float(first_T[j] / ts), float(peaks[amps[j]]),
                                  float(time_over[j] / ts)))
    overloads.sort(key=lambda o: o.first_T)
    stats["rhs_evaluations"] = nfev
    if halted is None and k_next < len(T_s):
        T_s, Y = T_s[:k_next], Y[:k_next]
    return RunResult(model, T_s, Y, peaks, overloads, events, stats, halted)
