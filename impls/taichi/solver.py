"""Taichi EMPS solver: `taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`, `taichi-gpu-tuned`.

One Taichi source for every architecture (ti.cpu with cpu_max_num_threads, or
ti.cuda; never ti.gpu), fast_math off unless options.extra['fast_math'],
float64 by default (default_fp) or float32 (options.precision 'f32').
Scheme: docs/EMPS-SPEC.md section 2, in the order and with the arithmetic
of the python reference (impls/python/solver.py), so float64 results agree
with it to rounding.

Two variants:
- paper-style (`_Kernels`), as the paper's section 3: Taichi fields for the
  state in the harness's order; one kernel per stage (Calculate_a, Move,
  Collision, Calculate_p, Pressure_gradient, Move again), Check_position a
  ti.func called from Move; the outermost loop runs over particles in
  parallel; the bucket build (bfst / blst / nxt linked list) is serialised
  with ti.loop_config(serialize=True) as the paper's Algorithm 2; neighbours
  by a 3x3x3 bucket walk; the cells are rebuilt after every position update.
- tuned (`_TunedKernels`), the same design as the numba and tuned C++ solvers:
  * slot order: walls first, sorted by cell once (walls never move), then the
    live fluid, renumbered along the cells at every rebuild, then the ghosts;
    state() restores the harness's order;
  * neighbour (Verlet) lists with a skin: each fluid particle keeps its
    candidates within re + skin (options.extra['skin'], in l0, default
    SKIN_DEFAULT; 0 = rebuild after every position update), walls first, then
    fluid (the collision's mass of j without a type branch). Every use tests
    r < re exactly (r^2 < re^2, the reference's arithmetic), so the neighbour
    set is the spec's and only the order of the sums changes. The predictor
    and the corrector set a flag when a particle moved more than half the skin
    since the build (2 max|x - x_build| > skin) or became a ghost. On CUDA the
    rebuild runs inside the step kernel, its loops' bounds multiplied by the
    flag (one launch per step, no host round trip). On the CPU every top-level
    loop is a thread-pool dispatch even with no iterations, so the rebuild's
    two dozen loops would cost more per step than the work of the step's six:
    the step is two kernels (steps 2-3, steps 4-7), the host reads the flag
    after each and launches the rebuild only when it is set. List radius and
    cell width carry a relative margin of 1e-5;
  * the rebuild: cells of width (re + skin) / M (options.extra['cells_per_re']
    = M, default 2) by a parallel counting sort (atomic counts, 3-level prefix
    sum, scatter, each cell ordered by the previous slot: stable, so the order
    is the same for every thread count), the lists (flat loops over
    (2M+1)^(d-1) rows of 2M+1 cells), then the walls' lists by transposing the
    wall part of the fluid lists the same way;
  * wall pressure: the wall-wall number density is constant (summed once at
    load); a wall near fluid adds the weights w_ij that the fluid pass stored
    (w_ij = w_ji bit for bit), the other walls keep the constant pressure;
  * collision and pressure are one pass (storing the weights); the gradient
    pass applies the corrector's u += a dt; stages are ti.func, inlined into
    the step kernel as flat top-level loops over the live fluid;
  * the list stride (slots per particle) starts at CAP0; a longer list is
    detected after advance(n) (one read of a small field, no per-step host
    round trip) and the steps are redone from a snapshot with a longer stride;
  * step 8 (the end-of-step pressure) is computed only after the last step of
    an advance(n) call: the next step recomputes the pressure (step 5) before
    anything reads it;
  * options.extra['phase_timing']: the same ti.funcs, one kernel per phase,
    each timed between ti.sync() calls (neighbour_build, viscosity_predictor,
    collision_pressure, wall_pressure, gradient_corrector, pressure).
  options.extra['particle_order'] names the loop order: 'cell' for the tuned
  variant (slot order), 'index' for the paper's; any other value is refused.

Deviations from the spec: none in the arithmetic. 2D runs as 3D with y = 0
and one cell layer in y, exactly as the reference. The paper-style variant's
sums run in the reference's order (bit for bit equal to it on the CPU in
practice); the tuned variant's in list order (equal to rounding). Scalar
parameters live in small fields (not compile-time constants) so the compiled
kernels, and Taichi's offline cache, serve every case.

GPU note (Taichi 1.7.4): a value computed in a kernel's serial part and read in
its parallel loops travels through a "global tmp" buffer that Taichi packs at
4-byte offsets without aligning 8-byte values. An f64 at offset 4 is fine on
x86 but is CUDA_ERROR_MISALIGNED_ADDRESS on the GPU (what the first H100 / H200
runs hit). So every kernel reads its float parameters inside the parallel
loops and only i32 loop bounds cross; tests/test_taichi.py checks the compiled
IR for misaligned 8-byte temporaries on the CPU.
"""

