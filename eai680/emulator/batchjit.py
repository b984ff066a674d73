"""The compiled fast path of a sweep's batch: the quiet steps of all its variants (optional).

The single run's compiled path (compiled.py) takes one variant's quiet steps at a time;
over a thousand variants that costs more than the numpy batch (about 6 us a step against
3 us a variant-step): its evaluation interprets each law's TAPE once per element and
step, and that dispatch, not the arithmetic, is most of a step. Here every loop runs
over the variants innermost, as the numpy batch's arrays do, so each TAPE operation and
each map entry is decided once for all of them: ``_steps`` is the batch iteration
(batchstep.BatchStepper._iteration and _quiet) compiled, over the batch's own stacked
maps (the ``Union`` patterns, each variant's coefficients in ``coef_block``), the laws
as their kinds' TAPE (compiled._tape) with each variant's parameters, and the rules of
the single run's compiled loop (compiled._advance): the same step-size controller, the
same quiet test (a surface off its bit or a domain margin at a fault at the step's
middle or end, an output past RUNAWAY_MU, an amplifier crossing the overload threshold
or an overloaded one peaking inside the step, the end row due, a retry too small, the
step budget spent). A variant's step that is not quiet is handed back untouched, and
the numpy batch takes that step itself, as it would have anyway (``BatchStepper.run``):
so each variant takes the steps it takes without this module, to rounding (the sums
run in another order).

Every variant runs on its own clock, as in the numpy batch: one iteration of ``_steps``
attempts one step of every variant still in it; a variant leaves at its first step to
hand back (or at its end), and the call returns when none is left or after
ITERATIONS_PER_CALL iterations (the progress bar's turn).
"""
from __future__ import annotations

from functools import partial

import numpy as np

from . import compiled, dopri, solver
from .compiled import _jit, END, BUDGET, HANDED_BACK, OPS

# iterations of every variant's step per call: each call costs a few hundred us of
# Python (the state's arrays passed in); 256 iterations of the copying system's 1000
# variants take about 0.2 s, so the progress bar and Ctrl-C still answer
ITERATIONS_PER_CALL = 256
PAUSED = 1                # a variant still quiet when the call's iterations ran out

_grown, _shrunk, _too_small, _due_rows = (compiled._grown, compiled._shrunk,
                                          compiled._too_small, compiled._due_rows)
_MUL, _ADD, _SUB, _DIV, _MAX, _NEG = (OPS[k] for k in ("mul", "add", "sub", "div", "max",
                                                       "neg"))


# ------------------------------------------------------------------ the kernel
@partial(_jit, inline="always")
def _apply(G, m, C, cols, na, vals, out, at):
    """out[at + r, v] = row r of map m (its entries' coefficients C[crow, v]) applied to
    vals[:, v], for the variants v = cols[:na], the entries of a row in their order."""
    MP, ptr, src, crow = G[1], G[2], G[3], G[4]
    r0, nr = MP[m, 0], MP[m, 1]
    for r in range(nr):
        rr = r0 + r
        for j in range(na):
            out[at + r, cols[j]] = 0.0
        for k in range(ptr[rr], ptr[rr + 1]):
            s, c = src[k], crow[k]
            for j in range(na):
                v = cols[j]
                out[at + r, v] += C[c, v] * vals[s, v]


