"""The host side of the Taichi solver's state (`taichi-cpu`, `taichi-cpu-tuned`,
`taichi-gpu`, `taichi-gpu-tuned`; solver.py is the Solver): the parameter fields, and the
copy of the state in and out of the fields. The paper-style variant keeps the harness's
order; the tuned one its slot order (walls sorted by cell once, the live fluid, the ghosts)
over cells of width (re + skin)(1 + MARGIN)^2 / M, and state() restores the harness's order.

Scheme: docs/EMPS-SPEC.md section 2 (solver.py says how). Deviations: none; 2D runs as 3D
with y = 0 and one cell layer in y, exactly as the reference.
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import numpy as np

from emps_bench.impls.base import FLUID, GHOST, WALL
from emps_bench.impls.skin import skin_rule

from .runtime import _Runtime
from .slots import (CHUNK, F_A1, F_A2, F_A3, F_DB, F_DT, F_DT2, F_E1, F_GX, F_GZ, F_SKIN,
                    F_MAXX, F_MAXZ, F_MINX, F_MINZ, F_N0, F_RE, F_RE2, F_RHOF, F_RHOW,
                    F_RL2, F_RLIM2, I_ALWAYS, I_CAP, I_COLL, I_M, I_N, I_NB, I_NBX, I_NBY,
                    I_NBZ, I_NCHUNK, I_NS, I_NW, I_VISC, I_YD, N_CF, N_CI, N_CI_T, N_SF,
                    S_UPD, SF_COST, SF_DIM, SF_DSUM, SF_MARGIN, SF_MAX, SF_MIN, SF_N,
                    SF_RE)

MARGIN = 1e-5                     # relative margin of the list radius and the cell width


class _HostState:
    """The parameter fields and the state's copy in and out of the fields (a base of the
    Solver class in solver.py, which owns the fields `_k` and the grid)."""

    def _write_params(self):
        p = self.params
        k = self._k
        cf = np.zeros(N_CF, dtype=np.float64)
        cf[F_RE], cf[F_RE2], cf[F_RLIM2] = p.re, p.re * p.re, p.rlim * p.rlim
        cf[F_A1], cf[F_A2], cf[F_A3], cf[F_N0] = p.A1, p.A2, p.A3, p.n0
        cf[F_DT], cf[F_DT2], cf[F_E1] = p.dt, p.dt * p.dt, 1.0 + p.restitution
        cf[F_RHOF], cf[F_RHOW] = p.rho_fluid, p.rho_wall
        cf[F_GX:F_GZ + 1] = self.g
        cf[F_MINX:F_MINZ + 1] = self.dmin
        cf[F_MAXX:F_MAXZ + 1] = self.dmax
        cf[F_DB] = self.db
        ci = np.zeros(N_CI, dtype=np.int32)
        ci[I_N], ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = self.n, self.nbx, self.nby, self.nbz, self.nb
        ci[I_YD] = 1 if p.dim == 3 else 0
        ci[I_VISC], ci[I_COLL] = int(bool(p.viscosity)), int(bool(p.collision))
        ci[I_NCHUNK] = (self.nb + CHUNK - 1) // CHUNK
        if self.TUNED:
            tg = self._tg
            sk = self._skin_state or {"skin": self.skin * p.l0, "upd": 0, "dsum": 0.0}
            cf[F_RL2] = ((p.re + sk["skin"]) * (1.0 + MARGIN)) ** 2
            cf[F_SKIN] = sk["skin"]
            sf = np.zeros(N_SF, np.float64)
            sf[SF_DSUM], sf[SF_N] = sk["dsum"], self.skin_steps
            sf[SF_MIN], sf[SF_MAX] = self.skin_range[0] * p.l0, self.skin_range[1] * p.l0
            sf[SF_RE], sf[SF_MARGIN] = p.re, MARGIN
            sf[SF_COST], sf[SF_DIM] = self.skin_cost, p.dim
            k.sf.from_numpy(sf.astype(self.np_fp))
            ci = np.concatenate([ci, np.zeros(N_CI_T - N_CI, np.int32)])
            ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = tg["nbx"], tg["nby"], tg["nbz"], tg["nb"]
            ci[I_NW], ci[I_NS], ci[I_M] = self._nw, self.n, self.cells_per_re
            ci[I_ALWAYS], ci[I_CAP] = int(sk["skin"] == 0), self._cap
            k.gf.from_numpy(tg["gf"])
        k.cf.from_numpy(cf.astype(self.np_fp))
        k.ci.from_numpy(ci)
        if self.TUNED:
            st = k.st.to_numpy()
            st[S_UPD] = sk["upd"]
            k.st.from_numpy(st)

    def _read_skin(self) -> dict:
        """The adaptive skin's state in the fields (the tuned variant): the skin now (m),
        the position updates since the last rebuild, d1 + d2 at the last one."""
        k = self._k
        return {"skin": float(k.cf.to_numpy()[F_SKIN]), "upd": int(k.st.to_numpy()[S_UPD]),
                "dsum": float(k.sf.to_numpy()[SF_DSUM])}

    def _tuned_grid(self, pos, typ):
        """Cells of width (re + grid skin)(1 + MARGIN)^2 / M over the domain and every
        loaded non-ghost particle, M spare cells on each side (the tuned variant; the grid
        skin: the adaptive skin's largest, or the fixed one)."""
        p, M = self.params, self.cells_per_re
        rl = (p.re + self.skin * p.l0) * (1.0 + MARGIN)
        db = (p.re + self.grid_skin * p.l0) * (1.0 + MARGIN) / M * (1.0 + MARGIN)
        lo, hi = np.array(self.dmin, float), np.array(self.dmax, float)
        live = (np.asarray(typ) != GHOST) & np.isfinite(pos).all(axis=1)
        if live.any():
            lo = np.minimum(lo, pos[live].min(axis=0))
            hi = np.maximum(hi, pos[live].max(axis=0))
        d3 = p.dim == 3
        nbx = int((hi[0] - lo[0]) / db) + 2 * M + 1
        nby = int((hi[1] - lo[1]) / db) + 2 * M + 1 if d3 else 1
        nbz = int((hi[2] - lo[2]) / db) + 2 * M + 1
        gf = np.array([lo[0], lo[1] if d3 else 0.0, lo[2], 1.0 / db], np.float64)
        self._tg = dict(rl=rl, db=db, gf=gf, nbx=nbx, nby=nby, nbz=nbz, nb=nbx * nby * nbz)
        self._nw = int(np.count_nonzero(np.asarray(typ) == WALL))

    def _cells_np(self, x):
        tg, M = self._tg, self.cells_per_re
        c = []
        for a, n in ((0, tg["nbx"]), (1, tg["nby"]), (2, tg["nbz"])):
            v = np.floor((x[:, a].astype(np.float64) - tg["gf"][a]) * tg["gf"][3]).astype(np.int64)
            c.append(np.clip(v + M, M, n - 1 - M))
        if self.params.dim == 2:
            c[1] = c[1] * 0
        return (c[2] * tg["nby"] + c[1]) * tg["nbx"] + c[0]

    def _write_raw(self, pos, vel, prs, typ):
        if self.TUNED:
            return self._write_slots(pos, vel, prs, typ)
        k = self._k
        k.pos.from_numpy(np.ascontiguousarray(pos, dtype=self.np_fp))
        k.vel.from_numpy(np.ascontiguousarray(vel, dtype=self.np_fp))
        k.prs.from_numpy(np.ascontiguousarray(prs, dtype=self.np_fp))
        k.typ.from_numpy(np.ascontiguousarray(typ, dtype=np.int32))

    def _write_slots(self, pos, vel, prs, typ):
        """Harness order -> slots: walls sorted by cell, the fluid, the ghosts."""
        k, fp = self._k, self.np_fp
        typ = np.asarray(typ)
        pos_fp = np.ascontiguousarray(pos, dtype=fp)
        walls = np.nonzero(typ == WALL)[0]
        wc = self._cells_np(pos_fp[walls])
        o = np.argsort(wc, kind="stable")
        walls, wc = walls[o], wc[o]
        fluid = np.nonzero(typ == FLUID)[0]
        ghosts = np.nonzero((typ != WALL) & (typ != FLUID))[0]
        order = np.concatenate([walls, fluid, ghosts]).astype(np.int64)
        self._order_n = (len(walls), len(fluid))
        gh = np.zeros(self.n, np.int32)
        gh[len(walls) + len(fluid):] = 1
        k.X.from_numpy(pos_fp[order])
        k.U.from_numpy(np.ascontiguousarray(vel, dtype=fp)[order])
        k.P.from_numpy(np.ascontiguousarray(prs, dtype=fp)[order])
        k.ids.from_numpy(order.astype(np.int32))
        k.gh.from_numpy(gh)
        nb = self._tg["nb"]
        ws = np.zeros(nb + 1, np.int32)
        np.cumsum(np.bincount(wc, minlength=nb)[:nb], out=ws[1:])
        k.wstart.from_numpy(ws)
        k.wall_density()
        self._fresh = False

    def _read_slots(self):
        k = self._k
        X, U, P = k.X.to_numpy(), k.U.to_numpy(), k.P.to_numpy()
        ids, gh = k.ids.to_numpy(), k.gh.to_numpy()
        n, nw = self.n, self._nw
        pos, vel, prs = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
        typ = np.empty(n, np.int32)
        pos[ids], vel[ids], prs[ids] = X, U, P
        t = np.where(gh != 0, GHOST, FLUID).astype(np.int32)
        t[:nw] = WALL
        typ[ids] = t
        return pos, vel, prs, typ

    def _read_raw(self):
        if self.TUNED:
            return self._read_slots()
        k = self._k
        return (k.pos.to_numpy().astype(np.float64), k.vel.to_numpy().astype(np.float64),
                k.prs.to_numpy().astype(np.float64), k.typ.to_numpy().astype(np.int32))

    def _skin_info(self) -> dict:
        l0 = self.params.l0
        live = self._k is not None and self._gen == _Runtime.gen
        sk = self._read_skin() if live else self._skin_state
        skin = sk["skin"] / l0 if sk else self.skin
        lo, hi = self.skin_range
        return {
            "skin_l0": skin, "skin_initial_l0": self.skin, "skin_steps": self.skin_steps,
            "skin_range_l0": [lo, hi] if self.skin_steps else None,
            "grid_skin_l0": self.grid_skin,
            "rebuild_rule": ("after every position update" if skin == 0 else
                             "d1 + d2 > skin (the two largest displacements since the build), "
                             "a new ghost, or load"),
            "skin_cost": self.skin_cost,
            "skin_rule": skin_rule(self.skin_steps, self.skin_cost)
            + ("; cells sized once for the top of the range" if self.skin_steps else "")}
