// cuda_bodies.hpp: the per-particle bodies of the CUDA kernels of `cuda` (tuned) and
// `cuda-classic`, written once as __host__ __device__ functions. nvcc compiles them into
// the device kernels (kernels_tuned.cuh, kernels_classic.cuh: thin wrappers that pick
// the particle, call a body, reduce across lanes); the system C++ compiler compiles the
// same bodies into the host launcher (host_engine.cpp, module emps_cuda_host), which
// loops over the particles on the CPU so that the kernels' logic can be tested without
// a GPU. Without __CUDACC__ the qualifiers are defined away and the vector types are
// plain structs, so this header builds with g++ alone.
// Scheme: docs/EMPS-SPEC.md section 2 (weights w = re/r - 1; neighbours: non-ghost j != i
// with r < re, strict; p = rho A2 (n - n0) for n > n0; p_hat = min(p_i, p_j)). 2D runs as
// 3D with y = 0 and one flat cell layer. `cuda` with a skin (Verlet lists): at a rebuild
// every non-ghost particle gets its candidates (non-ghost j != i within re + skin + a
// rounding margin, found by the cell walk, in walk order), kept until a fluid particle has
// moved more than skin / 2 since the rebuild (then every pair's separation has changed by
// less than the skin, the bound of cpp's rule "two largest displacements summed > skin");
// every use keeps the exact r < re test, so the neighbour set is the spec's; a particle
// with more candidates than the list's capacity walks the cells instead (still exact).
// Deviations: none in the arithmetic; the device build may contract a*b+c into FMA
// (rounding only), the host build does not.
#pragma once

#include <cmath>
#include <limits>
#include <stdexcept>
#include <type_traits>

#include "emps_cuda.h"

#ifdef __CUDACC__
#define EMPS_HD __host__ __device__ __forceinline__
#else
#define EMPS_HD inline
#endif

