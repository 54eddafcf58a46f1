"""`numpy-vec`: a compact vectorised NumPy EMPS solver, shipped as an installable plugin of
emps-bench (an example of bringing your own implementation).

Scheme: docs/EMPS-SPEC.md section 2, step by step. The neighbour search sorts the non-ghost
particles by bucket (width re, one spare bucket on each side, as the paper's Algorithm 2)
and builds the list of every pair (i, j), j != i, |x_j - x_i| < re, from the 3x3(x3) bucket
stencil, after every position update (start of step, after the predictor, after the
corrector), so the search is exact. Every per-particle sum is a `np.bincount` over that
pair list. 2D runs as 3D with y = 0 (exact zeros).

Deviations from the spec: none in the arithmetic; the sums are taken in pair-list order,
so results equal the reference's to rounding, not bit for bit.
"""

from __future__ import annotations

import numpy as np

from emps_bench.impls.base import FLUID, GHOST, WALL, BucketGrid, Options, Params, Solver, State, Unavailable


class NumpySolver(Solver):
    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        if options.precision != "f64":
            raise ValueError(f"numpy-vec runs f64 only, not {options.precision}")
        BucketGrid(params).adopt(self)
        self.g3 = np.array(self.g, float)
        self.lo, self.hi = np.array(self.dmin, float), np.array(self.dmax, float)
        p = params
        self.re, self.re2, self.rlim2, self.dt = p.re, p.re * p.re, p.rlim * p.rlim, p.dt
        off = [(ox, oy, oz) for oz in (-1, 0, 1) for oy in ((0,) if p.dim == 2 else (-1, 0, 1))
               for ox in (-1, 0, 1)]
        self.offsets = [(oz * self.nby + oy) * self.nbx + ox for ox, oy, oz in off]
        self._pairs = None
        self.rebuilds = 0

    # --- state in / out ---------------------------------------------------------------
    def load(self, state: State) -> None:
        pos, vel = np.asarray(state.pos, float), np.asarray(state.vel, float)
        self.n = n = pos.shape[0]
        self.X, self.U = np.zeros((n, 3)), np.zeros((n, 3))
        cols = [0, 1, 2] if self.params.dim == 3 else [0, 2]
        self.X[:, cols], self.U[:, cols] = pos, vel
        self.P = np.array(state.prs, float)
        self.typ = np.array(state.types, np.int8)
        self.rho = np.where(self.typ == WALL, self.params.rho_wall, self.params.rho_fluid)
        self._pairs = None

    def state(self) -> State:
        cols = [0, 1, 2] if self.params.dim == 3 else [0, 2]
        return State(self.X[:, cols].copy(), self.U[:, cols].copy(), self.P.copy(), self.typ.copy())

    # --- neighbours: the pair list ------------------------------------------------------
    def pairs(self):
        """(i, j, r_ij, r^2, w) of every neighbour pair, both orders."""
        self.rebuilds += 1
        act = np.flatnonzero(self.typ != GHOST)
        b = ((self.X[act] - self.lo) / self.db).astype(np.int64) + 1
        if self.params.dim == 2:
            b[:, 1] = 0
        cell = (b[:, 2] * self.nby + b[:, 1]) * self.nbx + b[:, 0]
        order = np.argsort(cell, kind="stable")
        members, cell_sorted = act[order], cell[order]
        counts = np.bincount(cell_sorted, minlength=self.nb)
        starts = np.cumsum(counts) - counts
        I, J = [], []
        for off in self.offsets:
            nc = cell_sorted + off
            cnt = counts[nc]
            total = int(cnt.sum())
            if total == 0:
                continue
            first = np.repeat(np.cumsum(cnt) - cnt, cnt)
            I.append(np.repeat(members, cnt))
            J.append(members[np.repeat(starts[nc], cnt) + np.arange(total) - first])
        i, j = (np.concatenate(I), np.concatenate(J)) if I else (np.zeros(0, int), np.zeros(0, int))
        keep = i != j
        i, j = i[keep], j[keep]
        d = self.X[j] - self.X[i]
        r2 = np.einsum("ij,ij->i", d, d)
        near = r2 < self.re2
        i, j, d, r2 = i[near], j[near], d[near], r2[near]
        return i, j, d, r2, self.re / np.sqrt(r2) - 1.0

    def _sum(self, i, values):
        return np.bincount(i, values, minlength=self.n)

    # --- the steps of spec section 2 ------------------------------------------------------
    def check_position(self, moved) -> None:
        inside = np.all((self.X >= self.lo) & (self.X <= self.hi), axis=1)   # NaN: outside
        out = moved & ~inside
        self.typ[out] = GHOST
        self.U[out] = 0.0
        self.P[out] = 0.0

    def pressure(self, pr) -> None:
        i, _, _, _, w = pr
        ni = self._sum(i, w)
        p = np.where(ni > self.params.n0, self.rho * self.params.A2 * (ni - self.params.n0), 0.0)
        p[self.typ == GHOST] = 0.0
        self.P = p

    def one_step(self) -> None:
        p, dt = self.params, self.dt
        pr = self._pairs if self._pairs is not None else self.pairs()     # 1.
        fl = self.typ == FLUID
        acc = np.zeros((self.n, 3))                                       # 2.
        if p.viscosity:
            i, j, _, _, w = pr
            for a in range(3):
                acc[:, a] = self._sum(i, (self.U[j, a] - self.U[i, a]) * w) * p.A1
        acc += self.g3
        self.U[fl] += acc[fl] * dt                                        # 3.
        self.X[fl] += self.U[fl] * dt
        self.check_position(fl)
        pr = self.pairs()
        if p.collision:                                                   # 4.
            i, j, d, r2, _ = pr
            m = (self.typ[i] == FLUID) & (r2 < self.rlim2)
            i, j, d, r2 = i[m], j[m], d[m], r2[m]
            s = np.einsum("ij,ij->i", self.U[i] - self.U[j], d)
            k = s > 0.0
            i, j, d, r2, s = i[k], j[k], d[k], r2[k], s[k]
            f = s * (1.0 + p.restitution) * self.rho[j] / (self.rho[i] + self.rho[j]) / r2
            du = np.stack([self._sum(i, d[:, a] * f) for a in range(3)], axis=1)
            self.U -= du                                                  # all from the old u
        self.pressure(pr)                                                 # 5.
        fl = self.typ == FLUID                                            # 6.
        i, j, d, r2, w = pr
        phat = self.P.copy()
        np.minimum.at(phat, i, self.P[j])
        f = (self.P[j] - phat[i]) / r2 * w
        k = p.A3 / self.rho
        acc = np.stack([self._sum(i, d[:, a] * f) * k for a in range(3)], axis=1)
        self.U[fl] += acc[fl] * dt                                        # 7.
        self.X[fl] += acc[fl] * (dt * dt)
        self.check_position(fl)
        self._pairs = self.pairs()
        self.pressure(self._pairs)                                        # 8.

    def advance(self, nsteps: int) -> None:
        for _ in range(nsteps):
            self.one_step()

    def info(self) -> dict:
        return {"buckets": [self.nbx, self.nby, self.nbz], "pair_list_builds": self.rebuilds,
                "numpy": np.__version__}


def load():
    if tuple(int(x) for x in np.__version__.split(".")[:2]) < (1, 24):
        raise Unavailable(f"numpy-vec needs numpy >= 1.24, found {np.__version__}")
    return NumpySolver
