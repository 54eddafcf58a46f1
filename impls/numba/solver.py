"""`numba`: EMPS with Numba @njit(parallel=True, cache=True), prange over particles.

Scheme: ../shared/EMPS-SPEC.md section 2, steps 1-8 in order; fastmath off.
float32: the state, the parameters and every literal are float32 (literals come
from the parameter vector, so nothing promotes to float64).

Speed devices, the same as the tuned C++ (impls/cpp/src/emps_tuned.hpp); none
changes the numerics beyond the summation order of the neighbour sums:
- cells of width re / M (options.extra['cells_per_re'] = M, default 2, as the
  tuned C++: a particle scans (2M+1)^2 rows of 2M+1 cells in 3D, 2M+1 rows in
  2D, 42 % fewer candidates than the 27 cells of width re; M = 1 is the
  reference's grid);
- walls never move and never become ghosts, so they are sorted into cells
  once, at load, and each wall's wall-wall number density is summed
  once then; a wall's pressure is that constant plus the weights of the fluid
  within its stencil, found through the fluid cells only;
- the fluid is re-sorted into its own cells (serial, stable counting sort, so
  ascending index within a cell) after every position update; each row of the
  stencil is one contiguous range of wall slots and one of fluid slots (walls
  first, then fluid, row by row: that is the summation order);
- one neighbour list (j, w) per fluid particle at the predicted positions,
  built once after the predictor and reused by collision, pressure (step 5) and
  both gradient passes; r_ij and r^2 are recomputed there by the same
  operations, so they are bit for bit those of the build. Its stride (slots per
  particle) starts at 48 (2D: 16) and grows when a compressed region needs more;
- the neighbour stages loop over the fluid in cell order (memory locality);
- step 8 (the end-of-step pressure) is computed only after the last step of an
  advance(n) call: the next step recomputes the pressure (step 5) before
  anything reads it, so the output is the same with one pressure pass less.
One jitted driver runs n steps without returning to Python (phase timing,
options.extra['phase_timing'], drives the same kernels from Python instead).

Threading: numba's default layer (omp here) unless NUMBA_THREADING_LAYER or
options.extra['threading_layer'] (e.g. 'workqueue') says otherwise; only the
first parallel region of a process fixes it, info() says which one ran. On an
oversubscribed machine the omp layer's spinning barriers can make 2 threads
slower than 1; workqueue degrades less.

Deviations from the spec: none in the arithmetic (sums in another order than
the python reference: float64 agrees with it to rounding, 1e-15 m after a step);
2D runs as 3D with y = 0.
"""

from __future__ import annotations

import os
import time

import numba
import numpy as np
from numba import njit, prange

from impls.base import Options, Params, Solver, State

from .common import (F_A1, F_A2, F_A3, F_DB, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_MAXX,
                     F_MAXY, F_MAXZ, F_MINX, F_MINY, F_MINZ, F_N0, F_ONE, F_RE, F_RE2,
                     F_RHOF, F_RHOW, F_RLIM2, F_ZERO, FLUID, GHOST, I_COLL, I_N, I_NB,
                     I_NBX, I_NBY, I_NBZ, I_VISC, I_YD, WALL, Geometry, from3,
                     param_vectors, to3)

OPT = dict(cache=True, fastmath=False, nogil=True)
CAP0 = {2: 16, 3: 48}          # first neighbour-list stride (a lattice has 12 / 32)
CAP_GROW = 16
I_M = 8                        # extra integer slot: cells per re (common.py has 0..7)


@njit(inline="always", **OPT)
def _cell3(x, y, z, cf, ci):
    db = cf[F_DB]
    m = ci[I_M]
    ix = int((x - cf[F_MINX]) / db) + m
    iy = (int((y - cf[F_MINY]) / db) + m) * ci[I_YD]
    iz = int((z - cf[F_MINZ]) / db) + m
    return ix, iy, iz


@njit(inline="always", **OPT)
def _sep(xi, yi, zi, p, k):
    """x_k - x_i and its squared length (the same operations everywhere, so a list
    entry's r^2 is bit for bit that of the walk that built it)."""
    dx = p[k, 0] - xi
    dy = p[k, 1] - yi
    dz = p[k, 2] - zi
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


