"""The compiled fast path of a sweep's batch: the quiet steps of all its variants (optional).

The single run's compiled path (compiled.py) takes one variant's quiet steps at a time;
over a thousand variants that would cost more than the numpy batch (measured for the
copying system: 6.7 us a step, against 3 us a variant-step in numpy): its evaluation
interprets each law's TAPE once per element and step, and that dispatch, not the
arithmetic, is most of it (the base values 250 ns, of which 170 the 14 TAPE operations,
60 the 15 port entries). Here every loop runs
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

The surface searches of the steps handed back run compiled too (``_bracket``,
batchstep._bracket's regula falsi with its early dip question handed to the stepper),
each (variant, surface) search a work column evaluated by the same ``_point``: measured
on the 1000-variant copying sweep, about 0.06 s (0.09 s with the dip questions)
against 0.21 s for the numpy searches.

Every variant runs on its own clock, as in the numpy batch: one iteration of ``_steps``
attempts one step of every variant still in it; a variant leaves at its first step to
hand back (or at its end), and the call returns when none is left or after
ITERATIONS_PER_CALL iterations (the progress bar's turn).
"""
from __future__ import annotations

import numpy as np

from . import compiled, dopri, solver
from .compiled import BUDGET, END, END_ROW, OPS, SURFACE, TOO_SMALL
from .solver import DIP_XTOL, EVENT_XTOL

# iterations of every variant's step per call: a call costs about 0.2 ms of Python
# (measured: 6 ms over the 32 calls of the 1000-variant copying sweep), and 256
# iterations of its 1000 variants take 0.12 to 0.14 s, so the progress bar and Ctrl-C
# still answer
ITERATIONS_PER_CALL = 256
PAUSED = 1                # a variant still quiet when the call's iterations ran out

# the rules it shares with the single run's loop (compiled.py's, bound by ``load``), and
# the functions ``load`` compiles (those in _INLINE inlined where they are called)
_RULES = ("_grown", "_shrunk", "_too_small", "_due_rows", "_weights")
_grown = _shrunk = _too_small = _due_rows = _weights = None
_COMPILED = ("_apply", "_base", "_point", "_check", "_weighted", "_steps", "_surfaces_at",
             "_bracket")
_INLINE = ("_apply",)
_SOURCES = (__file__, *compiled._SOURCES)
_loaded = False
# the kernel's work arrays, in the order _steps takes them: the evaluation's (the stages
# K, the states at the stage, end and middle, the base, ports and TAPE registers, [y, aux,
# rd] at the end and middle, their derivatives, surface and domain rows), per work
# column (scratch, the step tried, its error, a flag, the variant, still stepping, taken,
# its last sample row), the gathered numbers (coefficients, TAPE parameters, domain rows
# and forms, integrator modes), the gathered state (x, h, T, peaks, y at the last step,
# open excursions' peaks) and settings (atol, rtol, overload, end, max_step, bits, the
# surfaces' offsets off and on, overloaded, counting threshold), dense weights, halt; the
# samples' columns gathered (which work column, coefficients, TAPE parameters)
WORK = ("K", "XI", "X1", "XM", "Bv", "U", "R", "E1", "EM", "f1", "fm", "SV1", "SVm", "MV1",
        "MVm", "ACC", "SS", "ht", "err", "bad", "wv", "alive", "take", "rowk", "Cw", "PARw",
        "MCw", "domw", "opw", "Xw", "Hw", "Tw", "Pw", "Yp", "LPw", "atw", "rtw", "thw", "Tew",
        "msw", "bitw", "o0w", "o1w", "ovw", "tcw", "wq", "hw", "sj", "Cs", "PARs")
_MUL, _ADD, _SUB, _DIV, _MAX, _NEG = (OPS[k] for k in ("mul", "add", "sub", "div", "max",
                                                       "neg"))


# ------------------------------------------------------------------ the kernel
# The evaluation runs over the work columns 0..nw, contiguous (so the compiler
# vectorises the loops), column j being variant wv[j]: its numbers and its state are
# gathered there, and its state put back, when fewer than WORK_FILL of the columns still
# step (the others are computed and ignored, as the numpy batch's active set). Measured
# on the copying system's 1000 variants, ns per variant-step: 0.6: 700, 0.8: 500-530,
# 0.9: 490-550, 0.95: 520-550 (the gathers cost little: 128 coefficients a variant);
# read in place (no gather) about 1600, with only the coefficients gathered 1000.
WORK_FILL = 0.8
# The samples inside the steps taken are evaluated rank by rank (a step's first sample,
# its second, ...): in place over every work column, or, when fewer than SAMPLE_FILL of
# them have a sample at the rank, over those columns only, gathered (their coefficients
# and TAPE parameters). Measured on the copying system's 1000 variants: in place, 3.2
# column evaluations per sample (a step of one variant holds several samples while most
# hold none or one): 0.27 s of the kernel's 0.8 s; gathered below SAMPLE_FILL 0.5, the
# kernel 0.95 -> 0.84 s (medians of 4 rounds in turns, the machine loaded; 0.3 and 0.7
# within that noise of 0.5), every result bit for bit the same (one column's arithmetic)
SAMPLE_FILL = 0.5


