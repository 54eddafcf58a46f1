"""`numba`: EMPS with Numba @njit(parallel=True, cache=True), prange over particles.

Scheme: docs/EMPS-SPEC.md section 2, steps 1-8 in order; fastmath off.
float32: the state, the parameters and every literal are float32 (literals come
from the parameter vector, so nothing promotes to float64).

Speed devices (none changes the numerics beyond the summation order of the
neighbour sums; the neighbour set is exactly the spec's):
- memory order: walls first, sorted by cell once at load (walls never move
  and never become ghosts), then the live fluid, renumbered along the cells at
  every rebuild; positions, velocities and pressures live in that slot order
  (the harness order is restored in state());
- neighbour (Verlet) lists with a skin: every fluid particle keeps the list of
  candidates within re + skin (options.extra['skin'], in units of l0, default
  SKIN_DEFAULT), walls first, then fluid (a partition: the collision's mass of
  j and the wall / fluid split need no type branch). The list is rebuilt when
  d1 + d2 > skin, d1 >= d2 the two largest fluid displacements since the build
  (of two particles; checked after the predictor and after the corrector), when
  a particle became a ghost, and at load; skin = 0 rebuilds after every position
  update. With options.extra['skin_steps'] = N > 0 (default SKIN_STEPS_DEFAULT)
  the skin is re-chosen at each rebuild from rate = (d1 + d2) at the rebuild over
  the steps since the previous one (the first lists use `skin`): the balanced
  skin of impls/skin.py (options.extra['skin_cost'], default SKIN_COST_DEFAULT),
  or clamp(N * rate, SKIN_RANGE) with skin_cost = 0; the cells are then sized
  once for the range's top, so the walls' static order holds and the lists
  grow as needed. Every use tests r < re exactly (r^2 < re^2, the reference's
  arithmetic), so only the order of the sums changes. The list radius and the cell width carry a relative
  margin of 1e-5 above re + skin (rounding of the displacement check);
- a rebuild is parallel: counting sort of the fluid into cells of width
  (re + skin) / M (options.extra['cells_per_re'] = M, default 2) by per-thread
  histograms and a blocked prefix sum (stable: ascending slot within a cell,
  the same for every thread count), then the lists (prange over the fluid,
  (2M+1)^(d-1) rows of 2M+1 cells), then the walls' lists by transposing the
  wall part of the fluid lists (again per-thread histograms, so each wall's
  entries are in ascending fluid order);
- wall pressure: each wall's wall-wall number density is constant, summed once
  at load; a wall near fluid adds the weights w_ij that the fluid pressure
  pass stored for its pairs (w_ij = w_ji bit for bit); the other walls keep
  the constant pressure;
- list entries are unsigned 32-bit slot numbers (an unsigned index needs no
  negative-index wraparound test: about 8 % per step on dam_break_3d);
- the viscosity pass and the collision-and-pressure pass (at the predicted
  positions) first compact a particle's neighbours, r < re, in list order with
  their r^2 (all r^2 of the entries in one loop, then a branch-free compaction),
  then turn the r^2 into weights in one loop the compiler vectorises, then sum
  in list order; the second pass keeps that exact list with its weights for the
  gradient and stores each wall entry's weight for the walls, so no candidate
  is walked twice; the gradient pass also applies the corrector's u += a dt;
- error_model 'numpy': a division by zero gives IEEE inf / nan, as in the native
  codes (Python's model tests every divisor first, which keeps loops scalar);
- step 8 (the end-of-step pressure) is computed only after the last step of an
  advance(n) call: the next step recomputes the pressure (step 5) before
  anything reads it, so the output is the same with one pressure pass less.
One jitted driver runs n steps without returning to Python (phase timing,
options.extra['phase_timing'], drives the same kernels from Python instead).

Threading: numba's default layer (omp here) unless NUMBA_THREADING_LAYER or
options.extra['threading_layer'] (e.g. 'workqueue') says otherwise; only the
first parallel region of a process fixes it, info() says which one ran. On an
oversubscribed machine the omp layer's spinning barriers can make 2 threads
slower than 1; workqueue degrades less. Results are bit for bit the same for
every thread count (every sum runs serially per particle in list order).

Deviations from the spec: none in the arithmetic (sums in another order than
the python reference: float64 agrees with it to rounding); 2D runs as 3D with
y = 0.
"""

from __future__ import annotations

import math
import os
import time

import numba
import numpy as np

from emps_bench.impls.base import Options, Params, Solver, State
from emps_bench.impls.skin import SKIN_RANGE, skin_cost_option, skin_rule

