"""RODAS4: the linearly implicit step the stepper takes where the circuit is stiff.

Where a mode is so fast that stability, not accuracy, sets an explicit step (the hole
flow k sqrt|P_L| of the copying system with no load pulls P_L onto 0 with an infinite
slope), the stepper switches to this method (solver.py says when). RODAS4 (Hairer &
Wanner, Solving ODEs II, VI.4, the coefficients of their rodas.f) is a Rosenbrock
method of order 4 with an embedded order-3 estimate, L-stable and stiffly accurate: a
fast mode is damped onto its slow manifold in one step, whatever h |lambda|, so the
step is again set by the accuracy of the slow modes. Each step solves with
W = I / (GAMMA h) - J, J the Jacobian of the latched regime at the step's start (central
differences of the derivative alone, all columns in one batched call; the latched
regime is smooth, so J is its own). The circuit is autonomous in computer time (its
inputs are integrators), so the method's time-derivative terms vanish.

The step's interpolant is RODAS4's own (third order, built from the stages):
x(s) = (1 - s) x0 + s (x1 + (1 - s) (d2 + s d3)), handed to the stepper in
Dormand-Prince's dense-output form (``as_dp_stages``), so that events, dips, samples and
overloads read a step of either method alike.
"""
from __future__ import annotations

import numpy as np

from .dopri import GROW_MAX, P, SAFETY, SHRINK_MIN

GAMMA = 0.25
# stage i (1..5) is evaluated at x + STAGE_A[i, :i] . k[:i] and solves
# W k_i = dx(that point) + STAGE_C[i, :i] . k[:i] / h; x1 = the last stage's point + k[5],
# and k[5] is the error estimate (order 4 minus order 3).
STAGE_A = np.zeros((6, 5))
STAGE_A[1, :1] = [1.544]
STAGE_A[2, :2] = [0.9466785280815826, 0.2557011698983284]
STAGE_A[3, :3] = [3.314825187068521, 2.896124015972201, 0.9986419139977817]
STAGE_A[4, :4] = [1.221224509226641, 6.019134481288629, 12.53708332932087,
                  -0.6878860361058950]
STAGE_A[5, :5] = [1.221224509226641, 6.019134481288629, 12.53708332932087,
                  -0.6878860361058950, 1.0]
STAGE_C = np.zeros((6, 5))
STAGE_C[1, :1] = [-5.6688]
STAGE_C[2, :2] = [-2.430093356833875, -0.2063599157091915]
STAGE_C[3, :3] = [-0.1073529058151375, -9.594562251023355, -20.47028614809616]
STAGE_C[4, :4] = [7.496443313967647, -10.24680431464352, -33.99990352819905,
                  11.70890893206160]
STAGE_C[5, :5] = [8.083246795921522, -7.981132988064893, -31.52159432874371,
                  16.31930543123136, -6.058818238834054]
# the interpolant's d2 and d3 as weights of k[0..4]
DENSE_D = np.array([
    [10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823,
     1.025137723295662],
    [-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386,
     -6.594389125716872],
])
ORDER_EXP = 1 / 4      # 1/(q+1) for the order-3 error estimate
JAC_FLOOR = 1e-5       # Jacobian displacement sqrt(eps * max(JAC_FLOOR, |x_j|)) (rodas.f's
                       # rule): below |x_j| itself down to 1e-10 MU, so a state resting near
                       # a kink (P_L within atol of 0) is differenced on its own side

# Dormand-Prince's dense output is x0 + h K.T P th, th = (s, s^2, s^3, s^4); the weights of
# its stages 0, 2, 4 and 6 alone span the four coefficients (condition number 89; those of
# stages 0 to 5 span only three): _FROM_COEF maps coefficients to those four rows
_DP_ROWS = [0, 2, 4, 6]
_FROM_COEF = np.linalg.inv(P[_DP_ROWS].T)


def jacobian(dx, x):
    """Central-difference Jacobian of dx at x (displacement per component: JAC_FLOOR)."""
    n = len(x)
    d = np.sqrt(np.finfo(float).eps * np.maximum(JAC_FLOOR, np.abs(x)))
    F = dx(np.concatenate((x + np.diag(d), x - np.diag(d))))
    return ((F[:n] - F[n:]) / (2 * d)[:, None]).T


def ros_step(dx, deriv, x, f0, J, h):
    """One RODAS4 step of size h from x (f0 = dx(x), J its Jacobian there).

    Returns (x1, K, out1, err_vec): the new state, the interpolant as Dormand-Prince
    stages (``as_dp_stages``), deriv(x1) in full, and the embedded error estimate.
    """
    n = len(x)
    W = np.linalg.inv(np.eye(n) / (GAMMA * h) - J)
    k = np.empty((6, n))
    k[0] = W @ f0
    xi = x
    for i in range(1, 6):
        xi = x + STAGE_A[i, :i] @ k[:i]
        k[i] = W @ (dx(xi) + (STAGE_C[i, :i] @ k[:i]) / h)
    x1 = xi + k[5]
    out1 = deriv(x1)
    d2, d3 = DENSE_D @ k[:5]
    return x1, as_dp_stages(x, x1, d2, d3, h), out1, k[5]


def as_dp_stages(x0, x1, d2, d3, h):
    """RODAS4's interpolant (1 - s) x0 + s (x1 + (1 - s) (d2 + s d3)) as seven rows K
    whose Dormand-Prince dense output (dopri.dense) is that interpolant."""
    coef = np.stack(((x1 - x0 + d2) / h, (d3 - d2) / h, -d3 / h, np.zeros_like(x0)))
    K = np.zeros((7, len(x0)))
    K[_DP_ROWS] = _FROM_COEF @ coef
    return K


def error(err_vec, x, x1, rtol, atol):
    """Scaled RMS of the error estimate (as StepControl.error); <= 1 accepts."""
    if not len(x):
        return 0.0
    e = err_vec / (atol + rtol * np.maximum(np.abs(x), np.abs(x1)))
    return float(np.sqrt((e @ e) / len(e)))


def next_step(h, err):
    """The next step (after an accepted or a rejected one) for this method's order."""
    if not np.isfinite(err):
        return h * SHRINK_MIN
    if err == 0:
        return h * GROW_MAX
    return h * min(GROW_MAX, max(SHRINK_MIN, SAFETY * err ** -ORDER_EXP))
