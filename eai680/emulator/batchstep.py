"""The batch stepper: every variant of a sweep advanced together, each on its own clock.

Each variant keeps its own computer time T, step size h, error control, regime bits,
events, overload tracking and samples; what is shared is the numpy call: one attempted
Dormand-Prince 5(4) step of every unfinished variant per iteration, the stages evaluated
by one BatchCircuit call over all of them. The rules are those of a single run
(solver.py's module docstring, the same tableau and tuning constants): a step is
accepted by its own variant's scaled RMS error; surfaces, overloads and domains are
checked at the middle and the end of every accepted step and crossings are located on
that variant's own interpolant (the searches run over all (variant, surface) pairs at
once). So each variant takes the steps its single run would take, and its results agree
with that run within the solver's tolerance.

A search costs about 45 evaluations (a regula falsi to 1e-13 of the step), whatever the
number of variants in it. Done at once, every variant's every event would cost the whole
batch those evaluations in its own iteration, and their number would grow with the
variants. So an accepted step that needs a search (a surface off its bit, a failed
domain check, an overload threshold crossed, an overloaded amplifier peaking inside the
step) waits: its variant stops stepping (it keeps its own clock, so nothing it computes
changes) until SEARCH_WAIT iterations have passed or nothing else steps, and then the
searches of all waiting steps run together (``_flush``). A step with nothing to search
is finished at once (``_quiet``).

Why not one shared step with per-variant error control: the variants' events fall at
different instants (a comparator of one variant flips while another's does not), and a
shared step would have to stop at every event of every variant, so 1000 variants with a
handful of events each would cost thousands of extra steps for all of them.

A variant that faults (a square-root input below zero, a step-size underflow, a
non-finite output) or halts at an overload stops there and is reported; the others go on.

With numba, the quiet steps are taken by a compiled loop (batchjit.py) and this
stepper takes only the steps it hands back (``run``); the surface crossings of those
steps are searched by the same regula falsi compiled (BatchFast.bracket_surfaces);
which path runs is the single run's rule (compiled.wanted, EAI680_JIT).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import RunFault
from . import batchjit, compiled, dopri
from .dopri import GROW_MAX, ORDER_EXP, SAFETY, SHRINK_MIN
from .sliding import pushes_back_rows
from .solver import (DIP_MIN_THETA, DIP_XTOL, EVENT_XTOL, GOLDEN, MAX_EVENT_CASCADE,
                     MAX_STEP_SAMPLES, PEAK_ITERATIONS, RUNAWAY_MU, Lamps, RunResult,
                     evaluation_order, over_steps, ran_away, simulate, too_few_steps, zeno)

_AM = [np.array(a) for a in dopri.A]
LOCATE_ITERATIONS = 200   # as the single run's regula falsi
SEARCH_WAIT = 16          # iterations a step that needs a search may wait for others'
ACTIVE_FILL = 0.9         # an iteration's Part is gathered anew when fewer rows step


@dataclass
class VariantRun:
    """What one variant of a batch produced (RunResult's fields, and a fault if any)."""

    model: object
    peaks: np.ndarray
    final: np.ndarray             # the signals at the last instant (end, halt or fault), MU
    overloads: list
    events: list
    stats: dict
    halted: tuple | None = None
    fault: RunFault | None = None
    T: np.ndarray | None = None   # samples, when traces were asked for
    Y: np.ndarray | None = None
    chatter: list = field(default_factory=list)   # solver.Chatter: where it slid
    alone: bool = False           # run by the single stepper (it may slide: _hand_over_sliding)

    def result(self) -> RunResult:
        """As a single run's RunResult (traces required)."""
        return RunResult(model=self.model, T=self.T, Y=self.Y, peaks=self.peaks,
                         overloads=self.overloads, events=self.events, stats=self.stats,
                         halted=self.halted)


def _ran_away_rows(y):
    """Per row of y, whether an output is past RUNAWAY_MU or not finite (solver.ran_away's
    test); the whole block's max and min first, which seldom fail, with no |y| array."""
    if not y.size or (y.max() <= RUNAWAY_MU and y.min() >= -RUNAWAY_MU):   # (NaN fails)
        return np.zeros(len(y), dtype=bool)
    return ~(np.abs(y).max(axis=1) <= RUNAWAY_MU)


def _dense(x0, h, K, theta):
    """Rows of the 4th-order dense output: x0 (b, n), h (b,), K (7, b, n), theta (b,)."""
    th = np.stack([theta, theta ** 2, theta ** 3, theta ** 4], axis=-1)   # (b, 4)
    w = th @ dopri.P.T                                                      # (b, 7)
    return x0 + h[:, None] * np.einsum("sb,sbn->bn", w.T, K)


def _locate(fun, old, n):
    """Vectorised Illinois regula falsi of solver._locate over n independent searches:
    where fun (theta per search -> value per search) leaves the side of its bit."""
    return _bracket(fun, old, n)[1]


def _bracket(fun, old, n, early=None, asks=None):
    """(a, b) per search, as solver._bracket: the last point found on the old side and
    the first on the new. ``early(k, a, b)``, if given, is asked once for each search k
    of the mask ``asks``, when its bracket first narrows to DIP_XTOL, and returns the
    searches to end there (a boolean mask over all n); the others go on exactly as
    without it."""
    a, b = np.zeros(n), np.ones(n)
    fa, fb = fun(a), fun(b)
    side = np.zeros(n, dtype=int)
    ended = np.zeros(n, dtype=bool)
    asks = np.zeros(n, dtype=bool) if early is None else asks.copy()
    for _ in range(LOCATE_ITERATIONS):
        ask = asks & ~ended & (b - a <= DIP_XTOL)
        if ask.any():
            k = np.flatnonzero(ask)
            ended |= early(k, a[k], b[k])
            asks[k] = False
        live = ((b - a) > EVENT_XTOL) & ~ended
        if not live.any():
            break
        m = 0.5 * (a + b)
        with np.errstate(all="ignore"):
            r = b - fb * (b - a) / (fb - fa)
        use = np.isfinite(fa) & np.isfinite(fb) & (fa != fb) & (a < r) & (r < b)
        m = np.where(use, r, m)
        fm = fun(m)
        new = np.where(old, fm < 0, fm > 0)
        to_b, to_a = live & new, live & ~new
        fa = np.where(to_b & (side == 1), fa * 0.5, fa)
        fb = np.where(to_a & (side == -1), fb * 0.5, fb)
        b, fb = np.where(to_b, m, b), np.where(to_b, fm, fb)
        a, fa = np.where(to_a, m, a), np.where(to_a, fm, fa)
        side = np.where(to_b, 1, np.where(to_a, -1, side))
    return a, b


class BatchStepper:
    """One run of every variant of a BatchCircuit (see the module docstring)."""

    def __init__(self, bc, keep_traces=False, progress=None):
        self.bc, self.keep, self.progress = bc, keep_traces, progress
        models = bc.models
        B = self.B = bc.n_var
        mach = [m.values.machine for m in models]

        def col(f):
            return np.array([f(m, mc) for m, mc in zip(models, mach)], dtype=float)

        self.T_end = col(lambda m, mc: m.until_T)
        self.sT = col(lambda m, mc: m.sample_T)
        self.rtol, self.atol = col(lambda m, mc: mc["rtol"]), col(lambda m, mc: mc["atol"])
        self.max_step = col(lambda m, mc: mc["max_step"] if mc["max_step"] > 0
                            else MAX_STEP_SAMPLES * m.sample_T)
        self.thr = col(lambda m, mc: mc["overload"])
        tol = col(lambda m, mc: mc["overload_tol"])
        self.max_steps = col(lambda m, mc: mc["max_steps"])
        self.halt = col(lambda m, mc: mc["halt"]) > 0
        self.check_sqrt = col(lambda m, mc: mc["sqrt_negative"]) == 0
        self.ts = col(lambda m, mc: m.time_scale)
        self.amps = models[0].amplifiers
        self.names = models[0].signals
        self.order = evaluation_order(models[0])    # (the structure every variant shares)
        # samples: k * sample_T for k < n_grid, then T_end when it is off the grid
        self.n_grid = np.floor(self.T_end / self.sT + 1e-9).astype(int) + 1
        last = (self.n_grid - 1) * self.sT
        self.n_tot = self.n_grid + (self.T_end - last > 1e-9 * self.sT)
        self.k_next = np.ones(B, dtype=int)
        self.x = np.array([m.x0 for m in models], dtype=float).reshape(B, bc.n_int)
        self.T = np.zeros(B)
        # (each variant's first regime, condensed once for all: its consistent_bits finds it)
        bc.stack.prime(range(B), [c.clear_bits() for c in bc.circs])
        bc.settle(np.arange(B), [c.consistent_bits(self.x[v]) for v, c in enumerate(bc.circs)])
        with np.errstate(all="ignore"):
            self.f0, y0, _, _ = bc.deriv(self.x, bc.part())
        self.y_prev, self.y_last = y0, y0.copy()
        if self.keep:
            self.off = np.r_[0, np.cumsum(self.n_tot)[:-1]]
            self.Ybuf = np.full((int(self.n_tot.sum()), bc.n_sig), np.nan)
            self.Ybuf[self.off] = y0
        self.peaks = np.abs(y0)
        # the single run's overload rule, a row per variant (solver.Lamps)
        self.lamps = Lamps(self.thr[:, None], tol[:, None], np.abs(y0[:, self.amps]))
        self.events = [[] for _ in range(B)]
        self.halted = [None] * B
        self.fault = [None] * B
        self.done = np.zeros(B, dtype=bool)
        self.T_stop = np.full(B, np.nan)          # a halted run's last sample time
        self.steps = np.zeros(B, dtype=int)
        self.rejected = np.zeros(B, dtype=int)
        self.n_events = np.zeros(B, dtype=int)
        self.dips = np.zeros(B, dtype=int)
        self.nfev = np.ones(B, dtype=int)
        self._cached = None
        self.fast = None                          # the compiled path (``run``), if taken
        self.waiting = np.zeros(B, dtype=bool)    # an accepted step waits for its search
        self.alone = np.zeros(B, dtype=bool)      # sliding: run by the single stepper
        self.flip_times = [{} for _ in range(B)]  # per variant, as a single run's (zeno)
        self._pending = []                        # [(iteration, step arrays)]
        self.n_iter = 0
        self._ran_away(np.arange(B), np.zeros(B), y0, np.ones(B, dtype=bool))
        self._domain_at(np.arange(B), np.zeros(B), y0)
        counting = self.lamps.counting()
        for v in np.flatnonzero(self.halt & counting.any(axis=1) & ~self.done):
            self.halted[v] = (self.names[self.amps[int(np.argmax(counting[v]))]], 0.0)
            self.done[v] = True
            self.T_stop[v] = 0.0
        for v in range(B):      # (after the halts: a run held at once takes no step)
            refused = too_few_steps(self.T_end[v], self.max_step[v], self.max_steps[v])
            if refused:
                self._fail(v, 0.0, "solver", refused)

    # ---------------------------------------------------------------- faults
    def _fail(self, v, T, who, message):
        if self.fault[v] is None and self.halted[v] is None:
            self.fault[v] = RunFault(who, T, T / self.ts[v], message)
            self.done[v] = True

    def _domain_at(self, g, T_at, y, part=None):
        """Fault the variants g whose domain checks fail at signals y (one row each)."""
        m = self.bc.margins(y, part or self.bc.part(g), self.check_sqrt[g])
        if m is None:
            return np.zeros(len(g), dtype=bool)
        vals, margs, who = m
        bad = (margs >= 0).any(axis=1)
        for r in np.flatnonzero(bad):
            j = int(np.argmax(margs[r] >= 0))
            eid, msg = who[j]
            hint = ("; the real circuit latches up (machine setting sqrt_negative=1 makes a "
                    "square root of a negative input output 0)" if "square-root" in msg
                    else "; the real circuit latches up")
            self._fail(g[r], float(T_at[r]), eid, msg.format(vals[r, j]) + hint)
        return bad

    def _violation(self, y, g, part):
        m = self.bc.margins(y, part, self.check_sqrt[g])
        if m is None:
            return np.full(len(g), -np.inf)
        return m[1].max(axis=1)

    def _sig_at(self, part, x, h, K, theta):
        return self.bc.signals(_dense(x, h, K, theta), part)[0]

    def _active(self, r):
        """The variants an iteration computes and their Part: the last set is kept while
        it is not stale, holds every variant r that steps now and r is most of it (rows
        of a finished or waiting variant are computed and ignored: cheaper than
        gathering a new Part at every change)."""
        c = self._cached
        if c is not None and c[2].version == self.bc.version and c[1][r].all() \
                and len(r) >= ACTIVE_FILL * len(c[0]):
            return c[0], c[2]
        part = self.bc.part(None if len(r) == self.B else r)
        mask = np.zeros(self.B, dtype=bool)
        mask[r] = True
        self._cached = (r, mask, part)
        return r, part

    # ----------------------------------------------------------------- loop
    def run(self):
        bc, B = self.bc, self.B
        h = np.minimum(np.minimum(self.max_step, self.sT), self.T_end)
        if bc.n_int:
            with np.errstate(all="ignore"):
                d1 = np.sqrt(np.mean((self.f0 / (self.atol[:, None] + self.rtol[:, None]
                                                 * np.abs(self.x))) ** 2, axis=1))
            h = np.where(d1 > 0, np.minimum(h, 0.01 / np.where(d1 > 0, d1, 1.0)), h)
        self.h = np.maximum(h, 1e-12 * np.maximum(self.T_end, 1.0))
        self.fast, jit_asked = None, False
        t0, shown = time.monotonic(), -1.0
        with np.errstate(all="ignore"):
            while True:
                self.done |= self.T >= self.T_end * (1 - 1e-15)
                r = np.flatnonzero(~self.done & ~self.waiting)
                if self._pending and (not len(r) or self.n_iter - self._pending[0][0]
                                      >= SEARCH_WAIT):
                    self._flush()
                    continue
                if not len(r):
                    break
                if not jit_asked and compiled.wanted(time.monotonic() - t0):
                    self.fast, jit_asked = batchjit.fast(self), True     # (one rule: the
                    # single run's, compiled.wanted: from the start, or once it pays)
                if self.fast is not None:
                    # the quiet steps compiled; the batch takes the steps handed back
                    r = self.fast.advance(self, r)
                    if not len(r):
                        continue
                self._iteration(r)
                self.n_iter += 1
                if self.progress is not None and time.monotonic() - shown > 0.2:
                    shown = time.monotonic()
                    frac = np.where(self.done, 1.0, np.minimum(self.T / self.T_end, 1.0))
                    self.progress(float(frac.mean()), int(self.done.sum()), B, shown - t0)
        return [self._alone(v) if self.alone[v] else self._result(v) for v in range(B)]

    def _iteration(self, r):
        """One attempted step of every variant r (computed over the active set A)."""
        bc = self.bc
        n = bc.n_int
        A, P = self._active(r)
        live = ~self.done[A] & ~self.waiting[A]
        x, T = self.x[A], self.T[A]
        spent = self.steps[A] + self.rejected[A] + self.n_events[A]   # (as a single run counts)
        broke = live & (spent > self.max_steps[A])
        for v in A[broke]:
            self._fail(v, float(self.T[v]), "solver",
                       over_steps(self.max_steps[v], float(self.T[v]), float(self.T_end[v])))
        h = np.minimum(np.minimum(self.h[A], self.max_step[A]), self.T_end[A] - T)
        K = np.empty((7, len(A), n))
        K2 = K.reshape(7, -1)           # the stages as rows: one matrix product per combination
        hb = h[:, None]
        K[0] = self.f0[A]
        for i in range(1, 6):
            K[i] = bc.rates(x + hb * (_AM[i] @ K2[:i]).reshape(x.shape), P)
        x1 = x + hb * (dopri.B[:6] @ K2[:6]).reshape(x.shape)
        f1, y1, aux1, rd1 = bc.deriv(x1, P)
        K[6] = f1
        self.nfev[r] += 6
        if n:
            scale = self.atol[A, None] + self.rtol[A, None] * np.maximum(np.abs(x), np.abs(x1))
            err = np.sqrt(np.mean((hb * (dopri.E @ K2).reshape(x.shape) / scale) ** 2, axis=1))
        else:
            err = np.zeros(len(A))
        fin = np.isfinite(err)
        ok = live & fin & (err <= 1.0) & ~broke
        bad = live & ~ok & ~broke
        if bad.any():
            rb = A[bad]
            self.rejected[rb] += 1
            fac = np.where(fin[bad], np.maximum(SHRINK_MIN, SAFETY * err[bad] ** -ORDER_EXP),
                           SHRINK_MIN)
            self.h[rb] = h[bad] * fac
            for j in np.flatnonzero(self.h[rb] < 1e-14 * np.maximum(1.0, T[bad])):
                v, row = rb[j], np.flatnonzero(bad)[j]
                # as a single run: an output that ran away is the reason, if one did
                for y in (y1[row:row + 1], self.y_prev[v:v + 1]):
                    if self._ran_away(np.array([v]), T[row:row + 1], y, np.ones(1, bool)).any():
                        break
                else:
                    self._fail(v, float(T[row]), "solver", "step size underflow: the circuit "
                               "cannot be integrated here")
        if ok.any():
            self._accepted(P, A, ok, x, T, h, K, x1, f1, y1, aux1, rd1, err)

    def _accepted(self, P, A, ok, x, T, h, K, x1, f1, y1, aux1, rd1, err):
        """Finish the accepted steps (rows ok of the active set A): those with nothing to
        search (no surface crossed, no domain check failed, no overload threshold
        crossed, no overloaded peak inside the step) at once; the others wait (see
        _flush). The midpoint and the checks are computed for every row of A."""
        bc = self.bc
        h_next = h * np.where(err == 0, GROW_MAX, np.minimum(
            GROW_MAX, np.maximum(SHRINK_MIN, SAFETY * np.where(err > 0, err, 1.0) ** -ORDER_EXP)))
        _, ym, auxm, rdm = bc.deriv(_dense(x, h, K, np.full(len(A), 0.5)), P)
        need = self._needs_search(P, A, ym, auxm, rdm, y1, aux1, rd1)
        g = A[ok]
        self.steps[g] += 1
        self.nfev[g] += 1
        w = np.flatnonzero(ok & need)
        if len(w):
            step = (A, x, T, h, K, x1, f1, y1, aux1, rd1, h_next, ym, auxm, rdm)
            self._pending.append((self.n_iter, [a[:, w] if a is K else a[w] for a in step]))
            self.waiting[A[w]] = True
        q = np.flatnonzero(ok & ~need)
        if len(q):
            self._quiet(A[q], x[q], T[q], h[q], K[:, q], x1[q], f1[q], y1[q], h_next[q], ym[q],
                        (P, x, h, K, q))

    def _needs_search(self, Pg, g, ym, auxm, rdm, y1, aux1, rd1):
        """Per variant of g, whether its accepted step needs a search: a surface off its
        bit, a failed domain check, an overload threshold crossed or an overloaded
        amplifier peaking inside the step (the conditions _finish searches for)."""
        bc = self.bc
        need = np.zeros(len(g), dtype=bool)
        if bc.n_surf:
            bits = bc.bits[g]
            for y, aux, rd in ((ym, auxm, rdm), (y1, aux1, rd1)):
                sv = bc.surface_values(y, aux, rd, Pg)
                need |= np.where(bits, sv < 0, sv > 0).any(axis=1)
        for y in (ym, y1):
            need |= self._violation(y, g, Pg) >= 0
            need |= _ran_away_rows(y)
        amps = self.amps
        if len(amps):
            thr = self.thr[g][:, None]
            a = np.abs(self.y_prev.take(g, 0).take(amps, 1))   # (4x faster than np.ix_)
            b, c = np.abs(ym[:, amps]), np.abs(y1[:, amps])
            om, o1 = b > thr, c > thr
            over = self.lamps.over[g]
            need |= ((om != over) | (o1 != om) | ((b > a) & (b >= c) & om)).any(axis=1)
            # an open excursion of a variant that halts may begin to count in this step
            need |= self.halt[g] & over.any(axis=1)
        return need

    def _quiet(self, g, x, T, h, K, x1, f1, y1, h_next, ym, active):
        """An accepted step with nothing to search: peaks, samples, the new state.
        ``active``: (Part, x, h, K, rows of g) of the iteration's active set."""
        top = np.abs(ym)
        np.maximum(top, np.abs(y1), out=top)
        L = self.lamps
        over = L.over[g]
        if over.any():      # open excursions go on: their peak is the step's larger end
            L.peak[g] = np.where(over, np.maximum(L.peak[g], top[:, self.amps]), L.peak[g])
        np.maximum(top, self.peaks[g], out=top)
        self.peaks[g] = top
        T1 = T + h
        self._samples(g, x, T, h, K, T1, y1, active)
        self.T[g], self.x[g], self.f0[g] = T1, x1, f1
        self.y_prev[g], self.y_last[g] = y1, y1
        self.h[g] = h_next

    def _flush(self):
        """Finish every waiting step at once: the searches of all of them share each
        evaluation. A variant that waits does not step meanwhile (it keeps its own
        clock), so what it computes is what it would have computed at once."""
        steps = [st for _, st in self._pending]
        self._pending = []
        cat = [np.concatenate([st[i] for st in steps], axis=1 if i == 4 else 0)
               for i in range(len(steps[0]))]
        self.waiting[cat[0]] = False
        self._finish(self.bc.part(cat[0]), *cat)

    def _finish(self, Pg, g, x, T, h, K, x1, f1, y1, aux1, rd1, h_next, ym, auxm, rdm):
        """An accepted step with its searches: surface crossings located (the step cut
        there and the bits flipped), domain faults, overload crossings and halts, peaks
        refined inside the step; then samples and the new state."""
        bc = self.bc
        th, dip = self._locate_surfaces(Pg, g, x, h, K, ym, auxm, rdm, y1, aux1, rd1)
        self.dips[g[dip]] += 1
        crossed = np.isfinite(th) & ~dip        # a dip ends the step before it, bits kept
        th = np.where(np.isfinite(th), th, 1.0)
        tm = 0.5 * th
        c = np.flatnonzero(crossed | dip)
        if len(c):
            x1, f1, y1, ym = x1.copy(), f1.copy(), y1.copy(), ym.copy()
            x1[c] = _dense(x[c], h[c], K[:, c], th[c])
            Pc = bc.part(g[c])
            f1[c], y1[c], _, _ = bc.deriv(x1[c], Pc)
            ym[c] = self._sig_at(Pc, x[c], h[c], K[:, c], tm[c])
            self.nfev[g[c]] += 2
        faulted = self._check_domain(Pg, g, x, T, h, K, tm, th, ym, y1)
        mid_peak = self._refine_peaks(g, x, h, K, th, ym, y1)
        halt_th = self._overloads(g, x, T, h, K, (tm, th), (ym, y1), mid_peak)
        stop = faulted | np.isfinite(halt_th)
        for j in np.flatnonzero(np.isfinite(halt_th) & ~faulted):
            v, tc = g[j], halt_th[j]
            Tc = T[j] + tc * h[j]
            yh = self._sig_at(bc.part(g[j:j + 1]), x[j:j + 1], h[j:j + 1], K[:, j:j + 1],
                              np.array([tc]))[0]
            self._samples(g[j:j + 1], x[j:j + 1], T[j:j + 1], h[j:j + 1], K[:, j:j + 1],
                          np.array([Tc]), yh[None])
            self.done[v], self.T_stop[v] = True, Tc
            self.T[v], self.x[v], self.y_last[v] = Tc, _dense(
                x[j:j + 1], h[j:j + 1], K[:, j:j + 1], np.array([tc]))[0], yh
        go = np.flatnonzero(~stop)
        if not len(go):
            return
        g, T1 = g[go], T[go] + th[go] * h[go]
        self._samples(g, x[go], T[go], h[go], K[:, go], T1, y1[go])
        self.T[g], self.x[g], self.f0[g] = T1, x1[go], f1[go]
        self.y_prev[g], self.y_last[g] = y1[go], y1[go]
        hn = h_next[go]
        cg = crossed[go]
        if cg.any():
            e = g[cg]
            self.n_events[e] += 1
            self._flip(e)
            self.f0[e], self.y_prev[e], _, _ = bc.deriv(self.x[e], bc.part(e))
            self.y_last[e] = self.y_prev[e]
            hn = np.where(cg, np.maximum(hn, h[go]), hn)
        self.h[g] = hn

    # ------------------------------------------------------------- surfaces
    def _locate_surfaces(self, Pg, g, x, h, K, ym, auxm, rdm, y1, aux1, rd1):
        """Per variant, the earliest theta at which a surface disagrees with its bit (nan
        where none does) and whether it is only a dip; searched as
        solver._Stepper._locate_surfaces does: the first surface across (the lowest
        index) is asked once bracketed to DIP_XTOL whether it dips (``_dips``), and a
        dip ends the variant's step at the last point before it, bits kept."""
        bc = self.bc
        out = np.full(len(g), np.nan)
        dip = np.zeros(len(g), dtype=bool)
        if not bc.n_surf:
            return out, dip
        bits = bc.bits[g]
        sm, s1 = bc.surface_values(ym, auxm, rdm, Pg), bc.surface_values(y1, aux1, rd1, Pg)
        crm, cr1 = np.where(bits, sm < 0, sm > 0), np.where(bits, s1 < 0, s1 > 0)
        mid = crm.any(axis=1)
        cr = np.where(mid[:, None], crm, cr1)
        lo, hi = np.where(mid, 0.0, 0.5), np.where(mid, 0.5, 1.0)
        p, s = np.nonzero(cr)
        if not len(p):
            return out, dip
        old = bits[p, s]
        Pp = bc.part(g[p])
        first = np.r_[True, p[1:] != p[:-1]]      # (row-major: each row's lowest surface)

        def theta(k, u):
            return lo[p[k]] + u * (hi[p[k]] - lo[p[k]])

        def gval(u):
            xs = _dense(x[p], h[p], K[:, p], theta(slice(None), u))
            return bc.surfaces_at(xs, Pp)[np.arange(len(p)), s]

        def early(k, ua, ub):
            r = p[k]
            dip[r] = self._dips(g[r], x[r], h[r], K[:, r], theta(k, ua), theta(k, ub))
            out[r] = np.where(dip[r], theta(k, ua), out[r])
            return dip[p]

        if self.fast is not None:     # (the compiled path: the same search, compiled)
            ub = self.fast.bracket_surfaces(g[p], x[p], h[p], K[:, p], lo[p], hi[p], s, old,
                                            early, first, LOCATE_ITERATIONS)[1]
        else:
            ub = _bracket(gval, old, len(p), early, first)[1]
        th = np.where(dip[p], np.nan, theta(slice(None), ub))
        np.fmin.at(out, p, th)
        return out, dip

    def _dips(self, g, x, h, K, t_old, t_new):
        """solver._Stepper._dip for the variants g, whose interpolants crossed between
        t_old and t_new: nothing across at t_old (no earlier crossing), the step past
        DIP_MIN_THETA, and the latched field at t_new pushing every surface across
        there back (sliding.pushes_back_rows, one evaluation for all of them)."""
        bc = self.bc
        dip = np.zeros(len(g), dtype=bool)
        if not bc.n_int:
            return dip
        P = bc.part(g)
        bits = bc.bits[g]
        s_old = bc.surfaces_at(_dense(x, h, K, t_old), P)
        x_new = _dense(x, h, K, t_new)
        f, y, aux, rd = bc.deriv(x_new, P)
        s_new = bc.surface_values(y, aux, rd, P)
        across = np.where(bits, s_new < 0, s_new > 0)
        c = np.flatnonzero(~np.where(bits, s_old < 0, s_old > 0).any(axis=1)
                           & (t_old >= DIP_MIN_THETA))
        if len(c):
            P2 = bc.part(np.r_[g[c], g[c]])
            dip[c] = pushes_back_rows(lambda X: bc.surfaces_at(X, P2), x_new[c], f[c],
                                      bits[c], across[c])
        self.nfev[g] += 2
        self.nfev[g[c]] += 2
        return dip

    def _flip(self, e):
        """Flip every bit its surface disagrees with at the current instant, repeatedly
        (solver._Stepper._flip, for the variants e at their events)."""
        bc, live = self.bc, np.asarray(e)
        before = bc.bits[live].copy()
        try:
            self._cascade(live)
        finally:
            self._zeno(live, before)
            self._hand_over_sliding(np.asarray(e), before)

    def _zeno(self, e, before):
        """solver._Stepper._zeno for the variants e: each surface an event flipped
        (against the bits before it) is recorded; one that keeps flipping within a
        vanishing time chatters (a fault)."""
        for j, v in enumerate(e):
            for k in np.flatnonzero(self.bc.bits[v] != before[j]):
                owner = self.bc.models[v].surfaces[k].owner
                chatters = zeno(self.flip_times[v], k, float(self.T[v]), float(self.T_end[v]),
                                owner)
                if chatters:
                    self._fail(v, float(self.T[v]), owner, chatters)

    def _cascade(self, live):
        bc = self.bc
        for _ in range(MAX_EVENT_CASCADE):
            Pl = bc.part(live)
            _, ye, auxe, rde = bc.deriv(self.x[live], Pl)
            sv = bc.surface_values(ye, auxe, rde, Pl)
            bits = bc.bits[live]
            flip = np.where(bits, sv < 0, sv > 0)
            has = flip.any(axis=1)
            if not has.any():
                return
            js = np.flatnonzero(has)
            vs = live[js]
            was = bc.ic_active[vs].copy()       # (the integrators in IC: Circuit.resetting)
            bc.latch(vs, bits[js] ^ flip[js])
            now = bc.ic_active[vs]
            for j, k in zip(*np.nonzero(flip[js])):
                v = vs[j]
                s = bc.models[v].surfaces[k]
                self.events[v].append((float(self.T[v]), s.owner, s.name,
                                       not bool(bits[js[j], k])))
            for j, i in zip(*np.nonzero(was & ~now)):
                # leaving IC: the integrator starts from the value its output held
                self.x[vs[j], i] = ye[js[j], bc.models[vs[j]].integrators[i].sig]
            newly = now & ~was
            n = np.flatnonzero(newly.any(axis=1))
            if len(n):
                yn = bc.deriv(self.x[vs[n]], bc.part(vs[n]))[1]
                for r, i in zip(*np.nonzero(newly[n])):
                    self.x[vs[n[r]], i] = bc.models[vs[n[r]]].integrators[i].ic_output(yn[r])
            live, flip = live[has], flip[has]
        for v, row in zip(live, flip):
            self._fail(v, float(self.T[v]), bc.models[v].surfaces[int(np.argmax(row))].owner,
                       "switching chatters: the surfaces keep flipping at one instant")

    def _hand_over_sliding(self, e, before):
        """The batch has no sliding flow (solver.py's Filippov average, sliding.py): a
        variant whose event flipped a surface without hysteresis (any of them, when
        several flip together: a comparator and the limiter it drives) that its new
        side's field pushes straight back across, so that both sides pull onto it (where
        a single run may begin to slide), is taken out of the batch and run alone by the
        single-run stepper (``_result``). Its row is then the single run's by
        construction; the test is the dips' (sliding.pushes_back_rows), so a variant
        that crosses and goes on stays in the batch."""
        bc = self.bc
        live = ~self.done[e]
        if not bc.n_int or not live.any():
            return
        e, before = e[live], before[live]
        flipped = bc.bits[e] != before
        hyst = np.array([bc.circs[v].off0 != bc.circs[v].off1 for v in e]).reshape(flipped.shape)
        flipped &= ~hyst
        c = np.flatnonzero(flipped.any(axis=1))
        if not len(c):
            return
        g, flipped = e[c], flipped[c]
        f = bc.deriv(self.x[g], bc.part(g))[0]
        P2 = bc.part(np.r_[g, g])
        back = np.zeros(len(g), dtype=bool)
        for k in np.flatnonzero(flipped.any(axis=0)):   # each surface on its own, as
            one = np.zeros_like(flipped)                # solver._try_slide asks them
            one[:, k] = flipped[:, k]
            back |= one[:, k] & pushes_back_rows(lambda X: bc.surfaces_at(X, P2), self.x[g],
                                                 f, before[c], one)
            self.nfev[g] += 2
        self.nfev[g] += 1
        for v in g[back]:
            self.alone[v] = True
            self.done[v] = True

    # --------------------------------------------------------------- domains
    def _ran_away(self, g, T_at, y, rows):
        """Fault the variants g (where ``rows``) whose outputs y ran away or are not
        finite, as a single run does (solver.ran_away); the rows faulted."""
        hit = rows & _ran_away_rows(y)
        for r in np.flatnonzero(hit):
            v = g[r]
            sig, what = ran_away(y[r], self.order, self.amps, self.lamps, self.ts[v], v)
            self._fail(v, float(T_at[r]), self.names[sig], what)
        return hit

    def _check_domain(self, Pg, g, x, T, h, K, tm, th, ym, y1):
        """Locate the first instant a domain check fails in each variant's step; fault it."""
        faulted = np.zeros(len(g), dtype=bool)
        prev = np.zeros(len(g))
        for pt, y in ((tm, ym), (th, y1)):
            faulted |= self._ran_away(g, T + pt * h, y, ~faulted)
            viol = self._violation(y, g, Pg)
            j = np.flatnonzero((viol >= 0) & ~faulted)
            if len(j):
                a, b = prev[j], pt[j]
                Pj = self.bc.part(g[j])

                def fun(u, j=j, a=a, b=b, Pj=Pj):
                    return self._violation(self._sig_at(Pj, x[j], h[j], K[:, j],
                                                        a + u * (b - a)), g[j], Pj)

                tc = a + _locate(fun, np.zeros(len(j), dtype=bool), len(j)) * (b - a)
                yc = self._sig_at(Pj, x[j], h[j], K[:, j], tc)
                hit = self._domain_at(g[j], T[j] + tc * h[j], yc, Pj)
                rest = ~hit
                if rest.any():
                    jr = j[rest]
                    self._domain_at(g[jr], T[jr] + pt[jr] * h[jr], y[jr])
                faulted[j] = True
            prev = pt
        return faulted

    # ------------------------------------------------------------- overloads
    def _overloads(self, g, x, T, h, K, thetas, ys, mid_peak):
        """Threshold crossings over the sub-intervals; the halt theta per variant (nan:
        none). solver._Stepper._overloads, vectorised over (variant, amplifier) pairs,
        with its rule of what counts (Lamps): a variant that halts stops where its first
        counting excursion began (at the step's start if that was in an earlier step)."""
        amps, L = self.amps, self.lamps
        out = np.full(len(g), np.nan)
        if not len(amps):
            for y in ys:
                self.peaks[g] = np.maximum(self.peaks[g], np.abs(y))
            return out
        live = ~self.done[g]
        prev = np.zeros(len(g))
        starts = np.zeros((len(g), len(amps)))     # theta where an excursion began here
        who = {}
        thr = self.thr[g]
        for n, (th, y) in enumerate(zip(thetas, ys)):
            ay = np.abs(y[:, amps])
            now = ay > thr[:, None]
            p, a = np.nonzero((now != L.over[g]) & live[:, None])
            if len(p):
                sj = amps[a]
                lo, hi = prev[p], th[p]
                old = L.over[g[p], a]
                Pp = self.bc.part(g[p])

                def fun(u, p=p, sj=sj, lo=lo, hi=hi, Pp=Pp):
                    ys_ = self._sig_at(Pp, x[p], h[p], K[:, p], lo + u * (hi - lo))
                    return np.abs(ys_[np.arange(len(p)), sj]) - thr[p]

                tc = lo + _locate(fun, old, len(p)) * (hi - lo)
                Tc = T[p] + tc * h[p]
                for k in range(len(p)):
                    v, j = g[p[k]], a[k]
                    if now[p[k], j]:
                        L.over[v, j], L.since[v, j], L.peak[v, j] = True, Tc[k], thr[p[k]]
                        starts[p[k], j] = tc[k]
                    else:
                        L.close((v, j), Tc[k])
            rows = g[live]
            if len(rows):
                step = mid_peak[live] if n == 0 else ay[live]
                L.peak[rows] = np.where(L.over[rows], np.maximum(L.peak[rows], step), L.peak[rows])
            for r in np.flatnonzero(live & self.halt[g]):
                hit = np.flatnonzero(L.counting()[g[r]])
                if len(hit):
                    k = hit[int(np.argmin(starts[r, hit]))]
                    out[r], who[g[r]] = starts[r, k], self.names[amps[k]]
            stopping = np.isfinite(out) & live
            for j in np.flatnonzero(stopping):
                v = g[j]
                yh = self._sig_at(self.bc.part(g[j:j + 1]), x[j:j + 1], h[j:j + 1], K[:, j:j + 1],
                                  out[j:j + 1])[0]
                self.peaks[v] = np.maximum(self.peaks[v], np.abs(yh))
                self.halted[v] = (who[v], float(T[j] + out[j] * h[j]))
            go = live & ~stopping
            self.peaks[g[go]] = np.maximum(self.peaks[g[go]], np.abs(y[go]))
            live = go
            prev = th
        return out

    def _refine_peaks(self, g, x, h, K, th, ym, y1):
        """|y| of the amplifiers at the middle, with the maximum of an overloaded amplifier
        that peaks inside the step found by golden section, over every such (variant,
        amplifier) pair at once (solver._Stepper._step_peaks)."""
        amps = self.amps
        if not len(amps):
            return np.zeros((len(g), 0))
        a, b, c = (np.abs(self.y_prev[g][:, amps]), np.abs(ym[:, amps]), np.abs(y1[:, amps]))
        p, j = np.nonzero((b > a) & (b >= c) & (b > self.thr[g][:, None]) & ~self.done[g][:, None])
        if not len(p):
            return b
        sj = amps[j]
        Pp = self.bc.part(g[p])

        def f(t):
            return np.abs(self._sig_at(Pp, x[p], h[p], K[:, p], t)[np.arange(len(p)), sj])

        lo, hi = np.zeros(len(p)), th[p].copy()
        u, v = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
        fu, fv = f(u), f(v)
        for _ in range(PEAK_ITERATIONS):
            left = fu < fv
            lo = np.where(left, u, lo)
            hi = np.where(left, hi, v)
            nu = np.where(left, v, hi - GOLDEN * (hi - lo))
            nv = np.where(left, lo + GOLDEN * (hi - lo), u)
            nfu_known = np.where(left, fv, np.nan)
            nfv_known = np.where(left, np.nan, fu)
            fresh = f(np.where(left, nv, nu))
            fu = np.where(left, nfu_known, fresh)
            fv = np.where(left, fresh, nfv_known)
            u, v = nu, nv
        best = np.maximum(fu, fv)
        np.maximum.at(self.peaks, (g[p], sj), best)
        b[p, j] = np.maximum(b[p, j], best)
        return b

    # --------------------------------------------------------------- samples
    def _sample_count(self, g, lim):
        """Per variant g, how many of its sample instants lie at or before lim."""
        sT, ng = self.sT[g], self.n_grid[g]
        k = np.clip(np.floor(lim / sT).astype(int) + 1, 0, ng)
        for _ in range(3):
            k = np.where((k < ng) & (k * sT <= lim), k + 1, k)
            k = np.where((k > 0) & ((k - 1) * sT > lim), k - 1, k)
        extra = (self.n_tot[g] > ng) & (k == ng) & (self.T_end[g] <= lim)
        return k + extra

    def _samples(self, g, x, T, h, K, T1, y1, active=None):
        """The samples inside the steps of the variants g (from T to T1) and at their
        ends, into the peaks (and the traces). With ``active`` (as for _quiet) each
        step's first inner sample is computed over the whole active set, whose Part is
        at hand (rows without one at theta 1, ignored): most steps hold a sample, and
        gathering a Part for them costs about half an evaluation."""
        lim = T1 * (1 + 1e-14) + 1e-300
        k1 = self._sample_count(g, lim)
        k0 = self.k_next[g]
        cnt = np.maximum(k1 - k0, 0)
        if not cnt.any():
            return
        rows = np.repeat(np.arange(len(g)), cnt)
        start = np.cumsum(cnt) - cnt                  # each variant's first row
        ks = k0[rows] + np.arange(len(rows)) - start[rows]
        v = g[rows]
        Ts = np.where(ks < self.n_grid[v], ks * self.sT[v], self.T_end[v])
        at_end = np.abs(Ts - T1[rows]) <= 1e-14 * np.maximum(1.0, T1[rows])
        inner = np.flatnonzero(~at_end)
        if len(inner):
            rr = rows[inner]
            theta = (Ts[inner] - T[rr]) / h[rr]
            # a sample at the step's end is y1, already in the peaks; the inner ones by
            # their rank in the step, so each variant appears once per update
            rank = (np.arange(len(rows)) - start[rows])[inner]
            if active is None:
                Yi = self._sig_at(self.bc.part(g[rr]), x[rr], h[rr], K[:, rr], theta)
            else:
                P, xa, ha, Ka, q = active
                Yi = np.empty((len(rr), self.bc.n_sig))
                first = rank == 0
                th_a = np.ones(len(ha))
                th_a[q[rr[first]]] = theta[first]
                Yi[first] = self._sig_at(P, xa, ha, Ka, th_a)[q[rr[first]]]
                more = ~first
                if more.any():
                    rm = rr[more]
                    Yi[more] = self._sig_at(self.bc.part(g[rm]), x[rm], h[rm], K[:, rm],
                                            theta[more])
            aY = np.abs(Yi)
            for j in range(int(rank.max()) + 1):
                at = rank == j
                gv = v[inner[at]]
                self.peaks[gv] = np.maximum(self.peaks[gv], aY[at])
        if self.keep:
            Y = np.empty((len(rows), self.bc.n_sig))
            Y[at_end] = y1[rows[at_end]]
            if len(inner):
                Y[inner] = Yi
            self.Ybuf[self.off[v] + ks] = Y
        self.k_next[g] = np.maximum(k0, k1)

    # ---------------------------------------------------------------- result
    def _alone(self, v):
        """The single run of variant v (``_hand_over_sliding``), as a VariantRun."""
        model = self.bc.models[v]
        try:
            r = simulate(model)
        except RunFault as exc:
            return VariantRun(model, self.peaks[v].copy(), self.y_last[v].copy(), [], [],
                              {}, fault=exc, alone=True)
        run = VariantRun(model, r.peaks, r.Y[-1].copy(), r.overloads, r.events, r.stats,
                         r.halted, None, chatter=r.chatter, alone=True)
        if self.keep:
            run.T, run.Y = r.T, r.Y
        return run

    def _result(self, v):
        model = self.bc.models[v]
        overloads = self.lamps.overloads(model, self.peaks[v], self.T[v], self.halted[v], v)
        stats = {"steps": int(self.steps[v]), "rejected": int(self.rejected[v]),
                 "events": int(self.n_events[v]), "dips": int(self.dips[v]),
                 "rhs_evaluations": int(self.nfev[v])}
        run = VariantRun(model, self.peaks[v].copy(), self.y_last[v].copy(), overloads,
                         self.events[v], stats, self.halted[v], self.fault[v])
        if self.keep:
            k = int(self.k_next[v])
            Ts = np.where(np.arange(k) < self.n_grid[v], np.arange(k) * self.sT[v], self.T_end[v])
            Y = self.Ybuf[self.off[v]:self.off[v] + k].copy()
            if self.halted[v] is not None and (not k or Ts[-1] < self.T_stop[v]):
                Ts, Y = np.append(Ts, self.T_stop[v]), np.vstack([Y, self.y_last[v]])
            run.T, run.Y = Ts, Y
        return run
