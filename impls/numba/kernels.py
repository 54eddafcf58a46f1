"""The @njit kernels of `numba` (solver.py drives them): the cell sort, the neighbour
and wall lists, the stages of a step (prange over the live fluid) and the jitted
driver run_steps that runs n steps without returning to Python.

Scheme: docs/EMPS-SPEC.md section 2, steps 1-8 in order; fastmath off. Deviations:
none in the arithmetic (the neighbour sums run in list order, so float64 agrees with
the python reference to rounding); 2D runs as 3D with y = 0. solver.py's header
describes the speed devices (slot order, skin lists, parallel rebuilds).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .common import (F_A1, F_A2, F_A3, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_MAXX, F_MAXY,
                     F_MAXZ, F_MINX, F_MINY, F_MINZ, F_N0, F_ONE, F_RE, F_RE2, F_RHOF,
                     F_RHOW, F_RLIM2, F_ZERO, I_COLL, I_VISC)
from .lists import (CAP_GROW, F_SKIN, I_ALWAYS, OPT, SK_DSUM, SK_UPD, adapt_skin, build_lists,
                    sep, sort_fluid, wall_density, wall_lists)


@njit(inline="always", **OPT)
def _outside(X, s, cf):
    x, y, z = X[s, 0], X[s, 1], X[s, 2]
    return not (cf[F_MINX] <= x <= cf[F_MAXX] and cf[F_MINY] <= y <= cf[F_MAXY]
                and cf[F_MINZ] <= z <= cf[F_MAXZ])


@njit(inline="always", **OPT)
def _select(xi, yi, zi, X, L, q0, q1, re2, E, WE, m):
    """The list entries q0..q1 with r < re (r^2 as sep sums it) compacted from entry m of
    E (slots) and WE (their r^2), in list order, without a data-dependent branch: every
    entry is written at the next free place, which only a kept one takes. Returns the
    next free place."""
    Lk = L[q0:q1]
    Rk = WE[q0:q1]                 # r^2 of every entry first (m <= q: in place is safe)
    for q in range(Lk.shape[0]):
        dx, dy, dz, r2 = sep(xi, yi, zi, X, Lk[q])
        Rk[q] = r2
    for q in range(Lk.shape[0]):
        r2 = Rk[q]
        E[m] = Lk[q]
        WE[m] = r2
        m += 1 if r2 < re2 else 0
    return m


@njit(inline="always", **OPT)
def _weights(WE, b, e, re, one):
    """r^2 to w = re / r - 1 in place over WE[b:e] (no branch, no sum: a loop the
    compiler vectorises)."""
    v = WE[b:e]                    # a view: its index needs no wraparound test
    for q in range(v.shape[0]):
        v[q] = re / np.sqrt(v[q]) - one


@njit(parallel=True, **OPT)
def calc_visc(X, U, A, cf, nw, nf, L, lw, lm, cap, visc, E, WE):
    """2. a = A1 sum (u_j - u_i) w + g (fluid) over the neighbours (r < re exact): the
    list's neighbours are compacted into the particle's part of E / WE (free until
    coll_pres rewrites them), their weights computed in one loop, then summed in list
    order (the sum over all candidates with w = 0 beyond re, less its +-0 terms)."""
    re, re2, A1 = cf[F_RE], cf[F_RE2], cf[F_A1]
    one, zero = cf[F_ONE], cf[F_ZERO]
    gx, gy, gz = cf[F_GX], cf[F_GY], cf[F_GZ]
    for k in prange(nf):
        s = nw + k
        ax = zero
        ay = zero
        az = zero
        if visc != 0:
            xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
            ui, vi, wi = U[s, 0], U[s, 1], U[s, 2]
            base = k * cap
            m = _select(xi, yi, zi, X, L, base, base + lm[k], re2, E, WE, base)
            _weights(WE, base, m, re, one)
            Ek = E[base:m]
            Wk = WE[base:m]
            for q in range(Ek.shape[0]):
                j = Ek[q]
                w = Wk[q]
                ax += (U[j, 0] - ui) * w
                ay += (U[j, 1] - vi) * w
                az += (U[j, 2] - wi) * w
        A[s, 0] = ax * A1 + gx
        A[s, 1] = ay * A1 + gy
        A[s, 2] = az * A1 + gz


@njit(parallel=True, **OPT)
def move(X, U, P, A, Xb, gh, cf, ci, nw, nf, part, corrector, sk):
    """3. / 7. predictor (u += a dt; x += u dt) or corrector (x += a dt^2; u was
    updated by the gradient pass), the domain check, and the rebuild test: True when a
    particle became a ghost or d1 + d2 > skin, d1 >= d2 the two largest displacements
    since the build (of two particles; always with skin = 0). d1 + d2 and the count of
    position updates since the build go into sk (the rate the adaptive skin reads)."""
    dt, dt2, zero = cf[F_DT], cf[F_DT2], cf[F_ZERO]
    T = part.shape[0]
    cs = (nf + T - 1) // T
    for t in prange(T):
        top1 = zero
        top2 = zero
        ng = 0
        for s in range(nw + t * cs, nw + min((t + 1) * cs, nf)):
            if corrector:
                X[s, 0] += A[s, 0] * dt2
                X[s, 1] += A[s, 1] * dt2
                X[s, 2] += A[s, 2] * dt2
            else:
                U[s, 0] += A[s, 0] * dt
                U[s, 1] += A[s, 1] * dt
                U[s, 2] += A[s, 2] * dt
                X[s, 0] += U[s, 0] * dt
                X[s, 1] += U[s, 1] * dt
                X[s, 2] += U[s, 2] * dt
            if _outside(X, s, cf):
                gh[s] = 1
                U[s, 0] = zero
                U[s, 1] = zero
                U[s, 2] = zero
                P[s] = zero
                ng += 1
            else:
                ex = X[s, 0] - Xb[s, 0]
                ey = X[s, 1] - Xb[s, 1]
                ez = X[s, 2] - Xb[s, 2]
                d2 = ex * ex + ey * ey + ez * ez
                if d2 > top1:
                    top2 = top1
                    top1 = d2
                elif d2 > top2:
                    top2 = d2
        part[t, 0] = top1
        part[t, 1] = top2
        part[t, 2] = ng
    top1 = zero
    top2 = zero
    ng = zero
    for t in range(T):
        for c in range(2):
            d2 = part[t, c]
            if d2 > top1:
                top2 = top1
                top1 = d2
            elif d2 > top2:
                top2 = d2
        ng += part[t, 2]
    dsum = np.sqrt(top1) + np.sqrt(top2)
    sk[SK_DSUM] = dsum
    sk[SK_UPD] += 1.0
    return ci[I_ALWAYS] != 0 or ng > zero or dsum > cf[F_SKIN]


@njit(parallel=True, **OPT)
def coll_pres(X, U, U2, P, W, E, WE, ne, cf, nw, nf, L, lw, lm, cap, coll):
    """4. collision from the old velocities into U2 (coll != 0; else U2 = U) and
    5. fluid pressure at the predicted positions: the neighbours (r < re) compacted in
    list order into the exact list E / WE (ne[k] of them, walls first) for the gradient,
    the collision over its pairs closer than rlim (walls, then fluid: the mass of j
    without a type test), the weights in one loop, the number density summed in list
    order; and each wall entry's weight (-1: not a neighbour) into W for the walls."""
    re, re2, rlim2, e1 = cf[F_RE], cf[F_RE2], cf[F_RLIM2], cf[F_E1]
    A2, n0, one, zero = cf[F_A2], cf[F_N0], cf[F_ONE], cf[F_ZERO]
    rf, rw = cf[F_RHOF], cf[F_RHOW]
    rfA2 = rf * A2
    for k in prange(nf):
        s = nw + k
        xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
        ui, vi, wi = U[s, 0], U[s, 1], U[s, 2]
        nu, nv, nw_ = ui, vi, wi
        base = k * cap
        mw = _select(xi, yi, zi, X, L, base, base + lw[k], re2, E, WE, base)
        m = _select(xi, yi, zi, X, L, base + lw[k], base + lm[k], re2, E, WE, mw)
        if coll != 0:                  # WE holds r^2 here
            for q in range(base, m):
                if WE[q] < rlim2:
                    j = E[q]
                    dx, dy, dz, r2 = sep(xi, yi, zi, X, j)
                    sp = (ui - U[j, 0]) * dx + (vi - U[j, 1]) * dy + (wi - U[j, 2]) * dz
                    if sp > zero:
                        mj = rw if q < mw else rf
                        f = sp * e1 * mj / (rf + mj) / r2
                        nu -= dx * f
                        nv -= dy * f
                        nw_ -= dz * f
        _weights(WE, base, m, re, one)
        ni = zero
        for q in range(base, m):
            ni += WE[q]
        e = base                       # the wall entries: their weight or -1, in order
        for q in range(base, base + lw[k]):
            hit = e < mw and E[e] == L[q]
            W[q] = WE[e] if hit else -one
            e += 1 if hit else 0
        ne[k] = m - base
        U2[s, 0] = nu
        U2[s, 1] = nv
        U2[s, 2] = nw_
        P[s] = rfA2 * (ni - n0) if ni > n0 else zero