@partial(_jit, inline="always")
def _base(G, C, PAR, cols, na, X, Bv, U, R):
    """The base values Bv[:, v] at states X[:, v] for v in cols[:na] (Circuit.base, each
    variant on its own maps): +1, the states, each level's ports and laws."""
    lv, calls, parts, tape = G[0], G[5], G[6], G[7]
    n_int = X.shape[0]
    for j in range(na):
        v = cols[j]
        Bv[0, v] = 1.0
        for i in range(n_int):
            Bv[1 + i, v] = X[i, v]
    for lvl in range(lv.shape[0]):
        _apply(G, lv[lvl, 0], C, cols, na, Bv, U, lv[lvl, 1])
        for c in range(lv[lvl, 2], lv[lvl, 2] + lv[lvl, 3]):
            n, out0, t0, nt, out_reg = calls[c, 0], calls[c, 1], calls[c, 2], calls[c, 3], calls[c, 4]
            q0, pp0, npp, nq = calls[c, 5], calls[c, 6], calls[c, 7], calls[c, 8]
            for i in range(n):
                for k in range(npp):
                    row = parts[pp0 + k] + i
                    for j in range(na):
                        R[k, cols[j]] = U[row, cols[j]]
                for q in range(nq):
                    row = q0 + q * n + i
                    for j in range(na):
                        R[npp + q, cols[j]] = PAR[row, cols[j]]
                for t in range(t0, t0 + nt):
                    op, d, a, b = tape[t, 0], tape[t, 1], tape[t, 2], tape[t, 3]
                    if op == _MUL:
                        for j in range(na):
                            v = cols[j]
                            R[d, v] = R[a, v] * R[b, v]
                    elif op == _ADD:
                        for j in range(na):
                            v = cols[j]
                            R[d, v] = R[a, v] + R[b, v]
                    elif op == _SUB:
                        for j in range(na):
                            v = cols[j]
                            R[d, v] = R[a, v] - R[b, v]
                    elif op == _DIV:
                        for j in range(na):
                            v = cols[j]
                            R[d, v] = R[a, v] / R[b, v]
                    elif op == _MAX:     # (numpy's maximum: a NaN on either side wins)
                        for j in range(na):
                            v = cols[j]
                            va, vb = R[a, v], R[b, v]
                            R[d, v] = va if (va >= vb or va != va) else vb
                    elif op == _NEG:
                        for j in range(na):
                            v = cols[j]
                            R[d, v] = -R[a, v]
                    else:
                        for j in range(na):
                            v = cols[j]
                            R[d, v] = np.sqrt(R[a, v])
                for j in range(na):
                    Bv[out0 + i, cols[j]] = R[out_reg, cols[j]]


@partial(_jit, inline="always")
def _point(G, C, MC, PAR, flt, cols, na, X, Bv, U, R, E, f, SV, MV):
    """Everything the checks read at states X: E = [y, aux, rd] (the batch's surfaces'
    sources), f = rd * opmask, the surface values SV (without their offsets) and the
    domain rows MV (before scale and offset)."""
    sizes = G[-1]
    n_sig, n_nl, n_int, nl0, m_F, m_D, m_S, ns = (sizes[0], sizes[1], sizes[2], sizes[3],
                                                  sizes[4], sizes[5], sizes[7], sizes[8])
    _base(G, C, PAR, cols, na, X, Bv, U, R)
    _apply(G, m_F, C, cols, na, Bv, E, 0)
    for q in range(n_nl):
        for j in range(na):
            E[n_sig + q, cols[j]] = Bv[nl0 + q, cols[j]]
    _apply(G, m_D, C, cols, na, Bv, E, n_sig + n_nl)
    for i in range(n_int):
        for j in range(na):
            v = cols[j]
            f[i, v] = E[n_sig + n_nl + i, v] * flt[v, 2 * ns + i]
    _apply(G, m_S, C, cols, na, E, SV, 0)
    _apply(G, sizes[9], MC, cols, na, E, MV, 0)


@partial(_jit, inline="always")
def _clear(G, v, E, SV, MV, flt, flags, dom, runaway):
    """0 when nothing at the point (E, SV, MV: column v) is the numpy batch's to decide
    (every surface agrees with its bit, every output finite and below runaway, every
    domain margin below zero: compiled._clear's tests), else 10 (HANDED_BACK)."""
    sizes = G[-1]
    n_sig, ns = sizes[0], sizes[8]
    for s in range(ns):
        if flags[v, s]:
            if not SV[s, v] + flt[v, ns + s] >= 0.0:
                return 10
        elif not SV[s, v] + flt[v, s] <= 0.0:
            return 10
    for i in range(n_sig):
        if not abs(E[i, v]) <= runaway:
            return 10
    for d in range(MV.shape[0]):
        if dom[3, d, v] != 0.0 and not dom[1, d, v] * (dom[0, d, v] * MV[d, v]) \
                + dom[2, d, v] < 0.0:
            return 10
    return 0


