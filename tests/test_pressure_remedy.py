"""The output-pressure remedy (option output_pressure of python, cpp and openmp; the
registry's _OUTPUT_PRESSURE): with it on or off the implementations agree with the
reference to the spec's tolerances (section 5: positions within 1e-12 m after 1 step, types
identical; pressures within 1e-12 rho c^2, the equation of state's scale, which an error
in the average would exceed by orders of magnitude); the option changes the output
pressure and nothing else (positions, velocities and types bit for bit); and the
reference's smoothed pressure is the Shepard average of its definition, recomputed here
from the paper's state."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import states_at
from emps_bench.impls.base import FLUID, GHOST

IMPLS = ("python", "cpp", "openmp")
MODES = ("paper", "shepard")
_RUNS: dict = {}


def _setup(case: str):
    c = load_case(case)
    return derive_params(c), build_scene(c).initial_state()


_SCENES = {name: None for name in ("dam_break_2d", "still_tank_3d")}


def _states(case: str, name: str, mode: str, steps=(1, 10)):
    key = (case, name, mode, steps)
    if key not in _RUNS:
        require(name)
        if _SCENES[case] is None:
            _SCENES[case] = _setup(case)
        p, s = _SCENES[case]
        threads = 2 if name == "openmp" else 1
        _RUNS[key] = states_at(name, p, s, list(steps), "f64", threads, {"output_pressure": mode})[0]
    return _RUNS[key]


def _scale(case: str) -> float:
    p, _ = _SCENES[case]
    return p.rho_fluid * p.c ** 2


@pytest.mark.parametrize("case", ["dam_break_2d", "still_tank_3d"])
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", IMPLS[1:])
def test_option_agrees_with_the_reference(name, mode, case):
    ref = _states(case, "python", mode)
    got = _states(case, name, mode)
    tol_p = 1e-12 * _scale(case)
    for n, tol in ((1, 1e-12), (10, 1e-10)):
        assert np.array_equal(ref[n].types, got[n].types), n
        live = ref[n].types != GHOST
        assert np.abs(ref[n].pos[live] - got[n].pos[live]).max() < tol, n
        assert np.abs(ref[n].prs - got[n].prs).max() < tol_p, (n, np.abs(ref[n].prs - got[n].prs).max())


@pytest.mark.parametrize("case", ["dam_break_2d", "still_tank_3d"])
@pytest.mark.parametrize("name", IMPLS)
def test_option_changes_the_output_pressure_only(name, case):
    a = _states(case, name, "paper")
    b = _states(case, name, "shepard")
    for n in (1, 10):
        assert np.array_equal(a[n].pos, b[n].pos) and np.array_equal(a[n].vel, b[n].vel), n
        assert np.array_equal(a[n].types, b[n].types), n
        wall = a[n].types != FLUID
        assert np.array_equal(a[n].prs[wall], b[n].prs[wall]), n    # walls keep theirs
        assert np.abs(a[n].prs - b[n].prs).max() > 1e-3 * a[n].prs.max(), n


def test_reference_shepard_is_the_defined_average():
    """From the paper's state: p_i' = (p_i + sum_j W_ij p_j) / (1 + sum_j W_ij) over the
    non-ghost j != i with r < re, W = (1 - r/re)^4 (1 + 4 r/re), for every fluid i."""
    case = "dam_break_2d"
    a = _states(case, "python", "paper")[10]
    b = _states(case, "python", "shepard")[10]
    p, _ = _SCENES[case]
    live = a.types != GHOST
    pos, prs = a.pos[live], a.prs[live]
    want = b.prs[live].copy()
    fl = np.nonzero(a.types[live] == FLUID)[0]
    for i in fl:
        r = np.sqrt(((pos - pos[i]) ** 2).sum(axis=1))
        m = (r < p.re) & (np.arange(len(r)) != i)
        q = r[m] / p.re
        w = (1 - q) ** 4 * (1 + 4 * q)
        want[i] = (prs[i] + (w * prs[m]).sum()) / (1 + w.sum())
    assert np.abs(want - b.prs[live]).max() < 1e-9 * max(1.0, np.abs(prs).max())
