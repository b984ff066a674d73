"""The stepper: Dormand-Prince 5(4) with error control, dense output and located events,
RODAS4 where the circuit is stiff.

The contract of ``simulate`` (the methods themselves are in dopri.py and rosenbrock.py,
the sliding flow in sliding.py):

1. State. Computer time T, the integrator state x, the latched regime bits (comparator
   states, limiter and clip corners, absolute-value signs) and f0 = dx/dT at (T, x).
   Bits never change inside a step, so the right-hand side is smooth there and the
   method keeps its full order through every discontinuity.
2. Step. ``dp_step`` proposes x(T + h) and an embedded error estimate; the step is
   accepted when the scaled RMS error is <= 1 (``StepControl``), else retried smaller.
   h never exceeds max_step (default MAX_STEP_SAMPLES sample intervals, so a pulse
   shorter than half a step cannot hide between the checks) nor the end of the run.
3. Surfaces. After an accepted step every surface is evaluated at the middle of the
   step (on the dense-output interpolant) and at its end (both at once, signed by
   their bits: Circuit.crosses; searched only when one disagrees). A surface whose sign
   disagrees with its bit has been crossed: the first crossing is located on the
   interpolant (EVENT_XTOL of the step), the step is cut there, the bits flip
   (repeatedly, while the flips themselves move other surfaces: at most
   MAX_EVENT_CASCADE times) and integration restarts from the event. A surface exactly
   on zero agrees with either bit, so a stopped ramp does not retrigger. Surfaces that
   cross together (two elements watching one condition) are searched once. A crossing
   where the latched field pushes every crossed surface back is the step's dip, not an
   event (sliding.pushes_back): the step ends on the old side, the bits stay. Each
   regime seen lately keeps its latched circuit (REGIME_CACHE), so flipping back costs
   no re-latching.
4. Sliding. When a flipped surface pushes back from both sides (a comparator switching
   a switch in its own loop, no hysteresis; the other side is asked only where the side
   taken pushes onto the surface, sliding.may_slide) the run follows Filippov's sliding flow on
   it (sliding.py) instead of chattering, until one side stops pushing back; each
   episode is reported (element, where, how long, the flips a real comparator with the
   machine's switch_time would make). A surface that still flips ZENO_FLIPS times
   within ZENO_SPAN of the run is a fault that says so.
5. Faults. Every output is checked at the middle and end of every step: a non-finite
   output, or one past RUNAWAY_MU, stops the run naming the element that ran away
   first (with its overload, which is the real event) rather than letting the
   arithmetic overflow; square-root inputs and divisors leaving their domain are
   located and reported at the instant they do. numpy's floating-point warnings are
   silenced inside the run: what they would say is reported here instead.
6. Overloads. Each amplifier's crossings of the overload threshold are located on the
   interpolant (first_T, time over); the peak of an overloaded amplifier inside a step
   is found by golden-section search. An excursion counts as an overload only if its
   peak exceeds threshold * (1 + overload_tol), so a variable scaled to exactly 1 MU is
   not an overload through rounding; halt=1 drops to HOLD at the threshold crossing of
   the first excursion that counts.
7. Samples. Rows at every sample instant (and at the end, or at the halt) come from
   the interpolant (a step's rows evaluated one by one up to SAMPLE_SINGLE_MAX of
   them, else all at once: the same numbers either way) and written in place into the
   current chunk, which goes to the sink when full: chunks of at most
   SINK_CHUNK_ROWS, in time order, each row exactly once. Without a sink the trace is
   one chunk, the array the run returns (nothing copied), after checking before the
   run that it fits (MEMORY_TRACE_BYTES).
8. Budget. A run stops with a fault beyond the machine's max_steps steps (accepted,
   rejected and located events) or max_wall seconds of wall time, and at once when
   max_step leaves it more steps to take than that. A progress callback, if given, is
   called every PROGRESS_STEPS steps.
9. Stiffness. Explicit steps held by stability, not accuracy (``StiffnessTest``) are
   detected after a few steps; the note names the fast element and its time constant.
   Where implicit steps may grow past IMPLICIT_GAIN times the explicit stability limit
   (max_step bounds the gain), the run goes on with RODAS4 steps (rosenbrock.py, its
   interpolant in the same dense-output form, so items 3 to 7 hold as they are), back
   to explicit ones once NONSTIFF_STEPS implicit steps in a row are well inside the
   explicit limit (EXPLICIT_MARGIN). An implicit step that leaves a surface it starts
   on at once while the field pushes it back is retried smaller (``_overshoots``).
   Otherwise a run that the explicit limit would take past max_steps is refused at
   once, naming the fast element, the time constants and what to do.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..errors import RunFault, UsageError
from . import rosenbrock
from .circuit import Circuit, peak_rows
from .dopri import (NONSTIFF_STEPS, STABILITY_LIMIT, UNDERFLOW, StepControl, StiffnessTest, dense,
                    dense_many, dense_mid, dp_step, jacobian)
from .sliding import Sliding, may_slide, pushes_back, slides

__all__ = ["simulate", "RunResult", "Overload", "Chatter", "SampleSink", "MemorySink", "trace_rows"]

EVENT_XTOL = 1e-13       # event location tolerance, as a fraction of the step
EVENT_MAX_ITER = 200     # regula falsi iterations (the tolerance is reached long before)
MAX_EVENT_CASCADE = 50   # flips at one instant before it counts as chattering
ZENO_FLIPS = 100         # a surface flipping this many times ...
ZENO_SPAN = 1e-9         # ... within this fraction of the run chatters (no sliding flow)
GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0  # golden-section search for a peak inside a step
PEAK_ITERATIONS = 40     # brackets the peak's time to 0.618**40 ~ 4e-9 of the step
MAX_STEP_SAMPLES = 10    # default largest step: this many sample intervals (max_step = 0)
RUNAWAY_MU = 1e100       # an output past this has run away (the arithmetic stays finite)
SAMPLE_RTOL = 1e-14      # a sample this close (relative) to a step's end is that end
GRID_TOL = 1e-9          # sample intervals: an until this close to a grid point ends on it
END_RTOL = 1e-15         # the run is done within this fraction of its end
STIFF_ZERO = 1e-12       # modes this much slower than the fastest count as zero (integrators)
SINK_CHUNK_ROWS = 4096   # rows handed to a sink at a time
MEMORY_TRACE_BYTES = 2 ** 30  # a trace kept in memory (no sink) may take this much
PROGRESS_STEPS = 500     # steps between progress calls and wall-time checks
JIT_ASK_STEPS = 50       # steps between asking whether to load the compiled path (auto:
                         # after compiled.JIT_AFTER = 0.3 s, some 3000 numpy steps)
SAMPLE_SINGLE_MAX = 3    # a step's inner sample rows up to this many are evaluated one by
                         # one: measured on the copying patch, a row costs ~7 us alone and
                         # a batch ~17 us + 1.4 us a row (2 rows 14 against 21 us, 3 rows
                         # 21 against 22, 4 rows 27 against 23)
DIP_MIN_THETA = 1e-3     # a dip this early in a step is taken as a crossing (no stall)
DIP_XTOL = 1e-6          # a dip is told from a crossing once bracketed to this fraction
                         # of the window, and the step ends there: no search to EVENT_XTOL
                         # (ending 1e-3 short of the dip cost rejected steps after it)
REGIME_CACHE = 32        # circuits kept latched, one per regime (a sliding flow and its
                         # test need two or three latched at once): flipping back to a regime
                         # seen lately costs no re-latching (set_bits re-latches every group,
                         # and condenses the rows of a regime that circuit has not seen);
                         # the copying patch's cases latch up to 7 (the sliding test
                         # latches the other side only of a surface that may slide:
                         # sliding.may_slide; before, its neighbours made up to 23)
IMPLICIT_GAIN = 4.0      # switch to the implicit method (rosenbrock.py) only where it lets
                         # the step grow past this many times the explicit stability limit
                         # (max_step bounds the gain): a RODAS4 step costs about three
                         # explicit ones (measured on the copying patch: 130 us against 43 us;
                         # the batched difference Jacobian alone 46 us) and is of lower order;
                         # C-retraction's mild stiffness (limit 0.43 s, max_step 0.5 s) stays
                         # explicit, the no-load cases' (0.05 s and falling) does not
EXPLICIT_MARGIN = 0.5    # back to the explicit method after NONSTIFF_STEPS implicit steps
                         # whose next step is this far inside its stability limit (h rho <
                         # EXPLICIT_MARGIN * STABILITY_LIMIT), so it does not at once hover
                         # on the boundary again
_TINY = np.finfo(float).tiny


# ------------------------------------------------------------------- results
@dataclass
class Overload:
    element: str
    label: str
    first_T: float
    first_t: float
    peak_MU: float
    time_over: float    # problem seconds above the threshold


@dataclass
class Chatter:
    """A comparator that chattered: the run followed its average (sliding) flow."""

    element: str
    surface: str
    T_start: float
    t_start: float
    T_end: float
    t_end: float
    flips: float        # estimated switchings of a real comparator (machine switch_time)
    ripple_MU: float    # estimated peak-to-peak ripple of its input, MU
    tau: float          # the switching time the estimates assume, computer seconds

    def describe(self):
        return (f"{self.element} chattered from T={self.T_start:.6g} s (t={self.t_start:.6g} s) "
                f"to T={self.T_end:.6g} s (t={self.t_end:.6g} s): the trace is the average "
                f"(sliding on its switching surface); a real comparator would switch about "
                f"{self.flips:,.0f} times (switch_time {self.tau:g} s) with a ripple of about {self.ripple_MU:.2g} MU")


@dataclass
class RunResult:
    """What a run produced: samples of every signal (None when streamed to a sink),
    overloads, events, chattering, notes, statistics."""

    model: object
    T: np.ndarray | None
    Y: np.ndarray | None           # samples x signals, MU
    peaks: np.ndarray              # peak |output| per signal over the whole run, MU
    overloads: list
    events: list                   # (T, element, surface, new bit)
    stats: dict = field(default_factory=dict)
    halted: tuple | None = None    # (element, T) when halt-to-HOLD stopped the run
    chatter: list = field(default_factory=list)   # Chatter episodes
    notes: list = field(default_factory=list)     # what the user should know (stiffness)

    @property
    def t(self):
        return None if self.T is None else self.T / self.model.time_scale


# --------------------------------------------------------------------- sinks
class SampleSink(Protocol):
    """Receives the rows of a run: ``write`` gets each chunk once, in time order; the
    arrays are the sink's to keep (the run never writes to them again)."""

    def start(self, model) -> None: ...
    def write(self, T: np.ndarray, Y: np.ndarray) -> None: ...
    def close(self) -> None: ...


