"""Derived parameters: lattice n0 and lambda, A1..A3 (spec section 1)."""

from __future__ import annotations

import itertools
import math

from emps_bench.harness.case.case import Case
from emps_bench.impls.base import Params


def lattice_constants(dim: int, re_ratio: float) -> tuple[float, float, int]:
    """n0, lambda / l0^2 and the neighbour count of a perfect lattice of unit
    spacing: sum over lattice points j != origin with |r_j| <= re."""
    reach = int(math.floor(re_ratio))
    n0 = 0.0
    lam = 0.0
    count = 0
    for off in itertools.product(range(-reach, reach + 1), repeat=dim):
        if not any(off):
            continue
        r = math.sqrt(sum(o * o for o in off))
        if r <= re_ratio:
            w = re_ratio / r - 1.0
            n0 += w
            lam += r * r * w
            count += 1
    return n0, lam / n0, count


def derive_params(case: Case, dt: float | None = None) -> Params:
    ph = case.data["physics"]
    dim, l0 = case.dim, case.spacing
    re_ratio = float(ph["influence_radius"])
    n0, lam_l02, _ = lattice_constants(dim, re_ratio)
    lam = lam_l02 * l0 * l0
    nu = float(ph["kinematic_viscosity"])
    c = float(ph["sound_speed"])
    terms = ph["terms"]
    g = tuple(float(x) for x in ph["gravity"]) if terms["gravity"] else tuple(0.0 for _ in range(dim))
    lo, hi = case.domain()
    return Params(
        dim=dim, l0=l0, re=re_ratio * l0, n0=n0, lam=lam,
        A1=2.0 * nu * dim / (n0 * lam), A2=c * c / n0, A3=-dim / n0,
        rho_fluid=float(ph["fluid_density"]), rho_wall=float(ph["wall_density"]),
        nu=nu, c=c, g=g, dt=float(dt if dt is not None else case.dt),
        restitution=float(ph["restitution"]), rlim=float(ph["collision_distance"]) * l0,
        viscosity=bool(terms["viscosity"]), collision=bool(terms["collision"]),
        gravity=bool(terms["gravity"]),
        domain_min=tuple(lo), domain_max=tuple(hi),
    )
