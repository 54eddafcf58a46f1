"""An independent oracle: one EMPS step (spec section 2) on all pairs, O(N^2),
in vectorised numpy, with no cell structure at all. Used by the tests to check
every implementation's neighbour search and arithmetic on random scenes
(jittered_state makes them; the oracle tests, the switch tests and the numba-cuda
simulator check share it).
"""

from __future__ import annotations

import numpy as np

from emps_bench.impls.base import FLUID, GHOST, WALL, Params, State


def _pairs(pos: np.ndarray, live: np.ndarray, re: float):
    d = pos[None, :, :] - pos[:, None, :]          # d[i, j] = x_j - x_i
    r2 = np.einsum("ijk,ijk->ij", d, d)
    nb = (r2 < re * re) & live[None, :] & live[:, None]
    np.fill_diagonal(nb, False)
    r = np.sqrt(np.where(nb, r2, 1.0))
    w = np.where(nb, re / r - 1.0, 0.0)
    return d, r2, nb, w


def neighbour_sets(pos: np.ndarray, types: np.ndarray, re: float) -> list[set]:
    _, _, nb, _ = _pairs(pos, types != GHOST, re)
    return [set(np.nonzero(row)[0].tolist()) for row in nb]


def _domain(p: Params, pos, types, vel, prs):
    lo, hi = np.array(p.domain_min), np.array(p.domain_max)
    inside = np.all((pos >= lo) & (pos <= hi), axis=1)
    out = (types == FLUID) & ~inside
    types[out] = GHOST
    vel[out] = 0.0
    prs[out] = 0.0


def _pressure(p: Params, pos, types, rho):
    live = types != GHOST
    _, _, _, w = _pairs(pos, live, p.re)
    n = w.sum(axis=1)
    return np.where(live & (n > p.n0), rho * p.A2 * (n - p.n0), 0.0)


def step(p: Params, s: State) -> State:
    pos, vel, types = s.pos.copy(), s.vel.copy(), s.types.copy()
    prs = s.prs.copy()
    rho = np.where(types == WALL, p.rho_wall, p.rho_fluid)
    fluid = types == FLUID
    g = np.array(p.g)
    # 2. viscosity and gravity
    _, _, _, w = _pairs(pos, types != GHOST, p.re)
    u = np.where((types == FLUID)[:, None], vel, 0.0)
    acc = np.zeros_like(pos)
    if p.viscosity:
        acc = p.A1 * np.einsum("ij,ijk->ik", w, u[None, :, :] - u[:, None, :])
    acc = acc + g
    # 3. predictor
    vel[fluid] += acc[fluid] * p.dt
    pos[fluid] += vel[fluid] * p.dt
    _domain(p, pos, types, vel, prs)
    fluid = types == FLUID
    # 4. collision
    if p.collision:
        d, r2, nb, _ = _pairs(pos, types != GHOST, p.re)
        close = nb & (r2 < p.rlim * p.rlim)
        dv = vel[:, None, :] - vel[None, :, :]
        s_ij = np.einsum("ijk,ijk->ij", dv, d)
        hit = close & (s_ij > 0) & fluid[:, None]
        mi, mj = rho[:, None], rho[None, :]
        f = np.where(hit, s_ij * (1 + p.restitution) * mj / (mi + mj) / np.where(hit, r2, 1.0), 0.0)
        vel = vel - np.einsum("ij,ijk->ik", f, d)
    # 5. pressure
    prs = _pressure(p, pos, types, rho)
    # 6. gradient
    d, r2, nb, w = _pairs(pos, types != GHOST, p.re)
    pj = np.where(nb, prs[None, :], np.inf)
    p_hat = np.minimum(prs, pj.min(axis=1))
    coef = np.where(nb, (prs[None, :] - p_hat[:, None]) / np.where(nb, r2, 1.0) * w, 0.0)
    acc = (p.A3 / rho)[:, None] * np.einsum("ij,ijk->ik", coef, d)
    # 7. corrector
    vel[fluid] += acc[fluid] * p.dt
    pos[fluid] += acc[fluid] * p.dt * p.dt
    _domain(p, pos, types, vel, prs)
    # 8. pressure again
    prs = _pressure(p, pos, types, rho)
    return State(pos=pos, vel=vel, prs=prs, types=types)


def jittered_state(scene, seed: int, ghosts: bool = True) -> State:
    """The scene's initial state with every fluid particle moved by up to +-0.3 l0 per axis
    (so some pairs come closer than rlim and collide), random N(0, 0.5) m/s velocities and,
    when `ghosts`, 1 in 20 fluid particles made ghosts: a dense, irregular test scene."""
    rng = np.random.default_rng(seed)
    st = scene.initial_state()
    fluid = np.nonzero(st.types == FLUID)[0]
    shape = (len(fluid), st.pos.shape[1])
    st.pos[fluid] += rng.uniform(-0.3, 0.3, size=shape) * scene.l0
    st.vel[fluid] = rng.normal(0, 0.5, size=shape)
    if ghosts:
        gh = rng.choice(fluid, size=max(1, len(fluid) // 20), replace=False)
        st.types[gh] = GHOST
        st.vel[gh] = 0.0
    return st
