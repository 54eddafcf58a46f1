"""`numba-cuda`: EMPS with numba-cuda kernels, one thread per particle. This module is the
Solver (the state on the GPU, which kernels each step launches); the kernels are in
gpu_kernels.py.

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

import time

import numba
import numpy as np

from .compat import restore_numpy_aliases

restore_numpy_aliases()                 # before numba.cuda: numba-cuda 0.30 with numpy >= 2.5
from numba import cuda  # noqa: E402

from emps_bench.impls.base import Options, Params, Solver, State  # noqa: E402

from .common import GHOST, Geometry, from3, param_vectors, to3  # noqa: E402
from .gpu_kernels import (KERNELS, SCAN_T, TPB, k_cell, k_coll, k_coll_back, k_corr,  # noqa: E402
                          k_gather, k_grad, k_pred, k_pres, k_scan, k_scatter, k_sortcell,
                          k_visc)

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
