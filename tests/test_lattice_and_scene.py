"""Oracles: lattice n0 and lambda (spec check values) and particle counts."""

import math

import pytest

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params, lattice_constants
from emps_bench.harness.case.scene import FLUID, WALL, build_scene, lattice_count


def test_n0_lambda_3d():
    n0, lam, count = lattice_constants(3, 2.1)
    assert count == 32
    assert math.isclose(n0, 14.41858, abs_tol=5e-6)
    assert math.isclose(lam, 1.70174, abs_tol=5e-6)
    p = derive_params(load_case("dam_break_3d"))
    assert math.isclose(p.lam, 6.80695e-4, rel_tol=1e-5)


def test_n0_lambda_2d():
    n0, lam, count = lattice_constants(2, 2.1)
    assert count == 12
    assert math.isclose(n0, 6.539697, abs_tol=5e-7)
    assert math.isclose(lam, 1.388351, abs_tol=5e-7)


def test_derived_constants():
    c = load_case("dam_break_3d")
    p = derive_params(c)
    assert math.isclose(p.A1, 2 * 1e-6 * 3 / (p.n0 * p.lam))
    assert math.isclose(p.A2, 22.0 ** 2 / p.n0)
    assert math.isclose(p.A3, -3 / p.n0)
    assert math.isclose(p.re, 0.042)


@pytest.mark.parametrize("case,overrides,fluid,wall,obstacle", [
    ("dam_break_3d", [], 3380, 15756, 0),
    ("dam_break_2d", [], 338, 366, 0),
    ("marin_obstacle_3d", [], 10500, 25314, 200),
    ("marin_obstacle_3d", ["geometry.spacing=0.03"], 25080, 43005, 420),
    ("marin_obstacle_3d", ["geometry.spacing=0.02"], 85400, 94458, 1440),
])
def test_particle_counts(case, overrides, fluid, wall, obstacle):
    s = build_scene(load_case(case, overrides))
    assert s.counts["fluid"] == fluid
    assert s.counts["wall"] == wall
    assert s.counts["obstacle"] == obstacle
    assert s.counts["total"] == fluid + wall + obstacle == s.n
    assert (s.types == FLUID).sum() == fluid
    assert (s.types == WALL).sum() == wall + obstacle


def test_dam_break_3d_total():
    assert build_scene(load_case("dam_break_3d")).n == 19136


def test_marin_large_count():
    s = build_scene(load_case("marin_obstacle_3d", ["geometry.spacing=0.01", "run.dt=2.5e-4"]))
    assert (s.counts["fluid"], s.counts["wall"], s.counts["obstacle"]) == (683200, 363672, 10880)


def test_lattice_rounding_half_even():
    assert lattice_count(3.22, 0.04) == 80      # 80.5 -> 80 gives the paper's counts
    assert lattice_count(1.0, 0.02) == 50
    assert lattice_count(3.22, 0.03) == 107


def test_positions_are_integer_multiples():
    s = build_scene(load_case("dam_break_2d"))
    idx = s.pos / s.l0
    assert abs(idx - idx.round()).max() < 1e-9
    # the wall's inner face lies half a spacing outside the outermost inner site
    fluid = s.pos[s.types == FLUID]
    assert fluid[:, 0].min() == 0.0 and math.isclose(fluid[:, 0].max(), 0.24)


def test_still_tank_closed_top():
    s = build_scene(load_case("still_tank_2d"))
    top = s.pos[:, 1].max()
    assert math.isclose(top, (20 + 3) * 0.02)       # lid rows above the last wall row
    assert s.counts["fluid"] == 15 * 16
