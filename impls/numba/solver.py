"""`numba`: EMPS with Numba @njit(parallel=True, cache=True), prange over particles.

Scheme: docs/EMPS-SPEC.md section 2, steps 1-8 in order; fastmath off.
float32: the state, the parameters and every literal are float32 (literals come
from the parameter vector, so nothing promotes to float64).

Speed devices (none changes the numerics beyond the summation order of the
neighbour sums; the neighbour set is exactly the spec's):
- memory order: walls first, sorted by cell once at load (walls never move
  and never become ghosts), then the live fluid, renumbered along the cells at
  every rebuild; positions, velocities and pressures live in that slot order
  (the harness order is restored in state());
- neighbour (Verlet) lists with a skin: every fluid particle keeps the list of
  candidates within re + skin (options.extra['skin'], in units of l0, default
  SKIN_DEFAULT), walls first, then fluid (a partition: the collision's mass of
  j and the wall / fluid split need no type branch). The list is rebuilt when
  the largest fluid displacement since the build exceeds half the skin
  (rebuild when 2 max|x - x_build| > skin, checked after the predictor and
  after the corrector), when a particle became a ghost, and at load; skin = 0
  rebuilds after every position update (the old behaviour). Every use tests
  r < re exactly (r^2 < re^2, the reference's arithmetic), so only the order
  of the sums changes. The list radius and the cell width carry a relative
  margin of 1e-5 above re + skin (rounding of the displacement check);
- a rebuild is parallel: counting sort of the fluid into cells of width
  (re + skin) / M (options.extra['cells_per_re'] = M, default 2) by per-thread
  histograms and a blocked prefix sum (stable: ascending slot within a cell,
  the same for every thread count), then the lists (prange over the fluid,
  (2M+1)^(d-1) rows of 2M+1 cells), then the walls' lists by transposing the
  wall part of the fluid lists (again per-thread histograms, so each wall's
  entries are in ascending fluid order);
- wall pressure: each wall's wall-wall number density is constant, summed once
  at load; a wall near fluid adds the weights w_ij that the fluid pressure
  pass stored for its pairs (w_ij = w_ji bit for bit); the other walls keep
  the constant pressure;
- list entries are unsigned 32-bit slot numbers (an unsigned index needs no
  negative-index wraparound test: about 8 % per step on dam_break_3d);
- collision and pressure at the predicted positions are one pass (it stores
  the weights for the gradient and the walls); the gradient pass also applies
  the corrector's u += a dt;
- step 8 (the end-of-step pressure) is computed only after the last step of an
  advance(n) call: the next step recomputes the pressure (step 5) before
  anything reads it, so the output is the same with one pressure pass less.
One jitted driver runs n steps without returning to Python (phase timing,
options.extra['phase_timing'], drives the same kernels from Python instead).

Threading: numba's default layer (omp here) unless NUMBA_THREADING_LAYER or
options.extra['threading_layer'] (e.g. 'workqueue') says otherwise; only the
first parallel region of a process fixes it, info() says which one ran. On an
oversubscribed machine the omp layer's spinning barriers can make 2 threads
slower than 1; workqueue degrades less. Results are bit for bit the same for
every thread count (every sum runs serially per particle in list order).

Deviations from the spec: none in the arithmetic (sums in another order than
the python reference: float64 agrees with it to rounding); 2D runs as 3D with
y = 0.
"""

from __future__ import annotations

import math
import os
import time

import numba
import numpy as np
from numba import njit, prange

from impls.base import Options, Params, Solver, State

from .common import (F_A1, F_A2, F_A3, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_MAXX,
                     F_MAXY, F_MAXZ, F_MINX, F_MINY, F_MINZ, F_N0, F_ONE, F_RE, F_RE2,
                     F_RHOF, F_RHOW, F_RLIM2, F_ZERO, FLUID, GHOST, I_COLL, I_NB,
                     I_NBX, I_NBY, I_NBZ, I_VISC, I_YD, WALL, Geometry, from3,
                     param_vectors, to3)