from .common import (FLUID, GHOST, Geometry, I_COLL, I_NB, I_NBX, I_NBY, I_NBZ, I_VISC,
                     I_YD, WALL, from3, param_vectors, to3)
from .kernels import (KERNELS, calc_visc, coll_pres, gradient, move, pressure_walls, rebuild,
                      run_steps)
from .lists import (F_SKIN, G_INV, I_ALWAYS, I_M, N_SK, SK_COST, SK_DIM, SK_MARGIN, SK_MAX,
                    SK_MIN, SK_N, SK_RE, wall_density)

CAP0 = {2: 20, 3: 64}          # first list stride (a lattice has 12 / 32 within re)
SKIN_DEFAULT = 0.1             # in l0
SKIN_MAX = 2.0
SKIN_STEPS_DEFAULT = 16        # target steps between rebuilds (0: the fixed skin)
MARGIN = 1e-5                  # relative margin of the list radius and the cell width
PHASES = ("neighbour_build", "viscosity_predictor", "collision_pressure", "wall_pressure",
          "gradient_corrector")


def _cache_stats():
    hits = misses = 0
    for k in KERNELS:
        hits += sum(k.stats.cache_hits.values())
        misses += sum(k.stats.cache_misses.values())
    return hits, misses


def _number_option(extra: dict, key: str, default, lo: float, hi: float):
    v = extra.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not lo <= v <= hi:
        raise ValueError(f"options.extra.{key} = {v!r}: allowed numbers {lo:g} to {hi:g}")
    return float(v)