@_jit
def _steps(act, it_max, G, C, MC, PAR, dom, flt, flags, W, tabs, st, ist, why):
    """Quiet steps of the variants act, each on its own clock, in place (see the module
    docstring); why[v]: END, BUDGET, PAUSED or the HANDED_BACK cause per variant of act."""
    SR, E_, PM, PD = tabs
    (x, T, h, f0, y_prev, y_last, peaks, lpeak, thr_c, thr, T_end, max_step, rtol, atol,
     sT, Ybuf, scal) = st
    over, halt, k_next, n_grid, n_tot, max_steps, steps, rejected, nfev, n_events, off = ist
    K, XI, X1, XM, Bv, U, R, E1, EM, f1, fm, SV1, SVm, MV1, MVm, ht, err, cur, ok, sl, rowk = W
    runaway, end_rtol, sample_rtol, keep = scal[0], scal[1], scal[2], scal[3] != 0.0
    sizes = G[-1]
    n_sig, n_int, m_Dop, amps = sizes[0], sizes[2], sizes[6], G[8]
    n_amp = amps.shape[0]
    n_cur = act.shape[0]
    for j in range(n_cur):
        cur[j] = act[j]
        why[act[j]] = 0
    for it in range(it_max + 1):
        # ---- who steps: not at the end, the budget not spent (the batch's own tests)
        na = 0
        for j in range(n_cur):
            v = cur[j]
            if not T[v] < T_end[v] * (1 - end_rtol):
                why[v] = END
            elif steps[v] + rejected[v] + n_events[v] > max_steps[v]:
                why[v] = BUDGET
            elif it == it_max:
                why[v] = PAUSED
            else:
                cur[na] = v
                na += 1
        n_cur = na
        if not na:
            break
        for j in range(na):
            v = cur[j]
            ht[v] = min(h[v], max_step[v], T_end[v] - T[v])
        # ---- the Dormand-Prince step (dopri.dp_step)
        for i in range(n_int):
            for j in range(na):
                K[0, i, cur[j]] = f0[cur[j], i]
        for s in range(1, 6):
            for i in range(n_int):
                for j in range(na):
                    v = cur[j]
                    acc = 0.0
                    for q in range(s):
                        acc += (ht[v] * SR[s, q]) * K[q, i, v]
                    XI[i, v] = x[v, i] + acc
            _base(G, C, PAR, cur, na, XI, Bv, U, R)
            _apply(G, m_Dop, C, cur, na, Bv, K[s], 0)
        for i in range(n_int):
            for j in range(na):
                v = cur[j]
                acc = 0.0
                for q in range(6):
                    acc += (ht[v] * SR[6, q]) * K[q, i, v]
                X1[i, v] = x[v, i] + acc
        _point(G, C, MC, PAR, flt, cur, na, X1, Bv, U, R, E1, f1, SV1, MV1)
        # ---- its error (dopri.StepControl.error); rejected steps retried next iteration
        n_ok = 0
        for j in range(na):
            v = cur[j]
            ss = 0.0
            for i in range(n_int):
                K[6, i, v] = f1[i, v]
                acc = 0.0
                for q in range(7):
                    acc += E_[q] * K[q, i, v]
                e = ht[v] * acc / (atol[v] + rtol[v] * max(abs(x[v, i]), abs(X1[i, v])))
                ss += e * e
            err[v] = np.sqrt(ss / n_int)
            if err[v] <= 1.0:
                ok[n_ok] = v
                n_ok += 1
        keep_n = 0
        for j in range(na):
            v = cur[j]
            if err[v] <= 1.0:
                cur[keep_n] = v
                keep_n += 1
                continue
            h_retry = _shrunk(ht[v], err[v])
            if _too_small(h_retry, T[v]):
                why[v] = 14
                continue
            rejected[v] += 1
            nfev[v] += 6
            h[v] = h_retry
            cur[keep_n] = v
            keep_n += 1
        n_cur = keep_n
        if not n_ok:
            continue
        # ---- the middle (dopri.dense_mid) and the checks at both points
        for i in range(n_int):
            for j in range(n_ok):
                v = ok[j]
                acc = 0.0
                for q in range(7):
                    acc += K[q, i, v] * PM[q]
                XM[i, v] = x[v, i] + ht[v] * acc
        _point(G, C, MC, PAR, flt, ok, n_ok, XM, Bv, U, R, EM, fm, SVm, MVm)
        n_take = 0
        for j in range(n_ok):
            v = ok[j]
            cause = _clear(G, v, EM, SVm, MVm, flt, flags, dom, runaway)
            if not cause:
                cause = _clear(G, v, E1, SV1, MV1, flt, flags, dom, runaway)
            if not cause:
                for a in range(n_amp):
                    s = amps[a]
                    bm, c = abs(EM[s, v]), abs(E1[s, v])
                    if over[v, a]:
                        if bm <= thr[v] or c <= thr[v] or (bm > abs(y_prev[v, s]) and bm >= c):
                            cause = 11
                        elif halt[v] and max(lpeak[v, a], bm, c) > thr_c[v, a]:
                            cause = 11
                    elif bm > thr[v] or c > thr[v]:
                        cause = 11
            if not cause:
                j_end, end_row = _due_rows(k_next[v], n_tot[v], n_grid[v], sT[v], T_end[v],
                                           T[v] + ht[v])
                if end_row:
                    cause = 12
            if cause:
                why[v] = cause
                continue
            ok[n_take] = v
            n_take += 1
        # (the handed-back variants leave the iteration list)
        keep_n = 0
        for j in range(n_cur):
            v = cur[j]
            if why[v] < 10:
                cur[keep_n] = v
                keep_n += 1
        n_cur = keep_n
        # ---- the steps taken: peaks, samples (batchstep.BatchStepper._quiet, _samples)
        max_rows = 0
        for j in range(n_take):
            v = ok[j]
            nfev[v] += 7
            for a in range(n_amp):
                if over[v, a]:
                    s = amps[a]
                    lpeak[v, a] = max(lpeak[v, a], abs(EM[s, v]), abs(E1[s, v]))
            for i in range(n_sig):
                peaks[v, i] = max(peaks[v, i], abs(EM[i, v]), abs(E1[i, v]))
            j_end, _ = _due_rows(k_next[v], n_tot[v], n_grid[v], sT[v], T_end[v], T[v] + ht[v])
            max_rows = max(max_rows, j_end - k_next[v])
        for rank in range(max_rows):
            n_s = 0
            for j in range(n_take):
                v = ok[j]
                T1 = T[v] + ht[v]
                j_end, _ = _due_rows(k_next[v], n_tot[v], n_grid[v], sT[v], T_end[v], T1)
                kr = k_next[v] + rank
                if kr >= j_end:
                    continue
                Tr = kr * sT[v]
                if abs(Tr - T1) <= sample_rtol * max(1.0, T1):     # the step's end: y1
                    for i in range(n_sig):
                        if keep:
                            Ybuf[off[v] + kr, i] = E1[i, v]
                    continue
                th = (Tr - T[v]) / ht[v]
                for i in range(n_int):
                    acc = 0.0
                    for q in range(7):
                        wq = PD[q, 0] * th + PD[q, 1] * th ** 2 + PD[q, 2] * th ** 3 \
                            + PD[q, 3] * th ** 4
                        acc += K[q, i, v] * wq
                    XM[i, v] = x[v, i] + ht[v] * acc
                rowk[v] = kr
                sl[n_s] = v
                n_s += 1
            if n_s:
                _base(G, C, PAR, sl, n_s, XM, Bv, U, R)
                _apply(G, sizes[4], C, sl, n_s, Bv, EM, 0)
                for j in range(n_s):
                    v = sl[j]
                    kr = rowk[v]
                    for i in range(n_sig):
                        peaks[v, i] = max(peaks[v, i], abs(EM[i, v]))
                        if keep:
                            Ybuf[off[v] + kr, i] = EM[i, v]
        # ---- the new state
        for j in range(n_take):
            v = ok[j]
            T1 = T[v] + ht[v]
            j_end, _ = _due_rows(k_next[v], n_tot[v], n_grid[v], sT[v], T_end[v], T1)
            k_next[v] = max(k_next[v], j_end)
            h[v] = _grown(ht[v], err[v])
            T[v] = T1
            for i in range(n_int):
                x[v, i] = X1[i, v]
                f0[v, i] = K[6, i, v]
            for i in range(n_sig):
                y_prev[v, i] = E1[i, v]
                y_last[v, i] = E1[i, v]
            steps[v] += 1
    return 0