@njit(parallel=True, **OPT)
def pressure_walls(P, W, cf, nww, tstart, tent, act, na):
    """5. / 8. pressure of the walls near fluid: the constant wall-wall density plus the
    fluid's weights (stored by coll_pres; -1 entries add 0)."""
    A2, n0, zero = cf[F_A2], cf[F_N0], cf[F_ZERO]
    rwA2 = cf[F_RHOW] * A2
    for a in prange(na):
        w = act[a]
        ni = nww[w]
        for e in range(tstart[w], tstart[w + 1]):
            ni += max(W[tent[e]], zero)
        P[w] = rwA2 * (ni - n0) if ni > n0 else zero


@njit(parallel=True, **OPT)
def gradient(X, U, U2, P, A, E, WE, ne, cf, nw, nf, cap):
    """6. p_hat = min(p_i, p_j); a = (A3 / rho) sum (p_j - p_hat) r / r^2 w over the
    neighbours (the exact list and weights from coll_pres, in list order); then the
    corrector's u = u' + a dt."""
    zero, dt = cf[F_ZERO], cf[F_DT]
    kf = cf[F_A3] / cf[F_RHOF]
    for k in prange(nf):
        s = nw + k
        base = k * cap
        Ek = E[base:base + ne[k]]      # views: their index needs no wraparound test
        Wk = WE[base:base + ne[k]]
        ph = P[s]
        for q in range(Ek.shape[0]):
            pj = P[Ek[q]]
            if pj < ph:
                ph = pj
        xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
        ax = zero
        ay = zero
        az = zero
        for q in range(Ek.shape[0]):
            j = Ek[q]
            dx, dy, dz, r2 = sep(xi, yi, zi, X, j)
            f = (P[j] - ph) / r2 * Wk[q]
            ax += dx * f
            ay += dy * f
            az += dz * f
        ax *= kf
        ay *= kf
        az *= kf
        A[s, 0] = ax
        A[s, 1] = ay
        A[s, 2] = az
        U[s, 0] = U2[s, 0] + ax * dt
        U[s, 1] = U2[s, 1] + ay * dt
        U[s, 2] = U2[s, 2] + az * dt


