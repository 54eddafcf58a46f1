"""The numba-cuda kernels of `numba-cuda` (gpu_solver.py launches them), one thread per
particle: the cell lists of width re by a counting sort on the GPU (atomic counts, a
one-block prefix sum, atomic scatter, each cell sorted by particle index, so the neighbour
order equals the reference's), the gather in cell order, and one kernel per stage.

Scheme: docs/EMPS-SPEC.md section 2, in the order and with the arithmetic of the python
reference (impls/python/solver.py); fastmath off. Deviations from the spec: none in the
arithmetic; NVVM may contract a*b + c into fused multiply-adds, so float64 agrees with the
CPU to rounding, not bit for bit. 2D runs as 3D with y = 0.
"""

from __future__ import annotations

import math

import numba

from .compat import restore_numpy_aliases

restore_numpy_aliases()                 # before numba.cuda: numba-cuda 0.30 with numpy >= 2.5
from numba import cuda  # noqa: E402

from .common import (F_A1, F_A2, F_A3, F_DB, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_MAXX,  # noqa: E402
                     F_MAXY, F_MAXZ, F_MINX, F_MINY, F_MINZ, F_N0, F_ONE, F_RE, F_RE2,
                     F_RHOF, F_RHOW, F_RLIM2, F_ZERO, FLUID, GHOST, I_COLL, I_N, I_NB,
                     I_NBX, I_NBY, I_VISC, I_YD, WALL)

TPB = 128
SCAN_T = 1024
JIT = dict(cache=True, fastmath=False)


@cuda.jit(device=True, inline=True)
def _cell3(x, y, z, cf, ci):
    db = cf[F_DB]
    ix = int((x - cf[F_MINX]) / db) + 1
    iy = (int((y - cf[F_MINY]) / db) + 1) * ci[I_YD]
    iz = int((z - cf[F_MINZ]) / db) + 1
    return ix, iy, iz


@cuda.jit(device=True, inline=True)
def _rho(t, cf):
    return cf[F_RHOW] if t == WALL else cf[F_RHOF]


@cuda.jit(device=True, inline=True)
def _check(i, pos, vel, prs, typ, cf):
    x = pos[i, 0]
    y = pos[i, 1]
    z = pos[i, 2]
    if not (cf[F_MINX] <= x and x <= cf[F_MAXX] and cf[F_MINY] <= y and y <= cf[F_MAXY]
            and cf[F_MINZ] <= z and z <= cf[F_MAXZ]):
        typ[i] = GHOST
        vel[i, 0] = cf[F_ZERO]
        vel[i, 1] = cf[F_ZERO]
        vel[i, 2] = cf[F_ZERO]
        prs[i] = cf[F_ZERO]


@cuda.jit(device=True, inline=True)
def _particle(k, start, sidx, ci):
    i = -1
    if k < start[ci[I_NB]]:
        i = sidx[k]
    return i


# --- cell build ---------------------------------------------------------------
@cuda.jit(**JIT)
def k_cell(pos, typ, cf, ci, cell, slot, cnt):
    i = cuda.grid(1)
    if i < ci[I_N]:
        c = -1
        if typ[i] != GHOST:
            ix, iy, iz = _cell3(pos[i, 0], pos[i, 1], pos[i, 2], cf, ci)
            c = (iz * ci[I_NBY] + iy) * ci[I_NBX] + ix
            slot[i] = cuda.atomic.add(cnt, c, 1)
        cell[i] = c


@cuda.jit(**JIT)
def k_scan(cnt, start, ci):
    """Exclusive prefix sum of cnt into start (one block of SCAN_T threads)."""
    sh = cuda.shared.array(SCAN_T, numba.int32)
    t = cuda.threadIdx.x
    nb = ci[I_NB]
    per = (nb + SCAN_T - 1) // SCAN_T
    b0 = t * per
    b1 = min(b0 + per, nb)
    s = 0
    for b in range(b0, b1):
        s += cnt[b]
    sh[t] = s
    cuda.syncthreads()
    off = 1
    while off < SCAN_T:
        v = 0
        if t >= off:
            v = sh[t - off]
        cuda.syncthreads()
        sh[t] += v
        cuda.syncthreads()
        off *= 2
    e = sh[t] - s
    for b in range(b0, b1):
        start[b] = e
        e += cnt[b]
    if t == SCAN_T - 1:
        start[nb] = sh[t]