namespace emps {

// ---------------------------------------------------------------- types
template <class T> struct Vec4;
#ifdef __CUDACC__
template <> struct Vec4<double> { using type = double4_32a; };
template <> struct Vec4<float> { using type = float4; };
#else
struct alignas(32) HostDouble4 { double x, y, z, w; };
struct alignas(16) HostFloat4 { float x, y, z, w; };
template <> struct Vec4<double> { using type = HostDouble4; };
template <> struct Vec4<float> { using type = HostFloat4; };
#endif
template <class T> using V4 = typename Vec4<T>::type;

// FLUID, WALL, GHOST: emps_common.hpp

// the particle type rides in the position's w component (tuned layout)
template <class T> EMPS_HD bool is_ghost(T w) { return w < T(-0.5); }
template <class T> EMPS_HD bool is_fluid(T w) { return w > T(-0.5) && w < T(0.5); }
template <class T> EMPS_HD bool is_wall(T w) { return w > T(0.5); }

EMPS_HD int imin(int a, int b) { return a < b ? a : b; }
EMPS_HD int imax(int a, int b) { return a > b ? a : b; }
template <class T> EMPS_HD T esqrt(T x) {
#ifdef __CUDA_ARCH__
  return sqrt(x);
#else
  return std::sqrt(x);
#endif
}

// Parameters in the working precision, passed by value to every kernel.
template <class T> struct DP {
  T re, re2, rlim2, n0, A1, A2, A3, rho_f, rho_w, dt, dt2, e1;
  T g[3], lo[3], hi[3];
  T h;             // cell width
  T margin2;       // squared displacement allowed since the last build
  T rc2;           // lists: squared candidate radius (re + skin + rounding margin)
  int lists;       // 1: Verlet candidate lists (skin > 0), 0: walk the cells at every use
  int nb[3];       // cells per axis (2D: nb[1] = 1)
  int reach[3];    // cells searched each side (2D: reach[1] = 0)
  int ncell;
  int visc, coll;
};

// the rounding margin on the candidate radius: 16 ulp of the largest coordinate (as cpp)
template <class T> inline double skin_tol(const SimParams& sp, double skin) {
  double L = 0;
  for (int a = 0; a < sp.dim; ++a) L = std::fmax(L, std::fmax(std::fabs(sp.dmin[a]), std::fabs(sp.dmax[a])));
  return 16.0 * double(std::numeric_limits<T>::epsilon()) * (L + sp.re + skin);
}

// cell width of `cuda`: re (1 + pad) / div; with a skin at least (re + skin + tol) / div,
// so that the rebuild's +-div walk reaches every candidate
template <class T> inline double tuned_width(const SimParams& sp, double pad, double skin, int div) {
  double w = sp.re * (1.0 + pad);
  if (skin > 0) w = std::fmax(w, (sp.re + skin + skin_tol<T>(sp, skin)) * (1.0 + 1e-6));
  return w / div;
}

// DP from the double parameters: cells of `width`, searched +-reach, Verlet lists when
// skin (metres) > 0 (host code).
template <class T> inline DP<T> make_dp(const SimParams& sp, double width, int reach, double skin = 0) {
  DP<T> P;
  P.re = T(sp.re); P.re2 = T(sp.re * sp.re); P.rlim2 = T(sp.rlim * sp.rlim);
  P.n0 = T(sp.n0); P.A1 = T(sp.A1); P.A2 = T(sp.A2); P.A3 = T(sp.A3);
  P.rho_f = T(sp.rho_fluid); P.rho_w = T(sp.rho_wall);
  P.dt = T(sp.dt); P.dt2 = T(sp.dt * sp.dt); P.e1 = T(1.0 + sp.restitution);
  for (int a = 0; a < 3; ++a) {   // 2D embedded as (x, 0, z)
    P.g[a] = T(embed3(sp.g, sp.dim, a));
    P.lo[a] = T(embed3(sp.dmin, sp.dim, a));
    P.hi[a] = T(embed3(sp.dmax, sp.dim, a));
  }
  if (std::is_same<T, float>::value) {
    // the same operation order as the Python reference, in float: dt*dt in float
    P.dt2 = T(sp.dt) * T(sp.dt);
  }
  P.h = T(width);
  {  // the harness checks first; the module still refuses a grid whose count overflows an int
    double total = 1.0;
    for (int a = 0; a < 3; ++a) {
      const bool flat = (sp.dim == 2 && a == 1);
      const double ext = embed3(sp.dmax, sp.dim, a) - embed3(sp.dmin, sp.dim, a);
      const double n = flat ? 1.0 : std::floor(ext / width) + 1 + 2 * reach;
      if (!std::isfinite(n) || n < 1 || n > 1.0e9)
        throw std::length_error("emps_cuda: cell count per axis out of range");
      total *= n;
    }
    if (total > 1.0e9) throw std::length_error("emps_cuda: more than 1e9 cells");
  }
  for (int a = 0; a < 3; ++a) {
    const bool flat = (sp.dim == 2 && a == 1);
    P.reach[a] = flat ? 0 : reach;
    P.nb[a] = flat ? 1 : (int)((embed3(sp.dmax, sp.dim, a) - embed3(sp.dmin, sp.dim, a)) / width) + 1 + 2 * reach;
  }
  P.ncell = P.nb[0] * P.nb[1] * P.nb[2];
  // a neighbour within re of i sits, at build time, within re + margin of i's current
  // position: found by a +-reach stencil when re + margin <= reach * width.
  double margin = (reach * width - sp.re) * 0.999;
  if (!(margin > 0)) throw std::invalid_argument("emps_cuda: cell padding must be positive");
  P.lists = skin > 0 ? 1 : 0;
  P.rc2 = T(0);
  if (skin > 0) {
    // lists: the cells serve the rebuild only (and an overflowing particle's walk, whose
    // neighbours moved at most skin / 2); a list holds every j within rc at the rebuild
    const double rc = sp.re + skin + skin_tol<T>(sp, skin);
    if (!(reach * width >= rc)) throw std::invalid_argument("emps_cuda: cells narrower than re + skin");
    P.rc2 = T(rc * rc);
    margin = 0.5 * skin;
  }
  P.margin2 = T(margin * margin);
  P.visc = sp.viscosity ? 1 : 0;
  P.coll = sp.collision ? 1 : 0;
  return P;
}

template <class T> EMPS_HD T rho_of(const DP<T>& P, T w) { return is_wall(w) ? P.rho_w : P.rho_f; }

template <class T> EMPS_HD bool inside(const DP<T>& P, T x, T y, T z) {
  return P.lo[0] <= x && x <= P.hi[0] && P.lo[1] <= y && y <= P.hi[1] && P.lo[2] <= z &&
         z <= P.hi[2];
}

// Cell index along axis a; clamped so that the +-reach stencil stays in the grid.
template <class T> EMPS_HD int cell_axis(const DP<T>& P, T x, int a) {
  int c = (int)((x - P.lo[a]) / P.h) + P.reach[a];
  return imax(P.reach[a], imin(c, P.nb[a] - 1 - P.reach[a]));
}

template <class T> EMPS_HD int cell_of(const DP<T>& P, T x, T y, T z) {
  return (cell_axis(P, z, 2) * P.nb[1] + cell_axis(P, y, 1)) * P.nb[0] + cell_axis(P, x, 0);
}

template <class T> EMPS_HD T weight(const DP<T>& P, T r2) { return P.re / esqrt(r2) - T(1); }

// |r_ij|^2 and r_ij = x_j - x_i (the one formula of every pass)
template <class T> EMPS_HD T diff2(T xj, T yj, T zj, T xi, T yi, T zi, T& dx, T& dy, T& dz) {
  dx = xj - xi; dy = yj - yi; dz = zj - zi;
  return dx * dx + dy * dy + dz * dz;
}

// the position update's displacement test against the last build (squared)
template <class T> EMPS_HD bool moved_past_margin(const DP<T>& P, const V4<T>& p, const V4<T>& b) {
  T dx, dy, dz;
  return diff2(p.x, p.y, p.z, b.x, b.y, b.z, dx, dy, dz) > P.margin2;
}

// ================================================================ tuned (cuda)
// Verlet candidate lists (skin > 0): particle i's k-th candidate (sorted index) is
// j[i * si + k * sk] (si = cap, sk = 1 when TPP lanes share a particle; si = 1, sk = n
// for one thread a particle, so that a warp's loads coalesce); cnt[i] > cap: walk the cells.
struct CL {
  int* cnt = nullptr;
  int* j = nullptr;
  int cap = 0, si = 0, sk = 0;
};

// one candidate j of particle i: f(j, pj, dx, dy, dz, r2) when it is a neighbour
// (non-ghost, j != i, r^2 < cut2; cut2 is re^2 at every use, rc^2 at the list build)
template <class T, class F>
EMPS_HD void visit_one(int i, T xi, T yi, T zi, T cut2, int j, const V4<T>& pj, F& f) {
  if (j == i || is_ghost(pj.w)) return;
  T dx, dy, dz;
  const T r2 = diff2(pj.x, pj.y, pj.z, xi, yi, zi, dx, dy, dz);
  if (r2 < cut2) f(j, pj, dx, dy, dz, r2);
}

// Walk the cells around (xi, yi, zi): each row of 2R+1 cells along x is one contiguous
// range of the sorted arrays. Lane `lane` of the TPP threads of particle i takes every
// TPP-th candidate. f(j, pj, dx, dy, dz, r2) is called for every j within cut2.
template <class T, int TPP, class F>
EMPS_HD void tuned_walk(const DP<T>& P, const int* __restrict__ cs, const V4<T>* __restrict__ pos,
                        int i, T xi, T yi, T zi, int lane, T cut2, F& f) {
  const int cx = cell_axis(P, xi, 0), cy = cell_axis(P, yi, 1), cz = cell_axis(P, zi, 2);
  const int R = P.reach[0], Ry = P.reach[1], Rz = P.reach[2];
  const int ny = 2 * Ry + 1, nrows = ny * (2 * Rz + 1);
  auto row0 = [&](int k) {
    const int jy = cy - Ry + k % ny, jz = cz - Rz + k / ny;
    return (jz * P.nb[1] + jy) * P.nb[0] + cx - R;
  };
  int c0 = row0(0);
  int s = cs[c0], e = cs[c0 + 2 * R + 1];
  for (int k = 0; k < nrows; ++k) {
    int sn = 0, en = 0;
    if (k + 1 < nrows) {           // the next row's range, loaded ahead
      const int c1 = row0(k + 1);
      sn = cs[c1]; en = cs[c1 + 2 * R + 1];
    }
    int j = s + lane;
    for (; j + TPP < e; j += 2 * TPP) {
      const V4<T> pa = pos[j], pb = pos[j + TPP];
      visit_one(i, xi, yi, zi, cut2, j, pa, f);
      visit_one(i, xi, yi, zi, cut2, j + TPP, pb, f);
    }
    if (j < e) visit_one(i, xi, yi, zi, cut2, j, pos[j], f);
    s = sn; e = en;
  }
}

// The neighbours (r < re now) of particle i, lane's share: from its candidate list when
// the skin is on and the list holds them all, else by the cell walk.
template <class T, int TPP, class F>
EMPS_HD void tuned_visit(const DP<T>& P, const int* __restrict__ cs, const CL& L,
                         const V4<T>* __restrict__ pos, int i, T xi, T yi, T zi, int lane, F& f) {
  if (P.lists) {
    const int m = L.cnt[i];
    if (m <= L.cap) {
      const int* __restrict__ lj = L.j + (long)i * L.si;
      const long sk = L.sk;
      int k = lane;
      for (; k + TPP < m; k += 2 * TPP) {
        const int ja = lj[k * sk], jb = lj[(k + TPP) * sk];
        const V4<T> pa = pos[ja], pb = pos[jb];
        visit_one(i, xi, yi, zi, P.re2, ja, pa, f);
        visit_one(i, xi, yi, zi, P.re2, jb, pb, f);
      }
      if (k < m) { const int ja = lj[k * sk]; visit_one(i, xi, yi, zi, P.re2, ja, pos[ja], f); }
      return;
    }
  }
  tuned_walk<T, TPP>(P, cs, pos, i, xi, yi, zi, lane, P.re2, f);
}

// The rebuild's candidate list of particle i (sorted index; positions of the rebuild):
// every non-ghost j != i within rc, in the cell walk's order; the first cap are stored,
// cnt[i] is the full count (0 for a ghost).
template <class T>
EMPS_HD void build_list(const DP<T>& P, const int* __restrict__ cs, const V4<T>* __restrict__ pos,
                        int i, const CL& L) {
  const V4<T> pi = pos[i];
  int m = 0;
  if (!is_ghost(pi.w)) {
    int* lj = L.j + (long)i * L.si;
    const long sk = L.sk;
    const int cap = L.cap;
    auto f = [&](int j, const V4<T>&, T, T, T, T) {
      if (m < cap) lj[m * sk] = j;
      ++m;
    };
    tuned_walk<T, 1>(P, cs, pos, i, pi.x, pi.y, pi.z, 0, P.rc2, f);
  }
  L.cnt[i] = m;
}

// how many particles the cell walk around (xi, yi, zi) visits (info: candidates per walk)
template <class T> EMPS_HD int walk_candidates(const DP<T>& P, const int* cs, T xi, T yi, T zi) {
  const int cx = cell_axis(P, xi, 0), cy = cell_axis(P, yi, 1), cz = cell_axis(P, zi, 2);
  const int R = P.reach[0], Ry = P.reach[1], Rz = P.reach[2];
  int tot = 0;
  for (int jz = cz - Rz; jz <= cz + Rz; ++jz)
    for (int jy = cy - Ry; jy <= cy + Ry; ++jy) {
      const int c = (jz * P.nb[1] + jy) * P.nb[0] + cx - R;
      tot += cs[c + 2 * R + 1] - cs[c];
    }
  return tot;
}

// K1 (viscosity + gravity, predictor): lane's share of fluid particle i's viscosity sum
template <class T, int TPP>
EMPS_HD void visc_lane(const DP<T>& P, const int* __restrict__ cs, const CL& L, const V4<T>* __restrict__ Pin,
                       const V4<T>* __restrict__ Vin, int i, const V4<T>& pi, const V4<T>& vi,
                       int lane, T& ax, T& ay, T& az) {
  auto f = [&](int j, const V4<T>&, T, T, T, T r2) {
    const V4<T> vj = Vin[j];
    const T w = weight(P, r2);
    ax += (vj.x - vi.x) * w;
    ay += (vj.y - vi.y) * w;
    az += (vj.z - vi.z) * w;
  };
  tuned_visit<T, TPP>(P, cs, L, Pin, i, pi.x, pi.y, pi.z, lane, f);
}

// K1, lane 0 of a fluid particle, after the lane sum: acceleration, predictor, domain
// check (a ghost's velocity is zeroed); true when it moved past the margin since the build
template <class T>
EMPS_HD bool visc_pred_finish(const DP<T>& P, V4<T>& pi, V4<T>& vi, T ax, T ay, T az,
                              const V4<T>* __restrict__ Pbuild, int i) {
  ax = ax * P.A1 + P.g[0];
  ay = ay * P.A1 + P.g[1];
  az = az * P.A1 + P.g[2];
  vi.x += ax * P.dt; vi.y += ay * P.dt; vi.z += az * P.dt;
  pi.x += vi.x * P.dt; pi.y += vi.y * P.dt; pi.z += vi.z * P.dt;
  if (!inside(P, pi.x, pi.y, pi.z)) {
    pi.w = T(GHOST); vi.x = vi.y = vi.z = T(0);
    return false;
  }
  return moved_past_margin(P, pi, Pbuild[i]);
}

// K2 (collision + number density): lane's share of particle i's number density and, for
// a fluid particle with do_coll, of its collision impulse
template <class T, int TPP, bool COLL>
EMPS_HD void coll_pres_lane(const DP<T>& P, const int* __restrict__ cs, const CL& L, const V4<T>* __restrict__ Pin,
                            const V4<T>* __restrict__ Vin, int i, const V4<T>& pi, const V4<T>& vi,
                            int lane, bool do_coll, T mi, T& ni, T& cx, T& cy, T& cz) {
  auto f = [&](int j, const V4<T>& pj, T dx, T dy, T dz, T r2) {
    ni += weight(P, r2);
    if (COLL && do_coll && r2 < P.rlim2) {
      const V4<T> vj = Vin[j];
      const T s = (vi.x - vj.x) * dx + (vi.y - vj.y) * dy + (vi.z - vj.z) * dz;
      if (s > T(0)) {
        const T mj = rho_of(P, pj.w);
        const T fc = s * P.e1 * mj / (mi + mj) / r2;
        cx += dx * fc; cy += dy * fc; cz += dz * fc;
      }
    }
  };
  tuned_visit<T, TPP>(P, cs, L, Pin, i, pi.x, pi.y, pi.z, lane, f);
}

// K2, lane 0: pressure from the number density (0 for a ghost or n <= n0)
template <class T> EMPS_HD T pressure_of(const DP<T>& P, bool active, T mi, T ni) {
  return (active && ni > P.n0) ? mi * P.A2 * (ni - P.n0) : T(0);
}

// K3 (gradient + corrector): lane's p_hat = min(p_i, p_j over its neighbours)
template <class T, int TPP>
EMPS_HD void phat_lane(const DP<T>& P, const int* __restrict__ cs, const CL& L, const V4<T>* __restrict__ Pin,
                       const T* __restrict__ prs, int i, const V4<T>& pi, int lane, T& phat) {
  auto fmin = [&](int j, const V4<T>&, T, T, T, T) {
    const T pj = prs[j];
    if (pj < phat) phat = pj;
  };
  tuned_visit<T, TPP>(P, cs, L, Pin, i, pi.x, pi.y, pi.z, lane, fmin);
}

// K3: lane's share of the gradient sum, with the particle's p_hat (all lanes agree)
template <class T, int TPP>
EMPS_HD void grad_lane(const DP<T>& P, const int* __restrict__ cs, const CL& L, const V4<T>* __restrict__ Pin,
                       const T* __restrict__ prs, int i, const V4<T>& pi, int lane, T phat,
                       T& ax, T& ay, T& az) {
  auto fs = [&](int j, const V4<T>&, T dx, T dy, T dz, T r2) {
    const T fj = (prs[j] - phat) / r2 * weight(P, r2);
    ax += dx * fj; ay += dy * fj; az += dz * fj;
  };
  tuned_visit<T, TPP>(P, cs, L, Pin, i, pi.x, pi.y, pi.z, lane, fs);
}

// K3, lane 0 of a fluid particle: acceleration, corrector (u += a dt, x += a dt^2),
// domain check; true when it moved past the margin since the build
template <class T>
EMPS_HD bool grad_corr_finish(const DP<T>& P, V4<T>& pi, V4<T>& vi, T ax, T ay, T az,
                              const V4<T>* __restrict__ Pbuild, int i) {
  const T k = P.A3 / P.rho_f;
  ax = ax * k; ay = ay * k; az = az * k;
  vi.x += ax * P.dt; vi.y += ay * P.dt; vi.z += az * P.dt;
  pi.x += ax * P.dt2; pi.y += ay * P.dt2; pi.z += az * P.dt2;
  if (!inside(P, pi.x, pi.y, pi.z)) {
    pi.w = T(GHOST); vi.x = vi.y = vi.z = T(0);
    return false;
  }
  return moved_past_margin(P, pi, Pbuild[i]);
}

// ---- info (host code): particles visited per walk, over the non-ghost particles and over
// the fluid (the list's length, or the cell walk's rows), and lists over their capacity
struct WalkStats { double mean = 0, fluid_mean = 0; int max = 0, overflow = 0; };
template <class T>
inline WalkStats walk_stats(const DP<T>& P, const int* cs, const V4<T>* pos, const int* cnt, int cap, int n) {
  WalkStats w;
  long tot = 0, ftot = 0, live = 0, nfl = 0;
  for (int i = 0; i < n; ++i) {
    const V4<T> p = pos[i];
    if (is_ghost(p.w)) continue;
    int c = walk_candidates(P, cs, p.x, p.y, p.z);
    if (P.lists) {
      if (cnt[i] <= cap) c = cnt[i];
      else ++w.overflow;
    }
    tot += c; ++live;
    if (is_fluid(p.w)) { ftot += c; ++nfl; }
    if (c > w.max) w.max = c;
  }
  w.mean = live ? double(tot) / live : 0;
  w.fluid_mean = nfl ? double(ftot) / nfl : 0;
  return w;
}

// list capacity when the option leaves it open: the load's largest count, 25 % and 8
// slots more, a multiple of 8 (32-byte rows)
inline int auto_list_cap(int maxcount) { return ((maxcount + maxcount / 4 + 8) + 7) / 8 * 8; }

// ---- rebuild (counting sort by cell): ghosts go to the extra cell P.ncell
template <class T> EMPS_HD int sort_key(const DP<T>& P, const V4<T>& p) {
  return is_ghost(p.w) ? P.ncell : cell_of(P, p.x, p.y, p.z);
}

// Deterministic mode: cell c's run of perm ordered by original index (insertion sort)
EMPS_HD void segsort_cell(const int* __restrict__ start, int* __restrict__ perm,
                          const int* __restrict__ orig, int c) {
  const int s = start[c], e = start[c + 1];
  for (int k = s + 1; k < e; ++k) {
    const int pk = perm[k], key = orig[pk];
    int m = k - 1;
    while (m >= s && orig[perm[m]] > key) { perm[m + 1] = perm[m]; --m; }
    perm[m + 1] = pk;
  }
}

// ================================================================ classic (cuda-classic)
// Arrays as the classic code: pos/vel/acc xyz interleaved (3n), typ int8, bfst/nxt
// linked-list buckets; the 3 x 3 (x 3) buckets around i, each list in link order.
template <class T, class F>
EMPS_HD void classic_walk(const DP<T>& P, const int* __restrict__ bfst, const int* __restrict__ nxt,
                          const T* __restrict__ pos, const int8_t* __restrict__ typ, int i, T xi,
                          T yi, T zi, F& f) {
  const int cx = cell_axis(P, xi, 0), cy = cell_axis(P, yi, 1), cz = cell_axis(P, zi, 2);
  const int Ry = P.reach[1];
  for (int jz = cz - 1; jz <= cz + 1; ++jz)
    for (int jy = cy - Ry; jy <= cy + Ry; ++jy)
      for (int jx = cx - 1; jx <= cx + 1; ++jx) {
        int j = bfst[(jz * P.nb[1] + jy) * P.nb[0] + jx];
        while (j != -1) {
          if (j != i && typ[j] != GHOST) {
            T dx, dy, dz;
            const T r2 = diff2(pos[3 * j], pos[3 * j + 1], pos[3 * j + 2], xi, yi, zi, dx, dy, dz);
            if (r2 < P.re2) f(j, dx, dy, dz, r2);
          }
          j = nxt[j];
        }
      }
}

// viscosity + gravity of fluid particle i into acc
template <class T>
EMPS_HD void classic_visc(const DP<T>& P, const int* bfst, const int* nxt, const T* pos,
                          const T* vel, const int8_t* typ, T* acc, int i) {
  T ax = 0, ay = 0, az = 0;
  if (P.visc) {
    const T ui = vel[3 * i], vi = vel[3 * i + 1], wi = vel[3 * i + 2];
    auto f = [&](int j, T, T, T, T r2) {
      const T w = weight(P, r2);
      ax += (vel[3 * j] - ui) * w; ay += (vel[3 * j + 1] - vi) * w; az += (vel[3 * j + 2] - wi) * w;
    };
    classic_walk(P, bfst, nxt, pos, typ, i, pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], f);
  }
  acc[3 * i] = ax * P.A1 + P.g[0];
  acc[3 * i + 1] = ay * P.A1 + P.g[1];
  acc[3 * i + 2] = az * P.A1 + P.g[2];
}