OPT = dict(cache=True, fastmath=False, nogil=True)
CAP0 = {2: 20, 3: 64}          # first list stride (a lattice has 12 / 32 within re)
CAP_GROW = 16
SKIN_DEFAULT = 0.1             # in l0
SKIN_MAX = 2.0
MARGIN = 1e-5                  # relative margin of the list radius and the cell width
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
PHASES = ("neighbour_build", "viscosity_predictor", "collision_pressure", "wall_pressure",
          "gradient_corrector")


def _cache_stats():
    hits = misses = 0
    for k in KERNELS:
        hits += sum(k.stats.cache_hits.values())
        misses += sum(k.stats.cache_misses.values())
    return hits, misses


def _number_option(extra: dict, key: str, default, lo: float, hi: float):
    v = extra.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not lo <= v <= hi:
        raise ValueError(f"options.extra.{key} = {v!r}: allowed numbers {lo:g} to {hi:g}")
    return float(v)


class NumbaSolver(Solver):
    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        if options.precision not in ("f64", "f32"):
            raise ValueError(f"precision '{options.precision}': allowed f64, f32")
        self.fp = np.float64 if options.precision == "f64" else np.float32
        self.geo = Geometry(params)
        self.phase_timing = bool(options.extra.get("phase_timing", False))
        req = max(1, int(options.threads or 1))
        self.threads = min(req, numba.config.NUMBA_NUM_THREADS)
        self.threads_requested = req
        layer = options.extra.get("threading_layer")
        if layer:   # effective only before the first parallel region of the process
            numba.config.THREADING_LAYER = str(layer)
        M = options.extra.get("cells_per_re", 2)
        if not isinstance(M, int) or isinstance(M, bool) or not 1 <= M <= 4:
            raise ValueError(f"options.extra.cells_per_re = {M!r}: allowed integers 1 to 4")
        self.cells_per_re = M
        self.skin = _number_option(options.extra, "skin", SKIN_DEFAULT, 0.0, SKIN_MAX)
        self._times = {k: 0.0 for k in PHASES}
        self._prepare_s = None
        self._cache = None
        self._grown = 0
        self.ws = None

    # --- set-up ------------------------------------------------------------------
    def load(self, state: State) -> None:
        d, fp, p = self.params.dim, self.fp, self.params
        pos = to3(state.pos, d, fp)
        vel = to3(state.vel, d, fp)
        typ = np.ascontiguousarray(state.types, dtype=np.int8)
        prs = np.ascontiguousarray(state.prs, dtype=fp)
        prs[typ == GHOST] = 0.0
        n = pos.shape[0]
        self.n = n
        cf, ci, gf, nb = self._grid(pos, typ, fp)
        walls = np.nonzero(typ == WALL)[0]
        fluid = np.nonzero(typ == FLUID)[0]
        # walls sorted by cell once (static), fluid after them in harness order
        wc = self._cells_np(pos[walls], gf, ci)
        walls = walls[np.argsort(wc, kind="stable")]
        wc = np.sort(wc, kind="stable")
        nw, nf = len(walls), len(fluid)
        ns = max(nw + nf, 1)
        order = np.concatenate([walls, fluid]).astype(np.int64)
        X = np.zeros((ns, 3), fp)
        U = np.zeros((ns, 3), fp)
        P = np.zeros(ns, fp)
        X[:nw + nf], U[:nw + nf], P[:nw + nf] = pos[order], vel[order], prs[order]
        ids = np.zeros(ns, np.int64)
        ids[:nw + nf] = order
        wstart = np.zeros(nb + 1, np.int64)
        np.cumsum(np.bincount(wc, minlength=nb), out=wstart[1:])
        nww = np.zeros(max(nw, 1), fp)
        wall_density(X, cf, gf, ci, wstart, nw, nww)
        A2, n0 = fp(p.A2), fp(p.n0)
        pst = np.where(nww > n0, fp(p.rho_wall) * A2 * (nww - n0), fp(0)).astype(fp)
        T = max(1, self.threads)
        nfc = max(nf, 1)
        cap = CAP0[3 if d == 3 else 2]
        self.ws = dict(
            nf=nf, na=0, nreb=0, stale=True, X=X, U=U, U2=U.copy(), P=P,
            A=np.zeros((ns, 3), fp), ids=ids, gh=np.zeros(ns, np.int8),
            Xt=np.zeros((ns, 3), fp), Ut=np.zeros((ns, 3), fp), Pt=np.zeros(ns, fp),
            idt=np.zeros(ns, np.int64), cell=np.zeros(ns, np.int64),
            hist=np.zeros((T, nb), np.int32), bsum=np.zeros(max(4 * T, 16), np.int64),
            fstart=np.zeros(nb + 1, np.int64), wstart=wstart, Xb=X.copy(), cf=cf, gf=gf,
            ci=ci, nw=nw, pos=pos, vel=vel, prs=prs, typ=typ,
            L=np.zeros(nfc * cap, np.uint32), W=np.zeros(nfc * cap, fp),
            lw=np.zeros(nfc, np.int64), lm=np.zeros(nfc, np.int64), cap=cap,
            whist=np.zeros((T, max(nw, 1)), np.int32), tstart=np.zeros(max(nw, 1) + 1, np.int64),
            tent=np.zeros(nfc * cap, np.uint32), act=np.zeros(max(nw, 1), np.int64), pst=pst,
            nww=nww, part=np.zeros((T, 2), fp))
        self._times = {k: 0.0 for k in PHASES}

    ARGS = ("X", "U", "U2", "P", "A", "ids", "gh", "Xt", "Ut", "Pt", "idt", "cell", "hist",
            "bsum", "fstart", "wstart", "Xb", "cf", "gf", "ci", "nw", "pos", "vel", "prs",
            "typ", "L", "W", "lw", "lm", "cap", "whist", "tstart", "tent", "act", "pst", "nww",
            "part")

    def _grid(self, pos, typ, fp):
        """Parameter vectors; cells of width (re + skin)(1 + MARGIN)^2 / M over the domain
        and every loaded non-ghost particle, M spare cells on each side."""
        p, g, M = self.params, self.geo, self.cells_per_re
        cf, ci = param_vectors(p, g, pos.shape[0], np.float64)
        rl = (p.re + self.skin * p.l0) * (1.0 + MARGIN)
        db = rl / M * (1.0 + MARGIN)
        live = (typ != GHOST) & np.isfinite(pos).all(axis=1)
        lo = np.array(g.dmin, float)
        hi = np.array(g.dmax, float)
        if live.any():
            lo = np.minimum(lo, pos[live].astype(np.float64).min(axis=0))
            hi = np.maximum(hi, pos[live].astype(np.float64).max(axis=0))
        d3 = p.dim == 3
        nbx = int((hi[0] - lo[0]) / db) + 2 * M + 1
        nby = int((hi[1] - lo[1]) / db) + 2 * M + 1 if d3 else 1
        nbz = int((hi[2] - lo[2]) / db) + 2 * M + 1
        ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = nbx, nby, nbz, nbx * nby * nbz
        ci = np.concatenate([ci, np.array([M, 1 if self.skin == 0 else 0], dtype=ci.dtype)])
        cf = np.concatenate([cf, np.array([rl * rl, (0.5 * self.skin * p.l0) ** 2])]).astype(fp)
        gf = np.array([lo[0], lo[1] if d3 else 0.0, lo[2], 1.0 / db], dtype=np.float64)
        self.cells = (nbx, nby, nbz)
        self.cell_width = db
        return cf, ci, gf, nbx * nby * nbz

    @staticmethod
    def _cells_np(x, gf, ci):
        M = int(ci[I_M])
        c = []
        for a, n in ((0, ci[I_NBX]), (1, ci[I_NBY]), (2, ci[I_NBZ])):
            v = np.floor((x[:, a].astype(np.float64) - gf[a]) * gf[G_INV]).astype(np.int64)
            c.append(np.clip(v + M, M, int(n) - 1 - M))
        c[1] = c[1] * int(ci[I_YD])
        return (c[2] * int(ci[I_NBY]) + c[1]) * int(ci[I_NBX]) + c[0]

    # --- stepping ------------------------------------------------------------------
    def _run(self, ws, nsteps):
        out = run_steps(int(nsteps), ws["stale"], ws["nf"], ws["na"], ws["nreb"],
                        *[ws[k] for k in self.ARGS])
        nf, na, nreb, stale, L, W, tent, cap = out
        self._keep(ws, nf, na, nreb, stale, L, W, tent, cap)

    def _keep(self, ws, nf, na, nreb, stale, L, W, tent, cap):
        if int(cap) != ws["cap"]:
            self._grown += 1
        ws.update(nf=int(nf), na=int(na), nreb=int(nreb), stale=bool(stale), L=L, W=W,
                  tent=tent, cap=int(cap))

    def _rebuild(self, ws):
        a = [ws[k] for k in ("X", "U", "P", "ids", "gh", "Xt", "Ut", "Pt", "idt", "cell",
                             "hist", "bsum", "fstart", "wstart", "Xb", "cf", "gf", "ci", "nw")]
        nf, na, L, W, tent, cap = rebuild(*a, ws["nf"], ws["pos"], ws["vel"], ws["prs"],
                                          ws["typ"], ws["L"], ws["W"], ws["lw"], ws["lm"],
                                          ws["cap"], ws["whist"], ws["tstart"], ws["tent"],
                                          ws["act"], ws["pst"])
        self._keep(ws, nf, na, ws["nreb"] + 1, False, L, W, tent, cap)

    def _staged(self, ws, nsteps, t):
        """The driver's steps from Python, each phase timed (the same kernels)."""
        pc = time.perf_counter
        w = ws
        for step in range(int(nsteps)):
            t0 = pc()
            if w["stale"]:
                self._rebuild(w)
            t1 = pc()
            calc_visc(w["X"], w["U"], w["A"], w["cf"], w["nw"], w["nf"], w["L"], w["lw"],
                      w["lm"], w["cap"], w["ci"][I_VISC])
            need = move(w["X"], w["U"], w["P"], w["A"], w["Xb"], w["gh"], w["cf"], w["ci"],
                        w["nw"], w["nf"], w["part"], False)
            t2 = pc()
            if need:
                self._rebuild(w)
            t3 = pc()
            coll_pres(w["X"], w["U"], w["U2"], w["P"], w["W"], w["cf"], w["nw"], w["nf"],
                      w["L"], w["lw"], w["lm"], w["cap"], w["ci"][I_COLL])
            t3w = pc()
            pressure_walls(w["P"], w["W"], w["cf"], w["nww"], w["tstart"], w["tent"],
                           w["act"], w["na"])
            t4 = pc()
            gradient(w["X"], w["U"], w["U2"], w["P"], w["A"], w["W"], w["cf"], w["nw"],
                     w["nf"], w["L"], w["lm"], w["cap"])
            w["stale"] = bool(move(w["X"], w["U"], w["P"], w["A"], w["Xb"], w["gh"], w["cf"],
                                   w["ci"], w["nw"], w["nf"], w["part"], True))
            t5 = pc()
            t6 = t6w = t7 = t5
            if step == nsteps - 1:
                if w["stale"]:
                    self._rebuild(w)
                t6 = pc()
                coll_pres(w["X"], w["U"], w["U2"], w["P"], w["W"], w["cf"], w["nw"], w["nf"],
                          w["L"], w["lw"], w["lm"], w["cap"], 0)
                t6w = pc()
                pressure_walls(w["P"], w["W"], w["cf"], w["nww"], w["tstart"], w["tent"],
                               w["act"], w["na"])
                t7 = pc()
            t["neighbour_build"] += (t1 - t0) + (t3 - t2) + (t6 - t5)
            t["viscosity_predictor"] += t2 - t1
            t["collision_pressure"] += (t3w - t3) + (t6w - t6)
            t["wall_pressure"] += (t4 - t3w) + (t7 - t6w)
            t["gradient_corrector"] += t5 - t4

    def prepare(self) -> None:
        """JIT (or load from Numba's cache) every kernel by one step on copies."""
        h0, m0 = _cache_stats()
        t0 = time.perf_counter()
        numba.set_num_threads(self.threads)
        ws = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.ws.items()}
        grown = self._grown
        self._run(ws, 1)
        if self.phase_timing:
            self._staged(ws, 1, {k: 0.0 for k in PHASES})
        self._grown = grown
        self._prepare_s = time.perf_counter() - t0
        h1, m1 = _cache_stats()
        self._cache = {"hits": h1 - h0, "misses": m1 - m0}

    def advance(self, nsteps: int) -> None:
        numba.set_num_threads(self.threads)
        if self.phase_timing:
            self._staged(self.ws, int(nsteps), self._times)
        else:
            self._run(self.ws, int(nsteps))

    def state(self) -> State:
        w = self.ws
        d, nw, nf = self.params.dim, w["nw"], w["nf"]
        pos, vel, prs, typ = w["pos"].copy(), w["vel"].copy(), w["prs"].copy(), w["typ"].copy()
        ids = w["ids"]
        prs[ids[:nw]] = w["P"][:nw]
        f = ids[nw:nw + nf]
        pos[f] = w["X"][nw:nw + nf]
        vel[f] = w["U"][nw:nw + nf]
        prs[f] = w["P"][nw:nw + nf]
        typ[f] = FLUID
        g = w["gh"][nw:nw + nf] != 0      # flagged between a move and a rebuild only
        typ[f[g]] = GHOST
        return State(pos=from3(pos, d), vel=from3(vel, d),
                     prs=np.asarray(prs, dtype=np.float64).copy(),
                     types=typ.astype(np.int8).copy())

    def phase_times(self) -> dict:
        return dict(self._times) if self.phase_timing else {}

    def info(self) -> dict:
        try:
            layer = numba.threading_layer()
        except ValueError:
            layer = None
        cache = self._cache
        w = self.ws or {}
        return {
            "numba": numba.__version__,
            "precision": self.options.precision,
            "threads": self.threads,
            "threads_requested": self.threads_requested,
            "threading_layer": layer,
            "fastmath": False,
            "variant": ("slot order (walls static first, fluid renumbered along cells), "
                        "neighbour lists with a skin, parallel counting-sort rebuilds, "
                        "prange over the fluid"),
            "skin_l0": self.skin,
            "rebuild_rule": ("after every position update" if self.skin == 0 else
                             "2 max displacement > skin, a new ghost, or load"),
            "rebuilds": w.get("nreb"),
            "neighbour_list_stride": w.get("cap"),
            "neighbour_list_grown": self._grown,
            "prepare_s": self._prepare_s,
            "cache_warm": None if cache is None else cache["misses"] == 0,
            "cache_warm_rule": "Numba dispatcher stats: warm when every kernel signature was "
                               "loaded from the on-disk cache (misses == 0; hits == 0 as well: already compiled in this process)",
            "cache_stats": cache,
            "cache_dir": numba.config.CACHE_DIR or os.path.join(os.path.dirname(__file__), "__pycache__"),
            "cells": list(self.cells),
            "cell_width_m": self.cell_width,
            "cells_per_re": self.cells_per_re,
            "phase_timing": self.phase_timing,
        }
