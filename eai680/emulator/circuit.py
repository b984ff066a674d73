"""Numeric evaluation of a compiled circuit: the right-hand side the stepper calls.

With every regime bit latched (comparator states, limiter and absolute-value sides),
the linear elements of one level form a linear map: their outputs are K_p @ y, one
matrix product per level, rebuilt only when a bit changes (a located event). Between
levels, the nonlinear elements (multipliers, square-root and division forms, function
generators) are evaluated as one vectorised numpy operation per kind.

Arrays use the last axis for signals, so a leading batch axis is possible for the
state; the matrices are per-case here (a sweep of pot settings would stack them).
"""
from __future__ import annotations

import numpy as np

from ..blocks.stamps import ONE, ROWS

DOMAIN_TOL = 1e-9  # MU: a square-root input this far below 0 is a real sign fault, not rounding


class Circuit:
    def __init__(self, model):
        self.m = model
        n = model.n_sig
        self.n_sig = n
        self.int_sig = np.array([el.sig for el in model.integrators], dtype=int)
        self.D = model.D
        ns = len(model.surfaces)
        n_ext = 2 * n + len(model.integrators)
        self.S = np.zeros((ns, n_ext))
        self.off0 = np.zeros(ns)
        self.off1 = np.zeros(ns)
        for i, s in enumerate(model.surfaces):
            for j, c in s.row:
                self.S[i, j] += c
            self.off0[i], self.off1[i] = s.off0, s.off1
        self.ic_mode = np.array([el.p["mode"] == "IC" for el in model.integrators], dtype=bool)
        self.static_op = np.array([el.p["mode"] == "OP" for el in model.integrators], dtype=bool)
        self.groups = []
        for lin, nl in model.levels:
            lin_idx = np.array([el.sig for el in lin], dtype=int)
            nlg = []
            for key, els in nl.items():
                nlg.append((key, self._group(key, els)))
            self.groups.append((lin, lin_idx, nlg))
        # integrators whose output follows minus their IC input while in IC, per level
        self.track = {}
        for i, el in enumerate(model.integrators):
            if el.p.get("track"):
                self.track.setdefault(el.level, []).append((i, el.sig, el.p["ic_sig"],
                                                            el.p["ic_sign"]))
        self.track = {L: tuple(np.array(col) for col in zip(*rows))
                      for L, rows in self.track.items()}
        self.ic_active = np.zeros(len(model.integrators), dtype=bool)
        self.bits = None
        self.KT = None
        self.DT = np.ascontiguousarray(self.D.T)
        self.ST = np.ascontiguousarray(self.S.T)

    def _group(self, key, els):
        n = self.n_sig
        g = {"idx": np.array([e.sig for e in els], dtype=int), "els": els}
        clip_hi = [e.surf.get("hi", -1) for e in els]
        g["hi"] = np.array(clip_hi, dtype=int)
        g["lo"] = np.array([e.surf.get("lo", -1) for e in els], dtype=int)
        g["clip"] = self.m.values.machine["clip"]
        if key == "mul":
            g["xi"] = np.array([e.ins[0][0] for e in els], dtype=int)
            g["yi"] = np.array([e.ins[1][0] for e in els], dtype=int)
            g["c"] = np.array([e.ins[0][1] * e.ins[1][1] / e.p.get("mul_k", 1.0) for e in els])
        elif key in ("sqrt", "div"):
            W = np.zeros((len(els), n))
            for i, e in enumerate(els):
                for s, gain in e.ins:
                    W[i, s] += gain
            g["W"] = W
            g["WT"] = np.ascontiguousarray(W.T)
            g["c"] = np.array([e.p.get("mul_k", 1.0) / e.p.get("fb_gain", 1.0) for e in els])
            if key == "div":
                g["vi"] = np.array([e.p["divisor"] for e in els], dtype=int)
        elif key == "fn":
            nb = max(len(e.p["points"]) for e in els)
            X = np.full((len(els), nb), np.inf)
            Y = np.zeros((len(els), nb))
            for i, e in enumerate(els):
                pts = e.p["points"]
                X[i, :len(pts)] = [p[0] for p in pts]
                Y[i, :len(pts)] = [p[1] for p in pts]
                Y[i, len(pts):] = pts[-1][1]
            g["xi"] = np.array([e.ins[0][0] for e in els], dtype=int)
            g["gi"] = np.array([e.ins[0][1] for e in els])
            g["x0"], g["y0"] = X[:, 0], Y[:, 0]
            dx = np.diff(X, axis=1)
            slope = np.where(np.isfinite(dx) & (dx > 0), np.diff(Y, axis=1) / np.where(dx > 0, dx, 1), 0.0)
            g["lo_x"], g["hi_x"], g["slope"] = X[:, :-1], X[:, 1:], slope
            # end segments extended: first slope below x0, last slope beyond the end
            g["s_first"] = slope[:, 0]
            nseg = np.array([len(e.p["points"]) - 1 for e in els])
            g["s_last"] = slope[np.arange(len(els)), nseg - 1]
            g["x_last"] = X[np.arange(len(els)), nseg]
        return g

    # ---------------------------------------------------------------- regimes
    def set_bits(self, bits):
        """Latch regime bits and rebuild the per-level linear maps."""
        bits = np.asarray(bits, dtype=bool)
        if self.bits is not None and np.array_equal(bits, self.bits):
            return
        self.bits = bits.copy()
        n = self.n_sig
        Ks = []
        for lin, lin_idx, _ in self.groups:
            if not lin:
                Ks.append(None)
                continue
            pos = {el.sig: i for i, el in enumerate(lin)}
            A = np.zeros((len(lin), len(lin)))
            C = np.zeros((len(lin), n))
            for i, el in enumerate(lin):
                for s, c in ROWS[el.kind.keyword](el, bits):
                    if s in pos:
                        A[i, pos[s]] += c
                    else:
                        C[i, s] += c
            Ks.append(np.ascontiguousarray(np.linalg.solve(np.eye(len(lin)) - A, C).T))
        self.KT = Ks
        op = self.static_op.copy()
        for i, el in enumerate(self.m.integrators):
            for name in ("hold", "reset"):
                if name in el.surf and (bool(bits[el.surf[name]]) != el.p[name + "_negate"]):
                    op[i] = False
            if "rd" in el.surf:
                rd = bits[el.surf["rd"]]
                if (bits[el.surf["hi"]] and rd) or (not bits[el.surf["lo"]] and not rd):
                    op[i] = False
        self.opmask = op.astype(float)
        self.ic_active = self.resetting()

    def resetting(self):
        """Integrators held in IC by logic or by their static mode (bool array)."""
        out = self.ic_mode.copy()
        for i, el in enumerate(self.m.integrators):
            if "reset" in el.surf and (bool(self.bits[el.surf["reset"]]) != el.p["reset_negate"]):
                out[i] = True
        return out

    # ------------------------------------------------------------- evaluation
    def signals(self, x):
        """All element outputs y and raw nonlinear outputs aux at integrator state x.

        x may carry leading batch axes (..., n_integrators); y is then (..., n_signals).
        Matrices are kept transposed (y @ M.T) so one code path serves both shapes.
        """
        x = np.asarray(x, dtype=float)
        batched = x.ndim > 1
        E = Ellipsis
        shape = x.shape[:-1] + (self.n_sig,)
        y = np.zeros(shape)
        aux = np.zeros(shape)
        if batched:
            y[..., ONE] = 1.0
            y[..., self.int_sig] = x
        else:
            y[ONE] = 1.0
            y[self.int_sig] = x
        for level, ((lin, lin_idx, nlg), KT) in enumerate(zip(self.groups, self.KT)):
            if KT is not None:
                y[(E, lin_idx) if batched else lin_idx] = y @ KT
            for key, g in nlg:
                take = (lambda i: y[..., i]) if batched else y.__getitem__
                if key == "mul":
                    raw = -g["c"] * take(g["xi"]) * take(g["yi"])
                elif key == "sqrt":
                    raw = -np.sqrt(np.maximum(g["c"] * (y @ g["WT"]), 0.0))
                elif key == "div":
                    with np.errstate(divide="ignore", invalid="ignore"):
                        raw = g["c"] * (y @ g["WT"]) / take(g["vi"])
                else:  # fn: straight segments, end segments extended
                    xv = g["gi"] * take(g["xi"])
                    with np.errstate(invalid="ignore"):
                        seg = (np.clip(xv[..., None], g["lo_x"], g["hi_x"]) - g["lo_x"]) * g["slope"]
                    seg = np.where(np.isfinite(seg), seg, 0.0)
                    raw = (g["y0"] + seg.sum(axis=-1)
                           + g["s_first"] * np.minimum(xv - g["x0"], 0.0)
                           + g["s_last"] * np.maximum(xv - g["x_last"], 0.0))
                key_idx = (E, g["idx"]) if batched else g["idx"]
                aux[key_idx] = raw
                if g["clip"] > 0:
                    raw = np.where(self.bits[g["hi"]], g["clip"],
                                   np.where(~self.bits[g["lo"]], -g["clip"], raw))
                y[key_idx] = raw
            if level in self.track:
                ints, sig, ic, sign = self.track[level]
                on = self.ic_active[ints]
                if on.any():
                    at = (E, sig) if batched else sig
                    src = y[..., ic] if batched else y[ic]
                    y[at] = np.where(on, -sign * src, y[at])
        return y, aux

    def deriv(self, x):
        """(integrator derivatives, signals, raw nonlinear outputs, raw integrator inputs)."""
        y, aux = self.signals(x)
        rd = y @ self.DT
        return rd * self.opmask, y, aux, rd

    def surface_values(self, y, aux, rd):
        if not len(self.off0):
            return np.zeros(y.shape[:-1] + (0,))
        ext = np.concatenate((y, aux, rd), axis=-1)
        return ext @ self.ST + np.where(self.bits, self.off1, self.off0)

    def consistent_bits(self, x, bits=None, max_iter=20):
        """Bits that agree with the surfaces at state x (the start of a run, or static test).

        Comparators start on their sign without hysteresis; a surface exactly at zero
        starts clear.
        """
        ns = len(self.off0)
        bits = np.zeros(ns, dtype=bool) if bits is None else np.asarray(bits, bool).copy()
        for _ in range(max_iter):
            self.set_bits(bits)
            _, y, aux, rd = self.deriv(x)
            ext = np.concatenate((y, aux, rd))
            mid = self.off0 / 2 + self.off1 / 2   # (no overflow for levels near 1e308)
            new = (ext @ self.ST + mid) > 0 if ns else bits
            if np.array_equal(new, bits):
                return bits
            bits = new
        return bits

    def settle(self, x):
        self.set_bits(self.consistent_bits(x))
        return self.signals(x)[0]

    def domain_margins(self, y, sqrt=True):
        """[(element id, form, value, margin)] for every square-root and division form;
        margin >= 0 is a fault: a square-root input below -DOMAIN_TOL, a divisor not
        below zero (the sign for which the real circuit latches up)."""
        out = []
        for _, _, nlg in self.groups:
            for key, g in nlg:
                if key == "sqrt" and sqrt:
                    dom = g["c"] * (y @ g["WT"])
                    out += [(el.id, key, v, -v - DOMAIN_TOL) for el, v in zip(g["els"], dom)]
                elif key == "div":
                    out += [(el.id, key, v, v) for el, v in zip(g["els"], y[g["vi"]])]
        return out

    def domain_faults(self, y, sqrt=True):
        """The forms of domain_margins that are at fault: [(id, message)]."""
        msg = {"sqrt": "square-root form with input {:.6g} MU (needs >= 0)",
               "div": "division form with divisor {:.6g} MU (needs < 0)"}
        return [(eid, msg[form].format(v)) for eid, form, v, margin
                in self.domain_margins(y, sqrt) if margin >= 0]