@njit(inline="always", **OPT)
def _rho(t, cf):
    return cf[F_RHOW] if t == WALL else cf[F_RHOF]


@njit(inline="always", **OPT)
def _check(i, pos, vel, prs, typ, cf):
    x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
    if not (cf[F_MINX] <= x <= cf[F_MAXX] and cf[F_MINY] <= y <= cf[F_MAXY]
            and cf[F_MINZ] <= z <= cf[F_MAXZ]):
        typ[i] = GHOST
        vel[i, 0] = cf[F_ZERO]
        vel[i, 1] = cf[F_ZERO]
        vel[i, 2] = cf[F_ZERO]
        prs[i] = cf[F_ZERO]


@njit(**OPT)
def _sort_cells(pos, typ, kind, cf, ci, cell, cnt, start, idx, spos):
    """Serial, stable counting sort of the particles of type `kind` into cells;
    returns their count (cell holds each one's cell, -1 for the others)."""
    n = ci[I_N]
    nb = ci[I_NB]
    nbx = ci[I_NBX]
    nby = ci[I_NBY]
    for b in range(nb):
        cnt[b] = 0
    for i in range(n):
        if typ[i] == kind:
            ix, iy, iz = _cell3(pos[i, 0], pos[i, 1], pos[i, 2], cf, ci)
            c = (iz * nby + iy) * nbx + ix
            cell[i] = c
            cnt[c] += 1
        else:
            cell[i] = -1
    s = 0
    for b in range(nb):
        start[b] = s
        s += cnt[b]
        cnt[b] = start[b]          # cursor for the scatter
    start[nb] = s
    for i in range(n):             # ascending i: stable
        c = cell[i]
        if c >= 0:
            k = cnt[c]
            cnt[c] = k + 1
            idx[k] = i
            spos[k, 0] = pos[i, 0]
            spos[k, 1] = pos[i, 1]
            spos[k, 2] = pos[i, 2]
    return s


@njit(**OPT)
def build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos):
    """1. the live fluid into its cells (after every position update)."""
    return _sort_cells(pos, typ, FLUID, cf, ci, cell, cnt, fstart, fidx, fpos)


