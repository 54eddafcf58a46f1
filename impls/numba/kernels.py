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
                     F_RHOW, F_RLIM2, F_ZERO, GHOST, I_COLL, I_NB, I_NBX, I_NBY, I_NBZ,
                     I_VISC, I_YD)

OPT = dict(cache=True, fastmath=False, nogil=True)
CAP_GROW = 16                  # list stride growth after an overflow
# extra slots beyond common.py's vectors
F_RL2, F_HSKIN2 = 24, 25       # (list radius)^2, (skin / 2)^2
I_M, I_ALWAYS = 8, 9           # cells per (re + skin); 1: rebuild after every update
# float64 grid vector: lower corner of the grid and 1 / cell width
G_X, G_Y, G_Z, G_INV = range(4)


@njit(inline="always", **OPT)
def _cell3(x, y, z, gf, ci):
    """Cell coordinates (float64 arithmetic whatever the precision; clamped, which only
    a NaN needs: the grid covers the domain and every loaded particle)."""
    m = ci[I_M]
    inv = gf[G_INV]
    ix = int((np.float64(x) - gf[G_X]) * inv) if x == x else 0
    iy = int((np.float64(y) - gf[G_Y]) * inv) if y == y else 0
    iz = int((np.float64(z) - gf[G_Z]) * inv) if z == z else 0
    ix = min(max(ix + m, m), ci[I_NBX] - 1 - m)
    iy = min(max(iy + m, m), ci[I_NBY] - 1 - m) * ci[I_YD]
    iz = min(max(iz + m, m), ci[I_NBZ] - 1 - m)
    return ix, iy, iz


@njit(inline="always", **OPT)
def _sep(xi, yi, zi, p, k):
    """x_k - x_i and its squared length (the same operations everywhere, so a pair's
    r^2 is bit for bit the same in every pass and in both directions)."""
    dx = p[k, 0] - xi
    dy = p[k, 1] - yi
    dz = p[k, 2] - zi
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


@njit(inline="always", **OPT)
def _outside(X, s, cf):
    x, y, z = X[s, 0], X[s, 1], X[s, 2]
    return not (cf[F_MINX] <= x <= cf[F_MAXX] and cf[F_MINY] <= y <= cf[F_MAXY]
                and cf[F_MINZ] <= z <= cf[F_MAXZ])


@njit(parallel=True, **OPT)
def wall_density(X, cf, gf, ci, wstart, nw, nww):
    """Once at load: each wall's wall-wall number density (radius re, exact)."""
    re, re2, one, zero = cf[F_RE], cf[F_RE2], cf[F_ONE], cf[F_ZERO]
    nbx, nby, ydm, M = ci[I_NBX], ci[I_NBY], ci[I_YD] * ci[I_M], ci[I_M]
    for k in prange(nw):
        xi, yi, zi = X[k, 0], X[k, 1], X[k, 2]
        ix, iy, iz = _cell3(xi, yi, zi, gf, ci)
        ni = zero
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for j in range(wstart[row - M], wstart[row + M + 1]):
                    if j == k:
                        continue
                    dx, dy, dz, r2 = _sep(xi, yi, zi, X, j)
                    if r2 < re2:
                        ni += re / np.sqrt(r2) - one
        nww[k] = ni


@njit(parallel=True, **OPT)
def _scan_blocks(hist, nkeys, T, start, base, bsum):
    """Exclusive prefix sum over keys (major) and threads (minor) of hist[T, nkeys] in
    place (hist[t, c] becomes thread t's first slot of key c), start[c] = first slot of
    key c, start[nkeys] = the end; base = the first slot. Blocks of keys in parallel."""
    nblk = bsum.shape[0]
    bs = (nkeys + nblk - 1) // nblk
    for b in prange(nblk):
        s = 0
        for c in range(b * bs, min((b + 1) * bs, nkeys)):
            for t in range(T):
                s += hist[t, c]
        bsum[b] = s
    s = base
    for b in range(nblk):
        v = bsum[b]
        bsum[b] = s
        s += v
    for b in prange(nblk):
        r = bsum[b]
        for c in range(b * bs, min((b + 1) * bs, nkeys)):
            start[c] = r
            for t in range(T):
                v = hist[t, c]
                hist[t, c] = r
                r += v
    start[nkeys] = s
    return s