@njit(**OPT)
def rebuild(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, wstart, Xb, cf, gf,
            ci, nw, nf, pos, vel, prs, typ, L, W, E, WE, lw, lm, cap, whist, tstart, tent, act,
            pst, sk):
    """The skin for the new lists (adapt_skin), cells, lists (grown until they fit, with
    the arrays of the same stride) and wall lists; (nf, na, L, W, E, WE, tent, cap)."""
    adapt_skin(cf, ci, sk)
    nf = sort_fluid(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, gf, ci, nw,
                    nf, pos, vel, prs, typ, cf[F_ZERO])
    mx = build_lists(X, Xb, cf, gf, ci, wstart, fstart, nw, nf, L, lw, lm, cap)
    while mx > cap:
        cap = mx + CAP_GROW
        L = np.empty(lm.shape[0] * cap, L.dtype)
        W = np.empty(lm.shape[0] * cap, W.dtype)
        E = np.empty(lm.shape[0] * cap, E.dtype)
        WE = np.empty(lm.shape[0] * cap, WE.dtype)
        tent = np.empty(lm.shape[0] * cap, tent.dtype)
        mx = build_lists(X, Xb, cf, gf, ci, wstart, fstart, nw, nf, L, lw, lm, cap)
    na = wall_lists(nw, nf, L, lw, cap, whist, bsum, tstart, tent, act, P, pst)
    return nf, na, L, W, E, WE, tent, cap