# ------------------------------------------------------------------ the glue
def _csr(units, n_rows_of):
    """One CSR (row pointers, sources, coefficient rows) of several maps, their rows one
    after another, and each map's (first row, rows); ``units``: (n_rows, [(row, source,
    coefficient row)]) per map, the entries of a row kept in their order."""
    ptr, src, crow, mp = [0], [], [], []
    for n_rows, entries in units:
        mp.append((len(ptr) - 1, n_rows))
        by_row = [[] for _ in range(n_rows)]
        for r, s, c in entries:
            by_row[r].append((s, c))
        for row in by_row:
            src += [s for s, _ in row]
            crow += [c for _, c in row]
            ptr.append(len(src))
    as_int = (lambda a: np.array(a, dtype=np.int64))
    return as_int(ptr), as_int(src), as_int(crow), as_int(mp).reshape(-1, 2)


class BatchFast:
    """The compiled path of one BatchStepper: ``advance`` takes its variants' quiet steps."""

    def __init__(self, sp):
        bc = self.bc = sp.bc
        B, c0 = bc.n_var, bc.circs[0]
        self.tabs = tuple(np.ascontiguousarray(a, dtype=float) for a in
                          (dopri._STAGE_ROWS, dopri.E, dopri._P_MID, dopri.P))
        # the laws: each call's TAPE (the same code in every variant), its parameters
        # per variant (``_params``)
        self.calls, self.levels, code_all, parts, row0 = [], [], [], [], 0
        for lvl, ((known, calls), n_ports) in enumerate(zip(bc.layout, bc.port_counts)):
            self.levels.append([lvl, row0, len(self.calls), len(calls)])
            for (L, k), slices, out in calls:
                n = out.stop - out.start
                code, cols, out_reg, regs = compiled._tape(c0.groups[L][2][k], n, len(slices))
                self.calls.append([n, out.start, len(code_all), len(code), out_reg, 0,
                                   len(parts), len(slices), len(cols), L, k, regs])
                parts += [row0 + s.start for s in slices]
                code_all += code
            row0 += n_ports
        q = 0
        for c in self.calls:
            c[5] = q
            q += c[0] * c[8]
        self.n_par, self.n_regs = q, max([c[11] for c in self.calls], default=1)
        self.code = [c[:9] for c in self.calls]
        self.tape = np.array(code_all, dtype=np.int64).reshape(-1, 4)
        self.parts = np.array(parts, dtype=np.int64)
        self.n_u = max(row0, 1)
        self.PAR = np.zeros((max(self.n_par, 1), B))
        # the domain forms over y: a row pattern of the first variant, each variant's
        # coefficients, scale, sign, offset and whether it is checked (``dom``)
        self.check_sqrt = sp.check_sqrt
        self.dom_rows = [(gi, e) for gi, g in enumerate(c0.domain_groups)
                         if g.DOMAIN is not None for e in range(len(g.els))]
        pattern = self._domain(0)[0]
        self.M_entries = [(r, s, i) for i, (r, s, _) in enumerate(pattern)]
        self.MC = np.zeros((max(len(pattern), 1), B))
        self.dom = np.zeros((4, max(len(self.dom_rows), 1), B))
        self.seen = np.zeros_like(bc.bits)
        self.fresh = np.ones(B, dtype=bool)         # variants whose laws need refreshing
        self.C = None
        n_sig, n_int = bc.n_sig, bc.n_int
        n_ext = n_sig + bc.n_nl + n_int
        self.W = (np.zeros((7, n_int, B)), np.zeros((n_int, B)), np.zeros((n_int, B)),
                  np.zeros((n_int, B)), np.zeros((bc.n_base, B)), np.zeros((self.n_u, B)),
                  np.zeros((self.n_regs, B)), np.zeros((n_ext, B)), np.zeros((n_ext, B)),
                  np.zeros((n_int, B)), np.zeros((n_int, B)),
                  np.zeros((max(bc.n_surf, 1), B)), np.zeros((max(bc.n_surf, 1), B)),
                  np.zeros((self.dom.shape[1], B)), np.zeros((self.dom.shape[1], B)),
                  np.zeros(B), np.zeros(B), np.zeros(B, dtype=np.int64),
                  np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64),
                  np.zeros(B, dtype=np.int64))
        self.why = np.zeros(B, dtype=np.int64)
        self.thr_c = np.ascontiguousarray(sp.lamps.thr_c, dtype=float)
        self.amps = np.ascontiguousarray(sp.amps, dtype=np.int64)
        self.scal = np.array([solver.RUNAWAY_MU, solver.END_RTOL, solver.SAMPLE_RTOL,
                              float(sp.keep)])
        self.ybuf = sp.Ybuf if sp.keep else np.zeros((1, n_sig))
        self.off = np.ascontiguousarray(sp.off if sp.keep else np.zeros(B), dtype=np.int64)
        self.n_grid = np.ascontiguousarray(sp.n_grid, dtype=np.int64)
        self.n_tot = np.ascontiguousarray(sp.n_tot, dtype=np.int64)
        self.max_steps = np.ascontiguousarray(sp.max_steps, dtype=np.int64)
        self.steps = 0                               # (variant-steps it took)

    def _domain(self, v):
        """Variant v's domain rows: ([(row, source, coefficient)], scale, sign, offset,
        checked), as compiled.Program's M."""
        c = self.bc.circs[v]
        entries, cols = [], []
        for r, (gi, e) in enumerate(self.dom_rows):
            g = c.domain_groups[gi]
            port, sc, sg, off = g.DOMAIN
            entries += [(r, s, cf) for s, cf in g.ports()[port][e]]
            n = len(g.els)
            cols.append((np.broadcast_to(np.asarray(g.number(sc), dtype=float), (n,))[e],
                         float(sg), np.broadcast_to(np.asarray(g.number(off), dtype=float),
                                                    (n,))[e],
                         float(not (g.DOMAIN_IS_SQRT and not self.check_sqrt[v]))))
        return entries, cols

    def _refresh(self, vs):
        """The laws' parameters and the domain rows of the variants vs (their bits moved:
        a kind's latched arrays are among its parameters)."""
        for v in vs:
            gs = self.bc.circs[v].groups
            for n, _, _, _, _, q0, _, npp, nq, L, k, _ in self.calls:
                cols = compiled._tape(gs[L][2][k], n, npp)[1]
                if cols:
                    self.PAR[q0:q0 + n * nq, v] = np.concatenate(cols)
            if self.dom_rows:
                entries, cols = self._domain(v)
                if [(r, s) for r, s, _ in entries] != [(r, s) for r, s, _ in self.M_entries]:
                    raise RuntimeError("a variant's domain rows read other signals")
                self.MC[:len(entries), v] = [cf for _, _, cf in entries]
                self.dom[:, :len(cols), v] = np.array(cols).T

    def _structure(self):
        """The maps' CSR over the batch's coefficient block (anew when it is re-packed)."""
        bc = self.bc
        units = []
        for u in bc.maps + [bc.S]:
            at = u.block_slice.start
            units.append((u.n_rows, [(r, s, at + i) for i, (r, s) in enumerate(u.keys)]))
        units.append((len(self.dom_rows), self.M_entries))
        ptr, src, crow, mp = _csr(units, None)
        n_ports = len(bc.ports)
        lv = np.array([[lvl, row0, c0, nc] for lvl, row0, c0, nc in self.levels],
                      dtype=np.int64).reshape(-1, 4)
        sizes = np.array([bc.n_sig, bc.n_nl, bc.n_int, bc.nl_at.start, n_ports, n_ports + 1,
                          n_ports + 2, n_ports + 3, bc.n_surf, n_ports + 4], dtype=np.int64)
        self.G = (lv, mp, ptr, src, crow, np.array(self.code, dtype=np.int64).reshape(-1, 9),
                  self.parts, self.tape, self.amps, sizes)
        self.C = bc.coef_block

    def advance(self, sp, r):
        """Take the quiet steps of the variants r of the stepper sp, each until its first
        step that is not quiet; returns the variants whose next step the batch takes."""
        bc = self.bc
        moved = self.fresh | (bc.bits != self.seen).any(axis=1)
        if moved.any():
            self._refresh(np.flatnonzero(moved))
            self.seen[:] = bc.bits
            self.fresh[:] = False
        if self.C is not bc.coef_block:
            self._structure()
        L = sp.lamps
        for owner, name in ((sp, "x"), (sp, "f0"), (sp, "y_prev"), (sp, "y_last"),
                            (sp, "peaks"), (L, "peak"), (L, "over")):
            a = getattr(owner, name)
            if not a.flags.c_contiguous:      # (the kernel writes them in place)
                setattr(owner, name, np.ascontiguousarray(a))
        st = (sp.x, sp.T, sp.h, sp.f0, sp.y_prev, sp.y_last, sp.peaks, L.peak, self.thr_c,
              sp.thr, sp.T_end, sp.max_step, sp.rtol, sp.atol, sp.sT, self.ybuf, self.scal)
        ist = (L.over, sp.halt, sp.k_next, self.n_grid, self.n_tot, self.max_steps,
               sp.steps, sp.rejected, sp.nfev, sp.n_events, self.off)
        act = np.ascontiguousarray(r, dtype=np.int64)
        before = int(sp.steps[act].sum())
        _steps(act, ITERATIONS_PER_CALL, self.G, self.C, self.MC, self.PAR, self.dom,
               bc.float_block, bc.flag_block, self.W, self.tabs, st, ist, self.why)
        self.steps += int(sp.steps[act].sum()) - before
        w = self.why[act]
        return act[(w >= 10) | (w == BUDGET)]


def fast(sp):
    """The compiled path of a BatchStepper, or None (numba missing or EAI680_JIT=0)."""
    return BatchFast(sp) if compiled.available() and sp.bc.n_int else None