def _apply(G, m, C, nw, vals, out, at):
    """out[at + r, j] = row r of map m (its entries' coefficients C[crow, j]) applied to
    vals[:, j], j < nw, the entries of a row in their order."""
    MP, ptr, src, crow = G[1], G[2], G[3], G[4]
    r0, nr = MP[m, 0], MP[m, 1]
    for r in range(nr):
        o = out[at + r]
        for j in range(nw):
            o[j] = 0.0
        for k in range(ptr[r0 + r], ptr[r0 + r + 1]):
            c, s = C[crow[k]], vals[src[k]]
            for j in range(nw):
                o[j] += c[j] * s[j]


def _base(G, C, PAR, nw, X, Bv, U, R):
    """The base values Bv at states X, per work column (Circuit.base, each variant on its
    own maps): +1, the states, each level's ports and the laws' TAPE."""
    lv, calls, parts, tape = G[0], G[5], G[6], G[7]
    for j in range(nw):
        Bv[0, j] = 1.0
    for i in range(X.shape[0]):
        for j in range(nw):
            Bv[1 + i, j] = X[i, j]
    for lvl in range(lv.shape[0]):
        _apply(G, lv[lvl, 0], C, nw, Bv, U, lv[lvl, 1])
        for c in range(lv[lvl, 2], lv[lvl, 2] + lv[lvl, 3]):
            n, out0, t0, nt = calls[c, 0], calls[c, 1], calls[c, 2], calls[c, 3]
            out_reg, q0, pp0, npp, nq = (calls[c, 4], calls[c, 5], calls[c, 6], calls[c, 7],
                                         calls[c, 8])
            for i in range(n):
                for k in range(npp):
                    R[k, :nw] = U[parts[pp0 + k] + i, :nw]
                for q in range(nq):
                    R[npp + q, :nw] = PAR[q0 + q * n + i, :nw]
                for t in range(t0, t0 + nt):
                    op, d, a, b = tape[t, 0], tape[t, 1], tape[t, 2], tape[t, 3]
                    rd, ra, rb = R[d], R[a], R[max(b, 0)]
                    if op == _MUL:
                        for j in range(nw):
                            rd[j] = ra[j] * rb[j]
                    elif op == _ADD:
                        for j in range(nw):
                            rd[j] = ra[j] + rb[j]
                    elif op == _SUB:
                        for j in range(nw):
                            rd[j] = ra[j] - rb[j]
                    elif op == _DIV:
                        for j in range(nw):
                            rd[j] = ra[j] / rb[j]
                    elif op == _MAX:     # (numpy's maximum: a NaN on either side wins)
                        for j in range(nw):
                            va, vb = ra[j], rb[j]
                            rd[j] = va if (va >= vb or va != va) else vb
                    elif op == _NEG:
                        for j in range(nw):
                            rd[j] = -ra[j]
                    else:
                        for j in range(nw):
                            rd[j] = np.sqrt(ra[j])
                Bv[out0 + i, :nw] = R[out_reg, :nw]


def _point(G, C, MC, PAR, opw, nw, X, Bv, U, R, E, f, SV, MV):
    """Everything the checks read at states X: E = [y, aux, rd] (the batch's surfaces'
    sources), f = rd * opmask, the surface values SV (without their offsets) and the
    domain rows MV (before scale and offset)."""
    sizes = G[-1]
    n_sig, n_nl, n_int, nl0, m_F, m_D, m_S = (sizes[0], sizes[1], sizes[2], sizes[3],
                                              sizes[4], sizes[5], sizes[7])
    _base(G, C, PAR, nw, X, Bv, U, R)
    _apply(G, m_F, C, nw, Bv, E, 0)
    for q in range(n_nl):
        E[n_sig + q, :nw] = Bv[nl0 + q, :nw]
    _apply(G, m_D, C, nw, Bv, E, n_sig + n_nl)
    for i in range(n_int):
        e, o, fi = E[n_sig + n_nl + i], opw[i], f[i]
        for j in range(nw):
            fi[j] = e[j] * o[j]
    _apply(G, m_S, C, nw, E, SV, 0)
    _apply(G, sizes[9], MC, nw, E, MV, 0)


def _check(G, nw, E, SV, MV, bitw, o0w, o1w, domw, runaway, bad):
    """bad[j] set where something at the point (E, SV, MV) is the numpy batch's to decide:
    a surface off its bit, an output not finite or past runaway, a domain margin not
    below zero (compiled._clear's tests, the same comparisons)."""
    sizes = G[-1]
    for s in range(sizes[8]):
        sv, bt, o0, o1 = SV[s], bitw[s], o0w[s], o1w[s]
        for j in range(nw):
            if bt[j]:
                bad[j] |= not sv[j] + o1[j] >= 0.0
            else:
                bad[j] |= not sv[j] + o0[j] <= 0.0
    for i in range(sizes[0]):
        e = E[i]
        for j in range(nw):
            bad[j] |= not abs(e[j]) <= runaway
    for d in range(MV.shape[0]):
        m, sc, sg, of, on = MV[d], domw[0, d], domw[1, d], domw[2, d], domw[3, d]
        for j in range(nw):
            bad[j] |= on[j] != 0.0 and not sg[j] * (sc[j] * m[j]) + of[j] < 0.0