# (no `from __future__ import annotations`: Taichi reads the annotations)

import math
import os
import time
import weakref

import numpy as np
import taichi as ti

from impls.base import FLUID, GHOST, WALL, BucketGrid, Options, Params, Solver, State, Unavailable

# float parameter slots (field cf) and integer slots (field ci)
(F_RE, F_RE2, F_RLIM2, F_A1, F_A2, F_A3, F_N0, F_DT, F_DT2, F_E1, F_RHOF, F_RHOW,
 F_GX, F_GY, F_GZ, F_MINX, F_MINY, F_MINZ, F_MAXX, F_MAXY, F_MAXZ, F_DB) = range(22)
(I_N, I_NBX, I_NBY, I_NBZ, I_NB, I_YD, I_VISC, I_COLL, I_NCHUNK) = range(9)
N_CF, N_CI = 24, 12
CHUNK = 32                        # fan-in of the tuned prefix sum's levels

# neighbour-loop modes
M_VISC, M_COLL, M_N, M_PMIN, M_GRAD = range(5)


def cache_dir() -> str:
    d = os.environ.get("EMPS_TAICHI_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "emps-bench", "taichi")
    os.makedirs(d, exist_ok=True)
    return d


def _dir_listing(d: str) -> dict:
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            try:
                out[os.path.relpath(p, d)] = os.path.getsize(p)
            except OSError:
                pass
    return out


MANIFEST = "emps-manifest.json"


def _read_manifest() -> dict:
    import json
    try:
        with open(os.path.join(cache_dir(), MANIFEST)) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _write_manifest(man: dict) -> None:
    import json
    path = os.path.join(cache_dir(), MANIFEST)
    try:
        with open(path + ".tmp", "w") as f:
            json.dump(man, f, indent=0)
        os.replace(path + ".tmp", path)
    except OSError:
        pass


# --- the one Taichi runtime of this process ----------------------------------
class _Runtime:
    key = None            # (arch, precision, threads, fast_math) of the live ti.init
    gen = 0               # bumped at every (re-)init; solvers rebuild when it changes
    live: "weakref.WeakSet" = weakref.WeakSet()
    cuda_reason = None    # why CUDA is unavailable, once probed
    inits = 0


def _ti_init(arch: str, precision: str, threads: int, fast_math: bool) -> None:
    key = (arch, precision, int(threads) if arch == "cpu" else 0, bool(fast_math))
    if _Runtime.key == key:
        return
    if _Runtime.key is not None:
        for s in list(_Runtime.live):      # keep other solvers' state across the reset
            s._evict()
        ti.reset()
    kw = dict(default_fp=ti.f64 if precision == "f64" else ti.f32, default_ip=ti.i32,
              fast_math=bool(fast_math), offline_cache=True,
              offline_cache_file_path=cache_dir(), log_level=ti.WARN)
    if arch == "cpu":
        ti.init(arch=ti.cpu, cpu_max_num_threads=int(threads), **kw)
    else:
        ti.init(arch=ti.cuda, **kw)
    _Runtime.key = key
    _Runtime.gen += 1
    _Runtime.inits += 1
    actual = ti.lang.impl.current_cfg().arch
    if arch == "cuda" and actual != ti.cuda:
        _Runtime.key = ("fallback", str(actual))
        _Runtime.cuda_reason = f"no CUDA GPU: taichi fell back to {actual}"
        raise Unavailable(_Runtime.cuda_reason)


def probe_cuda() -> None:
    """Raise Unavailable unless ti.init(arch=ti.cuda) really gives CUDA."""
    if _Runtime.cuda_reason is not None:
        raise Unavailable(_Runtime.cuda_reason)
    if _Runtime.key is not None and _Runtime.key[0] == "cuda":
        return
    prev = _Runtime.key
    _ti_init("cuda", "f64", 0, False)      # raises Unavailable on fallback
    if prev is not None and prev[0] != "fallback":
        pass  # the next solver of another arch re-initialises on demand


# --- kernels -----------------------------------------------------------------
@ti.data_oriented
class _Kernels:
    """Fields and kernels of the paper-style variant (one SNode tree, destroyed on
    close)."""

    def __init__(self, n: int, nb: int, fp):
        self.fp = fp
        fb = ti.FieldsBuilder()

        def vec():
            f = ti.Vector.field(3, fp)
            fb.dense(ti.i, n).place(f)
            return f

        def scal(dt, size):
            f = ti.field(dt)
            fb.dense(ti.i, size).place(f)
            return f

        # (8-byte fields first, then the 4-byte ones; the GPU's misaligned-address
        # error came from kernel temporaries, not from here: see the module notes)
        self.pos, self.vel, self.acc, self.vel2 = vec(), vec(), vec(), vec()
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
        x = self.pos[i]
        inside = (self.cf[F_MINX] <= x[0]) and (x[0] <= self.cf[F_MAXX]) and \
                 (self.cf[F_MINY] <= x[1]) and (x[1] <= self.cf[F_MAXY]) and \
                 (self.cf[F_MINZ] <= x[2]) and (x[2] <= self.cf[F_MAXZ])
        if not inside:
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


# --- tuned: neighbour lists with a skin, slot order ---------------------------
# integer slots of the tuned variant's ci field (beyond the shared ones) and its
# scalar state field st
I_NW, I_NS, I_M, I_ALWAYS, I_CAP = 9, 10, 11, 12, 13
N_CI_T = 16
F_RL2, F_HSKIN2 = 22, 23                    # (list radius)^2, (skin / 2)^2
S_FLAG, S_NLIVE, S_NACT, S_OVF, S_NREB = range(5)


@ti.data_oriented
class _TunedKernels:
    """Fields and kernels of the tuned variant: slots = walls (sorted by cell once),
    then the fluid (renumbered along the cells at every rebuild), then the ghosts;
    Verlet lists of candidates within re + skin, rebuilt when a particle moved more
    than half the skin (or became a ghost)."""

    def __init__(self, ns: int, nw: int, nb: int, cap: int, fp):
        self.fp = fp
        self.cap = cap
        nfc = max(ns - nw, 1)
        nwc = max(nw, 1)
        fb = ti.FieldsBuilder()

        def vec(size):
            f = ti.Vector.field(3, fp)
            fb.dense(ti.i, size).place(f)
            return f

        def scal(dt, size):
            f = ti.field(dt)
            fb.dense(ti.i, size).place(f)
            return f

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
        self.ids, self.idt, self.ids_s = scal(ti.i32, ns), scal(ti.i32, ns), scal(ti.i32, ns)
        self.gh, self.ght, self.gh_s = scal(ti.i32, ns), scal(ti.i32, ns), scal(ti.i32, ns)
        self.cell, self.slot, self.perm = scal(ti.i32, ns), scal(ti.i32, ns), scal(ti.i32, ns)
        self.cnt, self.fstart = scal(ti.i32, nb + 1), scal(ti.i32, nb + 2)
        self.chunk, self.chunk2 = chunks(nb + 1)
        self.wstart = scal(ti.i32, nb + 1)
        self.L, self.lw, self.lm = scal(ti.i32, nfc * cap), scal(ti.i32, nfc), scal(ti.i32, nfc)
        self.tcnt, self.tstart = scal(ti.i32, nwc), scal(ti.i32, nwc + 1)
        self.tchunk, self.tchunk2 = chunks(nwc)
        self.tslot, self.tent = scal(ti.i32, nfc * cap), scal(ti.i32, nfc * cap)
        self.act = scal(ti.i32, nwc)
        self.tree = fb.finalize()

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
        for ch in range(nch * g):
            s = 0
            for b in range(ch * CHUNK, ti.min((ch + 1) * CHUNK, nkeys)):
                s += cnt[b]
            chunk[ch] = s
        for sc in range(nsc * g):
            s = 0
            for ch in range(sc * CHUNK, ti.min((sc + 1) * CHUNK, nch)):
                s += chunk[ch]
            chunk2[sc] = s
        for _ in range(g):
            s = base
            for sc in range(nsc):
                t = chunk2[sc]
                chunk2[sc] = s
                s += t
            start[nkeys] = s
        for sc in range(nsc * g):
            s = chunk2[sc]
            for ch in range(sc * CHUNK, ti.min((sc + 1) * CHUNK, nch)):
                t = chunk[ch]
                chunk[ch] = s
                s += t
        for ch in range(nch * g):
            s = chunk[ch]
            for b in range(ch * CHUNK, ti.min((ch + 1) * CHUNK, nkeys)):
                start[b] = s
                s += cnt[b]

    @ti.func
    def moved(self, s):
        """Domain check of slot s (ghost: u = 0, p = 0) and the rebuild test."""
        x = self.X[s]
        inside = (self.cf[F_MINX] <= x[0]) and (x[0] <= self.cf[F_MAXX]) and \
                 (self.cf[F_MINY] <= x[1]) and (x[1] <= self.cf[F_MAXY]) and \
                 (self.cf[F_MINZ] <= x[2]) and (x[2] <= self.cf[F_MAXZ])
        if not inside:
            self.gh[s] = 1
            self.U[s] = ti.Vector([0.0, 0.0, 0.0])
            self.P[s] = 0.0
            self.st[S_FLAG] = 1
        else:
            e = x - self.Xb[s]
            d2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
            if d2 > self.cf[F_HSKIN2] or self.ci[I_ALWAYS] != 0:
                self.st[S_FLAG] = 1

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
        for b in range((nb + 1) * g):
            self.cnt[b] = 0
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
        for s in range(nw, fe):
            self.perm[self.fstart[self.cell[s]] + self.slot[s]] = s
        for b in range(nb * g):                     # order each cell by the old slot
            s0 = self.fstart[b]
            s1 = self.fstart[b + 1]
            for k in range(s0 + 1, s1):
                v = self.perm[k]
                m = k - 1
                while m >= s0 and self.perm[m] > v:
                    self.perm[m + 1] = self.perm[m]
                    m -= 1
                self.perm[m + 1] = v
        for d in range(nw, fe):
            s = self.perm[d]
            self.X[d] = self.Xt[s]
            self.Xb[d] = self.Xt[s]
            self.U[d] = self.Ut[s]
            self.P[d] = self.Pt[s]
            self.ids[d] = self.idt[s]
            self.gh[d] = self.ght[s]
        for _ in range(g):
            self.st[S_NLIVE] = self.fstart[nb] - nw
            self.st[S_NACT] = 0
            self.st[S_NREB] += 1
        nl = self.st[S_NLIVE] * g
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
                            if r2 < rl2 and j != s:
                                if m < cap:
                                    self.L[base + m] = j
                                m += 1
                if ti.static(part == 0):
                    self.lw[k] = m
            self.lm[k] = m
            ti.atomic_max(self.st[S_OVF], m)
        for w in range(nw * g):
            self.tcnt[w] = 0
        for k in range(nl):
            base = k * cap
            for q in range(ti.min(self.lw[k], cap)):
                self.tslot[base + q] = ti.atomic_add(self.tcnt[self.L[base + q]], 1)
        self.prefix(self.tcnt, self.tstart, self.tchunk, self.tchunk2, nw, 0, g)
        for k in range(nl):
            base = k * cap
            for q in range(ti.min(self.lw[k], cap)):
                e = base + q
                self.tent[self.tstart[self.L[e]] + self.tslot[e]] = e
        for w in range(nw * g):
            a = self.tstart[w]
            b = self.tstart[w + 1]
            if b > a:
                for k in range(a + 1, b):
                    v = self.tent[k]
                    m = k - 1
                    while m >= a and self.tent[m] > v:
                        self.tent[m + 1] = self.tent[m]
                        m -= 1
                    self.tent[m + 1] = v
                self.act[ti.atomic_add(self.st[S_NACT], 1)] = w
            else:
                self.P[w] = self.pst[w]
        for _ in range(g):
            self.st[S_FLAG] = 0

    @ti.func
    def f_visc(self):
        """2. a = A1 sum (u_j - u_i) w + g over the list (r < re exact)."""
        nw = self.ci[I_NW]
        for k in range(self.st[S_NLIVE]):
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
                    if r2 < re2:
                        w = re / ti.sqrt(r2) - 1.0
                        a += (self.U[j] - ui) * w
            g = ti.Vector([self.cf[F_GX], self.cf[F_GY], self.cf[F_GZ]])
            self.A[s] = a * self.cf[F_A1] + g

    @ti.func
    def f_pred(self):
        """3. u += a dt; x += u dt; domain check; rebuild test."""
        nw = self.ci[I_NW]
        for k in range(self.st[S_NLIVE]):
            s = nw + k
            dt = self.cf[F_DT]
            u = self.U[s] + self.A[s] * dt
            self.U[s] = u
            self.X[s] = self.X[s] + u * dt
            self.moved(s)

    @ti.func
    def f_collpres(self, coll: ti.template()):
        """4. collision from the old velocities into U2 (else U2 = u) and 5. fluid
        pressure, one pass over the list; each entry's weight into W (-1: not a
        neighbour) for the gradient and the walls."""
        nw = self.ci[I_NW]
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
                    if r2 < re2:
                        w = re / ti.sqrt(r2) - 1.0
                        ni += w
                        self.W[base + q] = w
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
                    else:
                        self.W[base + q] = -1.0
            self.U2[s] = un
            p = 0.0
            if ni > self.cf[F_N0]:
                p = rf * self.cf[F_A2] * (ni - self.cf[F_N0])
            self.P[s] = p

    @ti.func
    def f_walls(self):
        """5. / 8. walls near fluid: the constant wall-wall density plus the fluid's
        weights stored by f_collpres (-1 entries add 0)."""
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
        """6. p_hat = min(p_i, p_j); a = (A3 / rho) sum (p_j - p_hat) r / r^2 w; then the
        corrector's u = u' + a dt."""
        nw = self.ci[I_NW]
        for k in range(self.st[S_NLIVE]):
            s = nw + k
            cap = self.ci[I_CAP]
            base = k * cap
            lmk = ti.min(self.lm[k], cap)
            ph = self.P[s]
            for q in range(lmk):
                if self.W[base + q] >= 0.0:
                    pj = self.P[self.L[base + q]]
                    if pj < ph:
                        ph = pj
            xi = self.X[s]
            a = ti.Vector([0.0, 0.0, 0.0])
            for q in range(lmk):
                w = self.W[base + q]
                if w >= 0.0:
                    j = self.L[base + q]
                    d = self.X[j] - xi
                    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                    f = (self.P[j] - ph) / r2 * w
                    a[0] += d[0] * f
                    a[1] += d[1] * f
                    a[2] += d[2] * f
            a = a * (self.cf[F_A3] / self.cf[F_RHOF])
            self.A[s] = a
            self.U[s] = self.U2[s] + a * self.cf[F_DT]

    @ti.func
    def f_corr(self):
        """7. x += a dt^2 (u was updated by f_grad); domain check; rebuild test."""
        nw = self.ci[I_NW]
        for k in range(self.st[S_NLIVE]):
            s = nw + k
            self.X[s] = self.X[s] + self.A[s] * self.cf[F_DT2]
            self.moved(s)

    # --- kernels ----------------------------------------------------------------
    @ti.kernel
    def wall_density(self):
        """Once at load: each wall's wall-wall number density and constant pressure."""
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
        for _ in range(1):
            self.st[S_FLAG] = 1
        self.f_rebuild()

    @ti.kernel
    def step_fused(self, coll: ti.template()):
        self.f_visc()
        self.f_pred()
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

    # the CPU's step: two kernels, the host launches k_rebuild after one when the flag
    # is set (see the module notes)
    @ti.kernel
    def k_visc_pred(self):
        self.f_visc()
        self.f_pred()

    @ti.kernel
    def k_rest(self, coll: ti.template()):
        self.f_collpres(coll)
        self.f_walls()
        self.f_grad()
        self.f_corr()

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
    def snapshot(self):
        """Keep the state of the start of an advance() (redone after a list overflow)."""
        for s in range(self.ci[I_NS]):
            self.Xs[s] = self.X[s]
            self.Us[s] = self.U[s]
            self.Ps[s] = self.P[s]
            self.ids_s[s] = self.ids[s]
            self.gh_s[s] = self.gh[s]
        for _ in range(1):
            self.st[S_OVF] = 0

    @ti.kernel
    def restore(self):
        for s in range(self.ci[I_NS]):
            self.X[s] = self.Xs[s]
            self.U[s] = self.Us[s]
            self.P[s] = self.Ps[s]
            self.ids[s] = self.ids_s[s]
            self.gh[s] = self.gh_s[s]


PHASES = ("neighbour_build", "viscosity_predictor", "collision", "pressure",
          "gradient_corrector")
PHASES_TUNED = ("neighbour_build", "viscosity_predictor", "collision_pressure", "wall_pressure",
                "gradient_corrector", "pressure")
SKIN_DEFAULT = 0.1                # tuned: list skin in l0
SKIN_MAX = 2.0
MARGIN = 1e-5                     # relative margin of the list radius and the cell width
CAP0 = {2: 20, 3: 64}             # tuned: first list stride (grown after an overflow)
CAP_GROW = 16


def _number_option(extra: dict, key: str, default, lo: float, hi: float):
    v = extra.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not lo <= v <= hi:
        raise ValueError(f"options.extra.{key} = {v!r}: allowed numbers {lo:g} to {hi:g}")
    return float(v)


def make_solver_class(arch: str, tuned: bool):
    name = f"taichi-{'cpu' if arch == 'cpu' else 'gpu'}{'-tuned' if tuned else ''}"

    class TaichiSolver(_TaichiSolver):
        ARCH = arch
        TUNED = tuned
        NAME = name

    TaichiSolver.__name__ = TaichiSolver.__qualname__ = (
        f"Taichi{'Cpu' if arch == 'cpu' else 'Gpu'}{'Tuned' if tuned else ''}Solver")
    return TaichiSolver


class _TaichiSolver(Solver):
    ARCH = "cpu"
    TUNED = False
    NAME = "taichi-cpu"

    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        opt = options
        if opt.precision not in ("f64", "f32"):
            raise ValueError(f"precision '{opt.precision}': allowed f64, f32")
        self.np_fp = np.float64 if opt.precision == "f64" else np.float32
        self.fast_math = bool(opt.extra.get("fast_math", False))
        self.phase_timing = bool(opt.extra.get("phase_timing", False))
        order = opt.extra.get("particle_order", "cell" if self.TUNED else "index")
        allowed = ("cell",) if self.TUNED else ("index",)
        if order not in allowed:
            raise ValueError(f"options.extra.particle_order: {self.NAME} allows "
                             f"{', '.join(allowed)}, not {order!r}")
        self.particle_order = order
        if self.TUNED:
            self.skin = _number_option(opt.extra, "skin", SKIN_DEFAULT, 0.0, SKIN_MAX)
            M = opt.extra.get("cells_per_re", 2)
            if not isinstance(M, int) or isinstance(M, bool) or not 1 <= M <= 4:
                raise ValueError(f"options.extra.cells_per_re = {M!r}: allowed integers 1 to 4")
            self.cells_per_re = M
            self._cap = CAP0[3 if params.dim == 3 else 2]
            self._grown = 0
            self._nreb = self._nreb_base = 0
        self.threads = max(1, int(opt.threads or 1))
        p = params
        BucketGrid(p).adopt(self)
        self.n = 0
        self._k = None
        self._gen = -1
        self._host = None          # numpy copy of the state while evicted
        self._fresh = False
        self._times = {k: 0.0 for k in (PHASES_TUNED if self.TUNED else PHASES)}
        self._prepare_s = None
        self._cache_warm = None
        self._cache_note = None
        self._init_s = 0.0
        self._evictions = 0
        t0 = time.perf_counter()
        self._ti_init()
        self._init_s = time.perf_counter() - t0
        _Runtime.live.add(self)

    # --- runtime / fields ------------------------------------------------------
    def _ti_init(self):
        _ti_init(self.ARCH, self.options.precision, self.threads, self.fast_math)

    def _evict(self):
        """The runtime is about to be reset: keep the state on the host."""
        if self._k is not None and self._gen == _Runtime.gen:
            self._host = self._read_raw()
            self._evictions += 1
        self._k = None

    def _ensure(self):
        """(Re-)initialise Taichi for this solver's configuration and rebuild
        its fields if another solver re-initialised the runtime meanwhile."""
        if self._k is not None and self._gen == _Runtime.gen:
            return
        self._ti_init()
        if self._host is None:
            raise RuntimeError(f"{self.NAME}: load() a state first")
        fp = ti.f64 if self.options.precision == "f64" else ti.f32
        if self.TUNED:
            self._k = _TunedKernels(self.n, self._nw, self._tg["nb"], self._cap, fp)
        else:
            self._k = _Kernels(self.n, self.nb, fp)
        self._gen = _Runtime.gen
        self._write_params()
        pos, vel, prs, typ = self._host
        self._write_raw(pos, vel, prs, typ)
        self._host = None
        self._fresh = False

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
            cf[F_RL2] = tg["rl"] ** 2
            cf[F_HSKIN2] = (0.5 * self.skin * p.l0) ** 2
            ci = np.concatenate([ci, np.zeros(N_CI_T - N_CI, np.int32)])
            ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = tg["nbx"], tg["nby"], tg["nbz"], tg["nb"]
            ci[I_NW], ci[I_NS], ci[I_M] = self._nw, self.n, self.cells_per_re
            ci[I_ALWAYS], ci[I_CAP] = int(self.skin == 0), self._cap
            k.gf.from_numpy(tg["gf"])
        k.cf.from_numpy(cf.astype(self.np_fp))
        k.ci.from_numpy(ci)

    def _tuned_grid(self, pos, typ):
        """Cells of width (re + skin)(1 + MARGIN)^2 / M over the domain and every loaded
        non-ghost particle, M spare cells on each side (the tuned variant)."""
        p, M = self.params, self.cells_per_re
        rl = (p.re + self.skin * p.l0) * (1.0 + MARGIN)
        db = rl / M * (1.0 + MARGIN)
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

    # --- interface -------------------------------------------------------------
    def load(self, state: State) -> None:
        pos = np.asarray(state.pos, dtype=np.float64)
        vel = np.asarray(state.vel, dtype=np.float64)
        n = pos.shape[0]
        if self.params.dim == 2:
            pos = np.column_stack([pos[:, 0], np.zeros(n), pos[:, 1]])
            vel = np.column_stack([vel[:, 0], np.zeros(n), vel[:, 1]])
        if self._k is not None and n != self.n:
            self.close()
        if self.TUNED:
            grid = (self._tg["nb"], self._nw) if self._k is not None else None
            self._tuned_grid(pos, state.types)
            if self._k is not None and grid != (self._tg["nb"], self._nw):
                self.close()                    # other field sizes: new fields
        self.n = n
        if self._k is not None and self._gen == _Runtime.gen:
            if self.TUNED:
                self._write_params()            # the grid follows the loaded state
            self._write_raw(pos, vel, np.asarray(state.prs, float), np.asarray(state.types))
        else:
            self._k = None
            self._host = (pos, vel, np.asarray(state.prs, float), np.asarray(state.types))
            _Runtime.live.add(self)
            self._ensure()
        self._fresh = False
        self._times = {k: 0.0 for k in (PHASES_TUNED if self.TUNED else PHASES)}
        if self.TUNED:                          # rebuilds counted from this load on
            self._nreb_base = -int(self._k.st.to_numpy()[S_NREB])
            self._nreb = 0

    def prepare(self) -> None:
        """Compile every kernel advance() and state() use, by running one step on
        the state and restoring it afterwards."""
        self._ensure()
        before = _dir_listing(cache_dir())
        t0 = time.perf_counter()
        saved = self._read_raw()
        times = dict(self._times)
        self._step_once(timing=self.phase_timing)
        if self.TUNED:
            self._k.k_rebuild()             # the step launches it only when flagged
        ti.sync()
        self._write_raw(*saved)
        self._read_raw()
        ti.sync()
        self._prepare_s = time.perf_counter() - t0
        self._times = times
        self._fresh = False
        after = _dir_listing(cache_dir())
        # Taichi writes its offline-cache files (*.tic) at ti.reset()/exit, not at
        # compile time, and its keys depend on the field shapes and the SNode-tree
        # id (the order solvers are created in a process). So: warm when an
        # earlier process prepared the same signature (manifest beside the
        # cache) and its .tic files are still there; the prepare time is recorded
        # too (a cold CPU compile takes seconds, a warm load a fraction).
        sig = self._signature()
        man = _read_manifest()
        tics = sum(1 for f in before if f.endswith(".tic"))
        self._cache_warm = bool(sig in man.get("seen", {}) and tics > 0)
        man.setdefault("seen", {})[sig] = time.strftime("%Y-%m-%dT%H:%M:%S")
        _write_manifest(man)
        self._cache_note = (f"warm = same kernel signature prepared by an earlier process and "
                            f"its cache present (manifest {MANIFEST}); prepare {self._prepare_s:.3f} s; "
                            f"{tics} .tic files before, {sum(1 for f in after if f.endswith('.tic'))} now "
                            f"(Taichi adds new ones at exit)")

    def _signature(self) -> str:
        import hashlib
        with open(__file__, "rb") as f:
            src = hashlib.sha256(f.read()).hexdigest()[:12]
        return "|".join(str(v) for v in (
            ti.__version__, src, self.ARCH, self.options.precision, self.fast_math, self.TUNED,
            self.particle_order, self.phase_timing, self.threads if self.ARCH == "cpu" else 0, self.n, self.nb,
            self._k.tree.id))

    def _step_once(self, timing: bool, last: bool = True):
        if self.TUNED:
            return self._step_tuned(timing, last)
        k = self._k
        if not timing:
            if not self._fresh:
                k.make_buckets()
            k.calculate_a()
            k.move_predictor()
            k.make_buckets()
            if self.params.collision:
                k.collision()
            k.calculate_p()
            k.pressure_gradient()
            k.move_corrector()
            k.make_buckets()
            k.calculate_p()
            self._fresh = True
            return
        t = self._times
        pc = time.perf_counter

        def run(phase, fn):
            ti.sync()
            t0 = pc()
            fn()
            ti.sync()
            t[phase] += pc() - t0

        if not self._fresh:
            run("neighbour_build", k.make_buckets)
        run("viscosity_predictor", k.calculate_a)
        run("viscosity_predictor", k.move_predictor)
        run("neighbour_build", k.make_buckets)
        if self.params.collision:
            run("collision", k.collision)
        run("pressure", k.calculate_p)
        run("gradient_corrector", k.pressure_gradient)
        run("gradient_corrector", k.move_corrector)
        run("neighbour_build", k.make_buckets)
        run("pressure", k.calculate_p)
        self._fresh = True

    def _step_tuned(self, timing: bool, last: bool):
        """One step of the tuned variant, plus the end-of-step pressure after the last
        step: on CUDA one kernel launch (the rebuilds are decided and run inside it), on
        the CPU two, each followed by the rebuild when the flag is set."""
        k = self._k
        coll = bool(self.params.collision)
        if not timing:
            if not self._fresh:
                k.force_rebuild()
            if self.ARCH == "cpu":
                st = k.st
                k.k_visc_pred()
                if st[S_FLAG]:
                    k.k_rebuild()
                k.k_rest(coll)
                if st[S_FLAG]:
                    k.k_rebuild()
            else:
                k.step_fused(coll)
            if last:
                k.final_pressure()
            self._fresh = True
            return
        t = self._times
        pc = time.perf_counter

        def run(phase, fn, *a):
            ti.sync()
            t0 = pc()
            fn(*a)
            ti.sync()
            t[phase] += pc() - t0

        if not self._fresh:
            run("neighbour_build", k.force_rebuild)
        run("viscosity_predictor", k.k_visc_pred)
        if k.st[S_FLAG]:
            run("neighbour_build", k.k_rebuild)
        run("collision_pressure", k.k_collpres, coll)
        run("wall_pressure", k.k_walls)
        run("gradient_corrector", k.k_grad_corr)
        if k.st[S_FLAG]:
            run("neighbour_build", k.k_rebuild)
        if last:
            run("pressure", k.final_pressure)
        self._fresh = True

    def advance(self, nsteps: int) -> None:
        self._ensure()
        n = int(nsteps)
        if not self.TUNED:
            for s in range(n):
                self._step_once(self.phase_timing, last=(s == n - 1))
            return
        # tuned: a list longer than its stride is detected after the steps (no host
        # round trip per step); the steps are then redone from a snapshot with a longer
        # stride
        while True:
            k = self._k
            k.snapshot()
            times = dict(self._times)
            for s in range(n):
                self._step_once(self.phase_timing, last=(s == n - 1))
            st = k.st.to_numpy()
            if st[S_OVF] <= self._cap:
                self._nreb = self._nreb_base + int(st[S_NREB])
                return
            k.restore()
            self._times = times
            self._nreb_base += int(st[S_NREB])
            self._cap = int(st[S_OVF]) + CAP_GROW
            self._grown += 1
            self._evict()                       # new fields with the longer stride
            self._evictions -= 1
            self._ensure()

    def synchronize(self) -> None:
        if self._k is not None and self._gen == _Runtime.gen:
            ti.sync()

    def state(self) -> State:
        if self._k is not None and self._gen == _Runtime.gen:
            pos, vel, prs, typ = self._read_raw()
        elif self._host is not None:
            pos, vel, prs, typ = self._host
        else:
            raise RuntimeError(f"{self.NAME}: no state loaded")
        if self.params.dim == 2:
            pos, vel = pos[:, [0, 2]], vel[:, [0, 2]]
        return State(pos=np.ascontiguousarray(pos, dtype=np.float64),
                     vel=np.ascontiguousarray(vel, dtype=np.float64),
                     prs=np.asarray(prs, dtype=np.float64), types=np.asarray(typ, dtype=np.int8))

    def phase_times(self) -> dict:
        if not self.phase_timing:
            return {}
        return dict(self._times)

    def info(self) -> dict:
        cfg = ti.lang.impl.current_cfg() if _Runtime.key is not None else None
        return {
            "variant": "tuned" if self.TUNED else "paper",
            "taichi": ".".join(str(v) for v in ti.__version__),
            "arch_requested": self.ARCH,
            "arch": str(cfg.arch) if cfg is not None else None,
            "precision": self.options.precision,
            "threads": self.threads if self.ARCH == "cpu" else None,
            "fast_math": self.fast_math,
            "offline_cache": cache_dir(),
            "cache_warm": self._cache_warm,
            "cache_warm_rule": self._cache_note,
            "prepare_s": self._prepare_s,
            "ti_init_s": self._init_s,
            "reinits_in_process": _Runtime.inits,
            "evictions": self._evictions,
            "buckets": [self.nbx, self.nby, self.nbz],
            "neighbour_search": (
                "neighbour lists with a skin (candidates within re + skin, r < re tested at "
                "every use), rebuilt in the step kernel: parallel counting sort into cells, "
                "fluid renumbered along the cells" if self.TUNED
                else "linked-list buckets, serialised build, 27 buckets"),
            "particle_order": self.particle_order,
            "kernel_launches_per_step": (6 if self.phase_timing else 2 if self.ARCH == "cpu" else 1)
                                        if self.TUNED else 9,
            "final_pressure": "after the last step of advance(n)" if self.TUNED else "every step",
            "phase_timing": self.phase_timing,
            **({"skin_l0": self.skin, "cells_per_re": self.cells_per_re,
                "rebuild_rule": ("after every position update" if self.skin == 0 else
                                 "2 max displacement > skin, a new ghost, or load"),
                "rebuilds": self._nreb, "neighbour_list_stride": self._cap,
                "neighbour_list_grown": self._grown,
                "cells": [self._tg["nbx"], self._tg["nby"], self._tg["nbz"]] if hasattr(self, "_tg") else None}
               if self.TUNED else {}),
        }

    def close(self) -> None:
        if self._k is not None and self._gen == _Runtime.gen:
            try:
                self._k.tree.destroy()
            except Exception:
                pass
        self._k = None
        self._host = None
        _Runtime.live.discard(self)
