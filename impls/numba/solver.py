"""`numba`: EMPS with Numba @njit(parallel=True, cache=True), prange over particles.

Scheme: ../shared/EMPS-SPEC.md section 2, in the order and with the arithmetic
of the python reference (impls/python/solver.py); fastmath off, so float64
agrees with the reference to rounding (in practice bit for bit). float32: the
state, the parameters and every literal are float32 (literals come from the
parameter vector, so nothing promotes to float64).

Neighbour search: cell lists of width re (as the reference's buckets), built
by a counting sort whose cell-index pass is parallel and whose count, prefix
sum and scatter are serial (stable: ascending index within a cell, so the
neighbour order equals the reference's); the 3 x-neighbour cells of a row are
contiguous, so a particle scans 9 flat ranges (3 in 2D); positions are
gathered in cell order and the neighbour stages loop over particles in cell
order. Rebuilt after every position update (after load, after the predictor,
after the corrector), so the search is exact. The end-of-step pressure (step
8) is computed only after the last step of an advance(n) call: the next step
recomputes the pressure (step 5) before anything reads it, so the output is
the same with one pressure pass per step less. One jitted driver runs n steps
without returning to Python (phase timing, options.extra['phase_timing'],
drives the stages from Python instead).

Threading: numba's default layer (omp here) unless NUMBA_THREADING_LAYER or
options.extra['threading_layer'] (e.g. 'workqueue') says otherwise; only the
first parallel region of a process fixes it, info() says which one ran. On an
oversubscribed machine the omp layer's spinning barriers can make 2 threads
slower than 1; workqueue degrades less.

Deviations from the spec: none in the arithmetic; 2D runs as 3D with y = 0.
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


@njit(inline="always", **OPT)
def _cell3(x, y, z, cf, ci):
    db = cf[F_DB]
    ix = int((x - cf[F_MINX]) / db) + 1
    iy = (int((y - cf[F_MINY]) / db) + 1) * ci[I_YD]
    iz = int((z - cf[F_MINZ]) / db) + 1
    return ix, iy, iz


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


@njit(parallel=True, **OPT)
def build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos):
    """Counting sort of the non-ghosts into cells; returns their count."""
    n = ci[I_N]
    nb = ci[I_NB]
    nbx = ci[I_NBX]
    nby = ci[I_NBY]
    for i in prange(n):
        if typ[i] != GHOST:
            ix, iy, iz = _cell3(pos[i, 0], pos[i, 1], pos[i, 2], cf, ci)
            cell[i] = (iz * nby + iy) * nbx + ix
        else:
            cell[i] = -1
    for b in range(nb):
        cnt[b] = 0
    for i in range(n):
        c = cell[i]
        if c >= 0:
            cnt[c] += 1
    s = 0
    for b in range(nb):
        start[b] = s
        s += cnt[b]
        cnt[b] = start[b]          # cursor for the scatter
    start[nb] = s
    for i in range(n):             # serial, ascending i: stable
        c = cell[i]
        if c >= 0:
            k = cnt[c]
            cnt[c] = k + 1
            sidx[k] = i
    for k in prange(s):
        j = sidx[k]
        spos[k, 0] = pos[j, 0]
        spos[k, 1] = pos[j, 1]
        spos[k, 2] = pos[j, 2]
    return s


@njit(parallel=True, **OPT)
def calc_visc(pos, vel, typ, acc, cf, ci, start, sidx, spos, ns):
    """Step 2: a = A1 sum (u_j - u_i) w + g (fluid)."""
    re, re2, A1 = cf[F_RE], cf[F_RE2], cf[F_A1]
    one, zero = cf[F_ONE], cf[F_ZERO]
    gx, gy, gz = cf[F_GX], cf[F_GY], cf[F_GZ]
    nbx, nby, yd, visc = ci[I_NBX], ci[I_NBY], ci[I_YD], ci[I_VISC]
    for k in prange(ns):
        i = sidx[k]
        if typ[i] != FLUID:
            continue
        ax = zero
        ay = zero
        az = zero
        if visc != 0:
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            ui, vi, wi = vel[i, 0], vel[i, 1], vel[i, 2]
            ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
            for jz in range(iz - 1, iz + 2):
                for jy in range(iy - yd, iy + yd + 1):
                    row = (jz * nby + jy) * nbx + ix
                    for kk in range(start[row - 1], start[row + 2]):
                        j = sidx[kk]
                        if j == i:
                            continue
                        dx = spos[kk, 0] - xi
                        dy = spos[kk, 1] - yi
                        dz = spos[kk, 2] - zi
                        r2 = dx * dx + dy * dy + dz * dz
                        if r2 < re2:
                            w = re / np.sqrt(r2) - one
                            ax += (vel[j, 0] - ui) * w
                            ay += (vel[j, 1] - vi) * w
                            az += (vel[j, 2] - wi) * w
        acc[i, 0] = ax * A1 + gx
        acc[i, 1] = ay * A1 + gy
        acc[i, 2] = az * A1 + gz


@njit(parallel=True, **OPT)
def predictor(pos, vel, prs, typ, acc, cf, ci):
    """Step 3: u += a dt; x += u dt; domain check."""
    dt = cf[F_DT]
    for i in prange(ci[I_N]):
        if typ[i] != FLUID:
            continue
        for a in range(3):
            vel[i, a] += acc[i, a] * dt
            pos[i, a] += vel[i, a] * dt
        _check(i, pos, vel, prs, typ, cf)


@njit(parallel=True, **OPT)
def collision(pos, vel, vel2, typ, cf, ci, start, sidx, spos, ns):
    """Step 4: impulses from the old velocities, written back together."""
    re2, rlim2, e1, zero = cf[F_RE2], cf[F_RLIM2], cf[F_E1], cf[F_ZERO]
    nbx, nby, yd = ci[I_NBX], ci[I_NBY], ci[I_YD]
    mi = cf[F_RHOF]
    for k in prange(ns):
        i = sidx[k]
        if typ[i] != FLUID:
            continue
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ui, vi, wi = vel[i, 0], vel[i, 1], vel[i, 2]
        nu, nv, nw = ui, vi, wi
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        for jz in range(iz - 1, iz + 2):
            for jy in range(iy - yd, iy + yd + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(start[row - 1], start[row + 2]):
                    j = sidx[kk]
                    if j == i:
                        continue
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
    for k in prange(ns):
        i = sidx[k]
        if typ[i] == FLUID:
            vel[i, 0] = vel2[i, 0]
            vel[i, 1] = vel2[i, 1]
            vel[i, 2] = vel2[i, 2]


@njit(parallel=True, **OPT)
def pressure(pos, prs, typ, cf, ci, start, sidx, spos, ns):
    """Steps 5 and 8: n = sum w; p = rho A2 (n - n0) if n > n0 else 0 (non-ghosts)."""
    re, re2, A2, n0 = cf[F_RE], cf[F_RE2], cf[F_A2], cf[F_N0]
    one, zero = cf[F_ONE], cf[F_ZERO]
    nbx, nby, yd = ci[I_NBX], ci[I_NBY], ci[I_YD]
    for k in prange(ns):
        i = sidx[k]
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        ni = zero
        for jz in range(iz - 1, iz + 2):
            for jy in range(iy - yd, iy + yd + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(start[row - 1], start[row + 2]):
                    if sidx[kk] == i:
                        continue
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2:
                        ni += re / np.sqrt(r2) - one
        prs[i] = _rho(typ[i], cf) * A2 * (ni - n0) if ni > n0 else zero


@njit(parallel=True, **OPT)
def gradient(pos, prs, typ, acc, cf, ci, start, sidx, spos, ns):
    """Step 6: p_hat = min(p_i, p_j); a = (A3 / rho) sum (p_j - p_hat) r / r^2 w."""
    re, re2, A3 = cf[F_RE], cf[F_RE2], cf[F_A3]
    one, zero = cf[F_ONE], cf[F_ZERO]
    nbx, nby, yd = ci[I_NBX], ci[I_NBY], ci[I_YD]
    kf = A3 / cf[F_RHOF]
    for k in prange(ns):
        i = sidx[k]
        if typ[i] != FLUID:
            continue
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ix, iy, iz = _cell3(xi, yi, zi, cf, ci)
        ph = prs[i]
        for jz in range(iz - 1, iz + 2):
            for jy in range(iy - yd, iy + yd + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(start[row - 1], start[row + 2]):
                    j = sidx[kk]
                    if j == i:
                        continue
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2 and prs[j] < ph:
                        ph = prs[j]
        ax = zero
        ay = zero
        az = zero
        for jz in range(iz - 1, iz + 2):
            for jy in range(iy - yd, iy + yd + 1):
                row = (jz * nby + jy) * nbx + ix
                for kk in range(start[row - 1], start[row + 2]):
                    j = sidx[kk]
                    if j == i:
                        continue
                    dx = spos[kk, 0] - xi
                    dy = spos[kk, 1] - yi
                    dz = spos[kk, 2] - zi
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 < re2:
                        f = (prs[j] - ph) / r2 * (re / np.sqrt(r2) - one)
                        ax += dx * f
                        ay += dy * f
                        az += dz * f
        acc[i, 0] = ax * kf
        acc[i, 1] = ay * kf
        acc[i, 2] = az * kf


@njit(parallel=True, **OPT)
def corrector(pos, vel, prs, typ, acc, cf, ci):
    """Step 7: u += a dt; x += a dt^2; domain check."""
    dt, dt2 = cf[F_DT], cf[F_DT2]
    for i in prange(ci[I_N]):
        if typ[i] != FLUID:
            continue
        for a in range(3):
            vel[i, a] += acc[i, a] * dt
            pos[i, a] += acc[i, a] * dt2
        _check(i, pos, vel, prs, typ, cf)


@njit(**OPT)
def run_steps(nsteps, ns, pos, vel, vel2, prs, typ, acc, cf, ci, cell, cnt, start, sidx, spos):
    """n whole steps; ns < 0: the cells are stale (after load). Returns ns."""
    for step in range(nsteps):
        if ns < 0:
            ns = build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos)
        calc_visc(pos, vel, typ, acc, cf, ci, start, sidx, spos, ns)
        predictor(pos, vel, prs, typ, acc, cf, ci)
        ns = build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos)
        if ci[I_COLL] != 0:
            collision(pos, vel, vel2, typ, cf, ci, start, sidx, spos, ns)
        pressure(pos, prs, typ, cf, ci, start, sidx, spos, ns)
        gradient(pos, prs, typ, acc, cf, ci, start, sidx, spos, ns)
        corrector(pos, vel, prs, typ, acc, cf, ci)
        ns = build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos)
        if step == nsteps - 1:     # step 8 only for the output (see the header)
            pressure(pos, prs, typ, cf, ci, start, sidx, spos, ns)
    return ns


KERNELS = (build_cells, calc_visc, predictor, collision, pressure, gradient, corrector, run_steps)
PHASES = ("neighbour_build", "viscosity_predictor", "collision", "pressure",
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
        self.ns = -1
        self._prepare_s = None
        self._cache = None

    def load(self, state: State) -> None:
        d, fp = self.params.dim, self.fp
        self.pos = to3(state.pos, d, fp)
        self.vel = to3(state.vel, d, fp)
        self.typ = np.ascontiguousarray(state.types, dtype=np.int8)
        self.prs = np.ascontiguousarray(state.prs, dtype=fp)
        self.prs[self.typ == GHOST] = 0.0
        n = self.pos.shape[0]
        self.n = n
        self.cf, self.ci = param_vectors(self.params, self.geo, n, fp)
        nb = self.geo.nb
        self.acc = np.zeros((n, 3), dtype=fp)
        self.vel2 = np.zeros((n, 3), dtype=fp)
        self.cell = np.zeros(n, dtype=np.int64)
        self.cnt = np.zeros(nb, dtype=np.int64)
        self.start = np.zeros(nb + 1, dtype=np.int64)
        self.sidx = np.zeros(n, dtype=np.int64)
        self.spos = np.zeros((n, 3), dtype=fp)
        self.ns = -1
        self._times = {k: 0.0 for k in PHASES}

    def _arrays(self, pos, vel, prs, typ):
        return (pos, vel, self.vel2, prs, typ, self.acc, self.cf, self.ci, self.cell,
                self.cnt, self.start, self.sidx, self.spos)

    def prepare(self) -> None:
        """JIT (or load from Numba's cache) every kernel by one step on copies."""
        h0, m0 = _cache_stats()
        t0 = time.perf_counter()
        numba.set_num_threads(self.threads)
        args = self._arrays(self.pos.copy(), self.vel.copy(), self.prs.copy(), self.typ.copy())
        run_steps(1, -1, *args)
        if self.phase_timing:
            self._staged(1, args, {k: 0.0 for k in PHASES}, -1)
        self._prepare_s = time.perf_counter() - t0
        h1, m1 = _cache_stats()
        self._cache = {"hits": h1 - h0, "misses": m1 - m0}
        self.ns = -1

    def _staged(self, nsteps, a, t, ns):
        pos, vel, vel2, prs, typ, acc, cf, ci, cell, cnt, start, sidx, spos = a
        pc = time.perf_counter
        for step in range(nsteps):
            if ns < 0:
                t0 = pc()
                ns = build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos)
                t["neighbour_build"] += pc() - t0
            t0 = pc()
            calc_visc(pos, vel, typ, acc, cf, ci, start, sidx, spos, ns)
            predictor(pos, vel, prs, typ, acc, cf, ci)
            t1 = pc()
            ns = build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos)
            t2 = pc()
            if ci[I_COLL] != 0:
                collision(pos, vel, vel2, typ, cf, ci, start, sidx, spos, ns)
            t3 = pc()
            pressure(pos, prs, typ, cf, ci, start, sidx, spos, ns)
            t4 = pc()
            gradient(pos, prs, typ, acc, cf, ci, start, sidx, spos, ns)
            corrector(pos, vel, prs, typ, acc, cf, ci)
            t5 = pc()
            ns = build_cells(pos, typ, cf, ci, cell, cnt, start, sidx, spos)
            t6 = pc()
            if step == nsteps - 1:
                pressure(pos, prs, typ, cf, ci, start, sidx, spos, ns)
            t7 = pc()
            t["viscosity_predictor"] += t1 - t0
            t["neighbour_build"] += (t2 - t1) + (t6 - t5)
            t["collision"] += t3 - t2
            t["pressure"] += (t4 - t3) + (t7 - t6)
            t["gradient_corrector"] += t5 - t4
        return ns

    def advance(self, nsteps: int) -> None:
        numba.set_num_threads(self.threads)
        args = self._arrays(self.pos, self.vel, self.prs, self.typ)
        if self.phase_timing:
            self.ns = self._staged(int(nsteps), args, self._times, self.ns)
        else:
            self.ns = int(run_steps(int(nsteps), self.ns, *args))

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
            "variant": "cell lists (counting sort), prange over particles in cell order",
            "prepare_s": self._prepare_s,
            "cache_warm": None if cache is None else cache["misses"] == 0,
            "cache_warm_rule": "Numba dispatcher stats: warm when every kernel signature was "
                               "loaded from the on-disk cache (misses == 0; hits == 0 as well: already compiled in this process)",
            "cache_stats": cache,
            "cache_dir": numba.config.CACHE_DIR or os.path.join(os.path.dirname(__file__), "__pycache__"),
            "buckets": [self.geo.nbx, self.geo.nby, self.geo.nbz],
            "phase_timing": self.phase_timing,
        }
