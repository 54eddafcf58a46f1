"""Fields and kernels of the tuned Taichi variant (`taichi-cpu-tuned`,
`taichi-gpu-tuned`), the same design as the numba and tuned C++ solvers: slots = walls
(sorted by cell once), the live fluid (renumbered along the cells at every rebuild), the
ghosts; Verlet lists of the candidates within re + skin, rebuilt when a particle moved
further than the skin allows (d1 + d2 > skin) or became a ghost (by a parallel counting sort: atomic counts, a
3-level prefix sum, scatter, each cell ordered by the previous slot, so the order is the
same for every thread count); wall pressure from the constant wall-wall density plus the
weights the fluid pass stored (w_ij = w_ji bit for bit; the walls away from the fluid
keep their constant pressure), the walls' lists being the wall part of the fluid lists
transposed; collision and pressure are one pass, and the gradient pass applies the
corrector's u += a dt. The stages are ti.funcs with flat top-level loops over
the live fluid (the rebuild's in rebuild_tuned.py); stepping.py says which kernels each
architecture launches.

Scheme: docs/EMPS-SPEC.md section 2. Deviations: none in the arithmetic (every use of
a list tests r < re exactly, so the neighbour set is the spec's); the sums run in list
order (equal to the reference to rounding); 2D runs as 3D with y = 0.
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import taichi as ti

from .rebuild_tuned import _Rebuild
from .slots import (CHUNK, TOPB, F_A1, F_A2, F_A3, F_DT, F_DT2, F_E1, F_GX, F_GY, F_GZ, F_N0,
                    F_RE, F_RE2, F_RHOF, F_RHOW, F_RLIM2, I_CAP, I_M, I_NBX, I_NBY, I_NS,
                    I_NW, I_VISC, I_YD, N_CF, N_CI_T, N_SF, S_FLAG, S_HELD, S_NACT,
                    S_NLIVE, S_OVF, field_makers)


@ti.data_oriented
class _TunedKernels(_Rebuild):
    """Fields and kernels of the tuned variant: slots = walls (sorted by cell once),
    then the fluid (renumbered along the cells at every rebuild), then the ghosts;
    Verlet lists of candidates within re + skin, rebuilt when a particle moved more
    than the skin allows (d1 + d2 > skin) or became a ghost."""

    def __init__(self, ns: int, nw: int, nb: int, cap: int, fp, serial_small: bool = False,
                 serial_all: bool = False):
        self.fp = fp
        self.cap = cap
        # loops run in the launching thread (ti.loop_config(serialize=True)) rather than
        # through Taichi's CPU thread pool, whose every dispatch wakes sleeping workers:
        # serial_small the light ones (the position updates, scans over cell chunks,
        # one-iteration loops, the zeroing of counts), serial_all every loop (one thread: the pool would only add
        # the hand-over)
        self.serial_small = bool(serial_small or serial_all)
        self.serial_all = bool(serial_all)
        # the rebuild test's two largest displacements by blocks of TOPB slots (one loop
        # an update) where the short loops are serial (the CPU), else by atomics
        self.block_top2 = self.serial_small
        nfc = max(ns - nw, 1)
        nwc = max(nw, 1)
        fb = ti.FieldsBuilder()
        vec, scal = field_makers(fb, fp)

        def chunks(nkeys):
            n1 = (nkeys + CHUNK - 1) // CHUNK
            return scal(ti.i32, n1), scal(ti.i32, (n1 + CHUNK - 1) // CHUNK)

        self.X, self.U, self.U2, self.A, self.Xb = vec(ns), vec(ns), vec(ns), vec(ns), vec(ns)
        self.Xt, self.Ut, self.Xs, self.Us = vec(ns), vec(ns), vec(ns), vec(ns)
        self.P, self.Pt, self.Ps = scal(fp, ns), scal(fp, ns), scal(fp, ns)
        self.W = scal(fp, nfc * cap)
        self.nww, self.pst = scal(fp, nwc), scal(fp, nwc)
        self.cf = scal(fp, N_CF)
        self.gf = scal(ti.f64, 4)
        self.ci = scal(ti.i32, N_CI_T)
        self.st = scal(ti.i32, 8)
        self.sf = scal(fp, N_SF)
        self.dsp = scal(fp, ns)
        self.top = scal(fp, 2 * ((nfc + TOPB - 1) // TOPB))
        self.ids, self.idt, self.ids_s = scal(ti.i32, ns), scal(ti.i32, ns), scal(ti.i32, ns)
        self.gh, self.ght, self.gh_s = scal(ti.i32, ns), scal(ti.i32, ns), scal(ti.i32, ns)
        self.cell, self.slot, self.perm = scal(ti.i32, ns), scal(ti.i32, ns), scal(ti.i32, ns)
        self.cnt, self.fstart = scal(ti.i32, nb + 1), scal(ti.i32, nb + 2)
        self.chunk, self.chunk2 = chunks(nb + 1)
        self.wstart = scal(ti.i32, nb + 1)
        self.L, self.lw, self.lm = scal(ti.i32, nfc * cap), scal(ti.i32, nfc), scal(ti.i32, nfc)
        # the exact list (r < re) and its weights, written by f_collpres for f_grad
        self.E, self.WE, self.ne = scal(ti.i32, nfc * cap), scal(fp, nfc * cap), scal(ti.i32, nfc)
        self.tcnt, self.tstart = scal(ti.i32, nwc), scal(ti.i32, nwc + 1)
        self.tchunk, self.tchunk2 = chunks(nwc)
        self.tslot, self.tent = scal(ti.i32, nfc * cap), scal(ti.i32, nfc * cap)
        self.act = scal(ti.i32, nwc)
        self.tree = fb.finalize()

    @ti.func
    def live(self, gated: ti.template()):
        """The live fluid count; gated: 0 when S_HELD says a rebuild comes first."""
        n = self.st[S_NLIVE]
        if ti.static(gated):
            n *= 1 - self.st[S_HELD]
        return n

    @ti.func
    def f_visc(self, gated: ti.template()):
        """2. a = A1 sum (u_j - u_i) w + g over the list (r < re exact)."""
        nw = self.ci[I_NW]
        ti.loop_config(serialize=self.serial_all)
        for k in range(self.live(gated)):
            s = nw + k
            a = ti.Vector([0.0, 0.0, 0.0])
            if self.ci[I_VISC] != 0:
                re = self.cf[F_RE]
                re2 = self.cf[F_RE2]
                xi = self.X[s]
                ui = self.U[s]
                cap = self.ci[I_CAP]
                base = k * cap
                for q in range(ti.min(self.lm[k], cap)):
                    j = self.L[base + q]
                    d = self.X[j] - xi
                    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                    # a select, not a branch: adding (u_j - u_i) 0 changes no sum
                    w = ti.select(r2 < re2, re / ti.sqrt(r2) - 1.0, 0.0)
                    a += (self.U[j] - ui) * w
            g = ti.Vector([self.cf[F_GX], self.cf[F_GY], self.cf[F_GZ]])
            self.A[s] = a * self.cf[F_A1] + g

    @ti.func
    def step_move(self, s, kind: ti.template()):
        """Slot s's position update: kind 0 the predictor's (3. u += a dt; x += u dt), 1 the
        corrector's (7. x += a dt^2; f_grad updated u)."""
        if ti.static(kind == 0):
            u = self.U[s] + self.A[s] * self.cf[F_DT]
            self.U[s] = u
            self.X[s] = self.X[s] + u * self.cf[F_DT]
        else:
            self.X[s] = self.X[s] + self.A[s] * self.cf[F_DT2]

    @ti.func
    def f_pred(self, gated: ti.template()):
        """3. u += a dt; x += u dt; domain check; rebuild test."""
        self.f_move(self.live(gated), 0)

    @ti.func
    def f_collpres(self, coll: ti.template()):
        """4. collision from the old velocities into U2 (else U2 = u) and 5. fluid
        pressure, one pass over the list; each entry's weight into W (-1: not a
        neighbour) for the walls, the neighbours and their weights in list order into
        the exact list E / WE (ne[k] of them) for the gradient."""
        nw = self.ci[I_NW]
        ti.loop_config(serialize=self.serial_all)
        for k in range(self.st[S_NLIVE]):
            s = nw + k
            re = self.cf[F_RE]
            re2 = self.cf[F_RE2]
            rf = self.cf[F_RHOF]
            xi = self.X[s]
            ui = self.U[s]
            un = ui
            ni = 0.0
            cap = self.ci[I_CAP]
            base = k * cap
            lwk = ti.min(self.lw[k], cap)
            lmk = ti.min(self.lm[k], cap)
            m = base
            for part in ti.static(range(2)):       # walls, then fluid: m_j without a branch
                q0 = 0
                q1 = lwk
                mj = self.cf[F_RHOW]
                if ti.static(part == 1):
                    q0 = lwk
                    q1 = lmk
                    mj = rf
                for q in range(q0, q1):
                    j = self.L[base + q]
                    d = self.X[j] - xi
                    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                    # selects, not branches: a non-neighbour adds +0 to ni (no change)
                    # and is written past the exact list's end, which the next one takes
                    inside = r2 < re2
                    w = re / ti.sqrt(r2) - 1.0
                    ni += ti.select(inside, w, 0.0)
                    self.W[base + q] = ti.select(inside, w, -1.0)
                    self.E[m] = j
                    self.WE[m] = w
                    m += ti.select(inside, 1, 0)
                    if ti.static(coll):
                        if r2 < self.cf[F_RLIM2]:
                            vj = self.U[j]
                            sp = (ui[0] - vj[0]) * d[0] + (ui[1] - vj[1]) * d[1] + \
                                 (ui[2] - vj[2]) * d[2]
                            if sp > 0.0:
                                f = sp * self.cf[F_E1] * mj / (rf + mj) / r2
                                un[0] -= d[0] * f
                                un[1] -= d[1] * f
                                un[2] -= d[2] * f
            self.ne[k] = m - base
            self.U2[s] = un
            p = 0.0
            if ni > self.cf[F_N0]:
                p = rf * self.cf[F_A2] * (ni - self.cf[F_N0])
            self.P[s] = p

    @ti.func
    def f_walls(self):
        """5. / 8. walls near fluid: the constant wall-wall density plus the fluid's
        weights stored by f_collpres (-1 entries add 0)."""
        ti.loop_config(serialize=self.serial_all)
        for a in range(self.st[S_NACT]):
            w = self.act[a]
            ni = self.nww[w]
            for e in range(self.tstart[w], self.tstart[w + 1]):
                ni += ti.max(self.W[self.tent[e]], 0.0)
            p = 0.0
            if ni > self.cf[F_N0]:
                p = self.cf[F_RHOW] * self.cf[F_A2] * (ni - self.cf[F_N0])
            self.P[w] = p

    @ti.func
    def f_grad(self):
        """6. p_hat = min(p_i, p_j); a = (A3 / rho) sum (p_j - p_hat) r / r^2 w over the
        exact list of f_collpres (in list order); then the corrector's u = u' + a dt."""
        nw = self.ci[I_NW]
        ti.loop_config(serialize=self.serial_all)
        for k in range(self.st[S_NLIVE]):
            s = nw + k
            base = k * self.ci[I_CAP]
            end = base + self.ne[k]
            ph = self.P[s]
            for q in range(base, end):
                pj = self.P[self.E[q]]
                if pj < ph:
                    ph = pj
            xi = self.X[s]
            a = ti.Vector([0.0, 0.0, 0.0])
            for q in range(base, end):
                j = self.E[q]
                d = self.X[j] - xi
                r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                f = (self.P[j] - ph) / r2 * self.WE[q]
                a[0] += d[0] * f
                a[1] += d[1] * f
                a[2] += d[2] * f
            a = a * (self.cf[F_A3] / self.cf[F_RHOF])
            self.A[s] = a
            self.U[s] = self.U2[s] + a * self.cf[F_DT]

    @ti.func
    def f_corr(self):
        """7. x += a dt^2 (u was updated by f_grad); domain check; rebuild test."""
        self.f_move(self.st[S_NLIVE], 1)

    # --- kernels ----------------------------------------------------------------
    @ti.kernel
    def wall_density(self):
        """Once at load: each wall's wall-wall number density and constant pressure."""
        ti.loop_config(serialize=self.serial_all)
        for k in range(self.ci[I_NW]):
            re = self.cf[F_RE]
            re2 = self.cf[F_RE2]
            xi = self.X[k]
            c = self.cell_of(xi)
            M = self.ci[I_M]
            nbx = self.ci[I_NBX]
            pl = self.ci[I_NBX] * self.ci[I_NBY]
            ydm = self.ci[I_YD] * M
            ni = 0.0
            for dz in range(-M, M + 1):
                for dy in range(-ydm, ydm + 1):
                    row = c + dz * pl + dy * nbx
                    for j in range(self.wstart[row - M], self.wstart[row + M + 1]):
                        d = self.X[j] - xi
                        r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                        if r2 < re2 and j != k:
                            ni += re / ti.sqrt(r2) - 1.0
            self.nww[k] = ni
            p = 0.0
            if ni > self.cf[F_N0]:
                p = self.cf[F_RHOW] * self.cf[F_A2] * (ni - self.cf[F_N0])
            self.pst[k] = p

    @ti.kernel
    def force_rebuild(self):
        ti.loop_config(serialize=self.serial_small)
        for _ in range(1):
            self.st[S_FLAG] = 1
        self.f_rebuild()

    @ti.kernel
    def step_fused(self, coll: ti.template()):
        self.f_visc(False)
        self.f_pred(False)
        self.f_rebuild()
        self.f_collpres(coll)
        self.f_walls()
        self.f_grad()
        self.f_corr()
        self.f_rebuild()

    @ti.kernel
    def final_pressure(self):
        self.f_collpres(False)
        self.f_walls()

    # the CPU's steps: the host launches k_rebuild after one of these when the flag is
    # set (see solver.py)
    @ti.kernel
    def k_visc_pred(self):
        self.f_visc(False)
        self.f_pred(False)

    @ti.kernel
    def k_rest(self, coll: ti.template()):
        self.f_collpres(coll)
        self.f_walls()
        self.f_grad()
        self.f_corr()

    @ti.kernel
    def k_rest_next(self, coll: ti.template()):
        """Steps 4-7, then the next step's 2-3 unless the corrector set the flag; S_HELD
        = 2 (held: 2-3 did not run, the flag is set) + the flag."""
        self.f_collpres(coll)
        self.f_walls()
        self.f_grad()
        self.f_corr()
        self.st[S_HELD] = self.st[S_FLAG]           # (serial statements: no dispatch)
        self.f_visc(True)
        self.f_pred(True)
        self.st[S_HELD] = 2 * self.st[S_HELD] + self.st[S_FLAG]

    # one kernel per phase (options.extra['phase_timing'])
    @ti.kernel
    def k_rebuild(self):
        self.f_rebuild()

    @ti.kernel
    def k_collpres(self, coll: ti.template()):
        self.f_collpres(coll)

    @ti.kernel
    def k_walls(self):
        self.f_walls()

    @ti.kernel
    def k_grad_corr(self):
        self.f_grad()
        self.f_corr()

    @ti.kernel
    def keep(self, save: ti.template()):
        """save: the state of the start of an advance() into the snapshot (the steps are
        redone from it after a list overflow) and the overflow count reset; else the
        snapshot back into the state."""
        ti.loop_config(serialize=self.serial_all)
        for s in range(self.ci[I_NS]):
            for a, b in ti.static(((self.X, self.Xs), (self.U, self.Us), (self.P, self.Ps),
                                   (self.ids, self.ids_s), (self.gh, self.gh_s))):
                if ti.static(save):
                    b[s] = a[s]
                else:
                    a[s] = b[s]
        if ti.static(save):
            ti.loop_config(serialize=self.serial_small)
            for _ in range(1):
                self.st[S_OVF] = 0
