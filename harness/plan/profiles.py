"""Benchmark profiles as data: run lengths, repeats, budgets, the cases and spacings of each
plan, and the scaling points derived from them.

`default` is the first result of `emps bench default` (`make bench`): every implementation
over one short horizon (`steps`, equal for all, so every ratio compares like with like; the
slow reference over `slow_steps`, marked as such in the table), one timed repeat, and no
speed-device or phase runs, so the whole plan fits about ten minutes on a 2-core machine.
`full` is the paper's whole-run plan (`emps bench default --profile full`, `emps bench
table1`); `quick` is the smoke profile of CI. `busy`: the plans of the side-by-side table add a
threaded run with one core kept busy (harness.plan.busy); `size_*`: the size plan. Read by the planner (harness.plan.bench) and
by the report (which finds scaling records by these points); it imports neither."""

from __future__ import annotations

import math
from typing import Optional

from emps_bench.harness.case.case import load_case

# the size plan (`emps bench size`): dam_break_3d, then MARIN from 0.04 m to 0.01 m (about
# 19k to 1M particles), each over the same short horizon; its implementations, by role (the
# baseline; the fastest parallel one), and their threads (0: all cores)
# (0.01 m at dt 2.5e-4: the case's 5e-4 s breaks the Courant bound there, c dt / l0 <= 1)
SIZE_POINTS = (("dam_break_3d", {}),) + tuple(
    ("marin_obstacle_3d", {"geometry.spacing": sp}) for sp in (0.04, 0.03, 0.02)) + (
    ("marin_obstacle_3d", {"geometry.spacing": 0.01, "run.dt": 0.00025}),)
SIZE_IMPLS = (("baseline", 1), ("parallel", 0))

PROFILES = {
    "default": {"steps": 500, "slow_steps": 3, "repeat": 1, "warmup": 10, "budget_s": None,
                "devices": False, "phases": False,
                "measure_steps": 500, "phase_steps": 500, "scaling_steps": 500,
                "table2_spacings": (0.04, 0.03, 0.02),
                "strong": (("dam_break_3d", {}),),
                "weak_case": "marin_obstacle_3d", "weak_spacings": (0.08, 0.07, 0.06, 0.05, 0.04),
                "resolution": {"dam_break_2d": (0.1, 0.08, 0.06, 0.05),
                               "dam_break_3d": (0.1, 0.08)},
                "resolution_steps": 1000, "marin_steps": 200, "busy": True,
                "size_points": SIZE_POINTS, "size_steps": 100, "size_impls": SIZE_IMPLS,},
    "quick": {"steps": 20, "slow_steps": 2, "repeat": 1, "warmup": 2, "budget_s": None,
              "measure_steps": 20, "phase_steps": 10, "scaling_steps": 20,
              "table2_spacings": (0.06, 0.05, 0.04), "strong": (("dam_break_3d", {}),),
              "weak_case": "marin_obstacle_3d", "weak_spacings": (0.08, 0.07, 0.06, 0.05, 0.04),
              "resolution": {"dam_break_2d": (0.1, 0.08, 0.06, 0.05),
                             "dam_break_3d": (0.1, 0.08)},
              "resolution_steps": 1000, "marin_steps": 200, "devices": True, "phases": True,
              "busy": True, "size_steps": 5, "size_impls": SIZE_IMPLS,
              "size_points": (("dam_break_3d", {"geometry.spacing": 0.04}),
                              ("marin_obstacle_3d", {"geometry.spacing": 0.08}))},
    "full": {"steps": None, "slow_steps": 5, "repeat": 3, "warmup": 10, "budget_s": 600.0,
             "measure_steps": 500, "phase_steps": 200, "scaling_steps": 500,
             "table2_spacings": (0.04, 0.03, 0.02),
             "strong": (("dam_break_3d", {}), ("marin_obstacle_3d", {"geometry.spacing": 0.02})),
             "weak_case": "marin_obstacle_3d",
             "weak_spacings": (0.04, 0.035, 0.03, 0.025, 0.02, 0.0175, 0.015, 0.0125),
             "resolution": {"dam_break_2d": (0.1, 0.08, 0.06, 0.05, 0.04, 0.03, 0.02, 0.015, 0.01),
                            "dam_break_3d": (0.1, 0.08, 0.06, 0.05, 0.04, 0.03)},
             "resolution_steps": None, "marin_steps": None, "devices": True, "phases": True,
             "busy": True,
             "size_points": SIZE_POINTS, "size_steps": 100, "size_impls": SIZE_IMPLS,},
}


def default_profile(bench: str) -> str:
    """The profile of `emps bench NAME` without --profile: the short first result for the
    default plan, the paper's lengths for every other plan."""
    return "default" if bench == "default" else "full"


def scaling_threads(ncores: int, threads: Optional[list] = None) -> list[int]:
    """Thread counts of the scaling plan: the powers of two below the core count, and it."""
    if threads:
        return sorted(set(threads))
    t, out = 1, []
    while t < ncores:
        out.append(t)
        t *= 2
    return sorted(set(out + [ncores]))


def weak_points(p: dict, threads: list[int]) -> list[tuple[float, int]]:
    """(spacing, threads) of the weak-scaling plan: per thread count, the spacing whose
    particle count is nearest (in log) to threads x the coarsest one's."""
    from emps_bench.harness.case.scene import estimate_particles
    cands = []
    for sp in p["weak_spacings"]:
        c = load_case(p["weak_case"], {"geometry.spacing": sp})
        cands.append((sp, estimate_particles(c)))
    base = cands[0][1]
    out, used = [], set()
    for t in threads:
        sp, n = min(cands, key=lambda c: abs(math.log(c[1] / (t * base))))
        if sp in used:
            continue
        used.add(sp)
        out.append((sp, t))
    return out
