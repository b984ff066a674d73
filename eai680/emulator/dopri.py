"""Dormand-Prince 5(4): the pure step, its dense output, the step-size controller and the
stiffness detector. Nothing here knows about circuits, events or samples: a right-hand
side is any function ``deriv(x) -> (f, ...)`` whose first item is dx/dT.
"""
from __future__ import annotations

import math

import numpy as np

# Dormand-Prince 5(4) tableau (Dormand & Prince 1980), with its 4th-order dense output:
# C (6,) the times of stages 0..5 as fractions of the step (stage 6, the first of the
# next step, is at 1); A[i] (i,) the weights of the earlier stages in stage i (A[0] is
# empty); B (7,) the 5th-order weights (x1 = x + h B.K); E (7,) the error weights (5th
# minus 4th order); P (7, 4) the dense output's weights of theta, ..., theta^4.
C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
A = [
    np.zeros(0),
    np.array([1 / 5]),
    np.array([3 / 40, 9 / 40]),
    np.array([44 / 45, -56 / 15, 32 / 9]),
    np.array([19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]),
    np.array([9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]),
]
B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0])
E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])
# A's rows, then B's first six weights, as one matrix: stage i (x1 for i = 6) combines
# K[:i] with _STAGE_ROWS[i, :i]
_STAGE_ROWS = np.array([np.pad(a, (0, 6 - len(a))) for a in A] + [B[:6]])

# ------------------------------------------------------------- controller tuning
SAFETY = 0.9           # step-size controller safety factor
GROW_MAX = 5.0         # largest step growth after an accepted step
SHRINK_MIN = 0.2       # largest step reduction after a rejected (or non-finite) step
ORDER_EXP = 1 / 5      # 1/(q+1) for the 4th-order error estimate
FIRST_STEP_ERR = 0.01  # first step: this fraction of the step an Euler error of 1 would take
FIRST_STEP_MIN = 1e-12  # ... but at least this fraction of the run length
UNDERFLOW = 1e-14      # a step below this fraction of T (or of 1 s) cannot advance T

# ------------------------------------------------------------ stiffness detection
# Hairer & Wanner's test for DOPRI5 (Solving ODEs II, IV.2): h * rho, with rho estimated
# from the last two stages (both at T + h), beyond the method's stability boundary on
# the negative real axis (about 3.3) on STIFF_STEPS accepted steps, with no run of
# NONSTIFF_STEPS steps below it in between, means the step is set by stability, not
# accuracy (the controller then hovers about the boundary, on both sides of it).
STIFF_HLAMB = 3.25
STIFF_STEPS = 15
NONSTIFF_STEPS = 6
STABILITY_LIMIT = 3.3  # h * |lambda| an explicit DOPRI5 step can take on a real decay


def dense(x0, h, K, theta):
    """The 4th-order interpolant at fraction theta of the step (a scalar theta)."""
    th = np.array([theta, theta ** 2, theta ** 3, theta ** 4])
    return x0 + h * K.T.dot(P.dot(th))     # (dot: the same products as @, less dispatch)


_P_MID = P @ np.array([0.5, 0.5 ** 2, 0.5 ** 3, 0.5 ** 4])   # (dense's P @ th at 0.5)


def dense_mid(x0, h, K):
    """The interpolant at the middle of the step: dense(x0, h, K, 0.5), the same numbers."""
    return x0 + h * K.T.dot(_P_MID)


def dense_many(x0, h, K, thetas):
    """The interpolant at several fractions at once: shape (len(thetas), n)."""
    th = np.asarray(thetas, dtype=float)[:, None] ** np.arange(1, 5)
    out = th @ (K.T @ P).T
    out *= h
    out += x0           # (x0 + h * (...), in place: the same sums, no temporaries)
    return out


