"""The @njit kernels of `numba`'s neighbour lists (kernels.py runs the steps): the cell of
a position, the walls' constant density, the parallel counting sort of the fluid into
cells, the Verlet lists within re + skin, the walls' lists, and the adaptive skin.

Scheme: docs/EMPS-SPEC.md section 2 (the lists only choose candidates: every use tests
r < re exactly); solver.py's header describes the design. Deviations: none; 2D runs as 3D
with y = 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .common import F_ONE, F_RE, F_RE2, F_ZERO, GHOST, I_NB, I_NBX, I_NBY, I_NBZ, I_YD

# error_model numpy: a division by zero gives IEEE inf / nan as in the native codes (the
# python model tests for zero before each division, which also keeps loops from vectorising)
OPT = dict(cache=True, fastmath=False, nogil=True, error_model="numpy")
CAP_GROW = 16                  # list stride growth after an overflow
# extra slots beyond common.py's vectors
F_RL2, F_SKIN = 24, 25         # (list radius)^2, the skin now (m)
I_M, I_ALWAYS = 8, 9           # cells per re + the grid's skin; 1: rebuild after every update
# the skin's state (float64 vector sk): d1 + d2 at the last position update, position
# updates since the last rebuild, the target steps between rebuilds (0: fixed skin), the
# skin's range (m), re (m), the list radius' relative margin, the rebuild's cost in
# exact-list passes (0: the N x rate rule; impls/skin.py) and the dimension
SK_DSUM, SK_UPD, SK_N, SK_MIN, SK_MAX, SK_RE, SK_MARGIN, SK_COST, SK_DIM = range(9)
N_SK = 9
# float64 grid vector: lower corner of the grid and 1 / cell width
G_X, G_Y, G_Z, G_INV = range(4)


@njit(inline="always", **OPT)
def cell3(x, y, z, gf, ci):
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
def sep(xi, yi, zi, p, k):
    """x_k - x_i and its squared length (the same operations everywhere, so a pair's
    r^2 is bit for bit the same in every pass and in both directions)."""
    dx = p[k, 0] - xi
    dy = p[k, 1] - yi
    dz = p[k, 2] - zi
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


@njit(parallel=True, **OPT)
def wall_density(X, cf, gf, ci, wstart, nw, nww):
    """Once at load: each wall's wall-wall number density (radius re, exact)."""
    re, re2, one, zero = cf[F_RE], cf[F_RE2], cf[F_ONE], cf[F_ZERO]
    nbx, nby, ydm, M = ci[I_NBX], ci[I_NBY], ci[I_YD] * ci[I_M], ci[I_M]
    for k in prange(nw):
        xi, yi, zi = X[k, 0], X[k, 1], X[k, 2]
        ix, iy, iz = cell3(xi, yi, zi, gf, ci)
        ni = zero
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for j in range(wstart[row - M], wstart[row + M + 1]):
                    if j == k:
                        continue
                    dx, dy, dz, r2 = sep(xi, yi, zi, X, j)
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
                ix, iy, iz = cell3(X[s, 0], X[s, 1], X[s, 2], gf, ci)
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
    largest count (> cap: grow and redo). The compaction has no data-dependent branch:
    every examined slot is written at the next free entry, which only a kept one takes."""
    rl2 = cf[F_RL2]
    nbx, nby, ydm, M = ci[I_NBX], ci[I_NBY], ci[I_YD] * ci[I_M], ci[I_M]
    for k in prange(nf):
        s = nw + k
        xi, yi, zi = X[s, 0], X[s, 1], X[s, 2]
        Xb[s, 0] = xi
        Xb[s, 1] = yi
        Xb[s, 2] = zi
        ix, iy, iz = cell3(xi, yi, zi, gf, ci)
        base = k * cap
        m = 0
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for j in range(wstart[row - M], wstart[row + M + 1]):
                    dx, dy, dz, r2 = sep(xi, yi, zi, X, j)
                    if m < cap:        # written always, kept when within the radius
                        L[base + m] = j
                    m += 1 if r2 < rl2 else 0
        lw[k] = m
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for j in range(fstart[row - M], fstart[row + M + 1]):
                    dx, dy, dz, r2 = sep(xi, yi, zi, X, j)
                    if m < cap:
                        L[base + m] = j
                    m += 1 if (r2 < rl2) & (j != s) else 0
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


@njit(**OPT)
def adapt_skin(cf, ci, sk):
    """At a rebuild, with the adaptive skin on (sk[SK_N] = N > 0): the skin for the next
    lists from rate = (d1 + d2) at the last position update over the steps since the last
    rebuild (two position updates a step): the balanced skin of impls/skin.py when
    sk[SK_COST] > 0, else N * rate, clamped to [skin_min, skin_max]; the first lists (no
    update yet) keep the initial skin. Then the count restarts."""
    if sk[SK_N] > 0.0 and sk[SK_UPD] > 0.0:
        rate = sk[SK_DSUM] / (0.5 * sk[SK_UPD])
        want = sk[SK_N] * rate
        b = sk[SK_COST] * rate
        if sk[SK_COST] > 0.0:
            want = 0.0
            if b > 0.0:
                d = sk[SK_DIM]
                q = (d - 1.0) * b
                want = (np.sqrt(q * q + 8.0 * d * b * sk[SK_RE]) - q) / (4.0 * d)
        skin = min(max(want, sk[SK_MIN]), sk[SK_MAX])
        rl = (sk[SK_RE] + skin) * (1.0 + sk[SK_MARGIN])
        cf[F_SKIN] = skin
        cf[F_RL2] = rl * rl
        ci[I_ALWAYS] = 1 if skin == 0.0 else 0
    sk[SK_UPD] = 0.0


