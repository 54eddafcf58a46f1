"""The step drivers of the Taichi solver (`taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`,
`taichi-gpu-tuned`; solver.py is the Solver): which kernels a step launches on each
architecture, with and without phase timing (a mixin of the solver class).

Scheme: docs/EMPS-SPEC.md section 2, steps 1-8 in order (solver.py says how); no deviations.
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import time

import taichi as ti

from .slots import S_FLAG, S_HELD


class _Stepping:
    """n steps of the solver's kernels (self._k): the paper-style variant's stages, or
    the tuned variant's fused launches."""

    def _step_once(self, timing: bool, last: bool = True):
        if self.TUNED:
            return self._step_tuned(timing, last)
        k = self._k
        if not timing:
            if not self._fresh:
                k.make_buckets()
            k.calculate_a()
            k.move_predictor()
            k.make_buckets()
            if self.params.collision:
                k.collision()
            k.calculate_p()
            k.pressure_gradient()
            k.move_corrector()
            k.make_buckets()
            k.calculate_p()
            self._fresh = True
            return
        t = self._times
        pc = time.perf_counter

        def run(phase, fn):
            ti.sync()
            t0 = pc()
            fn()
            ti.sync()
            t[phase] += pc() - t0

        if not self._fresh:
            run("neighbour_build", k.make_buckets)
        run("viscosity_predictor", k.calculate_a)
        run("viscosity_predictor", k.move_predictor)
        run("neighbour_build", k.make_buckets)
        if self.params.collision:
            run("collision", k.collision)
        run("pressure", k.calculate_p)
        run("gradient_corrector", k.pressure_gradient)
        run("gradient_corrector", k.move_corrector)
        run("neighbour_build", k.make_buckets)
        run("pressure", k.calculate_p)
        self._fresh = True

    def _step_tuned(self, timing: bool, last: bool):
        """One step of the tuned variant, plus the end-of-step pressure after the last
        step: one kernel launch (the rebuilds are decided and run inside it), or, with
        phase timing, one a phase and the rebuild when the flag is set."""
        k = self._k
        coll = bool(self.params.collision)
        if not timing:
            if not self._fresh:
                k.force_rebuild()
            k.step_fused(coll)
            if last:
                k.final_pressure()
            self._fresh = True
            return
        t = self._times
        pc = time.perf_counter

        def run(phase, fn, *a):
            ti.sync()
            t0 = pc()
            fn(*a)
            ti.sync()
            t[phase] += pc() - t0

        if not self._fresh:
            run("neighbour_build", k.force_rebuild)
        run("viscosity_predictor", k.k_visc_pred)
        if k.st[S_FLAG]:
            run("neighbour_build", k.k_rebuild)
        run("collision_pressure", k.k_collpres, coll)
        run("wall_pressure", k.k_walls)
        run("gradient_corrector", k.k_grad_corr)
        if k.st[S_FLAG]:
            run("neighbour_build", k.k_rebuild)
        if last:
            run("pressure", k.final_pressure)
        self._fresh = True

    def _steps(self, n: int) -> None:
        if self.TUNED and self.ARCH == "cpu" and not self.phase_timing:
            return self._steps_cpu(n)
        for s in range(n):
            self._step_once(self.phase_timing, last=(s == n - 1))

    def _steps_cpu(self, n: int) -> None:
        """n steps of the tuned variant on the CPU: steps 4-7 of one step and 2-3 of the
        next are one launch unless a rebuild falls between them; after each launch the
        host reads the flag and launches the rebuild when it is set."""
        if n <= 0:
            return
        k, st, coll = self._k, self._k.st, bool(self.params.collision)
        if not self._fresh:
            k.force_rebuild()
        k.k_visc_pred()
        if st[S_FLAG]:
            k.k_rebuild()
        for _ in range(n - 1):
            k.k_rest_next(coll)
            code = st[S_HELD]
            if code:
                k.k_rebuild()
                if code > 1:                    # held: steps 2-3 after the rebuild
                    k.k_visc_pred()
                    if st[S_FLAG]:
                        k.k_rebuild()
        k.k_rest(coll)
        if st[S_FLAG]:
            k.k_rebuild()
        k.final_pressure()
        self._fresh = True
