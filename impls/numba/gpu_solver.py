"""`numba-cuda`: EMPS with numba-cuda kernels, one thread per particle.

Scheme: docs/EMPS-SPEC.md section 2, in the order and with the arithmetic
of the python reference (impls/python/solver.py); fastmath off. The state
stays on the GPU between advance() calls.

Neighbour search: cell lists of width re by a counting sort on the GPU
(atomic counts, a one-block prefix sum, atomic scatter, then each cell sorted
by particle index, so the neighbour order equals the reference's and the run
is deterministic); the x-neighbour cells of a row are contiguous, so a
particle scans 9 flat ranges; positions are gathered in cell order; threads
take particles in cell order. Rebuilt after every position update. The
end-of-step pressure (step 8) runs only after the last step of advance(n):
the next step recomputes the pressure before anything reads it.

Deviations from the spec: none in the arithmetic. NVVM may contract a*b + c
into fused multiply-adds (numba-cuda's default, fastmath off), so float64
agrees with the CPU to rounding, not bit for bit. 2D runs as 3D with y = 0.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from .compat import restore_numpy_aliases

restore_numpy_aliases()                 # before numba.cuda: numba-cuda 0.30 with numpy >= 2.5
from numba import cuda  # noqa: E402

from impls.base import Options, Params, Solver, State  # noqa: E402

from .common import (F_A1, F_A2, F_A3, F_DB, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_MAXX,
                     F_MAXY, F_MAXZ, F_MINX, F_MINY, F_MINZ, F_N0, F_ONE, F_RE, F_RE2,
                     F_RHOF, F_RHOW, F_RLIM2, F_ZERO, FLUID, GHOST, I_COLL, I_N, I_NB,
                     I_NBX, I_NBY, I_VISC, I_YD, WALL, Geometry, from3, param_vectors, to3)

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
PHASES = ("neighbour_build", "viscosity_predictor", "collision", "pressure",
          "gradient_corrector")


class NumbaCudaSolver(Solver):
    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        if options.precision not in ("f64", "f32"):
            raise ValueError(f"precision '{options.precision}': allowed f64, f32")
        self.fp = np.float64 if options.precision == "f64" else np.float32
        self.geo = Geometry(params)
        self.phase_timing = bool(options.extra.get("phase_timing", False))
        self._times = {k: 0.0 for k in PHASES}
        self._fresh = False
        self._prepare_s = None
        self._cache = None

    def load(self, state: State) -> None:
        d, fp = self.params.dim, self.fp
        typ = np.ascontiguousarray(state.types, dtype=np.int8)
        prs = np.ascontiguousarray(state.prs, dtype=fp)
        prs[typ == GHOST] = 0.0
        n = typ.shape[0]
        self.n = n
        cf, ci = param_vectors(self.params, self.geo, n, fp)
        nb = self.geo.nb
        self.d = dict(
            pos=cuda.to_device(to3(state.pos, d, fp)), vel=cuda.to_device(to3(state.vel, d, fp)),
            prs=cuda.to_device(prs), typ=cuda.to_device(typ),
            acc=cuda.device_array((n, 3), fp), vel2=cuda.device_array((n, 3), fp),
            cf=cuda.to_device(cf), ci=cuda.to_device(ci.astype(np.int32)),
            cell=cuda.device_array(n, np.int32), slot=cuda.device_array(n, np.int32),
            cnt=cuda.to_device(np.zeros(nb, np.int32)), start=cuda.device_array(nb + 1, np.int32),
            sidx=cuda.device_array(n, np.int32), spos=cuda.device_array((n, 3), fp))
        self.gn = (n + TPB - 1) // TPB
        self.gb = (nb + TPB - 1) // TPB
        self._fresh = False
        self._times = {k: 0.0 for k in PHASES}

    # --- stages -------------------------------------------------------------
    def _build(self, D):
        gn, gb = self.gn, self.gb
        k_cell[gn, TPB](D["pos"], D["typ"], D["cf"], D["ci"], D["cell"], D["slot"], D["cnt"])
        k_scan[1, SCAN_T](D["cnt"], D["start"], D["ci"])
        k_scatter[gn, TPB](D["cell"], D["slot"], D["start"], D["sidx"], D["ci"])
        k_sortcell[gb, TPB](D["start"], D["sidx"], D["cnt"], D["ci"])
        k_gather[gn, TPB](D["pos"], D["start"], D["sidx"], D["spos"], D["ci"])

    def _visc_pred(self, D):
        gn = self.gn
        k_visc[gn, TPB](D["pos"], D["vel"], D["typ"], D["acc"], D["cf"], D["ci"], D["start"],
                        D["sidx"], D["spos"])
        k_pred[gn, TPB](D["pos"], D["vel"], D["prs"], D["typ"], D["acc"], D["cf"], D["ci"])

    def _coll(self, D):
        if self.params.collision:
            k_coll[self.gn, TPB](D["pos"], D["vel"], D["vel2"], D["typ"], D["cf"], D["ci"],
                                 D["start"], D["sidx"], D["spos"])
            k_coll_back[self.gn, TPB](D["vel"], D["vel2"], D["typ"], D["ci"])

    def _pres(self, D):
        k_pres[self.gn, TPB](D["pos"], D["prs"], D["typ"], D["cf"], D["ci"], D["start"],
                             D["sidx"], D["spos"])

    def _grad_corr(self, D):
        gn = self.gn
        k_grad[gn, TPB](D["pos"], D["prs"], D["typ"], D["acc"], D["cf"], D["ci"], D["start"],
                        D["sidx"], D["spos"])
        k_corr[gn, TPB](D["pos"], D["vel"], D["prs"], D["typ"], D["acc"], D["cf"], D["ci"])

    def _step(self, D, fresh, timed=None, last=True):
        seq = [] if fresh else [("neighbour_build", self._build)]
        seq += [("viscosity_predictor", self._visc_pred), ("neighbour_build", self._build),
                ("collision", self._coll), ("pressure", self._pres),
                ("gradient_corrector", self._grad_corr), ("neighbour_build", self._build)]
        if last:                         # step 8 only for the output (see the header)
            seq.append(("pressure", self._pres))
        for name, fn in seq:
            if timed is None:
                fn(D)
            else:
                cuda.synchronize()
                t0 = time.perf_counter()
                fn(D)
                cuda.synchronize()
                timed[name] += time.perf_counter() - t0

    # --- interface -------------------------------------------------------------
    def prepare(self) -> None:
        """JIT (or load from Numba's cache) every kernel: one step on device copies."""
        t0 = time.perf_counter()
        h0 = sum(sum(k.stats.cache_hits.values()) for k in KERNELS) if hasattr(k_cell, "stats") else 0
        D = dict(self.d)
        for key in ("pos", "vel", "prs", "typ"):
            a = cuda.device_array_like(self.d[key])
            a.copy_to_device(self.d[key])
            D[key] = a
        self._step(D, False)
        cuda.synchronize()
        self._prepare_s = time.perf_counter() - t0
        self._fresh = False
        try:
            hits = sum(sum(k.stats.cache_hits.values()) for k in KERNELS) - h0
            misses = sum(sum(k.stats.cache_misses.values()) for k in KERNELS)
            self._cache = {"hits": hits, "misses": misses}
        except Exception:
            self._cache = None

    def advance(self, nsteps: int) -> None:
        timed = self._times if self.phase_timing else None
        n = int(nsteps)
        for s in range(n):
            self._step(self.d, self._fresh, timed, last=(s == n - 1))
            self._fresh = True

    def synchronize(self) -> None:
        cuda.synchronize()

    def state(self) -> State:
        d = self.params.dim
        D = self.d
        return State(pos=from3(D["pos"].copy_to_host(), d), vel=from3(D["vel"].copy_to_host(), d),
                     prs=D["prs"].copy_to_host().astype(np.float64),
                     types=D["typ"].copy_to_host().astype(np.int8))

    def phase_times(self) -> dict:
        return dict(self._times) if self.phase_timing else {}

    def info(self) -> dict:
        try:
            dev = cuda.get_current_device()
            name = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
            cc = dev.compute_capability
        except Exception:
            name, cc = None, None
        cache = self._cache
        return {
            "numba": numba.__version__,
            "device": name, "compute_capability": cc,
            "precision": self.options.precision, "fastmath": False,
            "threads_per_block": TPB,
            "variant": "cell lists (GPU counting sort, cells sorted by index), thread per particle",
            "prepare_s": self._prepare_s,
            "cache_warm": None if cache is None else cache["misses"] == 0,
            "cache_warm_rule": "Numba dispatcher stats: warm when every kernel was loaded from "
                               "the on-disk cache (misses == 0; hits == 0 as well: already compiled in this process)",
            "cache_stats": cache,
            "kernel_launches_per_step": 22 if self.params.collision else 20,
            "phase_timing": self.phase_timing,
        }