@njit(**OPT)
def run_steps(nsteps, stale, nf, na, nreb, X, U, U2, P, A, ids, gh, Xt, Ut, Pt, idt, cell,
              hist, bsum, fstart, wstart, Xb, cf, gf, ci, nw, pos, vel, prs, typ, L, W, E, WE,
              ne, lw, lm, cap, whist, tstart, tent, act, pst, nww, part, sk):
    """n whole steps; stale: the lists must be built first (after load).
    Returns (nf, na, nreb, stale, L, W, E, WE, tent, cap): the list arrays may have grown."""
    for step in range(nsteps):
        if stale:
            nf, na, L, W, E, WE, tent, cap = rebuild(
                X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, wstart, Xb, cf, gf,
                ci, nw, nf, pos, vel, prs, typ, L, W, E, WE, lw, lm, cap, whist, tstart, tent,
                act, pst, sk)
            nreb += 1
        calc_visc(X, U, A, cf, nw, nf, L, lw, lm, cap, ci[I_VISC], E, WE)
        if move(X, U, P, A, Xb, gh, cf, ci, nw, nf, part, False, sk):
            nf, na, L, W, E, WE, tent, cap = rebuild(
                X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, wstart, Xb, cf, gf,
                ci, nw, nf, pos, vel, prs, typ, L, W, E, WE, lw, lm, cap, whist, tstart, tent,
                act, pst, sk)
            nreb += 1
        coll_pres(X, U, U2, P, W, E, WE, ne, cf, nw, nf, L, lw, lm, cap, ci[I_COLL])
        pressure_walls(P, W, cf, nww, tstart, tent, act, na)
        gradient(X, U, U2, P, A, E, WE, ne, cf, nw, nf, cap)
        stale = move(X, U, P, A, Xb, gh, cf, ci, nw, nf, part, True, sk)
        if step == nsteps - 1:     # step 8 only for the output (see the header)
            if stale:
                nf, na, L, W, E, WE, tent, cap = rebuild(
                    X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, wstart, Xb, cf,
                    gf, ci, nw, nf, pos, vel, prs, typ, L, W, E, WE, lw, lm, cap, whist, tstart,
                    tent, act, pst, sk)
                nreb += 1
                stale = False
            coll_pres(X, U, U2, P, W, E, WE, ne, cf, nw, nf, L, lw, lm, cap, 0)
            pressure_walls(P, W, cf, nww, tstart, tent, act, na)
    return nf, na, nreb, stale, L, W, E, WE, tent, cap


KERNELS = (wall_density, sort_fluid, build_lists, wall_lists, calc_visc, move, coll_pres,
           pressure_walls, gradient, adapt_skin, rebuild, run_steps)