def _weighted(K, s_max, coef, ht, X0, ACC, out, nw, n_int):
    """out[i, j] = X0[i, j] + sum_q (ht[j] coef[q]) K[q, i, j] (q < s_max), for the work
    columns j < nw (ACC: scratch)."""
    for i in range(n_int):
        acc = ACC[:nw]
        acc[:] = 0.0
        for q in range(s_max):
            c, k = coef[q], K[q, i]
            for j in range(nw):
                acc[j] += (ht[j] * c) * k[j]
        o, x0 = out[i], X0[i]
        for j in range(nw):
            o[j] = x0[j] + acc[j]


def _steps(act, it_max, G, C, MC, PAR, dom, flt, flags, W, tabs, st, ist, why):
    """Quiet steps of the variants act, each on its own clock, in place (see the module
    docstring); why[v]: END, BUDGET, PAUSED or the HANDED_BACK cause per variant of act."""
    SR, E_, PM, PD = tabs
    (x, T, h, f0, y_prev, y_last, peaks, lpeak, thr_c, thr, T_end, max_step, rtol, atol,
     sT, Ybuf, scal) = st
    over, halt, k_next, n_grid, n_tot, max_steps, steps, rejected, nfev, n_events, off = ist
    (K, XI, X1, XM, Bv, U, R, E1, EM, f1, fm, SV1, SVm, MV1, MVm,    # (WORK)
     ACC, SS, ht, err, bad, wv, alive, take, rowk,
     Cw, PARw, MCw, domw, opw,
     Xw, Hw, Tw, Pw, Yp, LPw,
     atw, rtw, thw, Tew, msw, bitw, o0w, o1w, ovw, tcw, wq, hw, sj, Cs, PARs) = W
    runaway, end_rtol, sample_rtol, keep = scal[0], scal[1], scal[2], scal[3] != 0.0
    sizes = G[-1]
    n_sig, n_int, ns, m_Dop, amps = sizes[0], sizes[2], sizes[8], sizes[6], G[8]
    n_amp = amps.shape[0]
    nw = act.shape[0]
    for j in range(nw):
        wv[j], alive[j] = act[j], True
        why[act[j]] = 0
    for it in range(it_max + 1):
        # ---- who steps: not at the end, the budget not spent (the batch's own tests)
        live = 0
        for j in range(nw):
            if not alive[j]:
                continue
            v = wv[j]
            if not (T[v] if it == 0 else Tw[j]) < T_end[v] * (1 - end_rtol):
                why[v] = END
            elif steps[v] + rejected[v] + n_events[v] > max_steps[v]:
                why[v] = BUDGET
            elif it == it_max:
                why[v] = PAUSED
            else:
                live += 1
                continue
            alive[j] = False
        if it == 0 or live < WORK_FILL * nw or not live:
            # ---- the work columns' state back to the variants, then gathered anew
            for j in range(nw if it else 0):
                v = wv[j]
                T[v], h[v] = Tw[j], Hw[j]
                for i in range(n_int):
                    x[v, i], f0[v, i] = Xw[i, j], K[0, i, j]
                for i in range(n_sig):
                    peaks[v, i], y_prev[v, i], y_last[v, i] = Pw[i, j], Yp[i, j], Yp[i, j]
                for a in range(n_amp):
                    lpeak[v, a] = LPw[a, j]
            if not live:
                break
            jn = 0
            for j in range(nw):
                if alive[j]:
                    wv[jn] = wv[j]
                    jn += 1
            nw = live
            for j in range(nw):
                alive[j] = True
            for e in range(C.shape[0]):
                for j in range(nw):
                    Cw[e, j] = C[e, wv[j]]
            for e in range(PAR.shape[0]):
                for j in range(nw):
                    PARw[e, j] = PAR[e, wv[j]]
            for e in range(MC.shape[0]):
                for j in range(nw):
                    MCw[e, j] = MC[e, wv[j]]
            for j in range(nw):
                v = wv[j]
                for q in range(4):
                    for d in range(dom.shape[1]):
                        domw[q, d, j] = dom[q, d, v]
                for i in range(n_int):
                    opw[i, j] = flt[v, 2 * ns + i]
                    Xw[i, j], K[0, i, j] = x[v, i], f0[v, i]
                for i in range(n_sig):
                    Pw[i, j], Yp[i, j] = peaks[v, i], y_prev[v, i]
                for a in range(n_amp):
                    LPw[a, j], ovw[a, j], tcw[a, j] = lpeak[v, a], over[v, a], thr_c[v, a]
                for s in range(ns):
                    bitw[s, j], o0w[s, j], o1w[s, j] = flags[v, s], flt[v, s], flt[v, ns + s]
                Tw[j], Hw[j], atw[j], rtw[j], thw[j] = T[v], h[v], atol[v], rtol[v], thr[v]
                Tew[j], msw[j], hw[j] = T_end[v], max_step[v], halt[v]
        for j in range(nw):
            ht[j] = min(Hw[j], msw[j], Tew[j] - Tw[j])
        # ---- the Dormand-Prince step (dopri.dp_step), over every work column
        for s in range(1, 6):
            _weighted(K, s, SR[s], ht, Xw, ACC, XI, nw, n_int)
            _base(G, Cw, PARw, nw, XI, Bv, U, R)
            _apply(G, m_Dop, Cw, nw, Bv, K[s], 0)
        _weighted(K, 6, SR[6], ht, Xw, ACC, X1, nw, n_int)
        _point(G, Cw, MCw, PARw, opw, nw, X1, Bv, U, R, E1, f1, SV1, MV1)
        for i in range(n_int):
            K[6, i, :nw] = f1[i, :nw]
        # ---- its error (dopri.StepControl.error); a rejected step is retried next time
        ss = SS[:nw]
        ss[:] = 0.0
        for i in range(n_int):
            acc = ACC[:nw]
            acc[:] = 0.0
            for q in range(7):
                c, k = E_[q], K[q, i]
                for j in range(nw):
                    acc[j] += c * k[j]
            x0, x1 = Xw[i], X1[i]
            for j in range(nw):
                e = ht[j] * acc[j] / (atw[j] + rtw[j] * max(abs(x0[j]), abs(x1[j])))
                ss[j] += e * e
        n_ok = 0
        for j in range(nw):
            err[j] = np.sqrt(ss[j] / n_int)
            if not alive[j]:
                continue
            if err[j] <= 1.0:
                n_ok += 1
                continue
            v = wv[j]
            h_retry = _shrunk(ht[j], err[j])
            if _too_small(h_retry, Tw[j]):
                why[v] = TOO_SMALL
                alive[j] = False
                continue
            rejected[v] += 1
            nfev[v] += 6
            Hw[j] = h_retry
        if not n_ok:
            continue
        # ---- the middle (dopri.dense_mid) and the checks at both points
        _weighted(K, 7, PM, ht, Xw, ACC, XM, nw, n_int)
        _point(G, Cw, MCw, PARw, opw, nw, XM, Bv, U, R, EM, fm, SVm, MVm)
        for j in range(nw):
            bad[j] = not (alive[j] and err[j] <= 1.0)
        _check(G, nw, EM, SVm, MVm, bitw, o0w, o1w, domw, runaway, bad)
        _check(G, nw, E1, SV1, MV1, bitw, o0w, o1w, domw, runaway, bad)
        for a in range(n_amp):       # (compiled._advance's overload tests)
            s = amps[a]
            em, e1, yp, ov, lp, tc = EM[s], E1[s], Yp[s], ovw[a], LPw[a], tcw[a]
            for j in range(nw):
                bm, c, th = abs(em[j]), abs(e1[j]), thw[j]
                bad[j] |= (ov[j] and (bm <= th or c <= th or (bm > abs(yp[j]) and bm >= c)
                                      or (hw[j] and max(lp[j], bm, c) > tc[j]))) \
                    or (not ov[j] and (bm > th or c > th))
        max_rows = 0
        for j in range(nw):
            take[j] = False
            if not alive[j] or not err[j] <= 1.0:
                continue
            v = wv[j]
            if bad[j]:
                why[v] = SURFACE
                alive[j] = False
                continue
            j_end, end_row = _due_rows(k_next[v], n_tot[v], n_grid[v], sT[v], Tew[j],
                                       Tw[j] + ht[j])
            if end_row:
                why[v] = END_ROW
                alive[j] = False
                continue
            take[j] = True
            rowk[j] = j_end
            max_rows = max(max_rows, j_end - k_next[v])
            nfev[v] += 7
        # ---- the steps taken: peaks (batchstep.BatchStepper._quiet)
        for a in range(n_amp):
            s = amps[a]
            em, e1, ov, lp = EM[s], E1[s], ovw[a], LPw[a]
            for j in range(nw):
                if take[j] and ov[j]:
                    lp[j] = max(lp[j], abs(em[j]), abs(e1[j]))
        for i in range(n_sig):
            em, e1, pw = EM[i], E1[i], Pw[i]
            for j in range(nw):
                if take[j]:
                    pw[j] = max(pw[j], abs(em[j]), abs(e1[j]))
        # ---- the samples inside them (BatchStepper._samples), rank by rank
        for rank in range(max_rows):
            n_s = 0
            for j in range(nw):
                bad[j] = False
                if not take[j]:
                    continue
                v = wv[j]
                kr = k_next[v] + rank
                if kr >= rowk[j]:
                    continue
                T1 = Tw[j] + ht[j]
                if abs(kr * sT[v] - T1) <= sample_rtol * max(1.0, T1):   # the end: y1
                    if keep:
                        for i in range(n_sig):
                            Ybuf[off[v] + kr, i] = E1[i, j]
                    continue
                _weights(PD, (kr * sT[v] - Tw[j]) / ht[j], wq)
                for i in range(n_int):
                    acc = 0.0
                    for q in range(7):
                        acc += K[q, i, j] * wq[q]
                    XM[i, j] = Xw[i, j] + ht[j] * acc
                bad[j] = True           # (this column has a sample at this rank)
                n_s += 1
            if not n_s:
                continue
            if n_s < SAMPLE_FILL * nw:
                # (the columns with a sample gathered, the states into XI, y into EM)
                q = 0
                for j in range(nw):
                    if bad[j]:
                        sj[q] = j
                        q += 1
                for e in range(Cw.shape[0]):
                    cs, cw = Cs[e], Cw[e]
                    for q in range(n_s):
                        cs[q] = cw[sj[q]]
                for e in range(PARw.shape[0]):
                    ps, pw_ = PARs[e], PARw[e]
                    for q in range(n_s):
                        ps[q] = pw_[sj[q]]
                for i in range(n_int):
                    xi, xm = XI[i], XM[i]
                    for q in range(n_s):
                        xi[q] = xm[sj[q]]
                _base(G, Cs, PARs, n_s, XI, Bv, U, R)
                _apply(G, sizes[4], Cs, n_s, Bv, EM, 0)
                for q in range(n_s):
                    j = sj[q]
                    for i in range(n_sig):
                        Pw[i, j] = max(Pw[i, j], abs(EM[i, q]))
                    if keep:
                        v = wv[j]
                        for i in range(n_sig):
                            Ybuf[off[v] + k_next[v] + rank, i] = EM[i, q]
                continue
            _base(G, Cw, PARw, nw, XM, Bv, U, R)
            _apply(G, sizes[4], Cw, nw, Bv, EM, 0)
            for i in range(n_sig):
                em, pw = EM[i], Pw[i]
                for j in range(nw):
                    if bad[j]:
                        pw[j] = max(pw[j], abs(em[j]))
            if keep:
                for j in range(nw):
                    if bad[j]:
                        v = wv[j]
                        for i in range(n_sig):
                            Ybuf[off[v] + k_next[v] + rank, i] = EM[i, j]
        # ---- the new state
        for j in range(nw):
            if take[j]:
                v = wv[j]
                k_next[v] = max(k_next[v], rowk[j])
                Hw[j] = _grown(ht[j], err[j])
                Tw[j] = Tw[j] + ht[j]
                steps[v] += 1
        for i in range(n_int):
            xw, x1, k0, k6 = Xw[i], X1[i], K[0, i], K[6, i]
            for j in range(nw):
                if take[j]:
                    xw[j], k0[j] = x1[j], k6[j]
        for i in range(n_sig):
            yp, e1 = Yp[i], E1[i]
            for j in range(nw):
                if take[j]:
                    yp[j] = e1[j]
    return 0


