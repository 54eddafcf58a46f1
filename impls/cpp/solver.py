"""Python wrapper of the C++ EMPS solvers (`cpp-classic`, `openmp-classic`, `cpp`,
`openmp`) in emps_cpp.

The state lives in the C++ object: load() copies the harness's arrays in once,
advance(n) runs n steps in C++ with the GIL released, state() copies float64 arrays
out (harness particle order). Scheme: docs/EMPS-SPEC.md section 2, in src/emps_classic.hpp
(cpp-classic, openmp-classic) and src/emps_tuned.hpp with tuned_lists.hpp, tuned_step.hpp,
tuned_simd.hpp and tuned_info.hpp (cpp, openmp). Deviations: none
(see there). Options: `options.threads` (the two OpenMP variants), `options.precision`
f64 | f32; the classic variants take no other option but phase_timing; the tuned ones, in
`options.extra` (each speed device can be switched off, so its gain can be measured):
skin (Verlet skin in l0, 0 .. 2, default 0.15; 0 = candidate lists rebuilt at every position
update), reorder (0/1: renumber the fluid in cell order at every rebuild), parallel_sort
(0/1: the cell build's counting sort in parallel in `openmp` with more than one thread),
skin_steps (target steps between rebuilds, 0 .. 10000, default 16: the skin re-chosen at each
rebuild as skin_steps x the two largest displacements per step since the last one, within
[0.05, 1] l0; 0: the fixed skin), skin_cost (0 .. 1000, default 7: a rebuild's cost in
exact-list passes; > 0 re-chooses the skin as the one of least modelled cost per step at that
displacement rate instead, impls/skin.py), thread_guard (0/1, `openmp`: run a step on 1 thread while
another process takes a core, probing the full team again later),
cells_per_re (cells per search radius re + skin, 1 .. 4), schedule ("static", "dynamic,64",
"guided", ...: the OpenMP loop schedule), eager_final_pressure (0/1: compute step 8 every
step, not only at the last step of each advance call), fuse_viscosity (0/1, default 1: step 2
summed inside the exact-list pass after the corrector, from the list just made; its time is
then part of neighbour_list), fuse_collision (0/1, default 1: step 4 inside the exact-list
pass after the predictor, likewise), simd (0/1, default 1: the explicit AVX2 loops of the
candidate build and of the exact-list compaction, f64 on a CPU with AVX2, info
list_select_isa; 0: the portable loops, the same lists), list_cap (initial list slots per
particle), phase_timing (accepted and ignored: the phases are always timed, at negligible
cost). The option list, its ranges and its error messages are the registry's (the cpp and
openmp entries' ImplSpec.options in impls/__init__.py): a solver built directly checks its
options against that schema too, and hands the native parser the normalised values; the
parser's own range checks are a guard for direct calls of emps_cpp.Sim and agree with the
registry (tests/test_cpp.py checks that).
"""

from __future__ import annotations

import numpy as np

from emps_bench.impls.base import Options, Params, Solver, State

from . import import_module

# chosen by measurement (python -m tools.cpp_bench, dam_break_3d, 2-core Xeon, fastest of
# 60-200 single-step rounds): 2-thread speed-up guided 1.88-1.99, static 1.75-1.89,
# dynamic,64 1.69-1.79 over 1 thread
DEFAULT_SCHEDULE = "guided"


def params_dict(p: Params) -> dict:
    return {
        "dim": p.dim, "l0": p.l0, "re": p.re, "n0": p.n0, "lam": p.lam, "A1": p.A1, "A2": p.A2,
        "A3": p.A3, "rho_fluid": p.rho_fluid, "rho_wall": p.rho_wall, "nu": p.nu, "c": p.c,
        "g": [float(x) for x in p.g], "dt": p.dt, "restitution": p.restitution, "rlim": p.rlim,
        "viscosity": bool(p.viscosity), "collision": bool(p.collision), "gravity": bool(p.gravity),
        "domain_min": [float(x) for x in p.domain_min],
        "domain_max": [float(x) for x in p.domain_max],
    }


def native_options(variant: str, extra: dict | None) -> dict:
    """`extra` checked against the registry's schema of `variant` (ValueError naming the
    option), as the strings emps_cpp.Sim parses: booleans "1" / "0", numbers as written."""
    from emps_bench import impls
    checked = impls.get(variant).check_options(extra)
    opts = {} if variant.endswith("classic") else {"schedule": DEFAULT_SCHEDULE}
    for key, value in checked.items():
        if key == "phase_timing":          # always timed
            continue
        opts[key] = ("1" if value else "0") if isinstance(value, bool) else str(value)
    return opts


class CppSolver(Solver):
    variant = "cpp"

    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        from emps_bench import impls
        mod = import_module()
        opts = native_options(self.variant, options.extra)
        self._sim = mod.Sim(self.variant, options.precision, params_dict(params),
                            impls.get(self.variant).clamp_threads(options.threads), opts)

    def load(self, state: State) -> None:
        self._sim.load(np.ascontiguousarray(state.pos, dtype=np.float64),
                       np.ascontiguousarray(state.vel, dtype=np.float64),
                       np.ascontiguousarray(state.prs, dtype=np.float64),
                       np.ascontiguousarray(state.types, dtype=np.int8))

    def advance(self, nsteps: int) -> None:
        self._sim.advance(int(nsteps))

    def state(self) -> State:
        pos, vel, prs, typ = self._sim.state()
        return State(pos=pos, vel=vel, prs=prs, types=typ)

    def phase_times(self) -> dict:
        t = dict(self._sim.phase_times())
        t.pop("steps", None)
        return t

    def info(self) -> dict:
        return dict(self._sim.info())

    # micro-benchmarks (tests/bench): one kernel `reps` times on the current state
    def kernel(self, name: str, reps: int = 1) -> float:
        return self._sim.kernel(name, reps)

    def memory_bytes(self) -> int:
        return int(self._sim.memory_bytes())


_CLASSES: dict = {}


def make_solver_class(variant: str):
    if variant not in _CLASSES:
        name = {"cpp-classic": "CppClassicSolver", "openmp-classic": "OpenMPClassicSolver",
                "cpp": "CppTunedSolver", "openmp": "OpenMPSolver"}[variant]
        _CLASSES[variant] = type(name, (CppSolver,), {"variant": variant,
                                                       "__doc__": f"emps_cpp variant {variant}"})
    return _CLASSES[variant]