class MemorySink:
    """Keeps the rows in memory: RunResult.T and .Y of a run without a sink. ``simulate``
    hands it the whole trace as one chunk (rows written in place, nothing copied)."""

    def start(self, model):
        self.chunks_T, self.chunks_Y, self.n_sig = [], [], model.n_sig

    def write(self, T, Y):
        self.chunks_T.append(T)
        self.chunks_Y.append(Y)

    def close(self):
        if len(self.chunks_T) == 1:
            self.T, self.Y = self.chunks_T[0], self.chunks_Y[0]
        elif self.chunks_T:
            self.T, self.Y = np.concatenate(self.chunks_T), np.concatenate(self.chunks_Y)
        else:
            self.T, self.Y = np.zeros(0), np.zeros((0, self.n_sig))
        self.chunks_T = self.chunks_Y = None


class _Samples:
    """The sample schedule (k * sample_T, and the end) and the chunked hand-over: rows
    are written in place into the chunk (``slots``, ``commit``), a chunk of at most
    ``chunk_rows`` rows (and never more than the run has still to come), allocated when
    the first of its rows is due."""

    def __init__(self, sample_T, T_end, n_sig, sink, chunk_rows=SINK_CHUNK_ROWS):
        self.dT, self.T_end = sample_T, T_end
        self.n, self.extra = self.schedule(sample_T, T_end)
        self.sink, self.n_sig = sink, n_sig
        self.k = 0
        self.chunk_rows = max(1, min(chunk_rows, self.rows))
        self.bT = self.bY = None
        self.fill = 0

    @staticmethod
    def schedule(sample_T, T_end):
        """(rows on the k * sample_T grid, whether one more row sits at T_end)."""
        n = int(np.floor(T_end / sample_T + GRID_TOL)) + 1
        return n, T_end - (n - 1) * sample_T > GRID_TOL * sample_T

    @property
    def rows(self):
        return self.n + int(self.extra)

    def time(self, k):
        return k * self.dT if k < self.n else self.T_end

    def room(self, need=0):
        """Rows left in the current chunk: a new one once the last was handed over, of
        chunk_rows rows or the rows still to come (at least ``need``), whichever is
        fewer (0: none to come)."""
        if self.bY is None:
            size = min(self.chunk_rows, max(self.rows - self.k, need))
            if size <= 0:
                return 0
            self.bT, self.bY = np.empty(size), np.empty((size, self.n_sig))
        return len(self.bT) - self.fill

    def due(self, T1, limit):
        """Sample times up to T1 (at most ``limit`` of them), from the next one on
        (``due_rows``); a list of floats (a step's one or two rows cost less so than as
        an array)."""
        k, dT = self.k, self.dT
        j, end = due_rows(k, min(self.rows, k + limit), self.n, dT, self.T_end, T1)
        Ts = [i * dT for i in range(k, j)]     # (a list of floats: the same products)
        if end:
            Ts.append(self.T_end)
        return Ts

    def slots(self, n):
        """The next n rows of the chunk (n <= ``room()``), to be written, then ``commit``."""
        return self.bY[self.fill:self.fill + n]

    def commit(self, Ts):
        """The rows at times Ts (just written into ``slots(len(Ts))``) are done."""
        n = len(Ts)
        self.bT[self.fill:self.fill + n] = Ts
        self.fill += n
        self.k += n
        if self.fill == len(self.bT):
            self.flush()

    def put(self, Ts, Ys):
        """Rows given whole (copied into the chunks)."""
        i = 0
        while i < len(Ts):
            take = min(len(Ts) - i, self.room(len(Ts) - i))
            self.slots(take)[:] = Ys[i:i + take]
            self.commit(Ts[i:i + take])
            i += take

    def flush(self):
        if self.fill:
            self.sink.write(self.bT[:self.fill], self.bY[:self.fill])
            self.bT = self.bY = None
            self.fill = 0