class NumbaSolver(Solver):
    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        if options.precision not in ("f64", "f32"):
            raise ValueError(f"precision '{options.precision}': allowed f64, f32")
        self.fp = np.float64 if options.precision == "f64" else np.float32
        self.geo = Geometry(params)
        self.phase_timing = bool(options.extra.get("phase_timing", False))
        req = max(1, int(options.threads or 1))
        self.threads = min(req, numba.config.NUMBA_NUM_THREADS)
        self.threads_requested = req
        layer = options.extra.get("threading_layer")
        if layer:   # effective only before the first parallel region of the process
            numba.config.THREADING_LAYER = str(layer)
        M = options.extra.get("cells_per_re", 2)
        if not isinstance(M, int) or isinstance(M, bool) or not 1 <= M <= 4:
            raise ValueError(f"options.extra.cells_per_re = {M!r}: allowed integers 1 to 4")
        self.cells_per_re = M
        self.skin = _number_option(options.extra, "skin", SKIN_DEFAULT, 0.0, SKIN_MAX)
        n = options.extra.get("skin_steps", SKIN_STEPS_DEFAULT)
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 10000:
            raise ValueError(f"options.extra.skin_steps = {n!r}: allowed integers 0 to 10000")
        self.skin_steps = n
        self.skin_cost = skin_cost_option(options.extra)
        # the cells (and the walls' static order) fit the widest list radius of the run
        self.grid_skin = max(self.skin, SKIN_RANGE[1]) if n > 0 else self.skin
        self._times = {k: 0.0 for k in PHASES}
        self._prepare_s = None
        self._cache = None
        self._grown = 0
        self.ws = None

    # --- set-up ------------------------------------------------------------------
    def load(self, state: State) -> None:
        d, fp, p = self.params.dim, self.fp, self.params
        pos = to3(state.pos, d, fp)
        vel = to3(state.vel, d, fp)
        typ = np.ascontiguousarray(state.types, dtype=np.int8)
        prs = np.ascontiguousarray(state.prs, dtype=fp)
        prs[typ == GHOST] = 0.0
        n = pos.shape[0]
        self.n = n
        cf, ci, gf, nb = self._grid(pos, typ, fp)
        walls = np.nonzero(typ == WALL)[0]
        fluid = np.nonzero(typ == FLUID)[0]
        # walls sorted by cell once (static), fluid after them in harness order
        wc = self._cells_np(pos[walls], gf, ci)
        walls = walls[np.argsort(wc, kind="stable")]
        wc = np.sort(wc, kind="stable")
        nw, nf = len(walls), len(fluid)
        ns = max(nw + nf, 1)
        order = np.concatenate([walls, fluid]).astype(np.int64)
        X = np.zeros((ns, 3), fp)
        U = np.zeros((ns, 3), fp)
        P = np.zeros(ns, fp)
        X[:nw + nf], U[:nw + nf], P[:nw + nf] = pos[order], vel[order], prs[order]
        ids = np.zeros(ns, np.int64)
        ids[:nw + nf] = order
        wstart = np.zeros(nb + 1, np.int64)
        np.cumsum(np.bincount(wc, minlength=nb), out=wstart[1:])
        nww = np.zeros(max(nw, 1), fp)
        wall_density(X, cf, gf, ci, wstart, nw, nww)
        A2, n0 = fp(p.A2), fp(p.n0)
        pst = np.where(nww > n0, fp(p.rho_wall) * A2 * (nww - n0), fp(0)).astype(fp)
        T = max(1, self.threads)
        nfc = max(nf, 1)
        cap = CAP0[3 if d == 3 else 2]
        self.ws = dict(
            nf=nf, na=0, nreb=0, stale=True, X=X, U=U, U2=U.copy(), P=P,
            A=np.zeros((ns, 3), fp), ids=ids, gh=np.zeros(ns, np.int8),
            Xt=np.zeros((ns, 3), fp), Ut=np.zeros((ns, 3), fp), Pt=np.zeros(ns, fp),
            idt=np.zeros(ns, np.int64), cell=np.zeros(ns, np.int64),
            hist=np.zeros((T, nb), np.int32), bsum=np.zeros(max(4 * T, 16), np.int64),
            fstart=np.zeros(nb + 1, np.int64), wstart=wstart, Xb=X.copy(), cf=cf, gf=gf,
            ci=ci, nw=nw, pos=pos, vel=vel, prs=prs, typ=typ,
            L=np.zeros(nfc * cap, np.uint32), W=np.zeros(nfc * cap, fp),
            E=np.zeros(nfc * cap, np.uint32), WE=np.zeros(nfc * cap, fp),
            ne=np.zeros(nfc, np.int64),
            lw=np.zeros(nfc, np.int64), lm=np.zeros(nfc, np.int64), cap=cap,
            whist=np.zeros((T, max(nw, 1)), np.int32), tstart=np.zeros(max(nw, 1) + 1, np.int64),
            tent=np.zeros(nfc * cap, np.uint32), act=np.zeros(max(nw, 1), np.int64), pst=pst,
            nww=nww, part=np.zeros((T, 3), fp), sk=self._skin_vector())
        self._times = {k: 0.0 for k in PHASES}

    ARGS = ("X", "U", "U2", "P", "A", "ids", "gh", "Xt", "Ut", "Pt", "idt", "cell", "hist",
            "bsum", "fstart", "wstart", "Xb", "cf", "gf", "ci", "nw", "pos", "vel", "prs",
            "typ", "L", "W", "E", "WE", "ne", "lw", "lm", "cap", "whist", "tstart", "tent", "act", "pst", "nww",
            "part", "sk")

    def _skin_vector(self):
        p = self.params
        sk = np.zeros(N_SK, np.float64)
        sk[SK_N] = self.skin_steps
        sk[SK_MIN], sk[SK_MAX] = SKIN_RANGE[0] * p.l0, SKIN_RANGE[1] * p.l0
        sk[SK_RE], sk[SK_MARGIN] = p.re, MARGIN
        sk[SK_COST], sk[SK_DIM] = self.skin_cost, p.dim
        return sk

    def _grid(self, pos, typ, fp):
        """Parameter vectors; cells of width (re + grid skin)(1 + MARGIN)^2 / M over the
        domain and every loaded non-ghost particle, M spare cells on each side (the grid
        skin: the adaptive skin's largest, or the fixed one)."""
        p, g, M = self.params, self.geo, self.cells_per_re
        cf, ci = param_vectors(p, g, pos.shape[0], np.float64)
        rl = (p.re + self.skin * p.l0) * (1.0 + MARGIN)
        db = (p.re + self.grid_skin * p.l0) * (1.0 + MARGIN) / M * (1.0 + MARGIN)
        live = (typ != GHOST) & np.isfinite(pos).all(axis=1)
        lo = np.array(g.dmin, float)
        hi = np.array(g.dmax, float)
        if live.any():
            lo = np.minimum(lo, pos[live].astype(np.float64).min(axis=0))
            hi = np.maximum(hi, pos[live].astype(np.float64).max(axis=0))
        d3 = p.dim == 3
        nbx = int((hi[0] - lo[0]) / db) + 2 * M + 1
        nby = int((hi[1] - lo[1]) / db) + 2 * M + 1 if d3 else 1
        nbz = int((hi[2] - lo[2]) / db) + 2 * M + 1
        ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = nbx, nby, nbz, nbx * nby * nbz
        ci = np.concatenate([ci, np.array([M, 1 if self.skin == 0 else 0], dtype=ci.dtype)])
        cf = np.concatenate([cf, np.array([rl * rl, self.skin * p.l0])]).astype(fp)
        gf = np.array([lo[0], lo[1] if d3 else 0.0, lo[2], 1.0 / db], dtype=np.float64)
        self.cells = (nbx, nby, nbz)
        self.cell_width = db
        return cf, ci, gf, nbx * nby * nbz

    @staticmethod
    def _cells_np(x, gf, ci):
        M = int(ci[I_M])
        c = []
        for a, n in ((0, ci[I_NBX]), (1, ci[I_NBY]), (2, ci[I_NBZ])):
            v = np.floor((x[:, a].astype(np.float64) - gf[a]) * gf[G_INV]).astype(np.int64)
            c.append(np.clip(v + M, M, int(n) - 1 - M))
        c[1] = c[1] * int(ci[I_YD])
        return (c[2] * int(ci[I_NBY]) + c[1]) * int(ci[I_NBX]) + c[0]

    # --- stepping ------------------------------------------------------------------
    def _run(self, ws, nsteps):
        out = run_steps(int(nsteps), ws["stale"], ws["nf"], ws["na"], ws["nreb"],
                        *[ws[k] for k in self.ARGS])
        nf, na, nreb, stale, L, W, E, WE, tent, cap = out
        self._keep(ws, nf, na, nreb, stale, L, W, E, WE, tent, cap)

    def _keep(self, ws, nf, na, nreb, stale, L, W, E, WE, tent, cap):
        if int(cap) != ws["cap"]:
            self._grown += 1
        ws.update(nf=int(nf), na=int(na), nreb=int(nreb), stale=bool(stale), L=L, W=W, E=E,
                  WE=WE, tent=tent, cap=int(cap))

    def _rebuild(self, ws):
        a = [ws[k] for k in ("X", "U", "P", "ids", "gh", "Xt", "Ut", "Pt", "idt", "cell",
                             "hist", "bsum", "fstart", "wstart", "Xb", "cf", "gf", "ci", "nw")]
        nf, na, L, W, E, WE, tent, cap = rebuild(
            *a, ws["nf"], ws["pos"], ws["vel"], ws["prs"], ws["typ"], ws["L"], ws["W"], ws["E"],
            ws["WE"], ws["lw"], ws["lm"], ws["cap"], ws["whist"], ws["tstart"], ws["tent"],
            ws["act"], ws["pst"], ws["sk"])
        self._keep(ws, nf, na, ws["nreb"] + 1, False, L, W, E, WE, tent, cap)

    def _staged(self, ws, nsteps, t):
        """The driver's steps from Python, each phase timed (the same kernels)."""
        pc = time.perf_counter
        w = ws
        for step in range(int(nsteps)):
            t0 = pc()
            if w["stale"]:
                self._rebuild(w)
            t1 = pc()
            calc_visc(w["X"], w["U"], w["A"], w["cf"], w["nw"], w["nf"], w["L"], w["lw"],
                      w["lm"], w["cap"], w["ci"][I_VISC], w["E"], w["WE"])
            need = move(w["X"], w["U"], w["P"], w["A"], w["Xb"], w["gh"], w["cf"], w["ci"],
                        w["nw"], w["nf"], w["part"], False, w["sk"])
            t2 = pc()
            if need:
                self._rebuild(w)
            t3 = pc()
            coll_pres(w["X"], w["U"], w["U2"], w["P"], w["W"], w["E"], w["WE"], w["ne"], w["cf"],
                      w["nw"], w["nf"], w["L"], w["lw"], w["lm"], w["cap"], w["ci"][I_COLL])
            t3w = pc()
            pressure_walls(w["P"], w["W"], w["cf"], w["nww"], w["tstart"], w["tent"],
                           w["act"], w["na"])
            t4 = pc()
            gradient(w["X"], w["U"], w["U2"], w["P"], w["A"], w["E"], w["WE"], w["ne"], w["cf"],
                     w["nw"], w["nf"], w["cap"])
            w["stale"] = bool(move(w["X"], w["U"], w["P"], w["A"], w["Xb"], w["gh"], w["cf"],
                                   w["ci"], w["nw"], w["nf"], w["part"], True, w["sk"]))
            t5 = pc()
            t6 = t6w = t7 = t5
            if step == nsteps - 1:
                if w["stale"]:
                    self._rebuild(w)
                t6 = pc()
                coll_pres(w["X"], w["U"], w["U2"], w["P"], w["W"], w["E"], w["WE"], w["ne"],
                          w["cf"], w["nw"], w["nf"], w["L"], w["lw"], w["lm"], w["cap"], 0)
                t6w = pc()
                pressure_walls(w["P"], w["W"], w["cf"], w["nww"], w["tstart"], w["tent"],
                               w["act"], w["na"])
                t7 = pc()
            t["neighbour_build"] += (t1 - t0) + (t3 - t2) + (t6 - t5)
            t["viscosity_predictor"] += t2 - t1
            t["collision_pressure"] += (t3w - t3) + (t6w - t6)
            t["wall_pressure"] += (t4 - t3w) + (t7 - t6w)
            t["gradient_corrector"] += t5 - t4

    def prepare(self) -> None:
        """JIT (or load from Numba's cache) every kernel by one step on copies."""
        h0, m0 = _cache_stats()
        t0 = time.perf_counter()
        numba.set_num_threads(self.threads)
        ws = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.ws.items()}
        grown = self._grown
        self._run(ws, 1)
        if self.phase_timing:
            self._staged(ws, 1, {k: 0.0 for k in PHASES})
        self._grown = grown
        self._prepare_s = time.perf_counter() - t0
        h1, m1 = _cache_stats()
        self._cache = {"hits": h1 - h0, "misses": m1 - m0}

    def advance(self, nsteps: int) -> None:
        numba.set_num_threads(self.threads)
        if self.phase_timing:
            self._staged(self.ws, int(nsteps), self._times)
        else:
            self._run(self.ws, int(nsteps))

    def state(self) -> State:
        w = self.ws
        d, nw, nf = self.params.dim, w["nw"], w["nf"]
        pos, vel, prs, typ = w["pos"].copy(), w["vel"].copy(), w["prs"].copy(), w["typ"].copy()
        ids = w["ids"]
        prs[ids[:nw]] = w["P"][:nw]
        f = ids[nw:nw + nf]
        pos[f] = w["X"][nw:nw + nf]
        vel[f] = w["U"][nw:nw + nf]
        prs[f] = w["P"][nw:nw + nf]
        typ[f] = FLUID
        g = w["gh"][nw:nw + nf] != 0      # flagged between a move and a rebuild only
        typ[f[g]] = GHOST
        return State(pos=from3(pos, d), vel=from3(vel, d),
                     prs=np.asarray(prs, dtype=np.float64).copy(),
                     types=typ.astype(np.int8).copy())

    def phase_times(self) -> dict:
        return dict(self._times) if self.phase_timing else {}

    def _skin_info(self, w: dict) -> dict:
        l0 = self.params.l0
        cf, ci = w.get("cf"), w.get("ci")
        skin = float(cf[F_SKIN]) / l0 if cf is not None else self.skin
        always = bool(ci[I_ALWAYS]) if ci is not None else self.skin == 0
        return {
            "skin_l0": skin, "skin_initial_l0": self.skin, "skin_steps": self.skin_steps,
            "skin_range_l0": list(SKIN_RANGE) if self.skin_steps else None,
            "grid_skin_l0": self.grid_skin,
            "rebuild_rule": ("after every position update" if always else
                             "d1 + d2 > skin (the two largest displacements since the build), "
                             "a new ghost, or load"),
            "skin_cost": self.skin_cost, "skin_rule": skin_rule(self.skin_steps, self.skin_cost),
            "rebuilds": w.get("nreb")}

    def info(self) -> dict:
        try:
            layer = numba.threading_layer()
        except ValueError:
            layer = None
        cache = self._cache
        w = self.ws or {}
        return {
            "numba": numba.__version__,
            "precision": self.options.precision,
            "threads": self.threads,
            "threads_requested": self.threads_requested,
            "threading_layer": layer,
            "fastmath": False,
            "variant": ("slot order (walls static first, fluid renumbered along cells), "
                        "neighbour lists with a skin, parallel counting-sort rebuilds, "
                        "prange over the fluid"),
            **self._skin_info(w),
            "neighbour_list_stride": w.get("cap"),
            "neighbour_list_grown": self._grown,
            "prepare_s": self._prepare_s,
            "cache_warm": None if cache is None else cache["misses"] == 0,
            "cache_warm_rule": "Numba dispatcher stats: warm when every kernel signature was "
                               "loaded from the on-disk cache (misses == 0; hits == 0 as well: already compiled in this process)",
            "cache_stats": cache,
            "cache_dir": numba.config.CACHE_DIR or os.path.join(os.path.dirname(__file__), "__pycache__"),
            "cells": list(self.cells),
            "cell_width_m": self.cell_width,
            "cells_per_re": self.cells_per_re,
            "phase_timing": self.phase_timing,
        }
