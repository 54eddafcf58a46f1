"""`python`: the pure-Python reference EMPS solver (the oracle).

Plain Python loops over particles, following docs/EMPS-SPEC.md section 2
step by step, with the bucket (linked-list cell) search of the paper's
Algorithm 2: bfst / blst / nxt arrays, buckets of width re, a 3x3(x3) bucket
stencil, ghosts left out. Readability first; it is slow by design.

Option `output_pressure` (registry): "paper" (default) outputs step 8's pressure as the
spec defines it; "shepard" replaces each fluid particle's output pressure by the Shepard
average of the step-8 pressures of itself and its non-ghost neighbours within re (fluid and
wall), with Wendland C2 weights W(r) = (1 - r/re)^4 (1 + 4 r/re) (Wendland 1995, Adv.
Comput. Math. 4: 389-396; Shepard 1968, Proc. 23rd ACM National Conference: 517-524; the
kernel filter SPH codes apply to the density, Colagrossi & Landrini 2003, J. Comput. Phys.
191: 448-475). Only the output changes: the next step recomputes the pressure (step 5), so
the flow is the paper's bit for bit.

Deviations from the spec: none in the arithmetic. Notes:
- 2D is run as 3D with y = 0 and one bucket layer in y; the y terms add exact
  zeros, so the results equal a 2D code's bit for bit.
- The buckets are rebuilt after every position update (start of step, after
  the predictor; the post-corrector build serves the end-of-step pressure and
  the next step), so the search is exact with no padding.
- The domain check keeps a particle only if MIN <= x <= MAX in every
  component, so a NaN position also becomes a ghost (the spec's "outside"
  says nothing of NaN).
"""

from __future__ import annotations

import math

import numpy as np

from emps_bench.impls.base import FLUID, GHOST, WALL, BucketGrid, Options, Params, Solver, State