def due_rows(k, hi, n, dT, T_end, T1):
    """The sample rows due by T1, from row k on and below row hi (of n rows on the
    k * dT grid, then the end row T_end): (j, end), the grid rows k .. j-1, counted in
    scalars (i * dT <= T1 within SAMPLE_RTOL), and whether the end row follows them.
    Scalars only: the compiled fast path (compiled.py) compiles this function."""
    last = T1 * (1 + SAMPLE_RTOL) + _TINY
    if k >= hi or (k * dT if k < n else T_end) > last:
        return k, False
    j = min(hi, n, int(last / dT) + 2)   # rows from here on are past T1
    while j > k and (j - 1) * dT > last:
        j -= 1
    j = max(j, k)
    return j, hi > n and j == n and T_end <= last


def trace_rows(model, T_end=None) -> int:
    """How many rows a run to T_end (computer seconds; default: the model's until) samples."""
    n, extra = _Samples.schedule(model.sample_T, model.until_T if T_end is None else T_end)
    return n + int(extra)


def memory_check(model, T_end):
    """Refuse, before the run, a trace that would not fit in memory."""
    n = trace_rows(model, T_end)
    cols = model.n_sig + 1
    need = n * cols * np.dtype(float).itemsize
    if need > MEMORY_TRACE_BYTES:
        raise UsageError(f"the trace would hold {n:,} rows x {cols:,} columns = "
                         f"{need / 2 ** 30:.3g} GiB, more than the "
                         f"{MEMORY_TRACE_BYTES / 2 ** 30:g} GiB a run keeps in memory: raise "
                         "sample or shorten until, or stream with the CLI (eai680 run writes "
                         "trace.csv as it goes)")


# ------------------------------------------------------------------ helpers
def _locate(fun, bit_old, ahead=None):
    """Find where fun leaves the side of its latched bit, for theta in (0, 1].

    bit_old True means fun >= 0 is the old side. Illinois regula falsi; returns
    theta_b, the first point found on the new side (so the flipped bit agrees there).
    ``ahead``: as ``_bracket`` takes it.
    """
    return _bracket(fun, bit_old, ahead=ahead)[1]


def _bracket(fun, bit_old, early=None, ahead=None):
    """(theta_a, theta_b) of ``_locate``: the last point found on the old side and the
    first on the new, at most EVENT_XTOL apart. ``early(a, b)``, if given, is asked once,
    when the bracket first narrows to DIP_XTOL: True ends the search there (a dip needs
    no precise place); otherwise the search goes on exactly as without it.

    ``ahead(points)``, if given, is told once the points the search is about to visit
    when it bisects from an old-side end exactly on zero (a surface on zero at the step's
    start, or met exactly): regula falsi makes no progress from there, so while the
    midpoints land on the new side the search halves its bracket to EVENT_XTOL, about 45
    points (``_halvings``), which ``ahead`` may evaluate at once (a batch) for ``fun`` to
    return. The search itself, its points and its result, is the same either way."""
    is_new = (lambda v: v < 0) if bit_old else (lambda v: v > 0)
    a, b = 0.0, 1.0
    fa, fb = fun(a), fun(b)
    side = 0
    for _ in range(EVENT_MAX_ITER):
        if early is not None and b - a <= DIP_XTOL:
            if early(a, b):
                break
            early = None
        if b - a <= EVENT_XTOL:
            break
        m = mid = 0.5 * (a + b)
        if math.isfinite(fa) and math.isfinite(fb) and fa != fb:   # (math: no array call)
            r = b - fb * (b - a) / (fb - fa)
            if a < r < b:
                m = r
        if ahead is not None and fa == 0 and m is mid:
            ahead(_halvings(a, b))
            ahead = None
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
    return a, b


def _halvings(a, b):
    """The points ``_bracket`` visits from the bracket (a, b) on while every midpoint
    lands on the new side: the same arithmetic, to EVENT_XTOL."""
    points = []
    while b - a > EVENT_XTOL:
        b = 0.5 * (a + b)
        points.append(b)
    return points


def _count(n):
    """A count for a message: 3,030,275, or 6.06e+20 past a billion."""
    return f"{n:,.0f}" if n < 1e9 else f"{n:.3g}"


def _mismatch(bits, g):
    """Surfaces whose value disagrees with the latched bit (zero agrees with either)."""
    return np.where(bits, g < 0, g > 0)


def _golden_max(f, lo, hi):
    """Largest value of a unimodal f on [lo, hi] (golden-section search)."""
    u, v = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fu, fv = f(u), f(v)
    for _ in range(PEAK_ITERATIONS):
        if fu < fv:
            lo, u, fu = u, v, fv
            v = lo + GOLDEN * (hi - lo)
            fv = f(v)
        else:
            hi, v, fv = v, u, fu
            u = hi - GOLDEN * (hi - lo)
            fu = f(u)
    return max(fu, fv)


def over_steps(max_steps, T, T_end):
    """What a run that ran out of its step budget says (a single run, a sweep's variant);
    the budget counts steps accepted and rejected and located events."""
    return (f"the run needs more than max_steps = {max_steps:g} steps and events (it reached "
            f"T={T:.6g} s of {T_end:.6g} s)")


def zeno(flip_times, j, T, T_end, owner):
    """Record that surface j flipped at T (flip_times: {surface: its last flip times});
    what to say when it has flipped ZENO_FLIPS times within ZENO_SPAN of the run (it
    chatters with no sliding flow to follow), else None."""
    dq = flip_times.setdefault(j, deque(maxlen=ZENO_FLIPS))
    dq.append(T)
    if len(dq) == ZENO_FLIPS and dq[-1] - dq[0] <= ZENO_SPAN * T_end:
        return (f"switching chatters: {owner} flipped {ZENO_FLIPS} times in "
                f"{dq[-1] - dq[0]:.3g} s; give its comparator some hysteresis (hyst=) or "
                "break the loop")
    return None


def too_few_steps(T_end, max_step, max_steps):
    """Why a run is refused before its first step, when max_step leaves it more steps to
    take than max_steps allows; else None."""
    least = T_end / max_step
    if least > max_steps:
        return (f"max_step = {max_step:.3g} s: the run needs at least {_count(least)} steps, "
                f"more than max_steps = {_count(max_steps)}")
    return None


def evaluation_order(model):
    """Signals in the order the circuit computes them (the first bad one is the cause)."""
    order = [el.sig for el in model.integrators]
    for lin, nl in model.levels:
        order += [el.sig for el in lin]
        order += [el.sig for els in nl.values() for el in els]
    seen = set(order)
    return np.array(order + [s for s in range(1, model.n_sig) if s not in seen], dtype=int)


def ran_away(y, order, amps, lamps, ts, v=None):
    """(signal, what to say) of the first output, in evaluation order ``order``, that is
    not finite or has run away past RUNAWAY_MU; None when none has. The message says
    since when the amplifier has been overloaded (``lamps``; ``v``: a sweep's variant)."""
    a = np.abs(y)
    if np.max(a, initial=0.0) <= RUNAWAY_MU:
        return None
    bad = ~(a[order] <= RUNAWAY_MU)
    sig = int(order[int(np.argmax(bad))])
    if np.isfinite(y[sig]):
        what = (f"output ran away past {RUNAWAY_MU:g} MU ({y[sig]:.3g} MU): the circuit "
                "is unstable")
    else:
        what = "output is not a finite number (the arithmetic overflowed)"
    where = np.flatnonzero(amps == sig)
    if len(where):
        j = where[0] if v is None else (v, where[0])
        T0 = lamps.first_T[j] if not np.isnan(lamps.first_T[j]) else lamps.since[j]
        if not np.isnan(T0):
            what += f"; it has been overloaded since T={T0:.6g} s (t={T0 / ts:.6g} s)"
    return sig, what