@njit(parallel=True, **OPT)
def sort_fluid(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, gf, ci, nw, nf,
               pos, vel, prs, typ, zero):
    """Parallel stable counting sort of the live fluid slots into cells (per-thread
    histograms, blocked prefix sum, scatter); ghosts are retired into the harness-order
    arrays and dropped. Returns the live fluid count."""
    T = hist.shape[0]
    nb = ci[I_NB]
    nbx, nby = ci[I_NBX], ci[I_NBY]
    cs = (nf + T - 1) // T
    for t in prange(T):
        for c in range(nb):
            hist[t, c] = 0
        for s in range(nw + t * cs, nw + min((t + 1) * cs, nf)):
            if gh[s] != 0:
                i = ids[s]
                pos[i, 0] = X[s, 0]
                pos[i, 1] = X[s, 1]
                pos[i, 2] = X[s, 2]
                vel[i, 0] = zero
                vel[i, 1] = zero
                vel[i, 2] = zero
                prs[i] = zero
                typ[i] = GHOST
                gh[s] = 0
                cell[s] = -1
            else:
                ix, iy, iz = _cell3(X[s, 0], X[s, 1], X[s, 2], gf, ci)
                c = (iz * nby + iy) * nbx + ix
                cell[s] = c
                hist[t, c] += 1
    end = _scan_blocks(hist, nb, T, fstart, nw, bsum)
    for t in prange(T):
        for s in range(nw + t * cs, nw + min((t + 1) * cs, nf)):
            c = cell[s]
            if c >= 0:
                d = hist[t, c]
                hist[t, c] = d + 1
                Xt[d, 0] = X[s, 0]
                Xt[d, 1] = X[s, 1]
                Xt[d, 2] = X[s, 2]
                Ut[d, 0] = U[s, 0]
                Ut[d, 1] = U[s, 1]
                Ut[d, 2] = U[s, 2]
                Pt[d] = P[s]
                idt[d] = ids[s]
    live = end - nw
    for s in prange(nw, end):
        X[s, 0] = Xt[s, 0]
        X[s, 1] = Xt[s, 1]
        X[s, 2] = Xt[s, 2]
        U[s, 0] = Ut[s, 0]
        U[s, 1] = Ut[s, 1]
        U[s, 2] = Ut[s, 2]
        P[s] = Pt[s]
        ids[s] = idt[s]
    return live


@njit(parallel=True, **OPT)
def build_lists(X, Xb, cf, gf, ci, wstart, fstart, nw, nf, L, lw, lm, cap):
    """Candidates within the list radius of every fluid slot: walls first, then fluid,
    rows (z, y) then x, ascending slot; positions at the build into Xb. Returns the
    largest count (> cap: grow and redo)."""
    rl2 = cf[F_RL2]
    nbx, nby, ydm, M = ci[I_NBX], ci[I_NBY], ci[I_YD] * ci[I_M], ci[I_M]
    for k in prange(nf):
        s = nw + k
        xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
        Xb[s, 0] = xi
        Xb[s, 1] = yi
        Xb[s, 2] = zi
        ix, iy, iz = _cell3(xi, yi, zi, gf, ci)
        base = k * cap
        m = 0
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for j in range(wstart[row - M], wstart[row + M + 1]):
                    dx, dy, dz, r2 = _sep(xi, yi, zi, X, j)
                    if r2 < rl2:
                        if m < cap:
                            L[base + m] = j
                        m += 1
        lw[k] = m
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for j in range(fstart[row - M], fstart[row + M + 1]):
                    if j == s:
                        continue
                    dx, dy, dz, r2 = _sep(xi, yi, zi, X, j)
                    if r2 < rl2:
                        if m < cap:
                            L[base + m] = j
                        m += 1
        lm[k] = m
    mx = 0
    for k in range(nf):
        mx = max(mx, lm[k])
    return mx


@njit(parallel=True, **OPT)
def wall_lists(nw, nf, L, lw, cap, whist, bsum, tstart, tent, act, P, pst):
    """The walls' fluid candidates: the wall part of the fluid lists transposed (entry
    index e = k * cap + q into the weight array), ascending k within a wall; the walls
    with candidates into act (returns their count); the others get their constant
    pressure."""
    T = whist.shape[0]
    cs = (nf + T - 1) // T
    for t in prange(T):
        for w in range(nw):
            whist[t, w] = 0
        for k in range(t * cs, min((t + 1) * cs, nf)):
            base = k * cap
            for q in range(lw[k]):
                whist[t, L[base + q]] += 1
    _scan_blocks(whist, nw, T, tstart, 0, bsum)
    for t in prange(T):
        for k in range(t * cs, min((t + 1) * cs, nf)):
            base = k * cap
            for q in range(lw[k]):
                w = L[base + q]
                d = whist[t, w]
                whist[t, w] = d + 1
                tent[d] = base + q
    na = 0
    for w in range(nw):
        if tstart[w + 1] > tstart[w]:
            act[na] = w
            na += 1
    for w in prange(nw):
        if tstart[w + 1] == tstart[w]:
            P[w] = pst[w]
    return na


