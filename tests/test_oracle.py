"""Oracles for the neighbour search and one step: brute-force O(N^2)."""

import numpy as np
import pytest
from conftest import require, threads_for
from oracle import jittered_state, neighbour_sets, step

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import states_at
from emps_bench.impls.base import GHOST, Options


def random_scene(dim: int, seed: int):
    """dam_break_{dim}d at l0 = 0.05 m, jittered, with random velocities and a few ghosts."""
    case = load_case(f"dam_break_{dim}d", ["geometry.spacing=0.05"])
    return case, jittered_state(build_scene(case), seed)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_bucket_search_equals_brute_force(dim, seed):
    cls = require("python")
    case, st = random_scene(dim, seed)
    p = derive_params(case)
    # built without the Driver on purpose: the python reference's own bucket search
    # (make_buckets, neighbours) is an internal the Driver does not expose
    solver = cls(p, Options())
    solver.load(st)
    solver.make_buckets()
    brute = neighbour_sets(st.pos, st.types, p.re)
    for i in range(len(st.types)):
        if st.types[i] == GHOST:
            continue
        got = {j for j, *_ in solver.neighbours(i)}
        assert got == brute[i], f"particle {i}"
    assert sum(len(s) for s in brute) > 5 * len(brute)   # a dense scene, not a trivial one


@pytest.mark.parametrize("dim", [2, 3])
def test_one_step_matches_brute_force_oracle(impl, dim):
    """Every implementation's step on a random scene equals the O(N^2) oracle."""
    require(impl)
    case, st = random_scene(dim, seed=7)
    p = derive_params(case)
    got = states_at(impl, p, st, [1], threads=threads_for(impl))[0][1]
    want = step(p, st)
    assert np.array_equal(got.types, want.types)
    assert np.abs(got.pos - want.pos).max() < 1e-12
    assert np.abs(got.vel - want.vel).max() < 1e-9
    scale = max(1.0, np.abs(want.prs).max())
    assert np.abs(got.prs - want.prs).max() < 1e-9 * scale