// domain check after a move: a ghost gets zero velocity and pressure; else true when
// it moved past the margin since the bucket build (xb)
template <class T>
EMPS_HD bool classic_check(const DP<T>& P, int i, const T* pos, T* vel, T* prs, int8_t* typ,
                           const T* xb) {
  const T x = pos[3 * i], y = pos[3 * i + 1], z = pos[3 * i + 2];
  if (!inside(P, x, y, z)) {
    typ[i] = GHOST;
    vel[3 * i] = vel[3 * i + 1] = vel[3 * i + 2] = T(0);
    prs[i] = T(0);
    return false;
  }
  T dx, dy, dz;
  return diff2(x, y, z, xb[3 * i], xb[3 * i + 1], xb[3 * i + 2], dx, dy, dz) > P.margin2;
}

// predictor (u += a dt, x += u dt) and check, fluid particle i
template <class T>
EMPS_HD bool classic_pred(const DP<T>& P, T* pos, T* vel, T* prs, int8_t* typ, const T* acc,
                          const T* xb, int i) {
  for (int a = 0; a < 3; ++a) vel[3 * i + a] += acc[3 * i + a] * P.dt;
  for (int a = 0; a < 3; ++a) pos[3 * i + a] += vel[3 * i + a] * P.dt;
  return classic_check(P, i, pos, vel, prs, typ, xb);
}