class Lamps:
    """Overload bookkeeping per amplifier: open excursions above the threshold, and the
    ones that count (peak above threshold * (1 + tol)): the one rule of what an overload
    is, for a single run and for a sweep's batch (there every array carries a leading
    variant axis, thr and tol one value per variant as a column, and j in ``close`` is a
    (variant, amplifier) pair)."""

    def __init__(self, thr, tol, a0):
        self.thr = thr
        self.thr_c = np.broadcast_to(thr * (1.0 + tol), np.shape(a0))   # (one per lamp)
        self.over = a0 > thr
        self.since = np.where(self.over, 0.0, np.nan)
        self.peak = np.where(self.over, a0, 0.0)
        self.first_T = np.full(np.shape(a0), np.nan)
        self.time_over = np.zeros(np.shape(a0))

    def close(self, j, Tc, force=False):
        if force or self.peak[j] > self.thr_c[j]:
            self.time_over[j] += Tc - self.since[j]
            if np.isnan(self.first_T[j]):
                self.first_T[j] = self.since[j]
        self.over[j] = False
        self.since[j] = np.nan
        self.peak[j] = 0.0

    def counting(self):
        """Open excursions that count already."""
        return self.over & (self.peak > self.thr_c)

    def overloads(self, model, peaks, T, halted, v=None):
        """The run's Overload list, by first T: the excursions still open at its end T
        closed first (the one it halted on counts whatever its peak). ``peaks``: the
        run's peak |y| per signal; ``v``: a sweep's variant (its row of every array)."""
        row = (lambda a: a) if v is None else (lambda a: a[v])
        amps, names, ts = model.amplifiers, model.signals, model.time_scale
        for j in np.flatnonzero(row(self.over)):
            forced = halted is not None and names[amps[j]] == halted[0]
            self.close(j if v is None else (v, j), T, force=forced)
        first, time_over = row(self.first_T), row(self.time_over)
        out = []
        for j in np.flatnonzero(~np.isnan(first)):
            el = model.elements[names[amps[j]]]
            out.append(Overload(el.id, el.label.text if el.label else "", float(first[j]),
                                float(first[j] / ts), float(peaks[amps[j]]),
                                float(time_over[j] / ts)))
        out.sort(key=lambda o: o.first_T)
        return out