@njit(parallel=True, **OPT)
def calc_visc(X, U, A, cf, nw, nf, L, lw, lm, cap, visc):
    """2. a = A1 sum (u_j - u_i) w + g (fluid) over the list, r < re exact."""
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
            for q in range(lm[k]):
                j = L[base + q]
                dx, dy, dz, r2 = _sep(xi, yi, zi, X, j)
                if r2 < re2:
                    w = re / np.sqrt(r2) - one
                    ax += (U[j, 0] - ui) * w
                    ay += (U[j, 1] - vi) * w
                    az += (U[j, 2] - wi) * w
        A[s, 0] = ax * A1 + gx
        A[s, 1] = ay * A1 + gy
        A[s, 2] = az * A1 + gz


@njit(parallel=True, **OPT)
def move(X, U, P, A, Xb, gh, cf, ci, nw, nf, part, corrector):
    """3. / 7. predictor (u += a dt; x += u dt) or corrector (x += a dt^2; u was
    updated by the gradient pass), the domain check, and the rebuild test: True when a
    particle became a ghost or 2 max|x - x_build| > skin (always with skin = 0)."""
    dt, dt2, zero = cf[F_DT], cf[F_DT2], cf[F_ZERO]
    T = part.shape[0]
    cs = (nf + T - 1) // T
    for t in prange(T):
        dmax = zero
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
                if d2 > dmax:
                    dmax = d2
        part[t, 0] = dmax
        part[t, 1] = ng
    dmax = zero
    ng = zero
    for t in range(T):
        dmax = max(dmax, part[t, 0])
        ng += part[t, 1]
    return ci[I_ALWAYS] != 0 or ng > zero or dmax > cf[F_HSKIN2]


@njit(parallel=True, **OPT)
def coll_pres(X, U, U2, P, W, cf, nw, nf, L, lw, lm, cap, coll):
    """4. collision from the old velocities into U2 (coll != 0; else U2 = U) and
    5. fluid pressure, one pass over the list at the predicted positions; stores each
    entry's weight (-1: not a neighbour) for the gradient and the walls."""
    re, re2, rlim2, e1 = cf[F_RE], cf[F_RE2], cf[F_RLIM2], cf[F_E1]
    A2, n0, one, zero = cf[F_A2], cf[F_N0], cf[F_ONE], cf[F_ZERO]
    rf, rw = cf[F_RHOF], cf[F_RHOW]
    rfA2 = rf * A2
    for k in prange(nf):
        s = nw + k
        xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
        ui, vi, wi = U[s, 0], U[s, 1], U[s, 2]
        nu, nv, nw_ = ui, vi, wi
        ni = zero
        base = k * cap
        for part in range(2):          # walls, then fluid: the mass of j without a branch
            q0 = 0 if part == 0 else lw[k]
            q1 = lw[k] if part == 0 else lm[k]
            mj = rw if part == 0 else rf
            for q in range(q0, q1):
                j = L[base + q]
                dx, dy, dz, r2 = _sep(xi, yi, zi, X, j)
                if r2 < re2:
                    w = re / np.sqrt(r2) - one
                    ni += w
                    W[base + q] = w
                    if coll != 0 and r2 < rlim2:
                        sp = (ui - U[j, 0]) * dx + (vi - U[j, 1]) * dy + (wi - U[j, 2]) * dz
                        if sp > zero:
                            f = sp * e1 * mj / (rf + mj) / r2
                            nu -= dx * f
                            nv -= dy * f
                            nw_ -= dz * f
                else:
                    W[base + q] = -one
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
def gradient(X, U, U2, P, A, W, cf, nw, nf, L, lm, cap):
    """6. p_hat = min(p_i, p_j); a = (A3 / rho) sum (p_j - p_hat) r / r^2 w over the
    neighbours (weights from coll_pres); then the corrector's u = u' + a dt."""
    zero, dt = cf[F_ZERO], cf[F_DT]
    kf = cf[F_A3] / cf[F_RHOF]
    for k in prange(nf):
        s = nw + k
        base = k * cap
        m = lm[k]
        ph = P[s]
        for q in range(m):
            if W[base + q] >= zero:
                pj = P[L[base + q]]
                if pj < ph:
                    ph = pj
        xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
        ax = zero
        ay = zero
        az = zero
        for q in range(m):
            w = W[base + q]
            if w >= zero:
                j = L[base + q]
                dx, dy, dz, r2 = _sep(xi, yi, zi, X, j)
                f = (P[j] - ph) / r2 * w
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
            ci, nw, nf, pos, vel, prs, typ, L, W, lw, lm, cap, whist, tstart, tent, act, pst):
    """Cells, lists (grown until they fit) and wall lists; (nf, na, L, W, tent, cap)."""
    nf = sort_fluid(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist, bsum, fstart, gf, ci, nw,
                    nf, pos, vel, prs, typ, cf[F_ZERO])
    mx = build_lists(X, Xb, cf, gf, ci, wstart, fstart, nw, nf, L, lw, lm, cap)
    while mx > cap:
        cap = mx + CAP_GROW
        L = np.empty(lm.shape[0] * cap, L.dtype)
        W = np.empty(lm.shape[0] * cap, W.dtype)
        tent = np.empty(lm.shape[0] * cap, tent.dtype)
        mx = build_lists(X, Xb, cf, gf, ci, wstart, fstart, nw, nf, L, lw, lm, cap)
    na = wall_lists(nw, nf, L, lw, cap, whist, bsum, tstart, tent, act, P, pst)
    return nf, na, L, W, tent, cap