// collision: particle i's new velocity from the old ones into vel2 (non-fluid: copied)
template <class T>
EMPS_HD void classic_coll(const DP<T>& P, const int* bfst, const int* nxt, const T* pos,
                          const T* vel, const int8_t* typ, T* vel2, int i) {
  T u = vel[3 * i], v = vel[3 * i + 1], w = vel[3 * i + 2];
  if (typ[i] == FLUID) {
    const T ui = u, vi = v, wi = w;
    const T mi = P.rho_f;
    auto f = [&](int j, T dx, T dy, T dz, T r2) {
      if (r2 < P.rlim2) {
        const T s = (ui - vel[3 * j]) * dx + (vi - vel[3 * j + 1]) * dy + (wi - vel[3 * j + 2]) * dz;
        if (s > T(0)) {
          const T mj = typ[j] == WALL ? P.rho_w : P.rho_f;
          const T fc = s * P.e1 * mj / (mi + mj) / r2;
          u -= dx * fc; v -= dy * fc; w -= dz * fc;
        }
      }
    };
    classic_walk(P, bfst, nxt, pos, typ, i, pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], f);
  }
  vel2[3 * i] = u; vel2[3 * i + 1] = v; vel2[3 * i + 2] = w;
}

// number density and pressure of particle i (0 for a ghost)
template <class T>
EMPS_HD void classic_pres(const DP<T>& P, const int* bfst, const int* nxt, const T* pos,
                          const int8_t* typ, T* prs, int i) {
  if (typ[i] == GHOST) { prs[i] = T(0); return; }
  T ni = 0;
  auto f = [&](int, T, T, T, T r2) { ni += weight(P, r2); };
  classic_walk(P, bfst, nxt, pos, typ, i, pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], f);
  const T rho = typ[i] == WALL ? P.rho_w : P.rho_f;
  prs[i] = ni > P.n0 ? rho * P.A2 * (ni - P.n0) : T(0);
}

