"""Fields and kernels of the paper-style Taichi variant (`taichi-cpu`, `taichi-gpu`),
as the paper's section 3: Taichi fields for the state in the harness's order; one kernel
per stage (Calculate_a, Move, Collision, Calculate_p, Pressure_gradient, Move again),
Check_position a ti.func called from Move; the outermost loop runs over particles in
parallel; the bucket build (bfst / blst / nxt linked list) is serialised with
ti.loop_config(serialize=True) as the paper's Algorithm 2; neighbours by a 3x3x3 bucket
walk; the cells are rebuilt after every position update.

Scheme: docs/EMPS-SPEC.md section 2, in the order and with the arithmetic of the python
reference (impls/python/solver.py). Deviations: none; the sums run in the reference's
order (bit for bit equal to it on the CPU in practice); 2D runs as 3D with y = 0 and one
cell layer in y, exactly as the reference.
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import taichi as ti

from emps_bench.impls.base import FLUID, GHOST, WALL

from .slots import (F_A1, F_A2, F_A3, F_DB, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_MINX,
                    F_MINY, F_MINZ, F_N0, F_RE, F_RE2, F_RHOF, F_RHOW, F_RLIM2, I_COLL,
                    I_N, I_NB, I_NBX, I_NBY, I_VISC, I_YD, M_COLL, M_GRAD, M_N, M_PMIN,
                    M_VISC, N_CF, N_CI, field_makers, inside_domain)


@ti.data_oriented
class _Kernels:
    """Fields and kernels of the paper-style variant (one SNode tree, destroyed on
    close)."""

    def __init__(self, n: int, nb: int, fp):
        self.fp = fp
        fb = ti.FieldsBuilder()
        vec, scal = field_makers(fb, fp)

        # (8-byte fields first, then the 4-byte ones; the GPU's misaligned-address
        # error came from kernel temporaries, not from here: see slots.py)
        self.pos, self.vel, self.acc, self.vel2 = vec(n), vec(n), vec(n), vec(n)
        self.prs = scal(fp, n)
        self.cf = scal(fp, N_CF)
        self.typ = scal(ti.i32, n)
        self.ci = scal(ti.i32, N_CI)
        self.bfst = scal(ti.i32, nb)
        self.blst = scal(ti.i32, nb)
        self.nxt = scal(ti.i32, n)
        self.tree = fb.finalize()

    # --- helpers ---------------------------------------------------------
    @ti.func
    def bucket_of(self, x):
        db = self.cf[F_DB]
        ix = ti.cast((x[0] - self.cf[F_MINX]) / db, ti.i32) + 1
        iy = (ti.cast((x[1] - self.cf[F_MINY]) / db, ti.i32) + 1) * self.ci[I_YD]
        iz = ti.cast((x[2] - self.cf[F_MINZ]) / db, ti.i32) + 1
        return ti.Vector([ix, iy, iz], dt=ti.i32)

    @ti.func
    def rho_of(self, t):
        r = self.cf[F_RHOF]
        if t == WALL:
            r = self.cf[F_RHOW]
        return r

    @ti.func
    def check_position(self, i):
        """Check_position: outside [MIN, MAX] (or NaN) -> ghost, u = 0, p = 0."""
        if not inside_domain(self.cf, self.pos[i]):
            self.typ[i] = GHOST
            self.vel[i] = ti.Vector([0.0, 0.0, 0.0])
            self.prs[i] = 0.0

    @ti.func
    def pair(self, mode: ti.template(), j, dx, dy, dz, r2, re, acc, ui, mi, ph):
        if ti.static(mode == M_VISC):
            w = re / ti.sqrt(r2) - 1.0
            acc += (self.vel[j] - ui) * w
        elif ti.static(mode == M_COLL):
            if r2 < self.cf[F_RLIM2]:
                vj = self.vel[j]
                s = (ui[0] - vj[0]) * dx + (ui[1] - vj[1]) * dy + (ui[2] - vj[2]) * dz
                if s > 0.0:
                    mj = self.rho_of(self.typ[j])
                    f = s * self.cf[F_E1] * mj / (mi + mj) / r2
                    acc[0] -= dx * f
                    acc[1] -= dy * f
                    acc[2] -= dz * f
        elif ti.static(mode == M_N):
            acc[0] += re / ti.sqrt(r2) - 1.0
        elif ti.static(mode == M_PMIN):
            pj = self.prs[j]
            if pj < acc[0]:
                acc[0] = pj
        elif ti.static(mode == M_GRAD):
            f = (self.prs[j] - ph) / r2 * (re / ti.sqrt(r2) - 1.0)
            acc[0] += dx * f
            acc[1] += dy * f
            acc[2] += dz * f
        return acc

    @ti.func
    def neigh(self, mode: ti.template(), i, init, ui, mi, ph):
        """Fold `pair` over every non-ghost j != i with |x_j - x_i| < re, in the
        reference's order (cells z, y, x; ascending index within a cell)."""
        acc = init
        xi = self.pos[i]
        re = self.cf[F_RE]
        re2 = self.cf[F_RE2]
        c = self.bucket_of(xi)
        nbx = self.ci[I_NBX]
        nby = self.ci[I_NBY]
        yd = self.ci[I_YD]
        for jz in range(c[2] - 1, c[2] + 2):
            for jy in range(c[1] - yd, c[1] + yd + 1):
                for jx in range(c[0] - 1, c[0] + 2):
                    j = self.bfst[(jz * nby + jy) * nbx + jx]
                    while j != -1:
                        if j != i:
                            xj = self.pos[j]
                            dx = xj[0] - xi[0]
                            dy = xj[1] - xi[1]
                            dz = xj[2] - xi[2]
                            r2 = dx * dx + dy * dy + dz * dz
                            if r2 < re2:
                                acc = self.pair(mode, j, dx, dy, dz, r2, re, acc, ui, mi, ph)
                        j = self.nxt[j]
        return acc

    # --- stages as funcs (top-level loops; kernels below wrap them) -----------
    @ti.func
    def f_build(self):
        n = self.ci[I_N]
        nb = self.ci[I_NB]
        nbx = self.ci[I_NBX]
        nby = self.ci[I_NBY]
        # Algorithm 2: linked-list buckets, serial build
        for b in range(nb):
            self.bfst[b] = -1
            self.blst[b] = -1
        for i in range(n):
            self.nxt[i] = -1
        ti.loop_config(serialize=True)
        for i in range(n):
            if self.typ[i] != GHOST:
                c = self.bucket_of(self.pos[i])
                ib = (c[2] * nby + c[1]) * nbx + c[0]
                j = self.blst[ib]
                self.blst[ib] = i
                if j == -1:
                    self.bfst[ib] = i
                else:
                    self.nxt[j] = i

    @ti.func
    def f_visc(self):
        """Calculate_a: a = A1 sum (u_j - u_i) w + g (fluid)."""
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID:
                g = ti.Vector([self.cf[F_GX], self.cf[F_GY], self.cf[F_GZ]])
                a = ti.Vector([0.0, 0.0, 0.0])
                if self.ci[I_VISC] != 0:
                    a = self.neigh(M_VISC, i, a, self.vel[i], 0.0, 0.0)
                self.acc[i] = a * self.cf[F_A1] + g

    @ti.func
    def f_pred(self):
        """Move (predictor): u += a dt; x += u dt; Check_position."""
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID:
                dt = self.cf[F_DT]
                u = self.vel[i] + self.acc[i] * dt
                self.vel[i] = u
                self.pos[i] = self.pos[i] + u * dt
                self.check_position(i)

    @ti.func
    def f_coll(self):
        """Collision from the old velocities, written back together."""
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID and self.ci[I_COLL] != 0:
                ui = self.vel[i]
                self.vel2[i] = self.neigh(M_COLL, i, ui, ui, self.rho_of(FLUID), 0.0)
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID and self.ci[I_COLL] != 0:
                self.vel[i] = self.vel2[i]

    @ti.func
    def f_pres(self):
        """Calculate_p: n_i = sum w; p = rho A2 (n - n0) if n > n0 else 0."""
        for i in range(self.ci[I_N]):
            p = 0.0
            t = self.typ[i]
            if t != GHOST:
                z = ti.Vector([0.0, 0.0, 0.0])
                ni = self.neigh(M_N, i, z, z, 0.0, 0.0)[0]
                if ni > self.cf[F_N0]:
                    p = self.rho_of(t) * self.cf[F_A2] * (ni - self.cf[F_N0])
            self.prs[i] = p

    @ti.func
    def f_grad(self):
        """Pressure_gradient: a = (A3 / rho) sum (p_j - p_hat) r / r^2 w."""
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID:
                z = ti.Vector([0.0, 0.0, 0.0])
                pi = self.prs[i]
                ph = self.neigh(M_PMIN, i, ti.Vector([pi, 0.0, 0.0]), z, 0.0, 0.0)[0]
                a = self.neigh(M_GRAD, i, z, z, 0.0, ph)
                self.acc[i] = a * (self.cf[F_A3] / self.rho_of(FLUID))

    @ti.func
    def f_corr(self):
        """Move (corrector): u += a dt; x += a dt^2; Check_position."""
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID:
                dt = self.cf[F_DT]
                dt2 = self.cf[F_DT2]
                a = self.acc[i]
                self.vel[i] = self.vel[i] + a * dt
                self.pos[i] = self.pos[i] + a * dt2
                self.check_position(i)

    # --- kernels: one per stage ---------------------------------------------
    @ti.kernel
    def make_buckets(self):
        self.f_build()

    @ti.kernel
    def calculate_a(self):
        self.f_visc()

    @ti.kernel
    def move_predictor(self):
        self.f_pred()

    @ti.kernel
    def collision(self):
        self.f_coll()

    @ti.kernel
    def calculate_p(self):
        self.f_pres()

    @ti.kernel
    def pressure_gradient(self):
        self.f_grad()

    @ti.kernel
    def move_corrector(self):
        self.f_corr()