def _surfaces_at(G, C, MC, PAR, opw, PD, X0, Hh, KK, lo, hi, u, sidx, soff, W2, out):
    """out[j] = surface sidx[j] of search j (its variant's numbers in column j) at the
    fraction lo[j] + u[j] (hi[j] - lo[j]) of its step (the dense output of X0, Hh, KK):
    batchstep's gval, each search in a column."""
    Bv, U, R, E, f, SV, MV, X, wq = W2
    nw, n_int = u.shape[0], X0.shape[0]
    for j in range(nw):
        _weights(PD, lo[j] + u[j] * (hi[j] - lo[j]), wq)
        for i in range(n_int):
            acc = 0.0
            for q in range(7):
                acc += KK[q, i, j] * wq[q]
            X[i, j] = X0[i, j] + Hh[j] * acc
    _point(G, C, MC, PAR, opw, nw, X, Bv, U, R, E, f, SV, MV)
    for j in range(nw):
        out[j] = SV[sidx[j], j] + soff[j]


def _bracket(G, C, MC, PAR, opw, PD, X0, Hh, KK, lo, hi, sidx, soff, old, st, ended, asks,
             flag, side, W2, it0, it_max, xtol, dip_xtol):
    """batchstep._bracket's Illinois regula falsi over the searches (columns), from its
    iteration it0, state st = (a, b, fa, fb, m, fm): returns (the iteration, 1) where
    searches ``asks`` first narrow to dip_xtol (``flag``: those, for the stepper's
    early question; call again from that iteration), else (the iteration, 0) when none
    is live (or it_max)."""
    a, b, fa, fb, m, fm = st[0], st[1], st[2], st[3], st[4], st[5]
    nw = a.shape[0]
    for it in range(it0, it_max):
        n_ask = 0
        for j in range(nw):
            flag[j] = asks[j] and not ended[j] and b[j] - a[j] <= dip_xtol
            n_ask += flag[j]
        if n_ask:
            return it, 1
        n_live = 0
        for j in range(nw):
            mj = 0.5 * (a[j] + b[j])
            if fa[j] != fb[j] and np.isfinite(fa[j]) and np.isfinite(fb[j]):
                r = b[j] - fb[j] * (b[j] - a[j]) / (fb[j] - fa[j])
                if a[j] < r and r < b[j]:
                    mj = r
            m[j] = mj
            n_live += (b[j] - a[j]) > xtol and not ended[j]
        if not n_live:
            return it, 0
        _surfaces_at(G, C, MC, PAR, opw, PD, X0, Hh, KK, lo, hi, m, sidx, soff, W2, fm)
        for j in range(nw):
            if not ((b[j] - a[j]) > xtol and not ended[j]):
                continue
            if (fm[j] < 0) if old[j] else (fm[j] > 0):
                if side[j] == 1:
                    fa[j] *= 0.5
                b[j], fb[j], side[j] = m[j], fm[j], 1
            else:
                if side[j] == -1:
                    fb[j] *= 0.5
                a[j], fa[j], side[j] = m[j], fm[j], -1
    return it_max, 0