@njit(parallel=True, **OPT)
def wall_setup(pos, typ, cf, ci, cell, cnt, wstart, widx, wpos, nww):
    """Once at load: walls into cells, and each wall's wall-wall number density."""
    nw = _sort_cells(pos, typ, WALL, cf, ci, cell, cnt, wstart, widx, wpos)
    re, re2, one, zero = cf[F_RE], cf[F_RE2], cf[F_ONE], cf[F_ZERO]
    nbx, nby, yd, M = ci[I_NBX], ci[I_NBY], ci[I_YD], ci[I_M]
    ydm = yd * M
    for k in prange(nw):
        xi, yi, zi = wpos[k, 0], wpos[k, 1], wpos[k, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        ni = zero
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(wstart[row - M], wstart[row + M + 1]):
                    if kk == k:
                        continue
                    dx, dy, dz, r2 = _sep(xi, yi, zi, wpos, kk)
                    if r2 < re2:
                        ni += re / np.sqrt(r2) - one
        nww[k] = ni
    return nw


@njit(parallel=True, **OPT)
def calc_visc(pos, vel, acc, cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf):
    """2. a = A1 sum (u_j - u_i) w + g (fluid), by the cell walk."""
    re, re2, A1 = cf[F_RE], cf[F_RE2], cf[F_A1]
    one, zero = cf[F_ONE], cf[F_ZERO]
    gx, gy, gz = cf[F_GX], cf[F_GY], cf[F_GZ]
    nbx, nby, yd, visc, M = ci[I_NBX], ci[I_NBY], ci[I_YD], ci[I_VISC], ci[I_M]
    ydm = yd * M
    for k in prange(nf):
        i = fidx[k]
        ax = zero
        ay = zero
        az = zero
        if visc != 0:
            xi, yi, zi = fpos[k, 0], fpos[k, 1], fpos[k, 2]
            ui, vi, wi = vel[i, 0], vel[i, 1], vel[i, 2]
            ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
            for jz in range(iz - M, iz + M + 1):
                for jy in range(iy - ydm, iy + ydm + 1):
                    row = (jz * nby + jy) * nbx + ix
                    for kk in range(wstart[row - M], wstart[row + M + 1]):
                        dx, dy, dz, r2 = _sep(xi, yi, zi, wpos, kk)
                        if r2 < re2:
                            j = widx[kk]
                            w = re / np.sqrt(r2) - one
                            ax += (vel[j, 0] - ui) * w
                            ay += (vel[j, 1] - vi) * w
                            az += (vel[j, 2] - wi) * w
                    for kk in range(fstart[row - M], fstart[row + M + 1]):
                        if kk == k:
                            continue
                        dx, dy, dz, r2 = _sep(xi, yi, zi, fpos, kk)
                        if r2 < re2:
                            j = fidx[kk]
                            w = re / np.sqrt(r2) - one
                            ax += (vel[j, 0] - ui) * w
                            ay += (vel[j, 1] - vi) * w
                            az += (vel[j, 2] - wi) * w
        acc[i, 0] = ax * A1 + gx
        acc[i, 1] = ay * A1 + gy
        acc[i, 2] = az * A1 + gz


@njit(parallel=True, **OPT)
def predictor(pos, vel, prs, typ, acc, cf, fidx, nf):
    """3. u += a dt; x += u dt; domain check."""
    dt = cf[F_DT]
    for k in prange(nf):
        i = fidx[k]
        for a in range(3):
            vel[i, a] += acc[i, a] * dt
            pos[i, a] += vel[i, a] * dt
        _check(i, pos, vel, prs, typ, cf)


@njit(parallel=True, **OPT)
def build_list(cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf, nl_j, nl_w, nl_c, cap):
    """Neighbour list (j, w) of every fluid particle at the predicted positions (walls
    first, then fluid, row by row); returns the largest count (> cap: grow and redo)."""
    re, re2, one = cf[F_RE], cf[F_RE2], cf[F_ONE]
    nbx, nby, yd, M = ci[I_NBX], ci[I_NBY], ci[I_YD], ci[I_M]
    ydm = yd * M
    for k in prange(nf):
        xi, yi, zi = fpos[k, 0], fpos[k, 1], fpos[k, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        base = k * cap
        m = 0
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(wstart[row - M], wstart[row + M + 1]):
                    dx, dy, dz, r2 = _sep(xi, yi, zi, wpos, kk)
                    if r2 < re2:
                        if m < cap:
                            nl_j[base + m] = widx[kk]
                            nl_w[base + m] = re / np.sqrt(r2) - one
                        m += 1
                for kk in range(fstart[row - M], fstart[row + M + 1]):
                    if kk == k:
                        continue
                    dx, dy, dz, r2 = _sep(xi, yi, zi, fpos, kk)
                    if r2 < re2:
                        if m < cap:
                            nl_j[base + m] = fidx[kk]
                            nl_w[base + m] = re / np.sqrt(r2) - one
                        m += 1
        nl_c[k] = m
    mx = 0
    for k in range(nf):
        mx = max(mx, nl_c[k])
    return mx


@njit(parallel=True, **OPT)
def collision(pos, vel, vel2, typ, cf, fidx, nf, nl_j, nl_c, cap):
    """4. impulses from the old velocities (list), written back together."""
    rlim2, e1, zero = cf[F_RLIM2], cf[F_E1], cf[F_ZERO]
    mi = cf[F_RHOF]
    for k in prange(nf):
        i = fidx[k]
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ui, vi, wi = vel[i, 0], vel[i, 1], vel[i, 2]
        nu, nv, nw = ui, vi, wi
        base = k * cap
        for q in range(nl_c[k]):
            j = nl_j[base + q]
            dx, dy, dz, r2 = _sep(xi, yi, zi, pos, j)
            if r2 < rlim2:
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
    for k in prange(nf):
        i = fidx[k]
        vel[i, 0] = vel2[i, 0]
        vel[i, 1] = vel2[i, 1]
        vel[i, 2] = vel2[i, 2]


@njit(parallel=True, **OPT)
def pressure_list(prs, cf, fidx, nf, nl_w, nl_c, cap):
    """5. fluid pressure at the predicted positions, from the list."""
    A2, n0, zero = cf[F_A2], cf[F_N0], cf[F_ZERO]
    rf = cf[F_RHOF]
    for k in prange(nf):
        base = k * cap
        ni = zero
        for q in range(nl_c[k]):
            ni += nl_w[base + q]
        prs[fidx[k]] = rf * A2 * (ni - n0) if ni > n0 else zero


@njit(parallel=True, **OPT)
def pressure_walk(prs, cf, ci, wstart, wpos, fstart, fidx, fpos, nf):
    """8. fluid pressure by the cell walk (the end-of-step pressure)."""
    re, re2, A2, n0 = cf[F_RE], cf[F_RE2], cf[F_A2], cf[F_N0]
    one, zero, rf = cf[F_ONE], cf[F_ZERO], cf[F_RHOF]
    nbx, nby, yd, M = ci[I_NBX], ci[I_NBY], ci[I_YD], ci[I_M]
    ydm = yd * M
    for k in prange(nf):
        xi, yi, zi = fpos[k, 0], fpos[k, 1], fpos[k, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        ni = zero
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(wstart[row - M], wstart[row + M + 1]):
                    dx, dy, dz, r2 = _sep(xi, yi, zi, wpos, kk)
                    if r2 < re2:
                        ni += re / np.sqrt(r2) - one
                for kk in range(fstart[row - M], fstart[row + M + 1]):
                    if kk == k:
                        continue
                    dx, dy, dz, r2 = _sep(xi, yi, zi, fpos, kk)
                    if r2 < re2:
                        ni += re / np.sqrt(r2) - one
        prs[fidx[k]] = rf * A2 * (ni - n0) if ni > n0 else zero


@njit(parallel=True, **OPT)
def pressure_walls(prs, cf, ci, widx, wpos, nw, nww, fstart, fpos):
    """5. / 8. wall pressure: the constant wall-wall density plus the fluid's weights."""
    re, re2, A2, n0 = cf[F_RE], cf[F_RE2], cf[F_A2], cf[F_N0]
    one, zero, rw = cf[F_ONE], cf[F_ZERO], cf[F_RHOW]
    nbx, nby, yd, M = ci[I_NBX], ci[I_NBY], ci[I_YD], ci[I_M]
    ydm = yd * M
    for k in prange(nw):
        xi, yi, zi = wpos[k, 0], wpos[k, 1], wpos[k, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        ni = nww[k]
        for jz in range(iz - M, iz + M + 1):
            for jy in range(iy - ydm, iy + ydm + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(fstart[row - M], fstart[row + M + 1]):
                    dx, dy, dz, r2 = _sep(xi, yi, zi, fpos, kk)
                    if r2 < re2:
                        ni += re / np.sqrt(r2) - one
        prs[widx[k]] = rw * A2 * (ni - n0) if ni > n0 else zero


@njit(parallel=True, **OPT)
def gradient(pos, prs, acc, cf, fidx, nf, nl_j, nl_w, nl_c, cap):
    """6. p_hat = min(p_i, p_j); a = (A3 / rho) sum (p_j - p_hat) r / r^2 w (list)."""
    zero = cf[F_ZERO]
    kf = cf[F_A3] / cf[F_RHOF]
    for k in prange(nf):
        i = fidx[k]
        base = k * cap
        m = nl_c[k]
        ph = prs[i]
        for q in range(m):
            pj = prs[nl_j[base + q]]
            if pj < ph:
                ph = pj
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ax = zero
        ay = zero
        az = zero
        for q in range(m):
            j = nl_j[base + q]
            dx, dy, dz, r2 = _sep(xi, yi, zi, pos, j)
            f = (prs[j] - ph) / r2 * nl_w[base + q]
            ax += dx * f
            ay += dy * f
            az += dz * f
        acc[i, 0] = ax * kf
        acc[i, 1] = ay * kf
        acc[i, 2] = az * kf


@njit(parallel=True, **OPT)
def corrector(pos, vel, prs, typ, acc, cf, fidx, nf):
    """7. u += a dt; x += a dt^2; domain check."""
    dt, dt2 = cf[F_DT], cf[F_DT2]
    for k in prange(nf):
        i = fidx[k]
        for a in range(3):
            vel[i, a] += acc[i, a] * dt
            pos[i, a] += acc[i, a] * dt2
        _check(i, pos, vel, prs, typ, cf)


@njit(**OPT)
def list_grown(cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf, nl_j, nl_w, nl_c, cap):
    """build_list, growing the stride until every list fits; (nl_j, nl_w, cap)."""
    mx = build_list(cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf, nl_j, nl_w, nl_c, cap)
    while mx > cap:
        cap = mx + CAP_GROW
        nl_j = np.empty(nl_c.shape[0] * cap, nl_j.dtype)
        nl_w = np.empty(nl_c.shape[0] * cap, nl_w.dtype)
        mx = build_list(cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf, nl_j, nl_w, nl_c, cap)
    return nl_j, nl_w, cap


@njit(**OPT)
def run_steps(nsteps, nf, pos, vel, vel2, prs, typ, acc, cf, ci, cell, cnt, fstart, fidx,
              fpos, wstart, widx, wpos, nw, nww, nl_j, nl_w, nl_c, cap):
    """n whole steps; nf < 0: the fluid cells are stale (after load).
    Returns (nf, nl_j, nl_w, cap): the list arrays may have grown."""
    for step in range(nsteps):
        if nf < 0:
            nf = build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos)
        calc_visc(pos, vel, acc, cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf)
        predictor(pos, vel, prs, typ, acc, cf, fidx, nf)
        nf = build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos)
        nl_j, nl_w, cap = list_grown(cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf,
                                     nl_j, nl_w, nl_c, cap)
        if ci[I_COLL] != 0:
            collision(pos, vel, vel2, typ, cf, fidx, nf, nl_j, nl_c, cap)
        pressure_list(prs, cf, fidx, nf, nl_w, nl_c, cap)
        pressure_walls(prs, cf, ci, widx, wpos, nw, nww, fstart, fpos)
        gradient(pos, prs, acc, cf, fidx, nf, nl_j, nl_w, nl_c, cap)
        corrector(pos, vel, prs, typ, acc, cf, fidx, nf)
        nf = build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos)
        if step == nsteps - 1:     # step 8 only for the output (see the header)
            pressure_walk(prs, cf, ci, wstart, wpos, fstart, fidx, fpos, nf)
            pressure_walls(prs, cf, ci, widx, wpos, nw, nww, fstart, fpos)
    return nf, nl_j, nl_w, cap


KERNELS = (build_fluid_cells, wall_setup, calc_visc, predictor, build_list, list_grown,
           collision, pressure_list, pressure_walk, pressure_walls, gradient, corrector,
           run_steps)
PHASES = ("neighbour_build", "neighbour_list", "viscosity_predictor", "collision", "pressure",
          "gradient_corrector")


def _cache_stats():
    hits = misses = 0
    for k in KERNELS:
        hits += sum(k.stats.cache_hits.values())
        misses += sum(k.stats.cache_misses.values())
    return hits, misses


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
        self._times = {k: 0.0 for k in PHASES}
        self.nf = -1
        self._prepare_s = None
        self._cache = None
        self._grown = 0
        M = options.extra.get("cells_per_re", 2)
        if not isinstance(M, int) or isinstance(M, bool) or not 1 <= M <= 4:
            raise ValueError(f"options.extra.cells_per_re = {M!r}: allowed integers 1 to 4")
        self.cells_per_re = M

    def load(self, state: State) -> None:
        d, fp = self.params.dim, self.fp
        self.pos = to3(state.pos, d, fp)
        self.vel = to3(state.vel, d, fp)
        self.typ = np.ascontiguousarray(state.types, dtype=np.int8)
        self.prs = np.ascontiguousarray(state.prs, dtype=fp)
        self.prs[self.typ == GHOST] = 0.0
        n = self.pos.shape[0]
        self.n = n
        self.cf, self.ci, nb = self._grid(n, fp)
        self.acc = np.zeros((n, 3), dtype=fp)
        self.vel2 = np.zeros((n, 3), dtype=fp)
        self.cell = np.zeros(n, dtype=np.int64)
        self.cnt = np.zeros(nb, dtype=np.int64)
        nfl = int(np.count_nonzero(self.typ == FLUID))
        self.fstart = np.zeros(nb + 1, dtype=np.int64)
        self.fidx = np.zeros(max(nfl, 1), dtype=np.int64)
        self.fpos = np.zeros((max(nfl, 1), 3), dtype=fp)
        nwl = int(np.count_nonzero(self.typ == WALL))
        self.wstart = np.zeros(nb + 1, dtype=np.int64)
        self.widx = np.zeros(max(nwl, 1), dtype=np.int64)
        self.wpos = np.zeros((max(nwl, 1), 3), dtype=fp)
        self.nww = np.zeros(max(nwl, 1), dtype=fp)
        self.nw = int(wall_setup(self.pos, self.typ, self.cf, self.ci, self.cell, self.cnt,
                                 self.wstart, self.widx, self.wpos, self.nww))
        self.cap = CAP0[3 if d == 3 else 2]
        self.nl_c = np.zeros(max(nfl, 1), dtype=np.int64)
        self.nl_j = np.zeros(self.nl_c.shape[0] * self.cap, dtype=np.int32)
        self.nl_w = np.zeros(self.nl_c.shape[0] * self.cap, dtype=fp)
        self.nf = -1
        self._times = {k: 0.0 for k in PHASES}

    def _grid(self, n, fp):
        """Parameter vectors with cells of width re / M (M = cells_per_re): M spare
        cells on each side, a particle scans (2M+1)^2 rows of 2M+1 cells (2D: 2M+1)."""
        cf, ci = param_vectors(self.params, self.geo, n, fp)
        g, M, d3 = self.geo, self.cells_per_re, self.params.dim == 3
        db = self.params.re / M
        nbx = int((g.dmax[0] - g.dmin[0]) / db) + 2 * M + 1
        nby = int((g.dmax[1] - g.dmin[1]) / db) + 2 * M + 1 if d3 else 1
        nbz = int((g.dmax[2] - g.dmin[2]) / db) + 2 * M + 1
        cf[F_DB] = db
        ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = nbx, nby, nbz, nbx * nby * nbz
        ci = np.concatenate([ci, np.array([M], dtype=ci.dtype)])
        self.cells = (nbx, nby, nbz)
        return cf, ci, nbx * nby * nbz

    def _args(self, pos, vel, prs, typ):
        return (pos, vel, self.vel2, prs, typ, self.acc, self.cf, self.ci, self.cell,
                self.cnt, self.fstart, self.fidx, self.fpos, self.wstart, self.widx,
                self.wpos, self.nw, self.nww)

    def _keep_list(self, nl_j, nl_w, cap):
        if cap != self.cap:
            self._grown += 1
        self.nl_j, self.nl_w, self.cap = nl_j, nl_w, int(cap)

    def prepare(self) -> None:
        """JIT (or load from Numba's cache) every kernel by one step on copies."""
        h0, m0 = _cache_stats()
        t0 = time.perf_counter()
        numba.set_num_threads(self.threads)
        args = self._args(self.pos.copy(), self.vel.copy(), self.prs.copy(), self.typ.copy())
        run_steps(1, -1, *args, self.nl_j.copy(), self.nl_w.copy(), self.nl_c.copy(), self.cap)
        if self.phase_timing:
            self._staged(1, args, {k: 0.0 for k in PHASES}, -1, keep=False)
        self._prepare_s = time.perf_counter() - t0
        h1, m1 = _cache_stats()
        self._cache = {"hits": h1 - h0, "misses": m1 - m0}
        self.nf = -1

    def _staged(self, nsteps, a, t, nf, keep=True):
        (pos, vel, vel2, prs, typ, acc, cf, ci, cell, cnt, fstart, fidx, fpos,
         wstart, widx, wpos, nw, nww) = a
        nl_j, nl_w, nl_c, cap = self.nl_j, self.nl_w, self.nl_c, self.cap
        if not keep:
            nl_j, nl_w, nl_c = nl_j.copy(), nl_w.copy(), nl_c.copy()
        pc = time.perf_counter
        for step in range(nsteps):
            if nf < 0:
                t0 = pc()
                nf = build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos)
                t["neighbour_build"] += pc() - t0
            t0 = pc()
            calc_visc(pos, vel, acc, cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf)
            predictor(pos, vel, prs, typ, acc, cf, fidx, nf)
            t1 = pc()
            nf = build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos)
            t2 = pc()
            nl_j, nl_w, cap = list_grown(cf, ci, wstart, widx, wpos, fstart, fidx, fpos, nf,
                                         nl_j, nl_w, nl_c, cap)
            t3 = pc()
            if ci[I_COLL] != 0:
                collision(pos, vel, vel2, typ, cf, fidx, nf, nl_j, nl_c, cap)
            t4 = pc()
            pressure_list(prs, cf, fidx, nf, nl_w, nl_c, cap)
            pressure_walls(prs, cf, ci, widx, wpos, nw, nww, fstart, fpos)
            t5 = pc()
            gradient(pos, prs, acc, cf, fidx, nf, nl_j, nl_w, nl_c, cap)
            corrector(pos, vel, prs, typ, acc, cf, fidx, nf)
            t6 = pc()
            nf = build_fluid_cells(pos, typ, cf, ci, cell, cnt, fstart, fidx, fpos)
            t7 = pc()
            if step == nsteps - 1:
                pressure_walk(prs, cf, ci, wstart, wpos, fstart, fidx, fpos, nf)
                pressure_walls(prs, cf, ci, widx, wpos, nw, nww, fstart, fpos)
            t8 = pc()
            t["viscosity_predictor"] += t1 - t0
            t["neighbour_build"] += (t2 - t1) + (t7 - t6)
            t["neighbour_list"] += t3 - t2
            t["collision"] += t4 - t3
            t["pressure"] += (t5 - t4) + (t8 - t7)
            t["gradient_corrector"] += t6 - t5
        if keep:
            self._keep_list(nl_j, nl_w, cap)
        return nf

    def advance(self, nsteps: int) -> None:
        numba.set_num_threads(self.threads)
        args = self._args(self.pos, self.vel, self.prs, self.typ)
        if self.phase_timing:
            self.nf = self._staged(int(nsteps), args, self._times, self.nf)
        else:
            nf, nl_j, nl_w, cap = run_steps(int(nsteps), self.nf, *args, self.nl_j, self.nl_w,
                                            self.nl_c, self.cap)
            self.nf = int(nf)
            self._keep_list(nl_j, nl_w, cap)

    def state(self) -> State:
        d = self.params.dim
        return State(pos=from3(self.pos, d), vel=from3(self.vel, d),
                     prs=np.asarray(self.prs, dtype=np.float64).copy(),
                     types=self.typ.astype(np.int8).copy())

    def phase_times(self) -> dict:
        return dict(self._times) if self.phase_timing else {}

    def info(self) -> dict:
        try:
            layer = numba.threading_layer()
        except ValueError:
            layer = None
        cache = self._cache
        return {
            "numba": numba.__version__,
            "precision": self.options.precision,
            "threads": self.threads,
            "threads_requested": self.threads_requested,
            "threading_layer": layer,
            "fastmath": False,
            "variant": ("walls in static cells (wall-wall density once), fluid cells by "
                        "counting sort, one neighbour list per step, prange over the fluid"),
            "neighbour_list_stride": self.cap,
            "neighbour_list_grown": self._grown,
            "prepare_s": self._prepare_s,
            "cache_warm": None if cache is None else cache["misses"] == 0,
            "cache_warm_rule": "Numba dispatcher stats: warm when every kernel signature was "
                               "loaded from the on-disk cache (misses == 0; hits == 0 as well: already compiled in this process)",
            "cache_stats": cache,
            "cache_dir": numba.config.CACHE_DIR or os.path.join(os.path.dirname(__file__), "__pycache__"),
            "cells": list(self.cells),
            "cells_per_re": self.cells_per_re,
            "phase_timing": self.phase_timing,
        }
