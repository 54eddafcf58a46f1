"""Python side of the CUDA solvers `cuda-classic` and `cuda` (module emps_cuda).

Scheme: docs/EMPS-SPEC.md section 2; the engines are in src/engine_*.cu, the kernels'
per-particle bodies in src/cuda_bodies.hpp.
`cuda-classic`: one thread per particle, one kernel per stage, linked-list buckets
(atomicExch) of width 1.1 re, rebuilt when a particle moved more than 0.1 re since the
build. `cuda`: particles sorted by cell, fused kernels, state resident on the GPU, the
step loop replayed as a CUDA graph; optionally Verlet (skin) lists. Both keep the
harness's particle order in state().

Options (options.extra) for `cuda`: deterministic (default True: the order inside each
cell is by original index, so results never depend on atomic ordering; False keeps the
atomic order of the counting sort), tpp (threads per particle, 1/2/4/8/16/32; default:
doubled until about 250k threads, so 16 for dam_break_3d, 2 for MARIN 0.02, 1 at 1M),
cell_div (1 or 2 cells per 1.1 re; default 2 from 500k particles, else 1), pad (0.1),
chunk (steps per graph, 16), graph (True), conditional (True: rebuilds in conditional
graph nodes, falling back to flag-gated kernels if the driver refuses), block (128),
skin (Verlet skin in l0, 0 .. 2, default 0: walk the cells at every use; > 0: candidate
lists within re + skin, rebuilt when a fluid particle moved more than skin / 2),
list_cap (candidate slots per particle; 0: from the load's largest count; a particle
with more walks the cells), fluid_launch (True: the viscosity and gradient kernels run
over the fluid list only). `cuda-classic` takes pad, block and device. The option list
and its ranges are the registry's (ImplSpec.options in impls/__init__.py); emps_cuda
keeps its own guard for direct calls. The kernels' logic is tested without a GPU through
the host launcher emps_cuda_host (the same kernel bodies in a C++ loop;
tests/test_cuda_host.py).

Deviations from the spec: none in the arithmetic; neighbour sums are taken in a different
order than the Python reference (rounding-level differences). The end-of-step pressure
(spec step 8) is computed once at the end of each advance() call: it is an output only,
and the next step recomputes the pressure before using it.
"""

from __future__ import annotations

import numpy as np

from emps_bench.impls.base import Options, Params, Solver, State


class CudaSolver(Solver):
    VARIANT = "cuda"

    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        from emps_bench import emps_cuda
        if options.precision not in ("f64", "f32"):
            raise ValueError(f"precision: '{options.precision}'; allowed: f64, f32")
        p = params
        pd = {"dim": p.dim, "l0": p.l0, "re": p.re, "n0": p.n0, "A1": p.A1, "A2": p.A2,
              "A3": p.A3, "rho_fluid": p.rho_fluid, "rho_wall": p.rho_wall, "dt": p.dt,
              "restitution": p.restitution, "rlim": p.rlim, "viscosity": bool(p.viscosity),
              "collision": bool(p.collision), "g": list(p.g),
              "domain_min": list(p.domain_min), "domain_max": list(p.domain_max)}
        from emps_bench import impls
        # the registry's schema (impls/__init__.py) is the option list: checked values only
        od = {"variant": self.VARIANT, "precision": options.precision,
              **impls.get(self.VARIANT).check_options(options.extra)}
        self._engine = emps_cuda.Engine(pd, od)
        self._n = 0

    def load(self, state: State) -> None:
        self._n = len(state.types)
        self._engine.load(np.ascontiguousarray(state.pos, dtype=np.float64),
                          np.ascontiguousarray(state.vel, dtype=np.float64),
                          np.ascontiguousarray(state.prs, dtype=np.float64),
                          np.ascontiguousarray(state.types, dtype=np.int8))

    def prepare(self) -> None:
        self._engine.prepare()

    def advance(self, nsteps: int) -> None:
        self._engine.advance(int(nsteps))

    def synchronize(self) -> None:
        self._engine.synchronize()

    def state(self) -> State:
        pos, vel, prs, types = self._engine.state()
        return State(pos=pos, vel=vel, prs=prs, types=types)

    def info(self) -> dict:
        from emps_bench import emps_cuda
        d = dict(self._engine.info())
        try:
            d["device"] = emps_cuda.device_info().get("name")
        except Exception:  # noqa: BLE001 - info must not fail
            pass
        return d

    def close(self) -> None:
        self._engine = None
