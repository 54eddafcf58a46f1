"""The neighbour-list rebuild of the tuned Taichi variant (`taichi-cpu-tuned`,
`taichi-gpu-tuned`; kernels_tuned.py holds the fields and the step's stages): the cell of
a position, a parallel counting sort (atomic counts, a 3-level prefix sum, scatter, each
cell ordered by the previous slot, so the order is the same for every thread count) that
renumbers the live fluid along the cells, the Verlet lists of the candidates within
re + skin, and the walls' lists by transposing the wall part of the fluid lists.

Scheme: docs/EMPS-SPEC.md section 2. Deviations: none in the arithmetic (every use of
a list tests r < re exactly, so the neighbour set is the spec's); 2D runs as 3D with y = 0.
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import taichi as ti

from .slots import (CHUNK, TOPB, F_RL2, F_SKIN, I_ALWAYS, I_CAP, I_M, I_NB, I_NBX, I_NBY, I_NBZ,
                    I_NS, I_NW, I_YD, S_FLAG, S_NACT, S_NLIVE, S_NREB, S_NTOP, S_OVF, S_UPD,
                    SF_COST, SF_D1, SF_D2, SF_DIM, SF_DSUM, SF_MARGIN, SF_MAX, SF_MIN, SF_N, SF_RE,
                    inside_domain)


@ti.data_oriented
class _Rebuild:
    """The rebuild's ti.funcs (a base of _TunedKernels, which owns the fields)."""

    # --- helpers -------------------------------------------------------------
    @ti.func
    def cell_of(self, x):
        """Cell of a position (float64 arithmetic whatever the precision; clamped, which
        only a NaN needs: the grid covers the domain and every loaded particle)."""
        m = self.ci[I_M]
        inv = self.gf[3]
        ix = ti.cast((ti.cast(x[0], ti.f64) - self.gf[0]) * inv, ti.i32)
        iy = ti.cast((ti.cast(x[1], ti.f64) - self.gf[1]) * inv, ti.i32)
        iz = ti.cast((ti.cast(x[2], ti.f64) - self.gf[2]) * inv, ti.i32)
        ix = ti.min(ti.max(ix + m, m), self.ci[I_NBX] - 1 - m)
        iy = ti.min(ti.max(iy + m, m), self.ci[I_NBY] - 1 - m) * self.ci[I_YD]
        iz = ti.min(ti.max(iz + m, m), self.ci[I_NBZ] - 1 - m)
        return (iz * self.ci[I_NBY] + iy) * self.ci[I_NBX] + ix

    @ti.func
    def prefix(self, cnt: ti.template(), start: ti.template(), chunk: ti.template(),
               chunk2: ti.template(), nkeys, base, g):
        """Exclusive prefix sum of cnt[0:nkeys] into start (start[nkeys] = the end),
        from base, in three levels of CHUNK (parallel chunk sums, parallel sums of chunk
        sums, a short serial scan, two parallel down-sweeps); g = 0 skips it."""
        nch = (nkeys + CHUNK - 1) // CHUNK
        nsc = (nch + CHUNK - 1) // CHUNK
        ti.loop_config(serialize=self.serial_small)
        for ch in range(nch * g):
            s = 0
            for b in range(ch * CHUNK, ti.min((ch + 1) * CHUNK, nkeys)):
                s += cnt[b]
            chunk[ch] = s
        ti.loop_config(serialize=self.serial_small)
        for sc in range(nsc * g):
            s = 0
            for ch in range(sc * CHUNK, ti.min((sc + 1) * CHUNK, nch)):
                s += chunk[ch]
            chunk2[sc] = s
        ti.loop_config(serialize=self.serial_small)
        for _ in range(g):
            s = base
            for sc in range(nsc):
                t = chunk2[sc]
                chunk2[sc] = s
                s += t
            start[nkeys] = s
        ti.loop_config(serialize=self.serial_small)
        for sc in range(nsc * g):
            s = chunk2[sc]
            for ch in range(sc * CHUNK, ti.min((sc + 1) * CHUNK, nch)):
                t = chunk[ch]
                chunk[ch] = s
                s += t
        ti.loop_config(serialize=self.serial_small)
        for ch in range(nch * g):
            s = chunk[ch]
            for b in range(ch * CHUNK, ti.min((ch + 1) * CHUNK, nkeys)):
                start[b] = s
                s += cnt[b]

    @ti.func
    def sort_run(self, a: ti.template(), lo, hi):
        """Insertion sort of a[lo:hi] (short runs: a cell's slots, a wall's entries)."""
        for k in range(lo + 1, hi):
            v = a[k]
            m = k - 1
            while m >= lo and a[m] > v:
                a[m + 1] = a[m]
                m -= 1
            a[m + 1] = v

    @ti.func
    def moved(self, s, atom: ti.template()):
        """Domain check of slot s (ghost: u = 0, p = 0, the flag set; -1 returned), else
        its displacement since the build, returned; atom: kept in dsp and the running
        largest by an atomic (only where it beats the value read: a few per pass)."""
        x = self.X[s]
        d = -1.0
        if not inside_domain(self.cf, x):
            self.gh[s] = 1
            self.U[s] = ti.Vector([0.0, 0.0, 0.0])
            self.P[s] = 0.0
            self.st[S_FLAG] = 1
        else:
            e = x - self.Xb[s]
            d = ti.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            if ti.static(atom):
                if d > self.sf[SF_D1]:
                    ti.atomic_max(self.sf[SF_D1], d)
        if ti.static(atom):
            self.dsp[s] = d
        return d

    @ti.func
    def f_move(self, n, kind: ti.template()):
        """A position update of the n live fluid slots (kind 0: the predictor's, 1: the
        corrector's; step_move), the domain check, and the rebuild test: d1 >= d2 the two
        largest displacements since the build (of two particles: d1 again where two share
        the largest), the flag set when d1 + d2 > skin (always with skin 0); d1 + d2 and
        the count of updates since the build kept for the adaptive skin. With block_top2
        (the CPU) the slots run in blocks of TOPB, each keeping its two largest, which one
        serial loop merges: no dispatch (a pass this light costs less than the hand-over
        to the thread pool). Otherwise (the GPU) d1 by an atomic max, then a
        second loop for d2 below d1 and the count of slots at d1."""
        nw = self.ci[I_NW]
        nbk = (n + TOPB - 1) // TOPB
        if ti.static(self.block_top2):
            ti.loop_config(serialize=self.serial_small)
            for b in range(nbk):
                t1 = 0.0
                t2 = 0.0
                for k in range(b * TOPB, ti.min((b + 1) * TOPB, n)):
                    s = nw + k
                    self.step_move(s, kind)
                    d = self.moved(s, False)
                    if d > t1:
                        t2 = t1
                        t1 = d
                    elif d > t2:
                        t2 = d
                self.top[2 * b] = t1
                self.top[2 * b + 1] = t2
        else:
            for k in range(n):
                s = nw + k
                self.step_move(s, kind)
                self.moved(s, True)
            for k in range(n):
                d = self.dsp[nw + k]
                d1 = self.sf[SF_D1]
                if d < d1:
                    if d > self.sf[SF_D2]:
                        ti.atomic_max(self.sf[SF_D2], d)
                elif d >= 0.0:
                    ti.atomic_add(self.st[S_NTOP], 1)
        ti.loop_config(serialize=self.serial_small)
        for _ in range(ti.min(n, 1)):
            d1 = self.sf[SF_D1]
            d2 = self.sf[SF_D2]
            if ti.static(self.block_top2):
                for b in range(nbk):
                    for h in ti.static(range(2)):
                        d = self.top[2 * b + h]
                        if d > d1:
                            d2 = d1
                            d1 = d
                        elif d > d2:
                            d2 = d
            if self.st[S_NTOP] >= 2:
                d2 = d1
            dsum = d1 + d2
            self.sf[SF_DSUM] = dsum
            if dsum > self.cf[F_SKIN] or self.ci[I_ALWAYS] != 0:
                self.st[S_FLAG] = 1
            self.st[S_UPD] += 1
            self.sf[SF_D1] = 0.0
            self.sf[SF_D2] = 0.0
            self.st[S_NTOP] = 0

    @ti.func
    def adapt_skin(self, g):
        """At a rebuild (g = 1) with the adaptive skin on (N > 0): the skin of the new lists
        from rate = d1 + d2 at the last update over the steps since the last rebuild (two
        updates a step): the balanced skin of impls/skin.py when its cost is > 0, else
        N * rate, clamped to [skin_min, skin_max]; the first lists keep the initial skin.
        Then the count restarts."""
        ti.loop_config(serialize=self.serial_small)
        for _ in range(g):
            if self.sf[SF_N] > 0.0 and self.st[S_UPD] > 0:
                rate = self.sf[SF_DSUM] / (0.5 * ti.cast(self.st[S_UPD], self.fp))
                want = self.sf[SF_N] * rate
                b = self.sf[SF_COST] * rate
                if self.sf[SF_COST] > 0.0:
                    want = 0.0
                    if b > 0.0:
                        d = self.sf[SF_DIM]
                        q = (d - 1.0) * b
                        want = (ti.sqrt(q * q + 8.0 * d * b * self.sf[SF_RE]) - q) / (4.0 * d)
                skin = ti.min(ti.max(want, self.sf[SF_MIN]), self.sf[SF_MAX])
                rl = (self.sf[SF_RE] + skin) * (1.0 + self.sf[SF_MARGIN])
                self.cf[F_SKIN] = skin
                self.cf[F_RL2] = rl * rl
                self.ci[I_ALWAYS] = 0
                if skin == 0.0:
                    self.ci[I_ALWAYS] = 1
            self.st[S_UPD] = 0

    # --- stages (top-level loops) ---------------------------------------------
    @ti.func
    def f_rebuild(self):
        """When the flag is set: counting sort of the fluid slots into cells (atomic
        counts, prefix sum, scatter, each cell ordered by the previous slot: stable,
        deterministic), ghosts after the live fluid; the lists; the walls' lists (the
        wall part of the fluid lists transposed, each wall's entries ascending)."""
        g = self.st[S_FLAG]
        nw = self.ci[I_NW]
        ns = self.ci[I_NS]
        nb = self.ci[I_NB]
        cap = self.ci[I_CAP]
        fe = nw + (ns - nw) * g
        self.adapt_skin(g)
        ti.loop_config(serialize=self.serial_small)
        for b in range((nb + 1) * g):
            self.cnt[b] = 0
        ti.loop_config(serialize=self.serial_all)
        for s in range(nw, fe):
            key = nb                                # ghosts: after every cell
            if self.gh[s] == 0:
                key = self.cell_of(self.X[s])
            self.cell[s] = key
            self.slot[s] = ti.atomic_add(self.cnt[key], 1)
            self.Xt[s] = self.X[s]
            self.Ut[s] = self.U[s]
            self.Pt[s] = self.P[s]
            self.idt[s] = self.ids[s]
            self.ght[s] = self.gh[s]
        self.prefix(self.cnt, self.fstart, self.chunk, self.chunk2, nb + 1, nw, g)
        ti.loop_config(serialize=self.serial_all)
        for s in range(nw, fe):
            self.perm[self.fstart[self.cell[s]] + self.slot[s]] = s
        ti.loop_config(serialize=self.serial_all)
        for b in range(nb * g):                     # order each cell by the old slot
            self.sort_run(self.perm, self.fstart[b], self.fstart[b + 1])
        ti.loop_config(serialize=self.serial_all)
        for d in range(nw, fe):
            s = self.perm[d]
            self.X[d] = self.Xt[s]
            self.Xb[d] = self.Xt[s]
            self.U[d] = self.Ut[s]
            self.P[d] = self.Pt[s]
            self.ids[d] = self.idt[s]
            self.gh[d] = self.ght[s]
        ti.loop_config(serialize=self.serial_small)
        for _ in range(g):
            self.st[S_NLIVE] = self.fstart[nb] - nw
            self.st[S_NACT] = 0
            self.st[S_NREB] += 1
        nl = self.st[S_NLIVE] * g
        ti.loop_config(serialize=self.serial_all)
        for k in range(nl):                         # the lists: walls, then fluid
            s = nw + k
            xi = self.X[s]
            rl2 = self.cf[F_RL2]
            c = self.cell_of(xi)
            M = self.ci[I_M]
            nbx = self.ci[I_NBX]
            pl = self.ci[I_NBX] * self.ci[I_NBY]
            ydm = self.ci[I_YD] * M
            base = k * cap
            m = 0
            for part in ti.static(range(2)):
                for dz in range(-M, M + 1):
                    for dy in range(-ydm, ydm + 1):
                        row = c + dz * pl + dy * nbx
                        j0 = 0
                        j1 = 0
                        if ti.static(part == 0):
                            j0 = self.wstart[row - M]
                            j1 = self.wstart[row + M + 1]
                        else:
                            j0 = self.fstart[row - M]
                            j1 = self.fstart[row + M + 1]
                        for j in range(j0, j1):
                            d = self.X[j] - xi
                            r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                            if m < cap:            # written always, kept within the radius
                                self.L[base + m] = j
                            m += ti.select((r2 < rl2) & (j != s), 1, 0)
                if ti.static(part == 0):
                    self.lw[k] = m
            self.lm[k] = m
            ti.atomic_max(self.st[S_OVF], m)
        ti.loop_config(serialize=self.serial_small)
        for w in range(nw * g):
            self.tcnt[w] = 0
        ti.loop_config(serialize=self.serial_all)
        for k in range(nl):
            base = k * cap
            for q in range(ti.min(self.lw[k], cap)):
                self.tslot[base + q] = ti.atomic_add(self.tcnt[self.L[base + q]], 1)
        self.prefix(self.tcnt, self.tstart, self.tchunk, self.tchunk2, nw, 0, g)
        ti.loop_config(serialize=self.serial_all)
        for k in range(nl):
            base = k * cap
            for q in range(ti.min(self.lw[k], cap)):
                e = base + q
                self.tent[self.tstart[self.L[e]] + self.tslot[e]] = e
        ti.loop_config(serialize=self.serial_all)
        for w in range(nw * g):
            a = self.tstart[w]
            b = self.tstart[w + 1]
            if b > a:
                self.sort_run(self.tent, a, b)
                self.act[ti.atomic_add(self.st[S_NACT], 1)] = w
            else:
                self.P[w] = self.pst[w]
        ti.loop_config(serialize=self.serial_small)
        for _ in range(g):
            self.st[S_FLAG] = 0
