"""The stepper: Dormand-Prince 5(4) with error control, dense output and located events.

Contract of a step (``_step``): from computer time T and integrator state x with the
derivative f0 = f(T, x) under the latched regime bits, propose x1 = x(T + h) with a
5th-order formula, estimate the local error with the embedded 4th-order one, and return
the seven stages (the last is f(T + h, x1), reused as the next f0). The driver accepts
the step when the scaled RMS error is <= 1, otherwise retries with a smaller h.

After an accepted step every switching surface (comparators, limiter corners, absolute
value signs, clip levels) is evaluated at the middle of the step (on the dense-output
interpolant) and at its end. A surface whose sign disagrees with its latched bit has
been crossed: the crossing is located on the interpolant, the step is cut there, the bit
flips and integration restarts from the event. Bits are never changed inside a step, so
the right-hand side stays smooth and the method keeps its full order. A surface that
lands exactly on zero and stays there does not count as a crossing (strict
inequalities), so a stopped ramp does not retrigger forever. The largest step is ten
sample intervals unless the machine's max_step says otherwise, so a pulse shorter than
half a step cannot hide between the checks of a polynomial (error-free) stretch.

Every amplifier output is checked against the overload threshold at the middle and the
end of every step; threshold crossings are located on the interpolant (first_T, time
over), and the peak of an overloaded amplifier inside a step is located by a
golden-section search. Square-root inputs and divisors are checked the same way and a
sign fault is reported at the located instant it happens.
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


GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0  # golden-section search for a peak inside a step
PEAK_ITERATIONS = 40   # brackets the peak's time to 0.618**40 ~ 4e-9 of the step
MAX_STEP_SAMPLES = 10  # default largest step: this many sample intervals (machine max_step = 0)


def _mismatch(bits, g):
    """Surfaces whose value disagrees with the latched bit (zero agrees with either)."""
    return np.where(bits, g < 0, g > 0)


class _Stepper:
    """One run: the integration loop of ``simulate`` and its bookkeeping."""

    def __init__(self, model, T_end):
        m = model.values.machine
        self.model, self.m = model, m
        self.circ = circ = Circuit(model)
        self.T_end = T_end
        self.rtol, self.atol = m["rtol"], m["atol"]
        self.max_step = m["max_step"] if m["max_step"] > 0 else MAX_STEP_SAMPLES * model.sample_T
        self.thr = m["overload"]
        self.halt = m["halt"] > 0
        self.check_sqrt = m["sqrt_negative"] == 0
        self.ts = model.time_scale
        self.amps = model.amplifiers
        self.names = model.signals
        self.x = model.x0.astype(float).copy()
        self.T = 0.0
        self.bits = circ.consistent_bits(self.x)
        circ.set_bits(self.bits)
        self.f0, y0, _, _ = circ.deriv(self.x)
        self.y_prev = y0
        self.nfev = 1
        n_samp = int(np.floor(T_end / model.sample_T + 1e-9)) + 1
        T_s = np.arange(n_samp) * model.sample_T
        if T_end - T_s[-1] > 1e-9 * model.sample_T:
            T_s = np.append(T_s, T_end)          # the last row is at the end of the run
        self.T_s = T_s
        self.Y = np.full((len(T_s), model.n_sig), np.nan)
        self.Y[0] = y0
        self.k_next = 1
        self.peaks = np.abs(y0)
        self.over = np.abs(y0[self.amps]) > self.thr
        self.first_T = np.where(self.over, 0.0, np.nan)
        self.time_over = np.zeros(len(self.amps))
        self.over_since = np.where(self.over, 0.0, np.nan)
        self.events = []
        self.halted = None
        self.stats = {"steps": 0, "rejected": 0, "events": 0}
        self._fault(0.0, y0)
        if self.halt and self.over.any():
            self.halted = (self.names[self.amps[int(np.argmax(self.over))]], 0.0)

    # ------------------------------------------------------------- faults
    def _violation(self, y):
        """Worst domain margin of the square-root and division forms (>= 0: a fault)."""
        m = [d[3] for d in self.circ.domain_margins(y, self.check_sqrt)]
        return max(m) if m else -np.inf

    def _fault(self, Tn, y):
        bad = ~np.isfinite(y)
        if bad.any():
            j = int(np.argmax(bad))
            raise RunFault(self.names[j], Tn, Tn / self.ts, "output is not a finite number")
        faults = self.circ.domain_faults(y, self.check_sqrt)
        if faults:
            hint = ("; the real circuit latches up (machine setting sqrt_negative=1 makes a "
                    "square root of a negative input output 0)" if "square-root" in faults[0][1]
                    else "; the real circuit latches up")
            raise RunFault(faults[0][0], Tn, Tn / self.ts, faults[0][1] + hint)

    def _check_domain(self, x, h, K, thetas, ys):
        """Locate the first instant a square-root or division form leaves its domain."""
        prev = 0.0
        for th, y in zip(thetas, ys):
            if self._violation(y) >= 0:
                def fun(u, a=prev, b=th):
                    return self._violation(self.circ.signals(_dense(x, h, K, a + u * (b - a)))[0])
                u = _locate(fun, False)
                tc = prev + u * (th - prev)
                yc = self.circ.signals(_dense(x, h, K, tc))[0]
                self._fault(self.T + tc * h, yc)
                self._fault(self.T + th * h, y)   # (rounding: report at the point itself)
            prev = th

    # ------------------------------------------------------------ overloads
    def _overloads(self, x, h, K, thetas, ys):
        """Track threshold crossings over the sub-intervals; return the halt theta or None."""
        amps, thr = self.amps, self.thr
        prev_t = 0.0
        for th, y in zip(thetas, ys):
            now = np.abs(y[amps]) > thr
            halt_at = None
            for j in np.flatnonzero(now != self.over):
                sj = amps[j]

                def fun(u, a=prev_t, b=th, sj=sj):
                    return abs(self.circ.signals(_dense(x, h, K, a + u * (b - a)))[0][sj]) - thr

                tc = prev_t + _locate(fun, bool(self.over[j])) * (th - prev_t)
                Tc = self.T + tc * h
                if now[j]:
                    self.over_since[j] = Tc
                    if np.isnan(self.first_T[j]):
                        self.first_T[j] = Tc
                    if self.halt and (halt_at is None or tc < halt_at[0]):
                        halt_at = (tc, self.names[sj])
                else:
                    self.time_over[j] += Tc - self.over_since[j]
                    self.over_since[j] = np.nan
            if halt_at is not None:
                yh = self.circ.signals(_dense(x, h, K, halt_at[0]))[0]
                self.peaks = np.maximum(self.peaks, np.abs(yh))
                self.halted = (halt_at[1], self.T + halt_at[0] * h)
                return halt_at[0]
            self.over = now
            self.peaks = np.maximum(self.peaks, np.abs(y))
            prev_t = th
        return None

    def _refine_peaks(self, x, h, K, theta_end, ym, y1):
        """Locate the maximum of an overloaded amplifier that peaks inside this step."""
        amps = self.amps
        a, b, c = np.abs(self.y_prev[amps]), np.abs(ym[amps]), np.abs(y1[amps])
        for j in np.flatnonzero((b > a) & (b >= c) & (b > self.thr)):
            sj = amps[j]

            def f(t, sj=sj):
                return abs(self.circ.signals(_dense(x, h, K, t))[0][sj])

            lo, hi = 0.0, theta_end
            g = GOLDEN
            u, v = hi - g * (hi - lo), lo + g * (hi - lo)
            fu, fv = f(u), f(v)
            for _ in range(PEAK_ITERATIONS):
                if fu < fv:
                    lo, u, fu = u, v, fv
                    v = lo + g * (hi - lo)
                    fv = f(v)
                else:
                    hi, v, fv = v, u, fu
                    u = hi - g * (hi - lo)
                    fu = f(u)
            self.peaks[sj] = max(self.peaks[sj], fu, fv)

    # -------------------------------------------------------------- samples
    def _samples(self, x, h, K, T1, y1):
        T_s = self.T_s
        while self.k_next < len(T_s) and T_s[self.k_next] <= T1 * (1 + 1e-14) + 1e-300:
            if abs(T_s[self.k_next] - T1) <= 1e-14 * max(1.0, T1):
                row = y1
            else:
                row = self.circ.signals(_dense(x, h, K, (T_s[self.k_next] - self.T) / h))[0]
            self.Y[self.k_next] = row
            self.peaks = np.maximum(self.peaks, np.abs(row))
            self.k_next += 1

    # --------------------------------------------------------------- events
    def _flip(self):
        """Flip every bit its surface disagrees with at the current instant, repeatedly."""
        circ, model = self.circ, self.model
        for _ in range(MAX_EVENT_CASCADE):
            _, ye, auxe, rde = circ.deriv(self.x)
            flip = _mismatch(self.bits, circ.surface_values(ye, auxe, rde))
            if not flip.any():
                return
            was_reset = circ.resetting()
            y_before = ye
            for j in np.flatnonzero(flip):
                s = model.surfaces[j]
                self.events.append((self.T, s.owner, s.name, not bool(self.bits[j])))
            self.bits = self.bits ^ flip
            circ.set_bits(self.bits)
            now_reset = circ.resetting()
            for i in np.flatnonzero(was_reset & ~now_reset):
                # leaving IC: the integrator starts from the value its output held
                self.x[i] = y_before[model.integrators[i].sig]
            newly = now_reset & ~was_reset
            if newly.any():
                ye = circ.deriv(self.x)[1]
                for i in np.flatnonzero(newly):
                    self.x[i] = model.integrators[i].ic_output(ye)
        raise RunFault(model.surfaces[int(np.argmax(flip))].owner, self.T, self.T / self.ts,
                       "switching chatters: the surfaces keep flipping at one instant")

    def _locate_surfaces(self, x, h, K, y_mid, aux_mid, rd_mid, y1, aux1, rd1):
        """Earliest theta at which a surface disagrees with its bit, or None."""
        circ, bits = self.circ, self.bits
        if not len(bits):
            return None
        cr = _mismatch(bits, circ.surface_values(y_mid, aux_mid, rd_mid))
        window = (0.0, 0.5)
        if not cr.any():
            cr = _mismatch(bits, circ.surface_values(y1, aux1, rd1))
            window = (0.5, 1.0)
            if not cr.any():
                return None
        a, b = window
        best = b
        for j in np.flatnonzero(cr):
            def g_at(u, j=j):
                _, ys, auxs, rds = circ.deriv(_dense(x, h, K, a + u * (b - a)))
                return circ.surface_values(ys, auxs, rds)[j]
            best = min(best, a + _locate(g_at, bool(bits[j])) * (b - a))
        return best

    # ----------------------------------------------------------------- loop
    def run(self) -> RunResult:
        circ, ts, names = self.circ, self.ts, self.names
        T_end = 0.0 if self.halted else self.T_end
        h = min(self.max_step, self.model.sample_T, T_end) if T_end > 0 else 0.0
        if len(self.x):
            d1 = np.sqrt(np.mean((self.f0 / (self.atol + self.rtol * np.abs(self.x))) ** 2))
            if d1 > 0:
                h = min(h, 0.01 / d1)
        h = max(h, 1e-12 * max(T_end, 1.0))
        n = len(self.x)
        while self.T < T_end * (1 - 1e-15) and self.halted is None:
            x, T = self.x, self.T
            if self.stats["steps"] + self.stats["rejected"] > MAX_STEPS:
                raise RunFault("solver", T, T / ts, f"more than {MAX_STEPS} steps; is the circuit "
                               "unstable or the tolerance too tight?")
            h = min(h, self.max_step, T_end - T)
            K = np.empty((7, n))
            K[0] = self.f0
            for i in range(1, 6):
                K[i] = circ.deriv(x + h * (np.dot(_A[i], K[:i]) if n else 0.0))[0]
            x1 = x + h * (_B[:6] @ K[:6]) if n else x.copy()
            f1, y1, aux1, rd1 = circ.deriv(x1)
            K[6] = f1
            self.nfev += 6
            if n:
                scale = self.atol + self.rtol * np.maximum(np.abs(x), np.abs(x1))
                err = np.sqrt(np.mean((h * (_E @ K) / scale) ** 2))
            else:
                err = 0.0
            if not np.isfinite(err) or err > 1.0:
                self.stats["rejected"] += 1
                h *= SHRINK_MIN if not np.isfinite(err) else max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP)
                if h < 1e-14 * max(1.0, T):
                    bad = ~np.isfinite(y1)
                    who = names[int(np.argmax(bad))] if bad.any() else "solver"
                    raise RunFault(who, T, T / ts, "step size underflow: the circuit cannot "
                                   "be integrated here")
                continue
            self.stats["steps"] += 1
            h_next = h * (GROW_MAX if err == 0 else
                          min(GROW_MAX, max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP)))
            # interior point: surfaces, overloads and domains are checked at the middle of
            # every step as well as at its end
            xm = _dense(x, h, K, 0.5)
            _, ym, auxm, rdm = circ.deriv(xm)
            self.nfev += 1
            theta_end = self._locate_surfaces(x, h, K, ym, auxm, rdm, y1, aux1, rd1)
            crossed = theta_end is not None
            if crossed:
                x1 = _dense(x, h, K, theta_end)
                f1, y1, aux1, rd1 = circ.deriv(x1)
                tm = 0.5 * theta_end
                ym = circ.signals(_dense(x, h, K, tm))[0]
                self.nfev += 2
            else:
                theta_end, tm = 1.0, 0.5
            self._check_domain(x, h, K, (tm, theta_end), (ym, y1))
            self._refine_peaks(x, h, K, theta_end, ym, y1)
            halt_theta = self._overloads(x, h, K, (tm, theta_end), (ym, y1))
            if halt_theta is not None:
                Tc = T + halt_theta * h
                xh = _dense(x, h, K, halt_theta)
                yh = circ.signals(xh)[0]
                self._samples(x, h, K, Tc, yh)
                keep = self.T_s[:self.k_next]
                self.T_s, self.Y = keep, self.Y[:self.k_next]
                if not len(keep) or keep[-1] < Tc:
                    self.T_s = np.append(keep, Tc)
                    self.Y = np.vstack([self.Y, yh])
                self.T, self.x = Tc, xh
                break
            T1 = T + theta_end * h
            self._samples(x, h, K, T1, y1)
            self.T, self.x, self.f0, self.y_prev = T1, x1, f1, y1
            if crossed:
                self.stats["events"] += 1
                self._flip()
                self.f0, self.y_prev, _, _ = circ.deriv(self.x)
                h_next = max(h_next, h)
            h = h_next
        return self._result()

    def _result(self) -> RunResult:
        model, ts = self.model, self.ts
        for j in range(len(self.amps)):
            if self.over[j] and not np.isnan(self.over_since[j]):
                self.time_over[j] += self.T - self.over_since[j]
        overloads = []
        for j in np.flatnonzero(~np.isnan(self.first_T)):
            el = model.elements[self.names[self.amps[j]]]
            overloads.append(Overload(el.id, el.label.text if el.label else "",
                                      float(self.first_T[j]), float(self.first_T[j] / ts),
                                      float(self.peaks[self.amps[j]]),
                                      float(self.time_over[j] / ts)))
        overloads.sort(key=lambda o: o.first_T)
        self.stats["rhs_evaluations"] = self.nfev
        T_s, Y = self.T_s, self.Y
        if self.halted is None and self.k_next < len(T_s):
            T_s, Y = T_s[:self.k_next], Y[:self.k_next]
        return RunResult(model, T_s, Y, self.peaks, overloads, self.events, self.stats,
                         self.halted)


def simulate(model, until_T=None) -> RunResult:
    """Run a compiled model from its IC to until_T (computer seconds; default: its until)."""
    return _Stepper(model, model.until_T if until_T is None else until_T).run()