# ------------------------------------------------------------------ the glue
def _csr(units):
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
        # the laws: each call's TAPE (the same code in every variant), its parameters a
        # column per variant (``_refresh``)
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
        self.seen = bc.group_block.copy()
        self.C = None
        n_sig, n_int = bc.n_sig, bc.n_int
        n_ext = n_sig + bc.n_nl + n_int
        n_dom, n_s, n_amp, ns = self.dom.shape[1], max(bc.n_surf, 1), len(sp.amps), bc.n_surf
        f, i, b = float, np.int64, bool
        shapes = {   # the kernel's work arrays (WORK), (shape, dtype); Cw: ``_structure``
            "K": ((7, n_int, B), f), "XI": ((n_int, B), f), "X1": ((n_int, B), f),
            "XM": ((n_int, B), f), "Bv": ((bc.n_base, B), f), "U": ((self.n_u, B), f),
            "R": ((self.n_regs, B), f), "E1": ((n_ext, B), f), "EM": ((n_ext, B), f),
            "f1": ((n_int, B), f), "fm": ((n_int, B), f), "SV1": ((n_s, B), f),
            "SVm": ((n_s, B), f), "MV1": ((n_dom, B), f), "MVm": ((n_dom, B), f),
            "ACC": ((B,), f), "SS": ((B,), f), "ht": ((B,), f), "err": ((B,), f),
            "bad": ((B,), b), "wv": ((B,), i), "alive": ((B,), b), "take": ((B,), b),
            "rowk": ((B,), i), "PARw": (self.PAR.shape, f), "MCw": (self.MC.shape, f),
            "domw": (self.dom.shape, f), "opw": ((n_int, B), f), "Xw": ((n_int, B), f),
            "Hw": ((B,), f), "Tw": ((B,), f), "Pw": ((n_sig, B), f), "Yp": ((n_sig, B), f),
            "LPw": ((n_amp, B), f), "atw": ((B,), f), "rtw": ((B,), f), "thw": ((B,), f),
            "Tew": ((B,), f), "msw": ((B,), f), "bitw": ((ns, B), b), "o0w": ((ns, B), f),
            "o1w": ((ns, B), f), "ovw": ((n_amp, B), b), "tcw": ((n_amp, B), f),
            "wq": ((7,), f), "hw": ((B,), b), "sj": ((B,), i), "PARs": (self.PAR.shape, f)}
        self.W = [None if k in ("Cw", "Cs") else np.zeros(*shapes[k]) for k in WORK]
        self.why = np.zeros(B, dtype=np.int64)
        self.thr_c = np.ascontiguousarray(sp.lamps.thr_c, dtype=float)
        self.amps = np.ascontiguousarray(sp.amps, dtype=np.int64)
        self.scal = np.array([solver.RUNAWAY_MU, solver.END_RTOL, solver.SAMPLE_RTOL,
                              float(sp.keep)])
        self.ybuf = sp.Ybuf if sp.keep else np.zeros((1, n_sig))
        self.off = np.ascontiguousarray(sp.off if sp.keep else np.zeros(B), dtype=np.int64)
        self.n_grid = np.ascontiguousarray(sp.n_grid, dtype=np.int64)
        self.n_tot = np.ascontiguousarray(sp.n_tot, dtype=np.int64)
        self.steps = 0                               # (variant-steps it took)
        self._refresh(range(B))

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
        """The laws' parameters and the domain rows of the variants vs (made anew: a
        kind's latched arrays are among its parameters): from the batch's stacked groups
        and ports for all of them at once, each variant on its own where those do not
        hold its numbers as one array (``_refresh_each``)."""
        vs = np.asarray(vs, dtype=int)
        if not len(vs):
            return
        bc = self.bc
        try:
            for n, _, _, _, _, q0, _, npp, nq, L, k, _ in self.calls:
                cols = compiled._tape(_Columns(bc.groups[L][k], vs, n), n * len(vs), npp)[1]
                if cols:
                    self.PAR[q0:q0 + n * nq][:, vs] = np.concatenate(cols).reshape(
                        n * nq, len(vs))
            if self.dom_rows:
                self._domains(vs)
        except _Unstacked:
            self._refresh_each(vs)

    def _domains(self, vs):
        """The domain rows of the variants vs, as ``_domain`` gives each (MC, dom)."""
        bc, c0 = self.bc, self.bc.circs[0]
        at = {id(g): (L, k) for L, (_, _, gs) in enumerate(c0.groups) for k, g in enumerate(gs)}
        e_at = 0
        for r, (gi, e) in enumerate(self.dom_rows):
            L, k = at[id(c0.domain_groups[gi])]
            g = bc.groups[L][k]
            port, sc, sg, off = g.DOMAIN
            ports = bc.stack.group_ports(L, k)
            if ports is None:
                raise _Unstacked
            srcs, C = ports[port][e]
            if [(r, s_) for s_ in srcs] != [(r_, s_) for r_, s_, _ in
                                             self.M_entries[e_at:e_at + len(srcs)]]:
                raise _Unsupported("a variant's domain rows read other signals")
            self.MC[e_at:e_at + len(srcs)][:, vs] = C[:, vs]
            e_at += len(srcs)
            n = len(g.els)
            cols = _Columns(g, vs, n)
            checked = ~(g.DOMAIN_IS_SQRT & ~self.check_sqrt[vs])
            self.dom[:, r, vs] = np.vstack(np.broadcast_arrays(
                cols.number(sc).reshape(n, len(vs))[e], float(sg),
                cols.number(off).reshape(n, len(vs))[e], checked.astype(float)))

    def _refresh_each(self, vs):
        """``_refresh``, each variant from its own circuit's groups."""
        for v in vs:
            gs = self.bc.circs[v].groups
            for n, _, _, _, _, q0, _, npp, nq, L, k, _ in self.calls:
                cols = compiled._tape(gs[L][2][k], n, npp)[1]
                if cols:
                    self.PAR[q0:q0 + n * nq, v] = np.concatenate(cols)
            if self.dom_rows:
                entries, cols = self._domain(v)
                if [(r, s) for r, s, _ in entries] != [(r, s) for r, s, _ in self.M_entries]:
                    raise _Unsupported("a variant's domain rows read other signals")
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
        ptr, src, crow, mp = _csr(units)
        n_ports = len(bc.ports)
        lv = np.array([[lvl, row0, c0, nc] for lvl, row0, c0, nc in self.levels],
                      dtype=np.int64).reshape(-1, 4)
        sizes = np.array([bc.n_sig, bc.n_nl, bc.n_int, bc.nl_at.start, n_ports, n_ports + 1,
                          n_ports + 2, n_ports + 3, bc.n_surf, n_ports + 4], dtype=np.int64)
        self.G = (lv, mp, ptr, src, crow, np.array(self.code, dtype=np.int64).reshape(-1, 9),
                  self.parts, self.tape, self.amps, sizes)
        self.C = bc.coef_block
        self.W[WORK.index("Cw")] = np.zeros_like(self.C)      # (its work columns)
        self.W[WORK.index("Cs")] = np.zeros_like(self.C)      # (its samples' columns)

    def _sync(self):
        """The numbers the kernel reads brought up to the batch's (after its bits changed)."""
        bc = self.bc
        # a law's parameters are its group's numbers and latched state: the arrays the
        # kind declares in VARIANT, one row of the group block per variant (the others
        # are the same in every variant: batch.structure), so a variant whose row moved
        # is refreshed (a flip that latches no group's state moves none)
        moved = (bc.group_block != self.seen).any(axis=1)
        if moved.any():
            self._refresh(np.flatnonzero(moved))
            self.seen[:] = bc.group_block
        if self.C is not bc.coef_block:
            self._structure()

    def bracket_surfaces(self, g, x, h, K, lo, hi, s, old, early, asks, iterations):
        """batchstep._bracket of the surfaces searches, compiled (``_bracket``): search j
        of variant g[j] for where its surface s[j] leaves the side of its bit old[j]
        between the fractions lo[j] and hi[j] of its step (x, h, K); ``early`` and
        ``asks`` as for _bracket, at most ``iterations``. Returns (a, b) per search."""
        self._sync()
        bc, n = self.bc, len(g)
        ns = bc.n_surf
        C = np.ascontiguousarray(self.C[:, g])
        MC, PAR = np.ascontiguousarray(self.MC[:, g]), np.ascontiguousarray(self.PAR[:, g])
        opw = np.ascontiguousarray(bc.float_block[g, 2 * ns:].T)
        X0 = np.ascontiguousarray(x.T)
        KK = np.ascontiguousarray(K.transpose(0, 2, 1))
        flt = bc.float_block
        soff = np.where(old, flt[g, ns + s], flt[g, s])
        n_ext = bc.n_sig + bc.n_nl + bc.n_int
        W2 = tuple(np.zeros((rows, n)) for rows in (
            bc.n_base, self.n_u, self.n_regs, n_ext, bc.n_int, max(ns, 1),
            self.dom.shape[1], bc.n_int)) + (np.zeros(7),)
        args = (self.G, C, MC, PAR, opw, self.tabs[3], X0, np.ascontiguousarray(h, dtype=float),
                KK, np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float))
        sidx = np.ascontiguousarray(s, dtype=np.int64)
        st = np.zeros((6, n))
        st[1] = 1.0
        _surfaces_at(*args, st[0], sidx, soff, W2, st[2])
        _surfaces_at(*args, st[1], sidx, soff, W2, st[3])
        ended, flag = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        asks = np.zeros(n, dtype=bool) if early is None else np.array(asks, dtype=bool)
        side = np.zeros(n, dtype=np.int64)
        old = np.ascontiguousarray(old, dtype=bool)
        it = 0
        while True:
            it, code = _bracket(*args, sidx, soff, old, st, ended, asks, flag, side, W2, it,
                                iterations, EVENT_XTOL, DIP_XTOL)
            if not code:
                return st[0].copy(), st[1].copy()
            k = np.flatnonzero(flag)
            ended |= early(k, st[0][k], st[1][k])
            asks[k] = False

    def advance(self, sp, r):
        """Take the quiet steps of the variants r of the stepper sp, each until its first
        step that is not quiet; returns the variants whose next step the batch takes."""
        bc = self.bc
        self._sync()
        L = sp.lamps
        for owner, name in ((sp, "x"), (sp, "f0"), (sp, "y_prev"), (sp, "y_last"),
                            (sp, "peaks"), (L, "peak"), (L, "over")):
            a = getattr(owner, name)
            if not a.flags.c_contiguous:      # (the kernel writes them in place)
                setattr(owner, name, np.ascontiguousarray(a))
        st = (sp.x, sp.T, sp.h, sp.f0, sp.y_prev, sp.y_last, sp.peaks, L.peak, self.thr_c,
              sp.thr, sp.T_end, sp.max_step, sp.rtol, sp.atol, sp.sT, self.ybuf, self.scal)
        ist = (L.over, sp.halt, sp.k_next, self.n_grid, self.n_tot, sp.max_steps,
               sp.steps, sp.rejected, sp.nfev, sp.n_events, self.off)
        act = np.ascontiguousarray(r, dtype=np.int64)
        before = int(sp.steps[act].sum())
        _steps(act, ITERATIONS_PER_CALL, self.G, self.C, self.MC, self.PAR, self.dom,
               bc.float_block, bc.flag_block, tuple(self.W), self.tabs, st, ist, self.why)
        self.steps += int(sp.steps[act].sum()) - before
        w = self.why[act]
        return act[(w >= SURFACE) | (w == BUDGET)]


