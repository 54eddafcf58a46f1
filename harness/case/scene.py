"""Scene builder: a case -> initial particles, from integer lattice indices.

Spec section 3. Site (i, j, k) sits at (i l0, j l0, k l0); the vertical axis is
the last one. Along a horizontal axis of inner length L the inner sites are
i = 0 .. N-1 with N = round(L / l0) (round half to even, as Python's round: it
is the rounding that gives the paper's counts, e.g. 3.22 / 0.04 = 80.5 -> 80);
the wall layers are i = -layers .. -1 and N .. N+layers-1. The bottom wall is
k = -layers .. -1; side walls rise to K = round(wall_top / l0). A closed top
adds `layers` lid rows k = K+1 .. K+layers over the whole width. Fluid and
obstacle membership is decided on indices, from bounds inclusive with a
tolerance of 1e-9 l0; no accumulated floats are compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emps_bench.harness.case.case import SITE_TOL, Case, CaseError
from emps_bench.impls.base import FLUID, GHOST, WALL

TYPE_NAMES = {FLUID: "fluid", WALL: "wall", GHOST: "ghost"}

# Refuse to enumerate more lattice sites than this (memory of the builder itself).
MAX_SITES = 400_000_000


def lattice_count(length: float, l0: float) -> int:
    """N = round(L / l0), round half to even, after snapping float noise."""
    return int(round(round(length / l0, 9)))


def index_range(lo: float, hi: float, l0: float) -> tuple[int, int]:
    """Integer sites i with lo <= i l0 <= hi (inclusive, tolerance 1e-9 l0)."""
    return int(math.ceil(lo / l0 - SITE_TOL)), int(math.floor(hi / l0 + SITE_TOL))


@dataclass
class Scene:
    pos: np.ndarray          # (N, dim) float64, m
    vel: np.ndarray          # (N, dim) float64, m/s
    types: np.ndarray        # (N,) int8: FLUID 0, WALL 1, GHOST -1
    dim: int
    l0: float
    counts: dict = field(default_factory=dict)
    blocks: dict = field(default_factory=dict)   # fluid block name -> info

    @property
    def n(self) -> int:
        return int(self.types.shape[0])

    def initial_state(self):
        """The state a run starts from: copies of the positions, velocities and types, p = 0."""
        from emps_bench.impls.base import State
        return State(pos=self.pos.copy(), vel=self.vel.copy(), prs=np.zeros(self.n),
                     types=self.types.copy())


def grid(case: Case):
    geo = case.data["geometry"]
    dim, l0, L = case.dim, case.spacing, int(geo["wall_layers"])
    n_inner = [lattice_count(x, l0) for x in geo["tank_inner"]]
    for a, n in enumerate(n_inner):
        if n < 1:
            raise CaseError(f"geometry.tank_inner.{a} = {geo['tank_inner'][a]} m is shorter than "
                            f"one spacing ({l0} m)")
    k_top = lattice_count(geo["wall_top"], l0)
    k_max = k_top + (L if geo["top"] == "closed" else 0)
    lo = [-L] * (dim - 1) + [-L]
    hi = [n + L - 1 for n in n_inner] + [k_max]
    return n_inner, k_top, lo, hi


def estimate_particles(case: Case) -> int:
    """Upper bound on the particle count, from index arithmetic alone."""
    n_inner, k_top, lo, hi = grid(case)
    box = 1
    for a in range(case.dim):
        box *= hi[a] - lo[a] + 1
    inner = 1
    for n in n_inner:
        inner *= n
    inner *= k_top + 1
    fluid = 0
    l0 = case.spacing
    for blk in case.data["geometry"]["fluid"]:
        c = 1
        for a in range(case.dim):
            i0, i1 = index_range(blk["min"][a], blk["max"][a], l0)
            c *= max(0, i1 - i0 + 1)
        fluid += c
    return box - inner + fluid


def build_scene(case: Case) -> Scene:
    geo = case.data["geometry"]
    dim, l0 = case.dim, case.spacing
    n_inner, k_top, lo, hi = grid(case)
    n_sites = 1
    for a in range(dim):
        n_sites *= hi[a] - lo[a] + 1
    if n_sites > MAX_SITES:
        raise CaseError(f"geometry.spacing = {l0} m gives {n_sites:,} lattice sites, more than the "
                        f"builder's limit of {MAX_SITES:,}; allowed: a coarser spacing")
    axes = [np.arange(lo[a], hi[a] + 1, dtype=np.int64) for a in range(dim)]
    # lattice order: x fastest, vertical slowest
    mesh = np.meshgrid(*axes, indexing="ij")
    idx = np.stack([m.transpose(tuple(reversed(range(dim)))).ravel() for m in mesh], axis=1)

    inner = np.ones(len(idx), dtype=bool)
    for a in range(dim - 1):
        inner &= (idx[:, a] >= 0) & (idx[:, a] <= n_inner[a] - 1)
    inner &= (idx[:, dim - 1] >= 0) & (idx[:, dim - 1] <= k_top)

    def in_box(bmin, bmax) -> np.ndarray:
        m = np.ones(len(idx), dtype=bool)
        for a in range(dim):
            i0, i1 = index_range(bmin[a], bmax[a], l0)
            m &= (idx[:, a] >= i0) & (idx[:, a] <= i1)
        return m

    kind = np.full(len(idx), -2, dtype=np.int8)    # -2: no particle
    kind[~inner] = WALL
    blocks = {}
    fluid_any = np.zeros(len(idx), dtype=bool)
    for blk in geo["fluid"]:
        m = in_box(blk["min"], blk["max"]) & inner
        fluid_any |= m
        i0, i1 = index_range(blk["min"][0], blk["max"][0], l0)
        k0, k1 = index_range(blk["min"][dim - 1], blk["max"][dim - 1], l0)
        blocks[blk["name"]] = {"sites": int(m.sum()), "x_index": [i0, min(i1, n_inner[0] - 1)],
                               "width": (min(i1, n_inner[0] - 1) - i0 + 1) * l0,
                               "height": (min(k1, k_top) - k0 + 1) * l0}
    kind[fluid_any] = FLUID
    n_obstacle = 0
    for ob in geo["obstacles"]:
        m = in_box(ob["min"], ob["max"]) & inner
        n_obstacle += int((m & (kind != WALL)).sum())
        kind[m] = WALL
    keep = kind != -2
    idx = idx[keep]
    types = kind[keep].astype(np.int8)
    pos = idx.astype(np.float64) * l0
    n_fluid = int((types == FLUID).sum())
    if n_fluid == 0:
        raise CaseError("geometry.fluid: the fluid blocks contain no lattice site")
    counts = {"fluid": n_fluid, "wall": int((types == WALL).sum()) - n_obstacle,
              "obstacle": n_obstacle, "total": int(len(types)),
              "lattice": {"inner": n_inner, "wall_top_row": k_top}}
    return Scene(pos=pos, vel=np.zeros_like(pos), types=types, dim=dim, l0=l0,
                 counts=counts, blocks=blocks)


_SCENES: dict = {}


def build_scene_cached(case: Case) -> Scene:
    """build_scene, kept for the last few cases (by case hash): a run, its record and its
    checks build one case's scene once."""
    key = case.hash
    if key not in _SCENES:
        if len(_SCENES) > 8:
            _SCENES.clear()
        _SCENES[key] = build_scene(case)
    return _SCENES[key]
