"""Shared checks of the adaptive skin (the `skin_steps` and `skin_cost` options) for the implementations
that own it here (tests/test_numba.py, tests/test_taichi.py); the generic test over every
implementation declaring the option is in tests/test_contract.py."""

from __future__ import annotations

import numpy as np

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import states_at
from emps_bench.impls.base import GHOST
from emps_bench.impls.skin import SKIN_COST_DEFAULT

STEPS = 200


def dam_break_at_dt_5e4():
    case = load_case("dam_break_2d", ["run.dt=0.0005"])
    return derive_params(case), build_scene(case).initial_state()


def check_adaptive_skin_gives_the_states_of_skin0(name: str, threads: int = 2) -> dict:
    """At dt 5e-4 the adaptive skin (the default balanced rule, a cheaper modelled rebuild,
    and the N x rate rule with a short target) gives the state of skin 0 (lists rebuilt after
    every position update) after STEPS steps: the same types, live positions within 1e-9 m
    (only the summation order differs), far fewer rebuilds than skin 0 and fewer than the
    fixed default skin; a cheaper rebuild or a shorter target rebuilds more often; info()
    says the skin and the options."""
    p, s = dam_break_at_dt_5e4()
    runs = {}
    for key, extra in (("zero", {"skin": 0, "skin_steps": 0}), ("fixed", {"skin_steps": 0}),
                       ("default", {}), ("cheap", {"skin_cost": 1}),
                       ("n16", {"skin_steps": 16, "skin_cost": 0}),
                       ("short", {"skin_steps": 4, "skin_cost": 0})):
        st, _, info = states_at(name, p, s, [STEPS], "f64", threads, extra)
        runs[key] = (st[STEPS], info)
    z, zi = runs["zero"]
    assert zi["rebuilds"] >= 2 * STEPS
    for key, (st, info) in runs.items():
        assert np.array_equal(z.types, st.types), key
        live = z.types != GHOST
        assert np.abs(z.pos[live] - st.pos[live]).max() < 1e-9, key
        assert np.abs(z.vel[live] - st.vel[live]).max() < 1e-6, key
    d, di = runs["default"]
    assert di["skin_steps"] == 16 and 0.05 <= di["skin_l0"] <= 1.0
    assert di["skin_cost"] == SKIN_COST_DEFAULT and "least modelled cost" in di["skin_rule"]
    assert runs["fixed"][1]["skin_l0"] == runs["fixed"][1]["skin_initial_l0"]
    assert di["rebuilds"] < runs["fixed"][1]["rebuilds"] < zi["rebuilds"]
    assert di["rebuilds"] < runs["cheap"][1]["rebuilds"]        # a cheaper rebuild: more
    assert runs["n16"][1]["rebuilds"] < runs["short"][1]["rebuilds"]   # a shorter target: more
    assert STEPS / runs["n16"][1]["rebuilds"] >= 8               # about 16 steps a rebuild
    assert STEPS / di["rebuilds"] >= 2
    return {k: v[1]["rebuilds"] for k, v in runs.items()}
