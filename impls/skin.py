"""The adaptive skin's rule, shared by the implementations that keep Verlet lists (cpp /
openmp in src/emps_common.hpp, numba in numba/lists.py, the tuned Taichi variants in
taichi/rebuild_tuned.py): at each rebuild the next skin is chosen from the displacement rate
v (the two largest displacements since the last rebuild, d1 + d2, per step).

- skin_cost = b > 0 (the default): the balanced skin. A step runs two exact-list passes over
  the candidates, a rebuild costs b such passes, the lists last s / v steps and the
  candidates grow as (re + s)^d, so the modelled cost per step is (re + s)^d (2 + b v / s);
  its least is the positive root of 2d s^2 + (d - 1) b v s - b v re = 0.
- skin_cost = 0: skin_steps x v (a fixed target of steps between rebuilds).
Either is clamped to SKIN_RANGE (in l0). skin_steps = 0 keeps the initial skin.
Scheme: docs/EMPS-SPEC.md section 2, step 1 (the neighbour structure; the skin decides
only when the lists are rebuilt, never which pairs are neighbours). Deviations: none.
"""

from __future__ import annotations

import math

SKIN_COST_DEFAULT = 7.0       # a rebuild's cost in exact-list passes (cpp, dam_break_3d)
SKIN_COST_MAX = 1000.0
SKIN_RANGE = (0.05, 1.0)      # the adaptive skin's range, in l0


def skin_cost_option(extra: dict) -> float:
    """options.extra['skin_cost'], checked (ValueError naming the option and its range)."""
    v = extra.get("skin_cost", SKIN_COST_DEFAULT)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not 0.0 <= v <= SKIN_COST_MAX:
        raise ValueError(f"options.extra.skin_cost = {v!r}: allowed numbers 0 to {SKIN_COST_MAX:g}")
    return float(v)


def balanced_skin(v: float, cost: float, re: float, d: int) -> float:
    """The skin (m) of least modelled cost per step at rate v (m per step), before clamping."""
    b = cost * v
    if not b > 0:
        return 0.0
    p = (d - 1) * b
    return (math.sqrt(p * p + 8.0 * d * b * re) - p) / (4.0 * d)


def skin_rule(steps: int, cost: float) -> str:
    """The rule in words, for info()."""
    lo, hi = SKIN_RANGE
    if not steps:
        return "fixed"
    if cost > 0:
        return (f"at each rebuild the skin of least modelled cost per step, (re + s)^d "
                f"(2 + {cost:g} v / s), v = (d1 + d2) per step since the last rebuild, within "
                f"[{lo}, {hi}] l0")
    return (f"at each rebuild clamp({steps} * v, {lo} l0, {hi} l0), v = (d1 + d2) per step "
            "since the last rebuild (two position updates a step)")