# ------------------------------------------------------------------- stepper
class _Stepper:
    """One run: the integration loop of ``simulate`` and its bookkeeping."""

    def __init__(self, model, T_end, sink, progress, chunk_rows=SINK_CHUNK_ROWS):
        m = model.values.machine
        self.model, self.m = model, m
        self.circ = circ = Circuit(model)
        self.rhs = circ.deriv
        self.sliding = None            # (Sliding, surface index, start T, d0, d1)
        self.regimes = {}              # bits.tobytes() -> Circuit latched so (most recent last)
        self.T_end = T_end
        self.max_step = m["max_step"] if m["max_step"] > 0 else MAX_STEP_SAMPLES * model.sample_T
        self.ctl = StepControl(m["rtol"], m["atol"], self.max_step)
        self.halt = m["halt"] > 0
        self.check_sqrt = m["sqrt_negative"] == 0
        self.max_steps, self.max_wall = m["max_steps"], m["max_wall"]
        self.switch_time = m["switch_time"]
        self.ts = model.time_scale
        self.amps = model.amplifiers
        self.names = model.signals
        self.order = evaluation_order(model)
        self.x = model.x0.astype(float).copy()
        self.T = 0.0
        self.bits = circ.consistent_bits(self.x)
        circ.set_bits(self.bits)
        self.regimes[self.bits.tobytes()] = circ
        self.f0, y0, _, _ = circ.deriv(self.x)
        self.y_prev = y0
        self.nfev = 1
        self.sink = sink
        self.samples = _Samples(model.sample_T, T_end, model.n_sig, sink, chunk_rows)
        self.peaks = np.abs(y0)
        self.lamps = Lamps(m["overload"], m["overload_tol"], np.abs(y0[self.amps]))
        self.events, self.chatter, self.notes = [], [], []
        self.flip_times = {}
        self.halted = None
        self.stats = {"steps": 0, "rejected": 0, "events": 0, "dips": 0, "implicit_steps": 0}
        self.stiff = StiffnessTest()
        self.stiff_told = False
        self.implicit = False          # stepping with RODAS4 (rosenbrock.py) while stiff
        self.J = None                  # its Jacobian at the current state (None: not yet)
        self.explicit_ok = 0           # implicit steps in a row that an explicit one could take
        self.grow = StepControl.accepted
        self.progress = progress
        self.t0 = time.monotonic()
        self.has_domain = bool(circ.domain_margins(y0, True))
        self.domain_groups = [i for i, g in enumerate(circ.all_groups)
                              if g.margins(y0, self.check_sqrt) is not None]
        self._fault(0.0, y0)
        self.samples.put(np.array([0.0]), y0[None])
        if self.halt and self.lamps.counting().any():
            j = int(np.argmax(self.lamps.counting()))
            self.halted = (self.names[self.amps[j]], 0.0)

    def outputs(self, x, out=None):
        """y alone at state x (the sliding flow's while sliding); ``out``, if given,
        receives it. (A method, not a callable kept on the stepper: a bound method or a
        closure over self stored on self is a reference cycle, which kept the finished
        run, its trace among it, alive until the next garbage collection.)"""
        if self.sliding is None:
            return self.circ.outputs(x, out)
        y = self.sliding[0].deriv(x)[1]
        if out is None:
            return y
        out[...] = y
        return out

    def fault(self, who, Tn, message):
        return RunFault(who, Tn, Tn / self.ts, message)

    # ------------------------------------------------------------- faults
    def _runaway(self, Tn, y):
        """Raise if an output is not finite or has run away past RUNAWAY_MU."""
        bad = ran_away(y, self.order, self.amps, self.lamps, self.ts)
        if bad is not None:
            raise self.fault(self.names[bad[0]], Tn, bad[1])

    def _fault(self, Tn, y):
        self._runaway(Tn, y)
        if not self.has_domain:
            return
        faults = self.circ.domain_faults(y, self.check_sqrt)
        if faults:
            hint = ("; the real circuit latches up (machine setting sqrt_negative=1 makes a "
                    "square root of a negative input output 0)" if "square-root" in faults[0][1]
                    else "; the real circuit latches up")
            raise self.fault(faults[0][0], Tn, faults[0][1] + hint)

    def _violation(self, y):
        """Worst domain margin of the square-root and division forms (>= 0: a fault)."""
        m = [d[3] for d in self.circ.domain_margins(y, self.check_sqrt)]
        return max(m) if m else -np.inf

    def _check_domain(self, x, h, K, thetas, ys):
        """Locate the first instant a square-root or division form leaves its domain."""
        prev = 0.0
        for th, y in zip(thetas, ys):
            self._runaway(self.T + th * h, y)
            if self.has_domain and self._violation(y) >= 0:
                def fun(u, a=prev, b=th):
                    return self._violation(self.outputs(dense(x, h, K, a + u * (b - a))))
                u = _locate(fun, False)
                tc = prev + u * (th - prev)
                self._fault(self.T + tc * h, self.outputs(dense(x, h, K, tc)))
                self._fault(self.T + th * h, y)   # (rounding: report at the point itself)
            prev = th

    def _step_clean(self, Ys, A):
        """True when no output of the step's points Ys (middle, end: 2 x n_signals; A =
        |Ys|) ran away and no domain form left its domain there: then ``_check_domain``
        has nothing to do. The same comparisons it makes (both points at once), without
        locating anything."""
        if not A.max() <= RUNAWAY_MU:         # (a NaN fails this too)
            return False
        if self.has_domain:
            groups = self.circ.all_groups
            for i in self.domain_groups:
                if groups[i].margins(Ys, self.check_sqrt)[1].max() >= 0:
                    return False
        return True

    # ------------------------------------------------------------ overloads
    def _quiet(self, top):
        """True when no amplifier is in an excursion and none is above the threshold at
        the step's points (top: the larger |y| of the two, per signal): ``_step_peaks``
        then has no peak to search (it searches only above the threshold) and
        ``_overloads`` no crossing to locate, no excursion to extend and nothing to halt on."""
        return not self.lamps.over.any() and not top[self.amps].max(initial=0.0) > self.lamps.thr

    def _step_outputs(self, x, h, K):
        """(at, ahead): at(theta) is y at fraction theta of the step (x, h, K), each
        theta evaluated once: the searches of one step for several amplifiers share their
        points (amplifiers whose |y| agree, copies of one variable crossing the threshold
        together, make the very same search, so all but the first cost nothing);
        ahead(thetas) evaluates points a search is about to visit as one batch (the
        numbers each gets alone; not while sliding). The stepper's latched circuit does
        not change while a step's peaks and crossings are searched."""
        ys = {}

        def at(theta):
            y = ys.get(theta)
            if y is None:
                y = ys[theta] = self.outputs(dense(x, h, K, theta))
            return y

        def ahead(thetas):
            thetas = [t for t in thetas if t not in ys]
            if thetas and self.sliding is None:
                Y = self.circ.outputs(np.array([dense(x, h, K, t) for t in thetas]))
                ys.update(zip(thetas, Y))
        return at, ahead

    def _step_peaks(self, y_at, theta_end, A_amps):
        """|y| of the amplifiers at the middle, with the peak of any overloaded amplifier
        that peaks inside this step located (golden section; y_at: ``_step_outputs``'s at).
        A_amps: the amplifiers' |y| at the middle and the end (2 x n_amplifiers)."""
        amps = self.amps
        a, b, c = np.abs(self.y_prev[amps]), A_amps[0].copy(), A_amps[1]
        for j in np.flatnonzero((b > a) & (b >= c) & (b > self.lamps.thr)):
            sj = amps[j]
            b[j] = max(b[j], _golden_max(lambda t, sj=sj: abs(y_at(t)[sj]), 0.0, theta_end))
            self.peaks[sj] = max(self.peaks[sj], b[j])
        return b

    def _overloads(self, h, points, thetas, A, A_amps, mid_peak):
        """Track threshold crossings over the sub-intervals (A: |y| at their ends, A_amps
        its amplifiers' columns; points: ``_step_outputs``); return the halt theta or None."""
        y_at, ahead = points
        amps, L = self.amps, self.lamps
        prev_t = 0.0
        starts = {}
        for n, (th, ay) in enumerate(zip(thetas, A_amps)):
            a = mid_peak if n == 0 else ay
            now = ay > L.thr
            changed = now != L.over
            for j in np.flatnonzero(changed) if changed.any() else ():
                sj = amps[j]

                def fun(u, a0=prev_t, b0=th, sj=sj):
                    return abs(y_at(a0 + u * (b0 - a0))[sj]) - L.thr

                def fun_ahead(us, a0=prev_t, b0=th):
                    ahead([a0 + u * (b0 - a0) for u in us])

                tc = prev_t + _locate(fun, bool(L.over[j]), fun_ahead) * (th - prev_t)
                if now[j]:
                    L.over[j], L.since[j], L.peak[j] = True, self.T + tc * h, L.thr
                    starts[j] = tc
                else:
                    L.close(j, self.T + tc * h)
            np.maximum(L.peak, a, out=L.peak, where=L.over)
            if self.halt:
                hit = np.flatnonzero(L.counting())
                if len(hit):
                    tcs = [starts.get(j, 0.0) for j in hit]
                    k = int(np.argmin(tcs))
                    self.halted = (self.names[amps[hit[k]]], self.T + tcs[k] * h)
                    return tcs[k]
            np.maximum(self.peaks, A[n], out=self.peaks)
            prev_t = th
        return None

    # -------------------------------------------------------------- samples
    def _samples(self, x, h, K, T1, y1):
        """Rows for the sample instants in (T, T1], interpolated all at once and written
        in place into the trace's chunk. Only the last row can be the step's end (the
        rows are a sample interval apart): it is y1, whose peak the step has counted
        already; the inner rows' peak |y| comes from the circuit (``sample_rows``)."""
        s = self.samples
        while True:
            room = s.room()
            Ts = s.due(T1, room)
            n = len(Ts)
            if not n:
                return
            inner = n - int(abs(Ts[-1] - T1) <= SAMPLE_RTOL * max(1.0, T1))
            Y = s.slots(n)
            if inner == 1:      # one row: the unbatched evaluation is cheaper
                Y[0] = self.outputs(dense(x, h, K, (Ts[0] - self.T) / h))
                np.maximum(self.peaks, np.abs(Y[0]), out=self.peaks)
            elif inner:
                X = dense_many(x, h, K, (np.array(Ts[:inner]) - self.T) / h)
                if inner <= SAMPLE_SINGLE_MAX:
                    # (each row evaluates as it would in the batch: the same numbers)
                    peaks = self.peaks
                    for xr, yr in zip(X, Y):
                        self.outputs(xr, out=yr)
                        np.maximum(peaks, np.abs(yr), out=peaks)
                else:
                    if self.sliding is None:
                        top = self.circ.sample_rows(X, Y[:inner])
                    else:
                        top = peak_rows(self.outputs(X, out=Y[:inner]))
                    np.maximum(self.peaks, top, out=self.peaks)
            if inner < n:
                Y[inner] = y1
            s.commit(Ts)
            if n < room:
                return

    # --------------------------------------------------------------- events
    def _switch_values(self, y, aux, rd, x):
        """(values, bits) of every surface, and while sliding of its two exits."""
        g = self.circ.surface_values(y, aux, rd)
        if self.sliding is None:
            return g, self.bits
        sl, j = self.sliding[0], self.sliding[1]
        g = np.array(g, dtype=float)
        g[..., j] = 0.0
        return (np.concatenate((g, sl.exits(x)), axis=-1),
                np.concatenate((self.bits, [True, True])))

    def _locate_surfaces(self, x, h, K, xm, outm, x1, out1):
        """The earliest crossing of a surface: (theta_a, theta_b, out, dip), the last
        point found on the old side of every surface, the first on the new side of one,
        whether it is only a dip (``_dip``), and the rhs where the step then ends (at
        theta_a for a dip, else at theta_b); or None.

        Surfaces that cross together (two elements watching one condition) are located
        once: a surface still on its side at the earliest theta_a so far crosses no
        earlier, and is not searched. A dip is told once the first search has bracketed
        it to DIP_XTOL, where it ends; a crossing is searched on to EVENT_XTOL."""
        if not len(self.bits):
            return None
        if self.sliding is None and not self.circ.crosses(outm, out1):
            return None
        g, bits = self._switch_values(outm[1], outm[2], outm[3], xm)
        cr = _mismatch(bits, g)
        window, u_mid = (0.0, 0.5), 1.0
        if not cr.any():
            g_end, bits = self._switch_values(out1[1], out1[2], out1[3], x1)
            cr = _mismatch(bits, g_end)
            window, u_mid = (0.5, 1.0), 0.0
            if not cr.any():
                return None
        a, b = window
        # the middle is one end of the window: its point is known (dense at 0.5 is
        # dense_mid, the same numbers), so the search does not evaluate it again
        values = {u_mid: (g, outm)}

        def at(u):
            """(switch values, rhs) at fraction u of the window (each point once)."""
            v = values.get(u)
            if v is None:
                xs = dense(x, h, K, a + u * (b - a))
                out = self.rhs(xs)
                v = values[u] = (self._switch_values(out[1], out[2], out[3], xs)[0], out)
            return v

        def ahead(us, top):
            """at(u * top) for the points us, the new ones evaluated as one batch (the
            numbers each would get alone: Circuit evaluates a batch row by row alike)."""
            us = [u * top for u in us]
            us = [u for u in us if u not in values]
            if not us:
                return
            X = np.array([dense(x, h, K, a + u * (b - a)) for u in us])
            f, y, aux, rd = self.rhs(X)
            g = self.circ.surface_values(y, aux, rd)
            for i, u in enumerate(us):
                values[u] = (g[i], (f[i], y[i], aux[i], rd[i]))

        is_dip = False

        def early(lo, hi):
            """A dip: nothing across at lo, and the field at hi pushes back all across."""
            nonlocal is_dip
            gb, out = at(hi)
            is_dip = (not _mismatch(bits, at(lo)[0]).any()
                      and self._dip(a + lo * (b - a), _mismatch(bits, gb), out[0],
                                    dense(x, h, K, a + hi * (b - a))))
            return is_dip

        ua = ub = None
        for j in np.flatnonzero(cr):
            if ua is not None and not _mismatch(bits[j], at(ua)[0][j]):
                continue
            first = ua is None     # (a later, earlier crossing is searched to the end)
            top = 1.0 if first else ua
            lo, hi = _bracket(lambda u, j=j: at(u * top)[0][j], bool(bits[j]),
                              early if first else None,
                              None if self.sliding is not None else
                              lambda us, top=top: ahead(us, top))
            if not first:
                is_dip = False
            ua, ub = lo * top, hi * top
        return a + ua * (b - a), a + ub * (b - a), at(ua if is_dip else ub)[1], is_dip

    def _dip(self, theta_old, across, f, x):
        """True when the latched field f at x, where a step's interpolant crossed the
        surfaces ``across`` (theta_old being the last point before), pushes every one
        of them back (sliding.pushes_back): the dip is the step's error, not a crossing.
        Not while sliding, nor at the very start of a step (DIP_MIN_THETA), which
        must make progress."""
        if self.sliding is not None or theta_old < DIP_MIN_THETA or not len(self.x):
            return False
        return pushes_back(self.circ, x, f, self.bits, across)

    def _flip(self):
        """Flip every bit its surface disagrees with at the current instant, repeatedly;
        return the surfaces that flipped and the latched circuit's deriv at the state."""
        circ, model = self.circ, self.model
        flipped = np.zeros(len(self.bits), dtype=bool)
        for _ in range(MAX_EVENT_CASCADE):
            out = circ.deriv(self.x)
            _, ye, auxe, rde = out
            flip = _mismatch(self.bits, circ.surface_values(ye, auxe, rde))
            if not flip.any():
                return flipped, out
            flipped |= flip
            was_reset = circ.resetting()
            y_before = ye
            for j in np.flatnonzero(flip):
                s = model.surfaces[j]
                self.events.append((self.T, s.owner, s.name, not bool(self.bits[j])))
            self.bits = self.bits ^ flip
            circ = self._use(self.bits)
            now_reset = circ.resetting()
            for i in np.flatnonzero(was_reset & ~now_reset):
                # leaving IC: the integrator starts from the value its output held
                self.x[i] = y_before[model.integrators[i].sig]
            newly = now_reset & ~was_reset
            if newly.any():
                ye = circ.deriv(self.x)[1]
                for i in np.flatnonzero(newly):
                    self.x[i] = model.integrators[i].ic_output(ye)
        raise self.fault(model.surfaces[int(np.argmax(flip))].owner, self.T,
                         "switching chatters: the surfaces keep flipping at one instant")

    def _zeno(self, flipped):
        """A surface that keeps flipping within a vanishing time chatters (a fault)."""
        for j in np.flatnonzero(flipped):
            owner = self.model.surfaces[j].owner
            chatters = zeno(self.flip_times, j, self.T, self.T_end, owner)
            if chatters:
                raise self.fault(owner, self.T, chatters)

    def _latched(self, bits):
        """A circuit latched at ``bits``, from the REGIME_CACHE most recently used ones; a
        new regime takes a fresh circuit, or re-latches the least recently used one that
        neither the run nor a sliding flow is using."""
        key = bits.tobytes()
        c = self.regimes.pop(key, None)
        if c is None:
            busy = {id(self.circ)}
            if self.sliding is not None:
                busy |= {id(self.sliding[0].c0), id(self.sliding[0].c1)}
            if len(self.regimes) >= REGIME_CACHE:
                old = next(k for k, v in self.regimes.items() if id(v) not in busy)
                c = self.regimes.pop(old)
            else:
                c = self.circ.twin()
            c.set_bits(bits)
        self.regimes[key] = c
        return c

    def _use(self, bits):
        """Run on the circuit latched at ``bits`` (the rhs too, unless sliding)."""
        self.circ = self._latched(bits)
        if self.sliding is None:
            self.rhs = self.circ.deriv
        return self.circ

    def _circuits_for(self, j):
        """Two circuits latched like the run's except bit j (False, True)."""
        out = []
        for b in (False, True):
            bits = self.bits.copy()
            bits[j] = b
            out.append(self._latched(bits))
        return out

    def _try_slide(self, flipped, f):
        """Enter sliding on the first flipped surface that both sides push onto (f: the
        latched field at the state). Only a surface the side the run is now on pushes onto
        is tried (sliding.may_slide): a crossing carried on away from it latches no
        neighbour regime. With no integrator nothing moves along a surface: a flip is
        then an algebraic chatter, which the Zeno check reports."""
        if not len(self.x):
            return
        for j in np.flatnonzero(flipped & may_slide(self.circ, self.x, f, self.bits)):
            c0, c1 = self._circuits_for(j)
            rates = slides(c0, c1, j, self.x)
            if rates is not None:
                sl = Sliding(c0, c1, j, self.max_step)
                self.sliding = (sl, j, self.T, rates[0], rates[1])
                self.rhs = sl.deriv
                return

    def _end_slide(self, side=None):
        """Leave the sliding flow; side: the bit of the side it leaves to (None: keep)."""
        sl, j, T0, d0, d1 = self.sliding
        self.sliding = None
        if side is not None and bool(self.bits[j]) != side:
            self.bits = self.bits.copy()
            self.bits[j] = side
            s = self.model.surfaces[j]
            self.events.append((self.T, s.owner, s.name, side))
        self._use(self.bits)
        tau, r = self.switch_time, d0 / -d1
        period = tau * (2 + r + 1 / r)
        self.chatter.append(Chatter(self.model.surfaces[j].owner, self.model.surfaces[j].name,
                                    T0, T0 / self.ts, self.T, self.T / self.ts,
                                    2 * (self.T - T0) / period, tau * (d0 - d1), tau))

    def _event(self):
        """The bookkeeping at a located event (the state is at the event)."""
        self.stats["events"] += 1
        if self.sliding is not None:
            # an exit leaves to the side that still pushes; another surface's event
            # ends the slide too (it is taken up again at the next crossing if it holds)
            d0, minus_d1 = self.sliding[0].exits(self.x)
            side = False if d0 <= 0 < minus_d1 else True if minus_d1 <= 0 < d0 else None
            self._end_slide(side)
        flipped, out = self._flip()
        self._zeno(flipped)
        if flipped.any():
            self._try_slide(flipped, out[0])
        if self.sliding is not None:
            out = self.rhs(self.x)
        self.f0, self.y_prev = out[0], out[1]

    # --------------------------------------------------------------- budget
    def _spent(self):
        st = self.stats
        return st["steps"] + st["rejected"] + st["events"]   # (an event costs about a step)

    def _budget(self):
        n = self._spent()
        if n > self.max_steps:
            raise self.fault("solver", self.T, over_steps(self.max_steps, self.T, self.T_end)
                             + self._why_slow())
        if n % PROGRESS_STEPS == 0:
            wall = time.monotonic() - self.t0
            if self.max_wall > 0 and wall > self.max_wall:
                raise self.fault("solver", self.T, f"the run took more than max_wall = "
                                 f"{self.max_wall:g} s of wall time (it reached "
                                 f"T={self.T:.6g} s of {self.T_end:.6g} s){self._why_slow()}")
            if self.progress is not None:
                self.progress(self.T, self.T_end, self.stats["steps"], wall)

    def _why_slow(self):
        if self.stiff_told:
            return "; " + self.notes[0] if self.notes else ""
        if self.stats["events"] > self.stats["steps"] / 4:
            owners = {}
            for e in self.events[-1000:]:
                owners[e[1]] = owners.get(e[1], 0) + 1
            top = max(owners, key=owners.get)
            return (f"; {self.stats['events']} switching events, most recently mostly on "
                    f"{top}: give its comparator some hysteresis (hyst=)")
        return "; is the circuit unstable or the tolerance too tight?"

    def _stiffness(self):
        """Called when the step is held by stability: switch to the implicit method where
        it pays (IMPLICIT_GAIN); else name the fast mode once and refuse the run if
        finishing it would exceed the step budget."""
        fast, need, msg, implicit = self._stiff_mode(switch=True)
        self.stiff = StiffnessTest()          # (counted afresh for the next time)
        if implicit:
            self.implicit, self.J, self.explicit_ok = True, None, 0
            self.grow = rosenbrock.next_step
            if not self.stiff_told:
                self.stiff_told = True
                self.notes.append(msg)
            return
        if self.stiff_told:
            return
        self.stiff_told = True
        self.notes.append(msg)
        if self.stats["steps"] + self.stats["rejected"] + need > self.max_steps:
            over = f"{_count(need)} steps, more than max_steps = {_count(self.max_steps)}."
            raise self.fault(fast, self.T, msg.replace(f"{_count(need)} steps.", over))

    def _stiff_mode(self, switch=False):
        """(element, steps the rest of the run needs, message, implicit) of the fastest
        mode; with ``switch``, implicit is whether implicit steps pay (IMPLICIT_GAIN),
        and the message then says the run goes on with them."""
        J = jacobian(self.rhs, self.x)
        self.nfev += 2 * len(self.x)
        lam, vec = np.linalg.eig(J)
        mag = np.abs(lam)
        k = int(np.argmax(mag))
        fast = self.model.integrators[int(np.argmax(np.abs(vec[:, k])))].id
        tau_f = 1.0 / mag[k]
        slow = mag[(mag > mag[k] * STIFF_ZERO) & (mag < mag[k])]
        against = (f"a slowest mode of {1.0 / slow.min():.3g} s" if len(slow)
                   else f"a run of {self.T_end:.3g} s")
        need = (self.T_end - self.T) * mag[k] / STABILITY_LIMIT
        msg = (f"stiff circuit: {fast} leads a mode with a time constant of {tau_f:.3g} s of "
               f"computer time (t: {tau_f / self.ts:.3g} s) against {against}, so stability "
               f"holds each explicit step near {STABILITY_LIMIT * tau_f:.2g} s")
        if switch and IMPLICIT_GAIN * STABILITY_LIMIT / mag[k] < self.max_step:
            msg += (f": from T={self.T:.6g} s the run takes linearly implicit (RODAS4) steps "
                    "wherever the circuit is that stiff")
            return fast, need, msg, True
        msg += (f" and the rest of the run needs about {_count(need)} steps. The real "
                "machine's integrators "
               "ran at x1 and x10 (faster only for repetitive operation): rescale time so "
               f"that this mode runs at such a rate, or, if it settles at once on the scale "
               f"of the run, replace the loop through {fast} by its static value")
        return fast, need, msg, False

    # ----------------------------------------------------------------- loop
    def _accepted(self, h, err, K, x1, out1):
        """The bookkeeping of an accepted step; returns the next h (None: the run halted)."""
        x, T = self.x, self.T
        h_next = self.grow(h, err)
        xm = dense_mid(x, h, K)
        outm = self.rhs(xm)
        self.nfev += 1
        found = self._locate_surfaces(x, h, K, xm, outm, x1, out1)
        crossed = found is not None
        ym = outm[1]
        if crossed:
            theta_old, theta_end, out1, is_dip = found
            if is_dip:
                # nothing crosses: the step ends on the old side of the dip, bits kept
                theta_end, crossed = theta_old, False
                self.stats["dips"] += 1
            x1 = dense(x, h, K, theta_end)
            ym = self.outputs(dense(x, h, K, 0.5 * theta_end))
            self.nfev += 2
        else:
            theta_end = 1.0
        y1 = out1[1]
        tm = 0.5 * theta_end
        ys = (ym, y1)
        Ys = np.array(ys)
        A = np.abs(Ys)
        top = A.max(axis=0)
        if not self._step_clean(Ys, A):
            self._check_domain(x, h, K, (tm, theta_end), ys)
        if self._quiet(top):
            # nothing came near the overload threshold: the peaks are the step's
            # points' (the samples add theirs)
            np.maximum(self.peaks, top, out=self.peaks)
            halt_theta = None
        else:
            A_amps = A[:, self.amps]
            points = self._step_outputs(x, h, K)
            mid_peak = self._step_peaks(points[0], theta_end, A_amps)
            halt_theta = self._overloads(h, points, (tm, theta_end), A, A_amps, mid_peak)
        if halt_theta is not None:
            Tc = T + halt_theta * h
            xh = dense(x, h, K, halt_theta)
            yh = self.outputs(xh)
            self._samples(x, h, K, Tc, yh)
            last = self.samples.time(self.samples.k - 1) if self.samples.k else -1.0
            if last < Tc:          # the last row is where the run halted
                self.samples.put(np.array([Tc]), yh[None])
            self.peaks = np.maximum(self.peaks, np.abs(yh))
            self.T, self.x = Tc, xh
            return None
        T1 = T + theta_end * h
        self._samples(x, h, K, T1, y1)
        self.T, self.x, self.f0, self.y_prev = T1, x1, out1[0], y1
        if crossed:
            self._event()
            h_next = max(h_next, h)
        return h_next

    def run(self) -> RunResult:
        T_end = 0.0 if self.halted else self.T_end
        refused = too_few_steps(T_end, self.max_step, self.max_steps)
        if refused:
            raise self.fault("solver", 0.0, refused)
        h = self.ctl.first(self.x, self.f0, T_end, self.model.sample_T)
        from . import compiled           # (it compiles rules of this module)
        # whether to take the compiled path is asked at the start, then every JIT_ASK_STEPS
        fast, ask = None, 0
        while self.T < T_end * (1 - END_RTOL) and self.halted is None:
            self._budget()
            if fast is None and len(self.x) and self._spent() >= ask:
                ask = self._spent() + JIT_ASK_STEPS
                if compiled.wanted(time.monotonic() - self.t0):
                    fast = compiled.Fast(self)
            if fast is not None and not self.implicit and self.sliding is None:
                h, mine = fast.advance(self, h, T_end)
                if not mine:
                    continue            # the end, the budget's turn, or a chunk handed over
            h = min(h, self.max_step, T_end - self.T)
            if self.implicit:
                x1, K, out1, err = self._implicit_step(h)
                if err <= 1.0 and self._overshoots(h, K):
                    err = np.inf          # retried at SHRINK_MIN of the step
            else:
                x1, K, out1, x6 = dp_step(self.rhs, self.x, self.f0, h,
                                          self.circ.dx if self.sliding is None else None)
                self.nfev += 6
                err = self.ctl.error(self.x, x1, K, h)
            if not err <= 1.0:
                self.stats["rejected"] += 1
                h = rosenbrock.next_step(h, err) if self.implicit else StepControl.rejected(h, err)
                if StepControl.too_small(h, self.T):
                    self._underflow(K, out1)
                continue
            self.stats["steps"] += 1
            if self.implicit:
                self.stats["implicit_steps"] += 1
            elif self.stiff.update(h, K, x1, x6):
                self._stiffness()
            J = self.J
            h_next = self._accepted(h, err, K, x1, out1)
            self.J = None
            if h_next is None:
                break
            h = h_next
            if self.implicit and J is not None:
                self._leave_implicit(J, h)
        return self._result()

    def _implicit_step(self, h):
        """A RODAS4 step (x1, K, out1, err), its Jacobian taken once per state (kept
        for the retries of a rejected step)."""
        dx = self.circ.dx if self.sliding is None else (lambda X: self.rhs(X)[0])
        if self.J is None:
            self.J = rosenbrock.jacobian(dx, self.x)
            self.nfev += 2 * len(self.x)
        x1, K, out1, e = rosenbrock.ros_step(dx, self.rhs, self.x, self.f0, self.J, h)
        self.nfev += 6
        return x1, K, out1, rosenbrock.error(e, self.x, x1, self.ctl.rtol, self.ctl.atol)

    def _overshoots(self, h, K):
        """True when an implicit step's interpolant is across a surface already at
        DIP_MIN_THETA while the field there pushes it back: a step from on the surface
        (just after its event) that a pull too steep for its Jacobian carried across
        (sqrt|P_L| with P_L at rest within atol of 0). Taken as a crossing it flips the
        bits back and forth at every step until the Zeno check stops the run; a dip so
        early cannot end the step (it must make progress): the step is retried smaller."""
        if not len(self.bits) or self.sliding is not None:
            return False
        xs = dense(self.x, h, K, DIP_MIN_THETA)
        f, y, aux, rd = self.rhs(xs)
        self.nfev += 1
        across = _mismatch(self.bits, self.circ.surface_values(y, aux, rd))
        return bool(across.any()) and pushes_back(self.circ, xs, f, self.bits, across)

    def _leave_implicit(self, J, h):
        """Back to explicit steps once NONSTIFF_STEPS implicit steps in a row would be
        well inside the explicit stability limit (EXPLICIT_MARGIN)."""
        rho = np.max(np.abs(np.linalg.eigvals(J)), initial=0.0)
        if h * rho < EXPLICIT_MARGIN * STABILITY_LIMIT:
            self.explicit_ok += 1
        else:
            self.explicit_ok = 0
        if self.explicit_ok >= NONSTIFF_STEPS:
            self.implicit, self.grow = False, StepControl.accepted
            self.stiff = StiffnessTest()

    def _underflow(self, K, out1):
        """The step cannot shrink further: say why (an output running away, if one is)."""
        self._runaway(self.T, out1[1])
        self._runaway(self.T, self.y_prev)
        if len(self.x):
            fast, need, msg, _ = self._stiff_mode()
            if need > (self.T_end - self.T) / (UNDERFLOW * max(1.0, self.T)):
                raise self.fault(fast, self.T, msg)   # a mode too fast to step over at all
        raise self.fault("solver", self.T, "step size underflow: the circuit cannot be "
                         "integrated here")

    def _result(self) -> RunResult:
        model = self.model
        overloads = self.lamps.overloads(model, self.peaks, self.T, self.halted)
        if self.sliding is not None:
            self._end_slide()
        self.stats["rhs_evaluations"] = self.nfev
        return RunResult(model, None, None, self.peaks, overloads, self.events, self.stats,
                         self.halted, self.chatter, self.notes)


def simulate(model, sink: SampleSink | None = None, until_T: float | None = None,
             progress=None) -> RunResult:
    """Run a compiled model from its IC to until_T (computer seconds; default: its until).

    Rows go to ``sink`` (see SampleSink) in chunks; without one they are kept in memory
    and returned as RunResult.T / .Y, after checking that they fit. ``progress``, if
    given, is called as progress(T, T_end, steps, wall_seconds) now and then.
    """
    T_end = model.until_T if until_T is None else until_T
    memory = sink is None
    chunk_rows = SINK_CHUNK_ROWS
    if memory:
        memory_check(model, T_end)
        sink = MemorySink()
        chunk_rows = trace_rows(model, T_end)   # one chunk: the trace itself, no copy
    sink.start(model)
    stepper = None
    try:
        with np.errstate(all="ignore"):
            stepper = _Stepper(model, T_end, sink, progress, chunk_rows)
            result = stepper.run()
    finally:
        if stepper is not None:
            stepper.samples.flush()     # (on a fault: the rows so far)
        sink.close()
    if memory:
        result.T, result.Y = sink.T, sink.Y
    return result