class PythonSolver(Solver):
    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        p = params
        self.re = p.re
        self.re2 = p.re * p.re
        self.rlim2 = p.rlim * p.rlim
        self.dt = p.dt
        # 3-component parameters (2D: y = 0) and buckets of width re, one spare
        # bucket on each side
        BucketGrid(p).adopt(self)
        self.ghost_time = 0.0
        self._buckets_fresh = False
        self.output_pressure = (options.extra or {}).get("output_pressure", "paper")

    # --- state in / out ---------------------------------------------------
    def load(self, state: State) -> None:
        pos, vel = np.asarray(state.pos, float), np.asarray(state.vel, float)
        n = pos.shape[0]
        self.n = n
        if self.params.dim == 3:
            self.x, self.y, self.z = (pos[:, a].tolist() for a in range(3))
            self.u, self.v, self.w = (vel[:, a].tolist() for a in range(3))
        else:
            self.x, self.z = pos[:, 0].tolist(), pos[:, 1].tolist()
            self.y = [0.0] * n
            self.u, self.w = vel[:, 0].tolist(), vel[:, 1].tolist()
            self.v = [0.0] * n
        self.p = np.asarray(state.prs, float).tolist()
        self.typ = [int(t) for t in state.types]
        self.rho = [self.params.rho_wall if t == WALL else self.params.rho_fluid for t in self.typ]
        self.bfst = [-1] * self.nb
        self.blst = [-1] * self.nb
        self.nxt = [-1] * n
        self._buckets_fresh = False

    def state(self) -> State:
        if self.params.dim == 3:
            pos = np.column_stack([self.x, self.y, self.z])
            vel = np.column_stack([self.u, self.v, self.w])
        else:
            pos = np.column_stack([self.x, self.z])
            vel = np.column_stack([self.u, self.w])
        return State(pos=pos.astype(float), vel=vel.astype(float),
                     prs=np.array(self.p, dtype=float), types=np.array(self.typ, dtype=np.int8))

    # --- Algorithm 2: bucket method ----------------------------------------
    def bucket_of(self, i: int) -> tuple[int, int, int]:
        ix = int((self.x[i] - self.dmin[0]) / self.db) + 1
        iy = 0 if self.params.dim == 2 else int((self.y[i] - self.dmin[1]) / self.db) + 1
        iz = int((self.z[i] - self.dmin[2]) / self.db) + 1
        return ix, iy, iz

    def make_buckets(self) -> None:
        bfst, blst, nxt = self.bfst, self.blst, self.nxt
        for ib in range(self.nb):
            bfst[ib] = -1
            blst[ib] = -1
        for i in range(self.n):
            nxt[i] = -1
        for i in range(self.n):            # serial: the linked list is order-dependent
            if self.typ[i] == GHOST:
                continue
            ix, iy, iz = self.bucket_of(i)
            ib = (iz * self.nby + iy) * self.nbx + ix
            j = blst[ib]
            blst[ib] = i
            if j == -1:
                bfst[ib] = i
            else:
                nxt[j] = i
        self._buckets_fresh = True

    def neighbours(self, i: int):
        """Yield (j, dx, dy, dz, r2) for every non-ghost j != i with r < re."""
        xi, yi, zi = self.x[i], self.y[i], self.z[i]
        ix, iy, iz = self.bucket_of(i)
        ylo, yhi = (0, 0) if self.params.dim == 2 else (iy - 1, iy + 1)
        x, y, z, nxt, bfst = self.x, self.y, self.z, self.nxt, self.bfst
        re2 = self.re2
        for jz in range(iz - 1, iz + 2):
            for jy in range(ylo, yhi + 1):
                for jx in range(ix - 1, ix + 2):
                    j = bfst[(jz * self.nby + jy) * self.nbx + jx]
                    while j != -1:
                        if j != i:
                            dx = x[j] - xi
                            dy = y[j] - yi
                            dz = z[j] - zi
                            r2 = dx * dx + dy * dy + dz * dz
                            if r2 < re2:
                                yield j, dx, dy, dz, r2
                        j = nxt[j]

    def weight(self, r: float) -> float:
        return self.re / r - 1.0

    # --- the steps of spec section 2 ---------------------------------------
    def check_position(self, i: int) -> None:
        if not (self.dmin[0] <= self.x[i] <= self.dmax[0]
                and self.dmin[1] <= self.y[i] <= self.dmax[1]
                and self.dmin[2] <= self.z[i] <= self.dmax[2]):
            self.typ[i] = GHOST
            self.u[i] = self.v[i] = self.w[i] = 0.0
            self.p[i] = 0.0

    def viscosity_and_gravity(self):
        """Step 2: a_i = A1 sum (u_j - u_i) w + g (walls have u = 0)."""
        A1 = self.params.A1
        gx, gy, gz = self.g
        acc = [(0.0, 0.0, 0.0)] * self.n
        for i in range(self.n):
            if self.typ[i] != FLUID:
                continue
            ax = ay = az = 0.0
            if self.params.viscosity:
                ui, vi, wi = self.u[i], self.v[i], self.w[i]
                for j, dx, dy, dz, r2 in self.neighbours(i):
                    wgt = self.weight(math.sqrt(r2))
                    ax += (self.u[j] - ui) * wgt
                    ay += (self.v[j] - vi) * wgt
                    az += (self.w[j] - wi) * wgt
            acc[i] = (ax * A1 + gx, ay * A1 + gy, az * A1 + gz)
        return acc

    def predictor(self, acc) -> None:
        """Step 3: u += a dt; x += u dt; domain check."""
        dt = self.dt
        for i in range(self.n):
            if self.typ[i] != FLUID:
                continue
            ax, ay, az = acc[i]
            self.u[i] += ax * dt
            self.v[i] += ay * dt
            self.w[i] += az * dt
            self.x[i] += self.u[i] * dt
            self.y[i] += self.v[i] * dt
            self.z[i] += self.w[i] * dt
            self.check_position(i)

    def collision(self) -> None:
        """Step 4: pairwise impulses from the old velocities, written back together."""
        e1 = 1.0 + self.params.restitution
        new = {}
        for i in range(self.n):
            if self.typ[i] != FLUID:
                continue
            mi = self.rho[i]
            ui, vi, wi = self.u[i], self.v[i], self.w[i]
            nu_, nv, nw = ui, vi, wi
            for j, dx, dy, dz, r2 in self.neighbours(i):
                if r2 < self.rlim2:
                    s = (ui - self.u[j]) * dx + (vi - self.v[j]) * dy + (wi - self.w[j]) * dz
                    if s > 0.0:
                        mj = self.rho[j]
                        f = s * e1 * mj / (mi + mj) / r2
                        nu_ -= dx * f
                        nv -= dy * f
                        nw -= dz * f
            new[i] = (nu_, nv, nw)
        for i, (a, b, c) in new.items():
            self.u[i], self.v[i], self.w[i] = a, b, c

    def pressure(self) -> None:
        """Steps 5 and 8: n_i = sum w; p = rho A2 (n - n0) if n > n0 else 0."""
        n0, A2 = self.params.n0, self.params.A2
        newp = [0.0] * self.n
        for i in range(self.n):
            if self.typ[i] == GHOST:
                continue
            ni = 0.0
            for j, dx, dy, dz, r2 in self.neighbours(i):
                ni += self.weight(math.sqrt(r2))
            newp[i] = self.rho[i] * A2 * (ni - n0) if ni > n0 else 0.0
        self.p = newp

    def pressure_gradient(self):
        """Step 6: a_i = (A3 / rho) sum (p_j - p_hat_i) r_ij / r^2 w."""
        A3 = self.params.A3
        acc = [(0.0, 0.0, 0.0)] * self.n
        for i in range(self.n):
            if self.typ[i] != FLUID:
                continue
            nbrs = list(self.neighbours(i))
            p_hat = self.p[i]
            for j, dx, dy, dz, r2 in nbrs:
                if self.p[j] < p_hat:
                    p_hat = self.p[j]
            ax = ay = az = 0.0
            for j, dx, dy, dz, r2 in nbrs:
                f = (self.p[j] - p_hat) / r2 * self.weight(math.sqrt(r2))
                ax += dx * f
                ay += dy * f
                az += dz * f
            k = A3 / self.rho[i]
            acc[i] = (ax * k, ay * k, az * k)
        return acc

    def corrector(self, acc) -> None:
        """Step 7: u += a dt; x += a dt^2; domain check."""
        dt = self.dt
        dt2 = dt * dt
        for i in range(self.n):
            if self.typ[i] != FLUID:
                continue
            ax, ay, az = acc[i]
            self.u[i] += ax * dt
            self.v[i] += ay * dt
            self.w[i] += az * dt
            self.x[i] += ax * dt2
            self.y[i] += ay * dt2
            self.z[i] += az * dt2
            self.check_position(i)

    def one_step(self) -> None:
        if not self._buckets_fresh:
            self.make_buckets()                        # 1. neighbour structure
        acc = self.viscosity_and_gravity()             # 2.
        self.predictor(acc)                            # 3.
        self.make_buckets()
        if self.params.collision:
            self.collision()                           # 4.
        self.pressure()                                # 5.
        acc = self.pressure_gradient()                 # 6.
        self.corrector(acc)                            # 7.
        self.make_buckets()
        self.pressure()                                # 8.
        if self.output_pressure == "shepard":
            self.shepard_pressure()                    # the output only

    def shepard_pressure(self) -> None:
        """Option output_pressure = shepard: each fluid particle's pressure becomes the
        Wendland-weighted (Shepard) average over itself and its neighbours within re, all
        read from step 8's pressures; walls and ghosts keep theirs."""
        re = self.re
        new = list(self.p)
        for i in range(self.n):
            if self.typ[i] != FLUID:
                continue
            sw = 1.0                                   # W(0)
            sp = self.p[i]
            for j, dx, dy, dz, r2 in self.neighbours(i):
                q = math.sqrt(r2) / re
                u = 1.0 - q
                w = u * u * u * u * (1.0 + 4.0 * q)
                sw += w
                sp += w * self.p[j]
            new[i] = sp / sw
        self.p = new

    def advance(self, nsteps: int) -> None:
        for _ in range(nsteps):
            self.one_step()

    def info(self) -> dict:
        return {"buckets": [self.nbx, self.nby, self.nbz], "bucket_width_m": self.db,
                "rebuilds_per_step": 2}