def load():
    """Compile the kernel (or read it from numba's cache), after the single run's loop,
    whose rules it calls."""
    global _loaded
    if _loaded:
        return
    compiled.load()
    g = globals()
    for name in _RULES:
        g[name] = getattr(compiled, name)
    compiled.jit_names(g, _COMPILED, _SOURCES, _INLINE)
    _loaded = True


def fast(sp):
    """The compiled path of a BatchStepper (numba loaded), or None where it has none (a
    circuit without integrators, or domain rows that read other signals in some variant)."""
    if not sp.bc.n_int:
        return None
    load()
    try:
        return BatchFast(sp)
    except _Unsupported:
        return None


class _Columns:
    """A batch's stacked group as compiled._tape reads a group, for the variants vs:
    each number (one value per element, or a constant) for all of them at once,
    element-major ((elements, variants) flattened), so that one parameter column of
    the TAPE holds each variant's values at its place (as ``_tape`` of each variant's
    own group gives them)."""

    def __init__(self, g, vs, n):
        self.g, self.vs, self.n = g, vs, n
        self.TAPE = g.TAPE

    def __getattr__(self, name):
        return getattr(self.g, name)

    def number(self, o):
        v = np.asarray(self.g.number(o), dtype=float)
        if isinstance(o, str) and o in self.g.VARIANT:
            v = v[self.vs]
            if v.shape != (len(self.vs), self.n):
                raise _Unstacked
            v = v.T
        elif v.ndim == 1:
            if v.shape != (self.n,):
                raise _Unstacked
            v = v[:, None]
        elif v.ndim:
            raise _Unstacked
        return np.broadcast_to(v, (self.n, len(self.vs))).ravel()


class _Unstacked(Exception):
    """A group whose numbers the batch does not hold one value per element and variant."""


class _Unsupported(Exception):
    """The batch's variants are not all of one form the kernel can take."""
