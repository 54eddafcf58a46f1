"""Taichi EMPS solver: `taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`, `taichi-gpu-tuned`.

One Taichi source for every architecture (ti.cpu with cpu_max_num_threads, or
ti.cuda; never ti.gpu; the runtime in runtime.py), fast_math off unless
options.extra['fast_math'], float64 by default (default_fp) or float32
(options.precision 'f32'). This module is the Solver class: the list-stride growth, the
runtime's life cycle; stepping.py launches each step's kernels, host.py copies the state
and the parameters in and out of the fields.
Scheme: docs/EMPS-SPEC.md section 2, in the order and with the arithmetic
of the python reference (impls/python/solver.py), so float64 results agree
with it to rounding.

Two variants:
- paper-style (kernels_paper.py): the state in the harness's order, one kernel per
  stage, the serial linked-list bucket build of the paper's Algorithm 2 after every
  position update;
- tuned (kernels_tuned.py), the same design as the numba and tuned C++ solvers:
  * slot order: walls first, sorted by cell once (walls never move), then the
    live fluid, renumbered along the cells at every rebuild, then the ghosts;
    state() restores the harness's order;
  * neighbour (Verlet) lists with a skin: each fluid particle keeps its
    candidates within re + skin (options.extra['skin'], in l0, default
    SKIN_DEFAULT; 0 = rebuild after every position update), walls first, then
    fluid (the collision's mass of j without a type branch). Every use tests
    r < re exactly (r^2 < re^2, the reference's arithmetic), so the neighbour
    set is the spec's and only the order of the sums changes. The predictor
    and the corrector set a flag when d1 + d2 > skin, d1 >= d2 the two largest
    displacements since the build (of two particles), or a particle became a
    ghost. With options.extra['skin_steps'] = N > 0 (default
    SKIN_STEPS_DEFAULT) the skin is re-chosen at each rebuild from rate =
    (d1 + d2) at the rebuild over the steps since the previous one (the first
    lists use `skin`): the balanced skin of impls/skin.py (options.extra
    ['skin_cost'], default SKIN_COST_DEFAULT), or clamp(N * rate, SKIN_RANGE)
    with skin_cost = 0; the cells are sized once at
    load for the range's top (the walls keep their static order) and the list
    stride grows as below. On CUDA the
    rebuild runs inside the step kernel, its loops' bounds multiplied by the
    flag (one launch per step, no host round trip). On the CPU a parallel
    loop is a dispatch to the thread pool's sleeping workers even with no
    iterations (tens of microseconds where an idle core halts, as in a VM):
    the host reads the flag after each launch and launches the rebuild only
    when it is set; steps 4-7 of one step and 2-3 of the next are one launch,
    the latter's loops bounded by zero when the corrector set the flag (they
    then run after the rebuild); the light loops (the position updates, the
    scans over cell chunks, one-iteration loops, zeroing) run in the launching
    thread, and at one thread every loop does (the results do not change).
    List radius and cell width carry a relative margin of 1e-5;
  * the rebuild (cells of width (re + skin) / M, options.extra['cells_per_re']
    = M, default 2), the wall pressure and the fused passes: kernels_tuned.py
    and rebuild_tuned.py, whose stages are ti.funcs inlined into the step
    kernels as flat top-level loops over the live fluid;
  * the list stride (slots per particle) starts at CAP0; a longer list is
    detected after advance(n) (one read of a small field, no per-step host
    round trip for it) and the steps are redone from a snapshot with a longer
    stride;
  * step 8 (the end-of-step pressure) is computed only after the last step of
    an advance(n) call: the next step recomputes the pressure (step 5) before
    anything reads it;
  * options.extra['phase_timing']: the same ti.funcs, one kernel per phase,
    each timed between ti.sync() calls (neighbour_build, viscosity_predictor,
    collision_pressure, wall_pressure, gradient_corrector, pressure).
  options.extra['particle_order'] names the loop order: 'cell' for the tuned
  variant (slot order), 'index' for the paper's; any other value is refused.

Deviations from the spec: none in the arithmetic. 2D runs as 3D with y = 0
and one cell layer in y, exactly as the reference. The paper-style variant's
sums run in the reference's order (bit for bit equal to it on the CPU in
practice); the tuned variant's in list order (equal to rounding).
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import math
import os
import time

import numpy as np
import taichi as ti

from emps_bench.impls.base import BucketGrid, Options, Params, Solver, State
from emps_bench.impls.skin import SKIN_RANGE, skin_cost_option

from .host import _HostState
from .kernels_paper import _Kernels
from .kernels_tuned import _TunedKernels
from .runtime import _dir_listing, _Runtime, _ti_init, cache_dir, cache_verdict
from .slots import S_NREB, S_OVF
from .stepping import _Stepping

PHASES = ("neighbour_build", "viscosity_predictor", "collision", "pressure",
          "gradient_corrector")
PHASES_TUNED = ("neighbour_build", "viscosity_predictor", "collision_pressure", "wall_pressure",
                "gradient_corrector", "pressure")
SKIN_DEFAULT = 0.1                # tuned: list skin in l0
SKIN_MAX = 2.0
SKIN_STEPS_DEFAULT = 16           # tuned: target steps between rebuilds (0: the fixed skin)
CAP0 = {2: 20, 3: 64}             # tuned: first list stride (grown after an overflow)
CAP_GROW = 16
SOURCES = ("runtime.py", "slots.py", "kernels_paper.py", "rebuild_tuned.py", "kernels_tuned.py",
           "host.py", "stepping.py", "solver.py")


def _number_option(extra: dict, key: str, default, lo: float, hi: float):
    v = extra.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not lo <= v <= hi:
        raise ValueError(f"options.extra.{key} = {v!r}: allowed numbers {lo:g} to {hi:g}")
    return float(v)


def make_solver_class(arch: str, tuned: bool):
    name = f"taichi-{'cpu' if arch == 'cpu' else 'gpu'}{'-tuned' if tuned else ''}"

    class TaichiSolver(_TaichiSolver):
        ARCH = arch
        TUNED = tuned
        NAME = name

    TaichiSolver.__name__ = TaichiSolver.__qualname__ = (
        f"Taichi{'Cpu' if arch == 'cpu' else 'Gpu'}{'Tuned' if tuned else ''}Solver")
    return TaichiSolver


class _TaichiSolver(_HostState, _Stepping, Solver):
    ARCH = "cpu"
    TUNED = False
    NAME = "taichi-cpu"

    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        opt = options
        if opt.precision not in ("f64", "f32"):
            raise ValueError(f"precision '{opt.precision}': allowed f64, f32")
        self.np_fp = np.float64 if opt.precision == "f64" else np.float32
        self.fast_math = bool(opt.extra.get("fast_math", False))
        self.phase_timing = bool(opt.extra.get("phase_timing", False))
        order = opt.extra.get("particle_order", "cell" if self.TUNED else "index")
        allowed = ("cell",) if self.TUNED else ("index",)
        if order not in allowed:
            raise ValueError(f"options.extra.particle_order: {self.NAME} allows "
                             f"{', '.join(allowed)}, not {order!r}")
        self.particle_order = order
        if self.TUNED:
            self.skin = _number_option(opt.extra, "skin", SKIN_DEFAULT, 0.0, SKIN_MAX)
            n = opt.extra.get("skin_steps", SKIN_STEPS_DEFAULT)
            if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 10000:
                raise ValueError(f"options.extra.skin_steps = {n!r}: allowed integers 0 to 10000")
            self.skin_steps = n
            self.skin_cost = skin_cost_option(opt.extra)
            self.skin_range = SKIN_RANGE
            # the cells are sized once, for the widest list radius of the run
            self.grid_skin = max(self.skin, SKIN_RANGE[1]) if n > 0 else self.skin
            self._skin_state = None             # None: the initial skin (host copy otherwise)
            M = opt.extra.get("cells_per_re", 2)
            if not isinstance(M, int) or isinstance(M, bool) or not 1 <= M <= 4:
                raise ValueError(f"options.extra.cells_per_re = {M!r}: allowed integers 1 to 4")
            self.cells_per_re = M
            self._cap = CAP0[3 if params.dim == 3 else 2]
            self._grown = 0
            self._nreb = self._nreb_base = 0
        self.threads = max(1, int(opt.threads or 1))
        p = params
        BucketGrid(p).adopt(self)
        self.n = 0
        self._k = None
        self._gen = -1
        self._host = None          # numpy copy of the state while evicted
        self._fresh = False
        self._times = {k: 0.0 for k in (PHASES_TUNED if self.TUNED else PHASES)}
        self._prepare_s = None
        self._cache_warm = None
        self._cache_note = None
        self._init_s = 0.0
        self._evictions = 0
        t0 = time.perf_counter()
        self._ti_init()
        self._init_s = time.perf_counter() - t0
        _Runtime.live.add(self)

    # --- runtime / fields ------------------------------------------------------
    def _ti_init(self):
        _ti_init(self.ARCH, self.options.precision, self.threads, self.fast_math)

    def _evict(self):
        """The runtime is about to be reset: keep the state on the host."""
        if self._k is not None and self._gen == _Runtime.gen:
            self._host = self._read_raw()
            if self.TUNED:
                self._skin_state = self._read_skin()
                self._nreb_base = self._nreb    # the new fields count rebuilds from 0
            self._evictions += 1
        self._k = None

    def _ensure(self):
        """(Re-)initialise Taichi for this solver's configuration and rebuild
        its fields if another solver re-initialised the runtime meanwhile."""
        if self._k is not None and self._gen == _Runtime.gen:
            return
        self._ti_init()
        if self._host is None:
            raise RuntimeError(f"{self.NAME}: load() a state first")
        fp = ti.f64 if self.options.precision == "f64" else ti.f32
        if self.TUNED:
            cpu = self.ARCH == "cpu"
            self._k = _TunedKernels(self.n, self._nw, self._tg["nb"], self._cap, fp,
                                    serial_small=cpu, serial_all=cpu and self.threads == 1)
        else:
            self._k = _Kernels(self.n, self.nb, fp)
        self._gen = _Runtime.gen
        self._write_params()
        pos, vel, prs, typ = self._host
        self._write_raw(pos, vel, prs, typ)
        self._host = None
        self._fresh = False

    # --- interface -------------------------------------------------------------
    def load(self, state: State) -> None:
        pos = np.asarray(state.pos, dtype=np.float64)
        vel = np.asarray(state.vel, dtype=np.float64)
        n = pos.shape[0]
        if self.params.dim == 2:
            pos = np.column_stack([pos[:, 0], np.zeros(n), pos[:, 1]])
            vel = np.column_stack([vel[:, 0], np.zeros(n), vel[:, 1]])
        if self._k is not None and n != self.n:
            self.close()
        if self.TUNED:
            grid = (self._tg["nb"], self._nw) if self._k is not None else None
            self._tuned_grid(pos, state.types)
            if self._k is not None and grid != (self._tg["nb"], self._nw):
                self.close()                    # other field sizes: new fields
        self.n = n
        if self._k is not None and self._gen == _Runtime.gen:
            if self.TUNED:
                self._write_params()            # the grid follows the loaded state
            self._write_raw(pos, vel, np.asarray(state.prs, float), np.asarray(state.types))
        else:
            self._k = None
            self._host = (pos, vel, np.asarray(state.prs, float), np.asarray(state.types))
            _Runtime.live.add(self)
            self._ensure()
        self._fresh = False
        self._times = {k: 0.0 for k in (PHASES_TUNED if self.TUNED else PHASES)}
        if self.TUNED and self._skin_state is not None:
            self._skin_state = None             # the initial skin again
            self._write_params()
        if self.TUNED:                          # rebuilds counted from this load on
            self._nreb_base = -int(self._k.st.to_numpy()[S_NREB])
            self._nreb = 0

    def prepare(self) -> None:
        """Compile every kernel advance() and state() use, by running steps on the
        state (two for the tuned variant: the CPU's first and later steps launch other
        kernels) and restoring it afterwards."""
        self._ensure()
        before = _dir_listing(cache_dir())
        t0 = time.perf_counter()
        saved = self._read_raw()
        skin = self._read_skin() if self.TUNED else None
        times = dict(self._times)
        self._steps(2 if self.TUNED else 1)
        if self.TUNED:
            self._k.k_rebuild()             # launched only when flagged: compiled here
        ti.sync()
        if self.TUNED:
            self._skin_state = skin
            self._write_params()
        self._write_raw(*saved)
        self._read_raw()
        ti.sync()
        self._prepare_s = time.perf_counter() - t0
        self._times = times
        self._fresh = False
        self._cache_warm, self._cache_note = cache_verdict(self._signature(), before,
                                                           self._prepare_s)

    def _signature(self) -> str:
        import hashlib
        h = hashlib.sha256()
        for name in SOURCES:
            with open(os.path.join(os.path.dirname(__file__), name), "rb") as f:
                h.update(f.read())
        src = h.hexdigest()[:12]
        return "|".join(str(v) for v in (
            ti.__version__, src, self.ARCH, self.options.precision, self.fast_math, self.TUNED,
            self.particle_order, self.phase_timing, self.threads if self.ARCH == "cpu" else 0, self.n, self.nb,
            self._k.tree.id))

    def advance(self, nsteps: int) -> None:
        self._ensure()
        n = int(nsteps)
        if not self.TUNED:
            self._steps(n)
            return
        # tuned: a list longer than its stride is detected after the steps (no host
        # round trip per step); the steps are then redone from a snapshot with a longer
        # stride
        while True:
            k = self._k
            k.keep(True)
            skin = self._read_skin()
            nreb0 = int(k.st[S_NREB])
            times = dict(self._times)
            self._steps(n)
            st = k.st.to_numpy()
            if st[S_OVF] <= self._cap:
                self._nreb = self._nreb_base + int(st[S_NREB])
                return
            k.keep(False)
            self._times = times
            self._nreb_base += nreb0            # the redone steps' rebuilds count once
            self._cap = int(st[S_OVF]) + CAP_GROW
            self._grown += 1
            self._evict()                       # new fields with the longer stride
            self._evictions -= 1
            self._skin_state = skin             # the steps are redone from the same skin
            self._ensure()

    def synchronize(self) -> None:
        if self._k is not None and self._gen == _Runtime.gen:
            ti.sync()

    def state(self) -> State:
        if self._k is not None and self._gen == _Runtime.gen:
            pos, vel, prs, typ = self._read_raw()
        elif self._host is not None:
            pos, vel, prs, typ = self._host
        else:
            raise RuntimeError(f"{self.NAME}: no state loaded")
        if self.params.dim == 2:
            pos, vel = pos[:, [0, 2]], vel[:, [0, 2]]
        return State(pos=np.ascontiguousarray(pos, dtype=np.float64),
                     vel=np.ascontiguousarray(vel, dtype=np.float64),
                     prs=np.asarray(prs, dtype=np.float64), types=np.asarray(typ, dtype=np.int8))

    def phase_times(self) -> dict:
        if not self.phase_timing:
            return {}
        return dict(self._times)

    def info(self) -> dict:
        cfg = ti.lang.impl.current_cfg() if _Runtime.key is not None else None
        return {
            "variant": "tuned" if self.TUNED else "paper",
            "taichi": ".".join(str(v) for v in ti.__version__),
            "arch_requested": self.ARCH,
            "arch": str(cfg.arch) if cfg is not None else None,
            "precision": self.options.precision,
            "threads": self.threads if self.ARCH == "cpu" else None,
            "fast_math": self.fast_math,
            "offline_cache": cache_dir(),
            "cache_warm": self._cache_warm,
            "cache_warm_rule": self._cache_note,
            "prepare_s": self._prepare_s,
            "ti_init_s": self._init_s,
            "reinits_in_process": _Runtime.inits,
            "evictions": self._evictions,
            "buckets": [self.nbx, self.nby, self.nbz],
            "neighbour_search": (
                "neighbour lists with a skin (candidates within re + skin, r < re tested at "
                "every use), rebuilt in the step kernel: parallel counting sort into cells, "
                "fluid renumbered along the cells" if self.TUNED
                else "linked-list buckets, serialised build, 27 buckets"),
            "particle_order": self.particle_order,
            "cpu_loops": (None if self.ARCH != "cpu" or not self.TUNED
                          else "serial (one thread)" if self.threads == 1
                          else "thread pool; short loops serial"),
            "kernel_launches_per_step": (6 if self.phase_timing else 1)
                                        if self.TUNED else 9,
            "final_pressure": "after the last step of advance(n)" if self.TUNED else "every step",
            "phase_timing": self.phase_timing,
            **({**self._skin_info(), "cells_per_re": self.cells_per_re,
                "rebuilds": self._nreb, "neighbour_list_stride": self._cap,
                "neighbour_list_grown": self._grown,
                "cells": [self._tg["nbx"], self._tg["nby"], self._tg["nbz"]] if hasattr(self, "_tg") else None}
               if self.TUNED else {}),
        }

    def close(self) -> None:
        if self._k is not None and self._gen == _Runtime.gen:
            try:
                self._k.tree.destroy()
            except Exception:
                pass
        self._k = None
        self._host = None
        _Runtime.live.discard(self)
