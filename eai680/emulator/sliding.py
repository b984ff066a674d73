"""Sliding on a switching surface (Filippov): what a chattering comparator does on average.

A comparator that drives a switch in its own loop with no hysteresis can reach a surface
g = 0 where the field on each side pushes back toward it: under bit 0 dg/dT = d0 > 0,
under bit 1 dg/dT = d1 < 0. A real comparator then chatters at the rate its finite
switching time allows, and the integrators see the average. The emulator follows that
average, Filippov's sliding solution: the right-hand side is the blend

    f = (1 - a) f0 + a f1,   a = (d0 + PULL * g / h_max) / (d0 - d1),

which keeps g at 0 (the small PULL term draws rounding drift back onto the surface). The
outputs are blended the same way (a switch output reads as its average). Sliding ends
where one side stops pushing back (d0 or -d1 reaches 0), located like any event; the
trajectory leaves on that side. A real comparator switching every ``tau`` seconds would
flip about 2 * duration / (tau (2 + r + 1/r)) times, r = d0 / -d1, with a ripple of about
tau (d0 - d1) MU on g: the run reports these estimates with the episode.

Where the latched side's own field pushes g back (``pushes_back``), nothing can cross:
a step's interpolant that dips across there is the step's error, and the stepper keeps
the bit instead of flipping it back and forth.
"""
from __future__ import annotations

import numpy as np

SLIDE_DIFF = 1e-5       # central-difference displacement for dg/dT, MU times max(1, |x|)
SLIDE_MIN_RATE = 1e-6   # each side must push back with this fraction of the larger rate
SLIDE_JUMP_TOL = 1e-9   # g may differ this much (MU, times max(1, |y|)) between the bits
SLIDE_PULL = 1.0        # drift correction: g relaxes onto 0 over h_max / SLIDE_PULL


def _rates(circ, j, x, v0, v1):
    """dg_j/dT along v0 and along v1 at x (central differences, one batched call)."""
    scale = SLIDE_DIFF * np.maximum(1.0, np.max(np.abs(x), axis=-1, keepdims=True))
    out = []
    pts = []
    for v in (v0, v1):
        size = np.max(np.abs(v), axis=-1, keepdims=True)
        d = np.where(size > 0, scale / np.where(size > 0, size, 1.0), 0.0)
        out.append(d)
        pts += [x + d * v, x - d * v]
    X = np.stack(pts)
    _, y, aux, rd = circ.deriv(X.reshape(-1, X.shape[-1]))
    g = circ.surface_values(y, aux, rd)[:, j].reshape(X.shape[:-1])
    rates = []
    for k, d in enumerate(out):
        d = d[..., 0]
        safe = np.where(d > 0, d, 1.0)
        rates.append(np.where(d > 0, (g[2 * k] - g[2 * k + 1]) / (2 * safe), 0.0))
    return rates


def slides(circ0, circ1, j, x):
    """(d0, d1) when surface j attracts from both sides at x, else None.

    circ0 and circ1 are latched alike except bit j (False, True). Sliding needs g to be
    continuous across its own switch (else the flip moves the surface: an algebraic
    loop) and both sides pushing back: d0 > 0 > d1.
    """
    if circ0.off0[j] != circ0.off1[j]:
        return None                        # hysteresis: ordinary located events
    if not np.array_equal(circ0.resetting(), circ1.resetting()):
        return None                        # a reset jumps the state: not a sliding flow
    f0, y0, a0, r0 = circ0.deriv(x)
    f1, y1, a1, r1 = circ1.deriv(x)
    g0 = circ0.surface_values(y0, a0, r0)[j]
    g1 = circ1.surface_values(y1, a1, r1)[j]
    if not abs(g0 - g1) <= SLIDE_JUMP_TOL * max(1.0, float(np.max(np.abs(y0)))):
        return None
    d0, d1 = (float(r) for r in _rates(circ0, j, x, f0, f1))
    big = max(abs(d0), abs(d1))
    if big > 0 and d0 > SLIDE_MIN_RATE * big and -d1 > SLIDE_MIN_RATE * big:
        return d0, d1
    return None