@njit(**OPT)
def run_steps(nsteps, stale, nf, na, nreb, X, U, U2, P, A, ids, gh, Xt, Ut, Pt, idt, cell,
              hist, bsum, fstart, wstart, Xb, cf, gf, ci, nw, pos, vel, prs, typ, L, W, lw,
              lm, cap, whist, tstart, tent, act, pst, nww, part):
    """n whole steps; stale: the lists must be built first (after load).
    Returns (nf, na, nreb, L, W, tent, cap): the list arrays may have grown."""
    for step in range(nsteps):
        if stale:
            nf, na, L, W, tent, cap = rebuild(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist,
                                              bsum, fstart, wstart, Xb, cf, gf, ci, nw, nf,
                                              pos, vel, prs, typ, L, W, lw, lm, cap, whist,
                                              tstart, tent, act, pst)
            nreb += 1
        calc_visc(X, U, A, cf, nw, nf, L, lw, lm, cap, ci[I_VISC])
        if move(X, U, P, A, Xb, gh, cf, ci, nw, nf, part, False):
            nf, na, L, W, tent, cap = rebuild(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell, hist,
                                              bsum, fstart, wstart, Xb, cf, gf, ci, nw, nf,
                                              pos, vel, prs, typ, L, W, lw, lm, cap, whist,
                                              tstart, tent, act, pst)
            nreb += 1
        coll_pres(X, U, U2, P, W, cf, nw, nf, L, lw, lm, cap, ci[I_COLL])
        pressure_walls(P, W, cf, nww, tstart, tent, act, na)
        gradient(X, U, U2, P, A, W, cf, nw, nf, L, lm, cap)
        stale = move(X, U, P, A, Xb, gh, cf, ci, nw, nf, part, True)
        if step == nsteps - 1:     # step 8 only for the output (see the header)
            if stale:
                nf, na, L, W, tent, cap = rebuild(X, U, P, ids, gh, Xt, Ut, Pt, idt, cell,
                                                  hist, bsum, fstart, wstart, Xb, cf, gf, ci,
                                                  nw, nf, pos, vel, prs, typ, L, W, lw, lm,
                                                  cap, whist, tstart, tent, act, pst)
                nreb += 1
                stale = False
            coll_pres(X, U, U2, P, W, cf, nw, nf, L, lw, lm, cap, 0)
            pressure_walls(P, W, cf, nww, tstart, tent, act, na)
    return nf, na, nreb, stale, L, W, tent, cap


KERNELS = (wall_density, sort_fluid, build_lists, wall_lists, calc_visc, move, coll_pres,
           pressure_walls, gradient, rebuild, run_steps)
