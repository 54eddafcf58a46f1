"""Taichi EMPS solver: `taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`, `taichi-gpu-tuned`.

One Taichi source for every architecture (ti.cpu with cpu_max_num_threads, or
ti.cuda; never ti.gpu), fast_math off unless options.extra['fast_math'],
float64 by default (default_fp) or float32 (options.precision 'f32').
Scheme: ../shared/EMPS-SPEC.md section 2, in the order and with the arithmetic
of the python reference (impls/python/solver.py), so float64 results agree
with it to rounding (in practice bit for bit on the CPU).

Two variants, one kernel body each (`tuned` is a compile-time switch):
- paper-style (tuned=False), as the paper's section 3: Taichi fields for the
  state; one kernel per stage (Calculate_a, Move, Collision, Calculate_p,
  Pressure_gradient, Move again), Check_position a ti.func called from Move;
  the outermost loop runs over particles in parallel; the bucket build
  (bfst / blst / nxt linked list) is serialised with
  ti.loop_config(serialize=True) as the paper's Algorithm 2; neighbours by a
  3x3x3 bucket walk.
- tuned (tuned=True): the paper's suggested optimisations. Cell lists by a
  parallel counting sort (atomic counts, 3-level prefix sum, atomic scatter,
  then each cell sorted by particle index so the neighbour order, and so the
  rounding, is deterministic and equals the reference's); the x-neighbour
  cells of a row are contiguous in the sorted array, so the neighbour loop is
  9 flat ranges instead of 27 buckets; positions are gathered in cell order;
  the particle loops of neighbour stages run in cell order on the GPU (warp
  neighbours share cells) and in index order on the CPU (options.extra
  'particle_order' = 'cell' | 'index' overrides): in cell order the writes
  acc[i] / vel2[i] scatter over the arrays, and once the column has collapsed
  two CPU threads then ran those stages only ~1.1x faster than one (measured
  on the 2-core VM, step 6000 of dam_break_3d: 2T 14.1-15.1 ms/step in cell
  order, 10.3-10.5 in index order, 1T ~19 both; results bit for bit equal,
  since the neighbour order inside a sum is the same either way);
  one kernel launch per time step (all stages fused as top-level loops); the
  end-of-step pressure (step 8) is computed only after the last step of an
  advance(n) call, since the next step recomputes the pressure (step 5) before
  anything reads it: the output is the same, one pressure pass per step less.

Deviations from the spec: none in the arithmetic. 2D runs as 3D with y = 0
and one cell layer in y, exactly as the reference. The cells are rebuilt after
every position update (start of a step only after load; after the predictor;
after the corrector), so the search is exact. Scalar parameters live in small
fields (not compile-time constants) so the compiled kernels, and Taichi's
offline cache, serve every case.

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
    """Fields and kernels of one solver (one SNode tree, destroyed on close)."""

    def __init__(self, n: int, nb: int, fp, tuned: bool, cell_order: bool = False):
        self.tuned = tuned
        self.cell_order = tuned and cell_order
        self.fp = fp
        nchunk = (nb + CHUNK - 1) // CHUNK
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
        if tuned:
            self.spos = vec()
        self.prs = scal(fp, n)
        self.cf = scal(fp, N_CF)
        self.typ = scal(ti.i32, n)
        self.ci = scal(ti.i32, N_CI)
        if tuned:
            self.cnt = scal(ti.i32, nb)
            self.start = scal(ti.i32, nb + 1)
            self.chunk = scal(ti.i32, nchunk)
            self.chunk2 = scal(ti.i32, (nchunk + CHUNK - 1) // CHUNK)
            self.cell = scal(ti.i32, n)
            self.slot = scal(ti.i32, n)
            self.sidx = scal(ti.i32, n)
        else:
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
                if ti.static(self.tuned):
                    row = (jz * nby + jy) * nbx + c[0]
                    for k in range(self.start[row - 1], self.start[row + 2]):
                        j = self.sidx[k]
                        if j != i:
                            xj = self.spos[k]
                            dx = xj[0] - xi[0]
                            dy = xj[1] - xi[1]
                            dz = xj[2] - xi[2]
                            r2 = dx * dx + dy * dy + dz * dz
                            if r2 < re2:
                                acc = self.pair(mode, j, dx, dy, dz, r2, re, acc, ui, mi, ph)
                else:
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
        if ti.static(self.tuned):
            # parallel counting sort into cell lists
            for b in range(nb):
                self.cnt[b] = 0
            for i in range(n):
                cid = -1
                if self.typ[i] != GHOST:
                    c = self.bucket_of(self.pos[i])
                    cid = (c[2] * nby + c[1]) * nbx + c[0]
                    self.slot[i] = ti.atomic_add(self.cnt[cid], 1)
                self.cell[i] = cid
            # exclusive prefix sum of cnt into start, three levels of CHUNK
            # (parallel chunk sums, parallel sums of chunk sums, a short serial
            # scan, then two parallel down-sweeps): no long serial chain on a GPU
            nch = self.ci[I_NCHUNK]
            nsc = (nch + CHUNK - 1) // CHUNK
            for ch in range(nch):
                s = 0
                for b in range(ch * CHUNK, ti.min((ch + 1) * CHUNK, nb)):
                    s += self.cnt[b]
                self.chunk[ch] = s
            for sc in range(nsc):
                s = 0
                for ch in range(sc * CHUNK, ti.min((sc + 1) * CHUNK, nch)):
                    s += self.chunk[ch]
                self.chunk2[sc] = s
            for _ in range(1):
                s = 0
                for sc in range(nsc):
                    t = self.chunk2[sc]
                    self.chunk2[sc] = s
                    s += t
                self.start[nb] = s
            for sc in range(nsc):
                s = self.chunk2[sc]
                for ch in range(sc * CHUNK, ti.min((sc + 1) * CHUNK, nch)):
                    t = self.chunk[ch]
                    self.chunk[ch] = s
                    s += t
            for ch in range(nch):
                s = self.chunk[ch]
                for b in range(ch * CHUNK, ti.min((ch + 1) * CHUNK, nb)):
                    self.start[b] = s
                    s += self.cnt[b]
            for i in range(n):                        # scatter
                cid = self.cell[i]
                if cid >= 0:
                    self.sidx[self.start[cid] + self.slot[i]] = i
            for b in range(nb):                       # order each cell by index
                s0 = self.start[b]
                s1 = self.start[b + 1]
                for k in range(s0 + 1, s1):
                    v = self.sidx[k]
                    m = k - 1
                    while m >= s0 and self.sidx[m] > v:
                        self.sidx[m + 1] = self.sidx[m]
                        m -= 1
                    self.sidx[m + 1] = v
            for k in range(n):                        # positions in cell order
                if k < self.start[nb]:
                    self.spos[k] = self.pos[self.sidx[k]]
        else:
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
    def particle(self, k):
        """The particle of loop index k: k itself (paper), the k-th in cell
        order (tuned, particle_order 'cell'; -1 past the non-ghosts), or k
        unless it is a ghost (tuned, particle_order 'index'; -1 for a ghost)."""
        i = k
        if ti.static(self.cell_order):
            i = -1
            if k < self.start[self.ci[I_NB]]:
                i = self.sidx[k]
        elif ti.static(self.tuned):
            if self.typ[k] == GHOST:
                i = -1
        return i

    @ti.func
    def f_visc(self):
        """Calculate_a: a = A1 sum (u_j - u_i) w + g (fluid)."""
        for k in range(self.ci[I_N]):
            i = self.particle(k)
            if i >= 0:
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
        for k in range(self.ci[I_N]):
            i = self.particle(k)
            if i >= 0:
                if self.typ[i] == FLUID and self.ci[I_COLL] != 0:
                    ui = self.vel[i]
                    self.vel2[i] = self.neigh(M_COLL, i, ui, ui, self.rho_of(FLUID), 0.0)
        for i in range(self.ci[I_N]):
            if self.typ[i] == FLUID and self.ci[I_COLL] != 0:
                self.vel[i] = self.vel2[i]

    @ti.func
    def f_pres(self):
        """Calculate_p: n_i = sum w; p = rho A2 (n - n0) if n > n0 else 0."""
        for k in range(self.ci[I_N]):
            i = self.particle(k)
            if i >= 0:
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
        for k in range(self.ci[I_N]):
            i = self.particle(k)
            if i >= 0:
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

    # --- tuned: the rest of a step in one launch ------------------------------
    @ti.kernel
    def step_fused(self):
        self.f_visc()
        self.f_pred()
        self.f_build()
        self.f_coll()
        self.f_pres()
        self.f_grad()
        self.f_corr()
        self.f_build()
        # step 8 (pressure again) is left to the end of advance(n): nothing in the
        # next step reads it before step 5 recomputes it


PHASES = ("neighbour_build", "viscosity_predictor", "collision", "pressure",
          "gradient_corrector")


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
        order = opt.extra.get("particle_order",
                              "cell" if self.TUNED and self.ARCH == "cuda" else "index")
        allowed = ("cell", "index") if self.TUNED else ("index",)
        if order not in allowed:
            raise ValueError(f"options.extra.particle_order: {self.NAME} allows "
                             f"{', '.join(allowed)}, not {order!r}")
        self.particle_order = order
        self.threads = max(1, int(opt.threads or 1))
        p = params
        BucketGrid(p).adopt(self)
        self.n = 0
        self._k = None
        self._gen = -1
        self._host = None          # numpy copy of the state while evicted
        self._fresh = False
        self._times = {k: 0.0 for k in PHASES}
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
        self._k = _Kernels(self.n, self.nb, fp, self.TUNED, self.particle_order == "cell")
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
        k.cf.from_numpy(cf.astype(self.np_fp))
        k.ci.from_numpy(ci)

    def _write_raw(self, pos, vel, prs, typ):
        k = self._k
        k.pos.from_numpy(np.ascontiguousarray(pos, dtype=self.np_fp))
        k.vel.from_numpy(np.ascontiguousarray(vel, dtype=self.np_fp))
        k.prs.from_numpy(np.ascontiguousarray(prs, dtype=self.np_fp))
        k.typ.from_numpy(np.ascontiguousarray(typ, dtype=np.int32))

    def _read_raw(self):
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
        self.n = n
        if self._k is not None and self._gen == _Runtime.gen:
            self._write_raw(pos, vel, np.asarray(state.prs, float), np.asarray(state.types))
        else:
            self._k = None
            self._host = (pos, vel, np.asarray(state.prs, float), np.asarray(state.types))
            _Runtime.live.add(self)
            self._ensure()
        self._fresh = False
        self._times = {k: 0.0 for k in PHASES}

    def prepare(self) -> None:
        """Compile every kernel advance() and state() use, by running one step on
        the state and restoring it afterwards."""
        self._ensure()
        before = _dir_listing(cache_dir())
        t0 = time.perf_counter()
        saved = self._read_raw()
        times = dict(self._times)
        self._step_once(timing=self.phase_timing)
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
        k = self._k
        if not timing:
            if not self._fresh:
                k.make_buckets()
            if self.TUNED:
                k.step_fused()
                if last:
                    k.calculate_p()
            else:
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
        if last or not self.TUNED:
            run("pressure", k.calculate_p)
        self._fresh = True

    def advance(self, nsteps: int) -> None:
        self._ensure()
        n = int(nsteps)
        for s in range(n):
            self._step_once(self.phase_timing, last=(s == n - 1))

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
            "neighbour_search": ("parallel counting sort, cells sorted by index, 9 flat ranges"
                                 if self.TUNED else "linked-list buckets, serialised build, 27 buckets"),
            "particle_order": self.particle_order,
            "kernel_launches_per_step": 1 if self.TUNED and not self.phase_timing else 9,
            "final_pressure": "after the last step of advance(n)" if self.TUNED else "every step",
            "phase_timing": self.phase_timing,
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