@cuda.jit(**JIT)
def k_scatter(cell, slot, start, sidx, ci):
    i = cuda.grid(1)
    if i < ci[I_N]:
        c = cell[i]
        if c >= 0:
            sidx[start[c] + slot[i]] = i


@cuda.jit(**JIT)
def k_sortcell(start, sidx, cnt, ci):
    b = cuda.grid(1)
    if b < ci[I_NB]:
        s0 = start[b]
        s1 = start[b + 1]
        for k in range(s0 + 1, s1):
            v = sidx[k]
            m = k - 1
            while m >= s0 and sidx[m] > v:
                sidx[m + 1] = sidx[m]
                m -= 1
            sidx[m + 1] = v
        cnt[b] = 0                      # ready for the next build


@cuda.jit(**JIT)
def k_gather(pos, start, sidx, spos, ci):
    k = cuda.grid(1)
    if k < start[ci[I_NB]]:
        j = sidx[k]
        spos[k, 0] = pos[j, 0]
        spos[k, 1] = pos[j, 1]
        spos[k, 2] = pos[j, 2]


# --- stages ---------------------------------------------------------------------
@cuda.jit(**JIT)
def k_visc(pos, vel, typ, acc, cf, ci, start, sidx, spos):
    i = _particle(cuda.grid(1), start, sidx, ci)
    if i < 0 or typ[i] != FLUID:
        return
    re = cf[F_RE]
    re2 = cf[F_RE2]
    one = cf[F_ONE]
    ax = cf[F_ZERO]
    ay = cf[F_ZERO]
    az = cf[F_ZERO]
    if ci[I_VISC] != 0:
        nbx = ci[I_NBX]
        nby = ci[I_NBY]
        yd = ci[I_YD]
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ui = vel[i, 0]
        vi = vel[i, 1]
        wi = vel[i, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        for jz in range(iz - 1, iz + 2):
            for jy in range(iy - yd, iy + yd + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(start[row - 1], start[row + 2]):
                    j = sidx[kk]
                    if j != i:
                        dx = spos[kk, 0] - xi
                        dy = spos[kk, 1] - yi
                        dz = spos[kk, 2] - zi
                        r2 = dx * dx + dy * dy + dz * dz
                        if r2 < re2:
                            w = re / math.sqrt(r2) - one
                            ax += (vel[j, 0] - ui) * w
                            ay += (vel[j, 1] - vi) * w
                            az += (vel[j, 2] - wi) * w
    A1 = cf[F_A1]
    acc[i, 0] = ax * A1 + cf[F_GX]
    acc[i, 1] = ay * A1 + cf[F_GY]
    acc[i, 2] = az * A1 + cf[F_GZ]


@cuda.jit(**JIT)
def k_pred(pos, vel, prs, typ, acc, cf, ci):
    i = cuda.grid(1)
    if i < ci[I_N] and typ[i] == FLUID:
        dt = cf[F_DT]
        for a in range(3):
            u = vel[i, a] + acc[i, a] * dt
            vel[i, a] = u
            pos[i, a] = pos[i, a] + u * dt
        _check(i, pos, vel, prs, typ, cf)


@cuda.jit(**JIT)
def k_coll(pos, vel, vel2, typ, cf, ci, start, sidx, spos):
    i = _particle(cuda.grid(1), start, sidx, ci)
    if i < 0 or typ[i] != FLUID:
        return
    re2 = cf[F_RE2]
    rlim2 = cf[F_RLIM2]
    e1 = cf[F_E1]
    zero = cf[F_ZERO]
    mi = cf[F_RHOF]
    nbx = ci[I_NBX]
    nby = ci[I_NBY]
    yd = ci[I_YD]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ui = vel[i, 0]
    vi = vel[i, 1]
    wi = vel[i, 2]
    nu = ui
    nv = vi
    nw = wi
    ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
    for jz in range(iz - 1, iz + 2):
        for jy in range(iy - yd, iy + yd + 1):
            row = (jz * nby + jy) * nbx + ix
            for kk in range(start[row - 1], start[row + 2]):
                j = sidx[kk]
                if j != i:
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2 and r2 < rlim2:
                        s = (ui - vel[j, 0]) * dx + (vi - vel[j, 1]) * dy + (wi - vel[j, 2]) * dz
                        if s > zero:
                            mj = _rho(typ[j], cf)
                            f = s * e1 * mj / (mi + mj) / r2
                            nu -= dx * f
                            nv -= dy * f
                            nw -= dz * f
    vel2[i, 0] = nu
    vel2[i, 1] = nv
    vel2[i, 2] = nw


@cuda.jit(**JIT)
def k_coll_back(vel, vel2, typ, ci):
    i = cuda.grid(1)
    if i < ci[I_N] and typ[i] == FLUID:
        vel[i, 0] = vel2[i, 0]
        vel[i, 1] = vel2[i, 1]
        vel[i, 2] = vel2[i, 2]


@cuda.jit(**JIT)
def k_pres(pos, prs, typ, cf, ci, start, sidx, spos):
    i = _particle(cuda.grid(1), start, sidx, ci)
    if i < 0:
        return
    re = cf[F_RE]
    re2 = cf[F_RE2]
    one = cf[F_ONE]
    n0 = cf[F_N0]
    nbx = ci[I_NBX]
    nby = ci[I_NBY]
    yd = ci[I_YD]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
    ni = cf[F_ZERO]
    for jz in range(iz - 1, iz + 2):
        for jy in range(iy - yd, iy + yd + 1):
            row = (jz * nby + jy) * nbx + ix
            for kk in range(start[row - 1], start[row + 2]):
                if sidx[kk] != i:
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2:
                        ni += re / math.sqrt(r2) - one
    p = cf[F_ZERO]
    if ni > n0:
        p = _rho(typ[i], cf) * cf[F_A2] * (ni - n0)
    prs[i] = p


@cuda.jit(**JIT)
def k_grad(pos, prs, typ, acc, cf, ci, start, sidx, spos):
    i = _particle(cuda.grid(1), start, sidx, ci)
    if i < 0 or typ[i] != FLUID:
        return
    re = cf[F_RE]
    re2 = cf[F_RE2]
    one = cf[F_ONE]
    nbx = ci[I_NBX]
    nby = ci[I_NBY]
    yd = ci[I_YD]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
    ph = prs[i]
    for jz in range(iz - 1, iz + 2):
        for jy in range(iy - yd, iy + yd + 1):
            row = (jz * nby + jy) * nbx + ix
            for kk in range(start[row - 1], start[row + 2]):
                j = sidx[kk]
                if j != i:
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2 and prs[j] < ph:
                        ph = prs[j]
    ax = cf[F_ZERO]
    ay = cf[F_ZERO]
    az = cf[F_ZERO]
    for jz in range(iz - 1, iz + 2):
        for jy in range(iy - yd, iy + yd + 1):
            row = (jz * nby + jy) * nbx + ix
            for kk in range(start[row - 1], start[row + 2]):
                j = sidx[kk]
                if j != i:
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2:
                        f = (prs[j] - ph) / r2 * (re / math.sqrt(r2) - one)
                        ax += dx * f
                        ay += dy * f
                        az += dz * f
    kf = cf[F_A3] / cf[F_RHOF]
    acc[i, 0] = ax * kf
    acc[i, 1] = ay * kf
    acc[i, 2] = az * kf


@cuda.jit(**JIT)
def k_corr(pos, vel, prs, typ, acc, cf, ci):
    i = cuda.grid(1)
    if i < ci[I_N] and typ[i] == FLUID:
        dt = cf[F_DT]
        dt2 = cf[F_DT2]
        for a in range(3):
            vel[i, a] = vel[i, a] + acc[i, a] * dt
            pos[i, a] = pos[i, a] + acc[i, a] * dt2
        _check(i, pos, vel, prs, typ, cf)


KERNELS = (k_cell, k_scan, k_scatter, k_sortcell, k_gather, k_visc, k_pred, k_coll,
           k_coll_back, k_pres, k_grad, k_corr)