def dp_step(deriv, x, f0, h, dx=None):
    """One Dormand-Prince step of size h from state x with f0 = deriv(x)[0].

    Returns (x1, K, out1, x6): the 5th-order state, the seven stages (K[6] is the
    derivative at x1, the next step's f0), deriv(x1) in full, and the input of the
    sixth stage (for the stiffness test). ``dx(x)``, if given, is the derivative alone
    (deriv(x)[0], cheaper): the five inner stages need nothing else. Pure: it changes
    nothing but calls deriv and dx.
    """
    if dx is None:
        def dx(xi):
            return deriv(xi)[0]
    K = np.empty((7, len(x)))
    K[0] = f0
    xi = x
    hA = h * _STAGE_ROWS
    for i in range(1, 6):
        xi = x + hA[i, :i].dot(K[:i])
        K[i] = dx(xi)
    x1 = x + hA[6, :6].dot(K[:6])
    out1 = deriv(x1)
    K[6] = out1[0]
    return x1, K, out1, xi


# The controller's and the stiffness test's rules on scalars, plain arithmetic: the
# compiled fast path (compiled.py) compiles these very functions.
def shrunk(h, err):
    """The retry after a rejected step (a non-finite error shrinks the most)."""
    if not math.isfinite(err):
        return h * SHRINK_MIN
    return h * max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP)


def grown(h, err):
    """The next step after an accepted one."""
    if err == 0:
        return h * GROW_MAX
    return h * min(GROW_MAX, max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP))


def too_small(h, T):
    return h < UNDERFLOW * max(1.0, T)


def stiff_count(stiff, nonstiff, h, dfdf, den):
    """(stiff, nonstiff) after an accepted step: dfdf = |K6 - K5|^2, den = |x1 - x6|^2."""
    if den > 0:
        if h * h * dfdf > STIFF_HLAMB ** 2 * den:
            return stiff + 1, 0
        nonstiff += 1
        if nonstiff == NONSTIFF_STEPS:
            stiff = 0
    return stiff, nonstiff


class StepControl:
    """The step-size controller: the error norm, and the next step after each outcome."""

    def __init__(self, rtol, atol, h_max):
        self.rtol, self.atol, self.h_max = rtol, atol, h_max

    def first(self, x, f0, T_end, sample_T):
        """The first step: no more than a sample interval, small where f0 is large."""
        h = min(self.h_max, sample_T, T_end) if T_end > 0 else 0.0
        if len(x):
            d1 = np.sqrt(np.mean((f0 / (self.atol + self.rtol * np.abs(x))) ** 2))
            if d1 > 0:
                h = min(h, FIRST_STEP_ERR / d1)
        return max(h, FIRST_STEP_MIN * max(T_end, 1.0))

    def error(self, x, x1, K, h):
        """Scaled RMS of the embedded error estimate; <= 1 accepts the step."""
        if not len(x):
            return 0.0
        e = h * E.dot(K) / (self.atol + self.rtol * np.maximum(np.abs(x), np.abs(x1)))
        return math.sqrt(e.dot(e) / len(e))     # (math.sqrt rounds as np.sqrt does; dot:
                                                # the product @ gives, less dispatch)

    rejected = staticmethod(shrunk)     # (the rules above, on scalars)
    accepted = staticmethod(grown)
    too_small = staticmethod(too_small)


class StiffnessTest:
    """Counts accepted steps whose h * rho estimate sits on the stability boundary."""

    def __init__(self):
        self.stiff = self.nonstiff = 0

    def update(self, h, K, x1, x6):
        """True once the step has been limited by stability (see STIFF_STEPS)."""
        dx, df = x1 - x6, K[6] - K[5]
        self.stiff, self.nonstiff = stiff_count(self.stiff, self.nonstiff, h, df.dot(df),
                                                dx.dot(dx))
        return self.stiff >= STIFF_STEPS


JAC_REL = 1e-7         # central-difference step of the Jacobian, relative to max(1, |x|)


def jacobian(deriv, x, rel=JAC_REL):
    """Central-difference Jacobian of deriv(x)[0], all columns in one batched call."""
    n = len(x)
    d = rel * np.maximum(1.0, np.abs(x))
    X = np.concatenate((x + np.diag(d), x - np.diag(d)))
    F = deriv(X)[0]
    return ((F[:n] - F[n:]) / (2 * d)[:, None]).T