// pressure gradient of fluid particle i into acc (p_hat pass, then the sum)
template <class T>
EMPS_HD void classic_grad(const DP<T>& P, const int* bfst, const int* nxt, const T* pos,
                          const int8_t* typ, const T* prs, T* acc, int i) {
  const T xi = pos[3 * i], yi = pos[3 * i + 1], zi = pos[3 * i + 2];
  T phat = prs[i];
  auto fmin = [&](int j, T, T, T, T) { if (prs[j] < phat) phat = prs[j]; };
  classic_walk(P, bfst, nxt, pos, typ, i, xi, yi, zi, fmin);
  T ax = 0, ay = 0, az = 0;
  auto fs = [&](int j, T dx, T dy, T dz, T r2) {
    const T fj = (prs[j] - phat) / r2 * weight(P, r2);
    ax += dx * fj; ay += dy * fj; az += dz * fj;
  };
  classic_walk(P, bfst, nxt, pos, typ, i, xi, yi, zi, fs);
  const T k = P.A3 / P.rho_f;
  acc[3 * i] = ax * k; acc[3 * i + 1] = ay * k; acc[3 * i + 2] = az * k;
}

// corrector (u += a dt, x += a dt^2) and check, fluid particle i
template <class T>
EMPS_HD bool classic_corr(const DP<T>& P, T* pos, T* vel, T* prs, int8_t* typ, const T* acc,
                          const T* xb, int i) {
  for (int a = 0; a < 3; ++a) {
    vel[3 * i + a] += acc[3 * i + a] * P.dt;
    pos[3 * i + a] += acc[3 * i + a] * P.dt2;
  }
  return classic_check(P, i, pos, vel, prs, typ, xb);
}

}  // namespace emps