def pushes_back(circ, x, f, bits, which):
    """True when, at x under the latched field f = dx/dT, every surface in ``which``
    (a boolean mask) moves back to the side of its bit (g rising for a set bit): the
    trajectory cannot cross there, whatever the other side does, so an interpolant
    that dips across has only its own error on the far side (an explicit step
    overshooting a stiff pull onto the surface, such as the infinite slope of sqrt|g|
    at 0). One row of ``pushes_back_rows``."""
    def surfaces(X):
        _, y, aux, rd = circ.deriv(X)
        return circ.surface_values(y, aux, rd)

    return bool(pushes_back_rows(surfaces, x[None], f[None], bits[None], which[None])[0])


def pushes_back_rows(surfaces, x, f, bits, which):
    """``pushes_back`` for each row of x and f (rows, integrators), bits and which
    (rows, surfaces): dg/dT by central differences along f, the 2 * rows displaced
    states (x + d f, then x - d f) evaluated in one call, ``surfaces(X)`` giving the
    surface values (2 * rows, surfaces) of the rows' latched circuits (the single run's
    circuit, or a sweep's variants twice over)."""
    moving, rate = _rates_along(surfaces, x, f)
    return moving & np.all(~which | (np.where(bits, rate, -rate) > 0), axis=-1)


def _rates_along(surfaces, x, f):
    """(moving, rate): per row of x and f (rows, integrators) whether f is not zero, and
    dg/dT of every surface along f by central differences, the 2 * rows displaced states
    evaluated in one call (``pushes_back_rows``). The displacement and the difference are
    ``_rates``'s arithmetic, so a rate is the one ``slides`` gets from the same surfaces."""
    size = np.max(np.abs(f), axis=-1, initial=0.0)
    moving = size > 0
    d = (SLIDE_DIFF * np.maximum(1.0, np.max(np.abs(x), axis=-1, initial=0.0))
         / np.where(moving, size, 1.0))[:, None]
    g = surfaces(np.concatenate((x + d * f, x - d * f)))
    n = len(x)
    return moving, (g[:n] - g[n:]) / (2 * d)


def may_slide(circ, x, f, bits):
    """Per surface, whether at x the latched field f carries g toward 0 from the side of
    its bit (g falling for a set bit): the side the run is on pushes onto the surface,
    which sliding needs of both sides (``slides``: d0 > 0 > d1). Where it carries g on
    away (a crossing, the common case) ``slides`` has nothing to find, and neither the
    other side's circuit nor its regime is needed. The rate is ``slides``'s own for that
    side (the same displacement and difference) wherever the surface does not read the
    switch it drives (g is then the same under either bit); one evaluation of two
    states for every surface at once (rounding 0 and NaN to no)."""
    def surfaces(X):
        _, y, aux, rd = circ.deriv(X)
        return circ.surface_values(y, aux, rd)

    moving, rate = _rates_along(surfaces, x[None], f[None])
    return moving[0] & np.where(bits, rate[0] < 0, rate[0] > 0)


class Sliding:
    """The blended right-hand side while surface j slides."""

    def __init__(self, circ0, circ1, j, h_max):
        self.c0, self.c1, self.j = circ0, circ1, j
        self.pull = SLIDE_PULL / h_max

    def _parts(self, x):
        e0 = self.c0.deriv(x)
        e1 = self.c1.deriv(x)
        d0, d1 = _rates(self.c0, self.j, x, e0[0], e1[0])
        return e0, e1, d0, d1

    def deriv(self, x):
        """(f, y, aux, rd) of the average flow on the surface (x may be batched)."""
        (f0, y0, a0, r0), (f1, y1, a1, r1), d0, d1 = self._parts(x)
        g = self.c0.surface_values(y0, a0, r0)[..., self.j]
        den = d0 - d1
        a = np.clip((d0 + self.pull * g) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        a = np.where(den > 0, a, np.where(d0 > 0, 1.0, 0.0))[..., None]
        return (f0 + a * (f1 - f0), y0 + a * (y1 - y0), a0 + a * (a1 - a0),
                r0 + a * (r1 - r0))

    def exits(self, x):
        """(d0, -d1): sliding lasts while both are > 0."""
        _, _, d0, d1 = self._parts(x)
        return np.stack((d0, -d1), axis=-1)
