// emps_cuda.cu: the CUDA engines behind `cuda-classic` and `cuda` (module emps_cuda).
//
// Scheme: docs/EMPS-SPEC.md section 2, step by step, in float64 or float32 (template T):
// neighbour structure; viscosity + gravity; predictor + domain check; collision (new
// velocities from old ones, written back together); pressure of every non-ghost;
// pressure gradient with p_hat = min(p_i, p_j); corrector (x += a dt^2) + domain check;
// pressure again. Weights w = re/r - 1, neighbours: non-ghost j != i with r < re (strict).
// 2D runs as 3D with y = 0 and one cell layer in y (the y terms add exact zeros).
//
// cuda-classic (ClassicEngine): one thread per particle, one kernel per stage as in the
// paper's CUDA code: bfst/nxt linked-list buckets built with atomicExch, bucket width
// re (1 + pad), pad = 0.1. The buckets are not rebuilt after every move: the predictor and
// the corrector flag any particle that moved more than pad*re since the build, and only
// then are the buckets rebuilt (device-side flag, no host round trip), so the search stays
// exact (contract rule 4). Kernels are launched from the host every step.
//
// cuda (TunedEngine): particles sorted by cell (counting sort: atomic histogram, one-block
// scan, scatter; in deterministic mode each cell's run is then ordered by original index,
// so the layout is a function of the positions alone), cell start array (end = next
// start); cells of width re (1 + pad) / div searched +-div, each row of cells one
// contiguous range. Stages fused where the data allow: viscosity+predictor (K1),
// collision+pressure (K2, they read the same positions), gradient+corrector (K3); the
// end-of-step pressure (K4) is computed once at the end of advance(), since the next
// step's K2 recomputes it before any use (spec step 8 is an output). Same padded-cell
// rebuild check as classic after K1 and K3; the rebuild runs inside a conditional graph
// node (CUDA >= 12.4) or, as a fallback, as flag-gated kernels. TPP threads cooperate
// on one particle (fixed-order shuffle reduction). State stays on the device; the step
// loop is captured in a CUDA graph and replayed. Positions are returned in original order.
//
// Deviations from the spec: none in the arithmetic (IEEE sqrt and division, no fast
// math; the compiler may contract a*b+c into FMA, which changes rounding only). The
// order of the neighbour sums differs from the Python reference (different search
// order), which moves results by rounding only. Step 8's pressure is computed at the end
// of each advance() call rather than every step (same values at every output).
#include "emps_cuda.h"

#include <cuda_runtime.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <sstream>
#include <stdexcept>
#include <type_traits>
#include <vector>

namespace emps {

// ---------------------------------------------------------------- errors
static void check_cuda(cudaError_t e, const char* what, const char* file, int line) {
  if (e != cudaSuccess) {
    std::ostringstream s;
    s << "CUDA error " << cudaGetErrorName(e) << ": " << cudaGetErrorString(e) << " (" << what
      << " at " << file << ":" << line << ")";
    throw CudaError(s.str());
  }
}
#define CK(call) check_cuda((call), #call, __FILE__, __LINE__)
#define CKL(name) check_cuda(cudaGetLastError(), "launch of " name, __FILE__, __LINE__)

// ---------------------------------------------------------------- types
template <class T> struct Vec4;
template <> struct Vec4<double> { using type = double4_32a; };
template <> struct Vec4<float> { using type = float4; };
template <class T> using V4 = typename Vec4<T>::type;

constexpr int FLUID = 0, WALL = 1, GHOST = -1;

template <class T> __host__ __device__ inline bool is_ghost(T w) { return w < T(-0.5); }
template <class T> __host__ __device__ inline bool is_fluid(T w) { return w > T(-0.5) && w < T(0.5); }
template <class T> __host__ __device__ inline bool is_wall(T w) { return w > T(0.5); }

// Parameters in the working precision, passed by value to every kernel.
template <class T> struct DP {
  T re, re2, rlim2, n0, A1, A2, A3, rho_f, rho_w, dt, dt2, e1;
  T g[3], lo[3], hi[3];
  T h;             // cell width
  T margin2;       // squared displacement allowed since the last build
  int nb[3];       // cells per axis (2D: nb[1] = 1)
  int reach[3];    // cells searched each side (2D: reach[1] = 0)
  int ncell;
  int visc, coll;
};

template <class T> __device__ __forceinline__ T rho_of(const DP<T>& P, T w) {
  return is_wall(w) ? P.rho_w : P.rho_f;
}

template <class T> __device__ __forceinline__ bool inside(const DP<T>& P, T x, T y, T z) {
  return P.lo[0] <= x && x <= P.hi[0] && P.lo[1] <= y && y <= P.hi[1] && P.lo[2] <= z &&
         z <= P.hi[2];
}

// Cell index along axis a; clamped so that the +-reach stencil stays in the grid.
template <class T> __device__ __forceinline__ int cell_axis(const DP<T>& P, T x, int a) {
  int c = (int)((x - P.lo[a]) / P.h) + P.reach[a];
  return max(P.reach[a], min(c, P.nb[a] - 1 - P.reach[a]));
}

template <class T> __device__ __forceinline__ int cell_of(const DP<T>& P, T x, T y, T z) {
  return (cell_axis(P, z, 2) * P.nb[1] + cell_axis(P, y, 1)) * P.nb[0] + cell_axis(P, x, 0);
}

template <class T> __device__ __forceinline__ T weight(const DP<T>& P, T r2) {
  return P.re / sqrt(r2) - T(1);
}

template <int TPP, class T> __device__ __forceinline__ T gsum(T v) {
#pragma unroll
  for (int o = TPP / 2; o > 0; o >>= 1) v += __shfl_xor_sync(0xffffffffu, v, o);
  return v;
}
template <int TPP, class T> __device__ __forceinline__ T gmin(T v) {
#pragma unroll
  for (int o = TPP / 2; o > 0; o >>= 1) {
    T u = __shfl_xor_sync(0xffffffffu, v, o);
    v = u < v ? u : v;
  }
  return v;
}

__global__ void k_latch(int* flag, int* active, int* nreb, cudaGraphConditionalHandle h,
                        int use_handle) {
  const int f = *flag;
  *flag = 0;
  if (active) *active = f;
  *nreb += f;
  if (use_handle) cudaGraphSetConditional(h, f ? 1u : 0u);
}

// ================================================================ tuned kernels
// Walk the cells around (xi, yi, zi): each row of 2R+1 cells along x is one contiguous
// range of the sorted arrays. Lane `lane` of the TPP threads of particle i takes every
// TPP-th candidate. f(j, pj, dx, dy, dz, r2) is called for every neighbour.
template <class T, int TPP, class F>
__device__ __forceinline__ void tuned_walk(const DP<T>& P, const int* __restrict__ cs,
                                           const V4<T>* __restrict__ pos, int i, T xi, T yi,
                                           T zi, int lane, F& f) {
  const int cx = cell_axis(P, xi, 0), cy = cell_axis(P, yi, 1), cz = cell_axis(P, zi, 2);
  const int R = P.reach[0], Ry = P.reach[1], Rz = P.reach[2];
  const int ny = 2 * Ry + 1, nrows = ny * (2 * Rz + 1);
  auto visit = [&](int j, const V4<T>& pj) {
    if (j == i || is_ghost(pj.w)) return;
    const T dx = pj.x - xi, dy = pj.y - yi, dz = pj.z - zi;
    const T r2 = dx * dx + dy * dy + dz * dz;
    if (r2 < P.re2) f(j, pj, dx, dy, dz, r2);
  };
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
      visit(j, pa);
      visit(j + TPP, pb);
    }
    if (j < e) visit(j, pos[j]);
    s = sn; e = en;
  }
}

// K1: viscosity + gravity, predictor, domain check, displacement check.
template <class T, int TPP>
__global__ void k_visc_pred(DP<T> P, const int* __restrict__ cs, const V4<T>* __restrict__ Pin,
                            const V4<T>* __restrict__ Vin, V4<T>* __restrict__ Pout,
                            V4<T>* __restrict__ Vout, const V4<T>* __restrict__ Pbuild,
                            int* flag, int n) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  const int i = t / TPP, lane = t % TPP;
  const bool valid = i < n;
  V4<T> pi = {0, 0, 0, 0}, vi = {0, 0, 0, 0};
  if (valid) { pi = Pin[i]; vi = Vin[i]; }
  const bool fluid = valid && is_fluid(pi.w);
  T ax = 0, ay = 0, az = 0;
  if (fluid && P.visc) {
    auto f = [&](int j, const V4<T>&, T, T, T, T r2) {
      const V4<T> vj = Vin[j];
      const T w = weight(P, r2);
      ax += (vj.x - vi.x) * w;
      ay += (vj.y - vi.y) * w;
      az += (vj.z - vi.z) * w;
    };
    tuned_walk<T, TPP>(P, cs, Pin, i, pi.x, pi.y, pi.z, lane, f);
  }
  if (TPP > 1) { ax = gsum<TPP>(ax); ay = gsum<TPP>(ay); az = gsum<TPP>(az); }
  if (!valid || lane != 0) return;
  if (fluid) {
    ax = ax * P.A1 + P.g[0];
    ay = ay * P.A1 + P.g[1];
    az = az * P.A1 + P.g[2];
    vi.x += ax * P.dt; vi.y += ay * P.dt; vi.z += az * P.dt;
    pi.x += vi.x * P.dt; pi.y += vi.y * P.dt; pi.z += vi.z * P.dt;
    if (!inside(P, pi.x, pi.y, pi.z)) {
      pi.w = T(GHOST); vi.x = vi.y = vi.z = T(0);
    } else {
      const V4<T> b = Pbuild[i];
      const T dx = pi.x - b.x, dy = pi.y - b.y, dz = pi.z - b.z;
      if (dx * dx + dy * dy + dz * dz > P.margin2) *flag = 1;
    }
  }
  Pout[i] = pi;
  Vout[i] = vi;
}

// K2: collision (fluid; COLL) + number density and pressure (every non-ghost).
// Vout gets the new velocities (WRITEV); K4 (end-of-step pressure) is <false, false>.
template <class T, int TPP, bool COLL, bool WRITEV>
__global__ void k_coll_pres(DP<T> P, const int* __restrict__ cs, const V4<T>* __restrict__ Pin,
                            const V4<T>* __restrict__ Vin, V4<T>* __restrict__ Vout,
                            T* __restrict__ prs, int n) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  const int i = t / TPP, lane = t % TPP;
  const bool valid = i < n;
  V4<T> pi = {0, 0, 0, 0}, vi = {0, 0, 0, 0};
  if (valid) { pi = Pin[i]; if (COLL || WRITEV) vi = Vin[i]; }
  const bool active = valid && !is_ghost(pi.w);
  const bool do_coll = COLL && valid && is_fluid(pi.w);
  const T mi = valid ? (is_wall(pi.w) ? P.rho_w : P.rho_f) : T(1);
  T ni = 0, cx = 0, cy = 0, cz = 0;
  if (active) {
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
    tuned_walk<T, TPP>(P, cs, Pin, i, pi.x, pi.y, pi.z, lane, f);
  }
  if (TPP > 1) {
    ni = gsum<TPP>(ni);
    if (COLL) { cx = gsum<TPP>(cx); cy = gsum<TPP>(cy); cz = gsum<TPP>(cz); }
  }
  if (!valid || lane != 0) return;
  prs[i] = (active && ni > P.n0) ? mi * P.A2 * (ni - P.n0) : T(0);
  if (WRITEV) {
    if (COLL && do_coll) { vi.x -= cx; vi.y -= cy; vi.z -= cz; }
    Vout[i] = vi;
  }
}

// K3: pressure gradient (p_hat pass, then the sum) + corrector + checks.
// Reads and writes only its own velocity in V (in place); positions Pin -> Pout.
template <class T, int TPP>
__global__ void k_grad_corr(DP<T> P, const int* __restrict__ cs, const V4<T>* __restrict__ Pin,
                            V4<T>* __restrict__ V, const T* __restrict__ prs,
                            V4<T>* __restrict__ Pout, const V4<T>* __restrict__ Pbuild, int* flag,
                            int n) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  const int i = t / TPP, lane = t % TPP;
  const bool valid = i < n;
  V4<T> pi = {0, 0, 0, 0};
  T phat = 0;
  if (valid) { pi = Pin[i]; phat = prs[i]; }
  const bool fluid = valid && is_fluid(pi.w);
  if (fluid) {
    auto fmin = [&](int j, const V4<T>&, T, T, T, T) {
      const T pj = prs[j];
      if (pj < phat) phat = pj;
    };
    tuned_walk<T, TPP>(P, cs, Pin, i, pi.x, pi.y, pi.z, lane, fmin);
  }
  if (TPP > 1) phat = gmin<TPP>(phat);
  T ax = 0, ay = 0, az = 0;
  if (fluid) {
    auto fs = [&](int j, const V4<T>&, T dx, T dy, T dz, T r2) {
      const T fj = (prs[j] - phat) / r2 * weight(P, r2);
      ax += dx * fj; ay += dy * fj; az += dz * fj;
    };
    tuned_walk<T, TPP>(P, cs, Pin, i, pi.x, pi.y, pi.z, lane, fs);
  }
  if (TPP > 1) { ax = gsum<TPP>(ax); ay = gsum<TPP>(ay); az = gsum<TPP>(az); }
  if (!valid || lane != 0) return;
  if (fluid) {
    V4<T> vi = V[i];
    const T k = P.A3 / P.rho_f;
    ax = ax * k; ay = ay * k; az = az * k;
    vi.x += ax * P.dt; vi.y += ay * P.dt; vi.z += az * P.dt;
    pi.x += ax * P.dt2; pi.y += ay * P.dt2; pi.z += az * P.dt2;
    if (!inside(P, pi.x, pi.y, pi.z)) {
      pi.w = T(GHOST); vi.x = vi.y = vi.z = T(0);
    } else {
      const V4<T> b = Pbuild[i];
      const T dx = pi.x - b.x, dy = pi.y - b.y, dz = pi.z - b.z;
      if (dx * dx + dy * dy + dz * dz > P.margin2) *flag = 1;
    }
    V[i] = vi;
  }
  Pout[i] = pi;
}

// ---- rebuild (counting sort by cell); `active` null: unconditional
template <class T>
__global__ void k_cells(DP<T> P, const V4<T>* __restrict__ pos, int* __restrict__ cell,
                        int* __restrict__ rank, int* cnt, int n, const int* active) {
  if (active && !*active) return;
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const V4<T> p = pos[i];
  const int c = is_ghost(p.w) ? P.ncell : cell_of(P, p.x, p.y, p.z);
  cell[i] = c;
  rank[i] = atomicAdd(cnt + c, 1);
}

// One block: start[c] = sum of cnt[0..c), c = 0..m; zeroes cnt for the next build.
__global__ void k_scan(int* __restrict__ cnt, int* __restrict__ start, int m, const int* active) {
  if (active && !*active) return;
  __shared__ int wsum[32];
  const int lane = threadIdx.x & 31, w = threadIdx.x >> 5, nw = blockDim.x >> 5;
  int carry = 0;
  for (int base = 0; base < m; base += blockDim.x * 4) {
    const int idx = base + threadIdx.x * 4;
    int v[4];
#pragma unroll
    for (int k = 0; k < 4; ++k) v[k] = (idx + k < m) ? cnt[idx + k] : 0;
    const int tsum = v[0] + v[1] + v[2] + v[3];
    int x = tsum;
#pragma unroll
    for (int o = 1; o < 32; o <<= 1) {
      const int y = __shfl_up_sync(0xffffffffu, x, o);
      if (lane >= o) x += y;
    }
    if (lane == 31) wsum[w] = x;
    __syncthreads();
    if (w == 0) {
      int s = lane < nw ? wsum[lane] : 0;
#pragma unroll
      for (int o = 1; o < 32; o <<= 1) {
        const int y = __shfl_up_sync(0xffffffffu, s, o);
        if (lane >= o) s += y;
      }
      wsum[lane] = s;
    }
    __syncthreads();
    int excl = carry + (w > 0 ? wsum[w - 1] : 0) + x - tsum;
#pragma unroll
    for (int k = 0; k < 4; ++k) {
      if (idx + k < m) { start[idx + k] = excl; cnt[idx + k] = 0; }
      excl += v[k];
    }
    carry += wsum[nw - 1];
    __syncthreads();
  }
  if (threadIdx.x == 0) start[m] = carry;
}

__global__ void k_scatter(const int* __restrict__ cell, const int* __restrict__ rank,
                          const int* __restrict__ start, int* __restrict__ perm, int n,
                          const int* active) {
  if (active && !*active) return;
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  perm[start[cell[i]] + rank[i]] = i;
}

// Deterministic mode: order each cell's run by original index (ghost run left as is).
__global__ void k_segsort(const int* __restrict__ start, int* __restrict__ perm,
                          const int* __restrict__ orig, int ncell, const int* active) {
  if (active && !*active) return;
  const int c = blockIdx.x * blockDim.x + threadIdx.x;
  if (c >= ncell) return;
  const int s = start[c], e = start[c + 1];
  for (int k = s + 1; k < e; ++k) {
    const int pk = perm[k], key = orig[pk];
    int m = k - 1;
    while (m >= s && orig[perm[m]] > key) { perm[m + 1] = perm[m]; --m; }
    perm[m + 1] = pk;
  }
}

template <class T>
__global__ void k_gather(const int* __restrict__ perm, const V4<T>* __restrict__ P,
                         const V4<T>* __restrict__ V, const T* __restrict__ p,
                         const int* __restrict__ orig, V4<T>* __restrict__ tP,
                         V4<T>* __restrict__ tV, T* __restrict__ tp, int* __restrict__ to, int n,
                         const int* active) {
  if (active && !*active) return;
  const int d = blockIdx.x * blockDim.x + threadIdx.x;
  if (d >= n) return;
  const int s = perm[d];
  tP[d] = P[s]; tV[d] = V[s]; tp[d] = p[s]; to[d] = orig[s];
}

template <class T>
__global__ void k_copyback(V4<T>* __restrict__ P, V4<T>* __restrict__ V, T* __restrict__ p,
                           int* __restrict__ orig, V4<T>* __restrict__ Pb,
                           const V4<T>* __restrict__ tP, const V4<T>* __restrict__ tV,
                           const T* __restrict__ tp, const int* __restrict__ to, int n,
                           const int* active) {
  if (active && !*active) return;
  const int d = blockIdx.x * blockDim.x + threadIdx.x;
  if (d >= n) return;
  const V4<T> q = tP[d];
  P[d] = q; Pb[d] = q; V[d] = tV[d]; p[d] = tp[d]; orig[d] = to[d];
}

// ================================================================ classic kernels
// Arrays as the classic code: pos/vel/acc xyz interleaved (3n), typ int8, bfst/nxt.
template <class T, class F>
__device__ __forceinline__ void classic_walk(const DP<T>& P, const int* __restrict__ bfst,
                                             const int* __restrict__ nxt,
                                             const T* __restrict__ pos,
                                             const int8_t* __restrict__ typ, int i, T xi, T yi,
                                             T zi, F& f) {
  const int cx = cell_axis(P, xi, 0), cy = cell_axis(P, yi, 1), cz = cell_axis(P, zi, 2);
  const int Ry = P.reach[1];
  for (int jz = cz - 1; jz <= cz + 1; ++jz)
    for (int jy = cy - Ry; jy <= cy + Ry; ++jy)
      for (int jx = cx - 1; jx <= cx + 1; ++jx) {
        int j = bfst[(jz * P.nb[1] + jy) * P.nb[0] + jx];
        while (j != -1) {
          if (j != i && typ[j] != GHOST) {
            const T dx = pos[3 * j] - xi, dy = pos[3 * j + 1] - yi, dz = pos[3 * j + 2] - zi;
            const T r2 = dx * dx + dy * dy + dz * dz;
            if (r2 < P.re2) f(j, dx, dy, dz, r2);
          }
          j = nxt[j];
        }
      }
}

template <class T>
__global__ void c_visc(DP<T> P, const int* bfst, const int* nxt, const T* pos, const T* vel,
                       const int8_t* typ, T* acc, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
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

template <class T>
__device__ __forceinline__ void c_check(const DP<T>& P, int i, T* pos, T* vel, T* prs,
                                        int8_t* typ, const T* xb, int* flag) {
  const T x = pos[3 * i], y = pos[3 * i + 1], z = pos[3 * i + 2];
  if (!inside(P, x, y, z)) {
    typ[i] = GHOST;
    vel[3 * i] = vel[3 * i + 1] = vel[3 * i + 2] = T(0);
    prs[i] = T(0);
  } else {
    const T dx = x - xb[3 * i], dy = y - xb[3 * i + 1], dz = z - xb[3 * i + 2];
    if (dx * dx + dy * dy + dz * dz > P.margin2) *flag = 1;
  }
}

template <class T>
__global__ void c_pred(DP<T> P, T* pos, T* vel, T* prs, int8_t* typ, const T* acc, const T* xb,
                       int* flag, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
  for (int a = 0; a < 3; ++a) vel[3 * i + a] += acc[3 * i + a] * P.dt;
  for (int a = 0; a < 3; ++a) pos[3 * i + a] += vel[3 * i + a] * P.dt;
  c_check(P, i, pos, vel, prs, typ, xb, flag);
}

__global__ void c_clear(int* bfst, int nb, const int* active) {
  if (active && !*active) return;
  const int c = blockIdx.x * blockDim.x + threadIdx.x;
  if (c < nb) bfst[c] = -1;
}

template <class T>
__global__ void c_insert(DP<T> P, const T* pos, const int8_t* typ, int* bfst, int* nxt, T* xb,
                         int n, const int* active) {
  if (active && !*active) return;
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  if (typ[i] == GHOST) { nxt[i] = -1; return; }
  const T x = pos[3 * i], y = pos[3 * i + 1], z = pos[3 * i + 2];
  xb[3 * i] = x; xb[3 * i + 1] = y; xb[3 * i + 2] = z;
  nxt[i] = atomicExch(bfst + cell_of(P, x, y, z), i);
}

template <class T>
__global__ void c_coll(DP<T> P, const int* bfst, const int* nxt, const T* pos, const T* vel,
                       const int8_t* typ, T* vel2, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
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

template <class T> __global__ void c_copy(T* dst, const T* src, int m) {
  const int k = blockIdx.x * blockDim.x + threadIdx.x;
  if (k < m) dst[k] = src[k];
}

template <class T>
__global__ void c_pres(DP<T> P, const int* bfst, const int* nxt, const T* pos, const int8_t* typ,
                       T* prs, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  if (typ[i] == GHOST) { prs[i] = T(0); return; }
  T ni = 0;
  auto f = [&](int, T, T, T, T r2) { ni += weight(P, r2); };
  classic_walk(P, bfst, nxt, pos, typ, i, pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], f);
  const T rho = typ[i] == WALL ? P.rho_w : P.rho_f;
  prs[i] = ni > P.n0 ? rho * P.A2 * (ni - P.n0) : T(0);
}

template <class T>
__global__ void c_grad(DP<T> P, const int* bfst, const int* nxt, const T* pos, const int8_t* typ,
                       const T* prs, T* acc, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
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

template <class T>
__global__ void c_corr(DP<T> P, T* pos, T* vel, T* prs, int8_t* typ, const T* acc, const T* xb,
                       int* flag, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
  for (int a = 0; a < 3; ++a) {
    vel[3 * i + a] += acc[3 * i + a] * P.dt;
    pos[3 * i + a] += acc[3 * i + a] * P.dt2;
  }
  c_check(P, i, pos, vel, prs, typ, xb, flag);
}

// ================================================================ host side
// Device allocations of one engine; freed together (destructors cannot throw, so
// cudaFree's status is not checked there).
struct DevFree {
  std::vector<void*> ptrs;
  template <class T> T* alloc(size_t count) {
    void* p = nullptr;
    CK(cudaMalloc(&p, std::max<size_t>(count, 1) * sizeof(T)));
    ptrs.push_back(p);
    return static_cast<T*>(p);
  }
  void release() {
    for (void* p : ptrs) cudaFree(p);
    ptrs.clear();
  }
};

static std::string compiler_string() {
  std::ostringstream s;
  s << "nvcc " << __CUDACC_VER_MAJOR__ << "." << __CUDACC_VER_MINOR__ << "." << __CUDACC_VER_BUILD__;
  return s.str();
}

template <class T>
static DP<T> make_dp(const SimParams& sp, double width, int reach) {
  DP<T> P;
  P.re = T(sp.re); P.re2 = T(sp.re * sp.re); P.rlim2 = T(sp.rlim * sp.rlim);
  P.n0 = T(sp.n0); P.A1 = T(sp.A1); P.A2 = T(sp.A2); P.A3 = T(sp.A3);
  P.rho_f = T(sp.rho_fluid); P.rho_w = T(sp.rho_wall);
  P.dt = T(sp.dt); P.dt2 = T(sp.dt * sp.dt); P.e1 = T(1.0 + sp.restitution);
  for (int a = 0; a < 3; ++a) { P.g[a] = T(sp.g[a]); P.lo[a] = T(sp.dmin[a]); P.hi[a] = T(sp.dmax[a]); }
  if (std::is_same<T, float>::value) {
    // the same operation order as the Python reference, in float: dt*dt in float
    P.dt2 = T(sp.dt) * T(sp.dt);
  }
  P.h = T(width);
  {  // the harness checks first; the module still refuses a grid whose count overflows an int
    double total = 1.0;
    for (int a = 0; a < 3; ++a) {
      const bool flat = (sp.dim == 2 && a == 1);
      const double n = flat ? 1.0 : std::floor((sp.dmax[a] - sp.dmin[a]) / width) + 1 + 2 * reach;
      if (!std::isfinite(n) || n < 1 || n > 1.0e9)
        throw std::length_error("emps_cuda: cell count per axis out of range");
      total *= n;
    }
    if (total > 1.0e9) throw std::length_error("emps_cuda: more than 1e9 cells");
  }
  for (int a = 0; a < 3; ++a) {
    const bool flat = (sp.dim == 2 && a == 1);
    P.reach[a] = flat ? 0 : reach;
    P.nb[a] = flat ? 1 : (int)((sp.dmax[a] - sp.dmin[a]) / width) + 1 + 2 * reach;
  }
  P.ncell = P.nb[0] * P.nb[1] * P.nb[2];
  // a neighbour within re of i sits, at build time, within re + margin of i's current
  // position: found by a +-reach stencil when re + margin <= reach * width.
  const double margin = (reach * width - sp.re) * 0.999;
  if (!(margin > 0)) throw std::invalid_argument("emps_cuda: cell padding must be positive");
  P.margin2 = T(margin * margin);
  P.visc = sp.viscosity ? 1 : 0;
  P.coll = sp.collision ? 1 : 0;
  return P;
}

static inline int nblocks(long work, int block) { return (int)((work + block - 1) / block); }

// ---------------------------------------------------------------- classic engine
template <class T> class ClassicEngine : public Engine {
 public:
  ClassicEngine(const SimParams& sp, const SimOptions& op) : sp_(sp), op_(op) {
    CK(cudaSetDevice(op.device));
    P_ = make_dp<T>(sp, sp.re * (1.0 + op.pad), 1);
    CK(cudaStreamCreateWithFlags(&s_, cudaStreamNonBlocking));
  }
  ~ClassicEngine() override {
    mem_.release();
    if (s_) cudaStreamDestroy(s_);
  }
  void load(int n, const double* pos, const double* vel, const double* prs,
            const int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    mem_.release();
    n_ = n;
    const size_t n3 = 3 * (size_t)n;
    pos_ = mem_.alloc<T>(n3); vel_ = mem_.alloc<T>(n3); vel2_ = mem_.alloc<T>(n3); acc_ = mem_.alloc<T>(n3);
    xb_ = mem_.alloc<T>(n3); prs_ = mem_.alloc<T>(n); typ_ = mem_.alloc<int8_t>(n);
    nxt_ = mem_.alloc<int>(n); bfst_ = mem_.alloc<int>(P_.ncell); flags_ = mem_.alloc<int>(3);
    std::vector<T> h(n3);
    for (size_t k = 0; k < n3; ++k) h[k] = T(pos[k]);
    CK(cudaMemcpyAsync(pos_, h.data(), n3 * sizeof(T), cudaMemcpyHostToDevice, s_));
    CK(cudaStreamSynchronize(s_));  // h is reused below
    for (size_t k = 0; k < n3; ++k) h[k] = T(vel[k]);
    CK(cudaMemcpyAsync(vel_, h.data(), n3 * sizeof(T), cudaMemcpyHostToDevice, s_));
    std::vector<T> hp(n);
    for (int k = 0; k < n; ++k) hp[k] = T(prs[k]);
    CK(cudaMemcpyAsync(prs_, hp.data(), n * sizeof(T), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(typ_, types, n, cudaMemcpyHostToDevice, s_));
    CK(cudaMemsetAsync(acc_, 0, n3 * sizeof(T), s_));
    CK(cudaMemsetAsync(vel2_, 0, n3 * sizeof(T), s_));
    const int init[3] = {0, 1, 0};  // flag, active (build now), rebuild count
    CK(cudaMemcpyAsync(flags_, init, sizeof init, cudaMemcpyHostToDevice, s_));
    rebuild();  // same stream as the uploads
    CK(cudaStreamSynchronize(s_));
  }
  void prepare() override { CK(cudaStreamSynchronize(s_)); }
  void advance(long nsteps) override {
    const int B = op_.block, G = nblocks(n_, B);
    for (long st = 0; st < nsteps; ++st) {
      c_visc<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, vel_, typ_, acc_, n_); CKL("c_visc");
      c_pred<T><<<G, B, 0, s_>>>(P_, pos_, vel_, prs_, typ_, acc_, xb_, flags_, n_); CKL("c_pred");
      latch_and_rebuild();
      if (sp_.collision) {
        c_coll<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, vel_, typ_, vel2_, n_); CKL("c_coll");
        c_copy<T><<<nblocks(3L * n_, B), B, 0, s_>>>(vel_, vel2_, 3 * n_); CKL("c_copy");
      }
      c_pres<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, typ_, prs_, n_); CKL("c_pres");
      c_grad<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, typ_, prs_, acc_, n_); CKL("c_grad");
      c_corr<T><<<G, B, 0, s_>>>(P_, pos_, vel_, prs_, typ_, acc_, xb_, flags_, n_); CKL("c_corr");
      latch_and_rebuild();
      c_pres<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, typ_, prs_, n_); CKL("c_pres");
    }
    steps_ += nsteps;
  }
  void synchronize() override { CK(cudaStreamSynchronize(s_)); }
  void get_state(double* pos, double* vel, double* prs, int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    const size_t n3 = 3 * (size_t)n_;
    std::vector<T> h(n3);
    CK(cudaMemcpyAsync(h.data(), pos_, n3 * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    for (size_t k = 0; k < n3; ++k) pos[k] = double(h[k]);
    CK(cudaMemcpyAsync(h.data(), vel_, n3 * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    for (size_t k = 0; k < n3; ++k) vel[k] = double(h[k]);
    std::vector<T> hp(n_);
    CK(cudaMemcpyAsync(hp.data(), prs_, n_ * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(types, typ_, n_, cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    for (int k = 0; k < n_; ++k) prs[k] = double(hp[k]);
  }
  int size() const override { return n_; }
  std::map<std::string, std::string> info() override {
    int fl[3] = {0, 0, 0};
    if (flags_) { CK(cudaStreamSynchronize(s_)); CK(cudaMemcpyAsync(fl, flags_, sizeof fl, cudaMemcpyDeviceToHost, s_)); CK(cudaStreamSynchronize(s_)); }
    std::map<std::string, std::string> m;
    m["variant"] = "cuda-classic";
    m["precision"] = std::is_same<T, double>::value ? "f64" : "f32";
    m["compiler"] = compiler_string();
    m["search"] = "linked-list buckets (bfst/nxt, atomicExch), 3x3x3 buckets";
    m["bucket_width_m"] = std::to_string(double(P_.h));
    m["buckets"] = std::to_string(P_.nb[0]) + "x" + std::to_string(P_.nb[1]) + "x" + std::to_string(P_.nb[2]);
    m["rebuilds"] = std::to_string(fl[2]);
    m["steps"] = std::to_string(steps_);
    m["block"] = std::to_string(op_.block);
    m["launch"] = "one kernel per stage, host loop, no graph";
    m["deterministic"] = "no (atomicExch bucket order)";
    return m;
  }

 private:
  void rebuild() {
    const int B = op_.block;
    const int* act = flags_ + 1;
    c_clear<<<nblocks(P_.ncell, B), B, 0, s_>>>(bfst_, P_.ncell, act); CKL("c_clear");
    c_insert<T><<<nblocks(n_, B), B, 0, s_>>>(P_, pos_, typ_, bfst_, nxt_, xb_, n_, act); CKL("c_insert");
  }
  void latch_and_rebuild() {
    k_latch<<<1, 1, 0, s_>>>(flags_, flags_ + 1, flags_ + 2, 0, 0); CKL("k_latch");
    rebuild();
  }
  SimParams sp_; SimOptions op_; DP<T> P_;
  cudaStream_t s_ = nullptr;
  DevFree mem_;
  int n_ = 0; long steps_ = 0;
  T *pos_ = nullptr, *vel_ = nullptr, *vel2_ = nullptr, *acc_ = nullptr, *xb_ = nullptr, *prs_ = nullptr;
  int8_t* typ_ = nullptr;
  int *nxt_ = nullptr, *bfst_ = nullptr, *flags_ = nullptr;
};

// ---------------------------------------------------------------- tuned engine
#define EMPS_TPP_DISPATCH(tpp, ...)                                  \
  switch (tpp) {                                                     \
    case 1: { constexpr int TP = 1; __VA_ARGS__; } break;            \
    case 2: { constexpr int TP = 2; __VA_ARGS__; } break;            \
    case 4: { constexpr int TP = 4; __VA_ARGS__; } break;            \
    case 8: { constexpr int TP = 8; __VA_ARGS__; } break;            \
    case 16: { constexpr int TP = 16; __VA_ARGS__; } break;          \
    case 32: { constexpr int TP = 32; __VA_ARGS__; } break;          \
    default: throw std::invalid_argument("emps_cuda: tpp must be 1, 2, 4, 8, 16 or 32"); \
  }

template <class T> class TunedEngine : public Engine {
 public:
  TunedEngine(const SimParams& sp, const SimOptions& op) : sp_(sp), op_(op) {
    CK(cudaSetDevice(op.device));
    set_div(op.cell_div > 0 ? op.cell_div : 1);
    CK(cudaStreamCreateWithFlags(&s_, cudaStreamNonBlocking));
    CK(cudaStreamCreateWithFlags(&s2_, cudaStreamNonBlocking));
  }
  ~TunedEngine() override {
    destroy_graphs();
    mem_.release();
    if (s_) cudaStreamDestroy(s_);
    if (s2_) cudaStreamDestroy(s2_);
  }
  void load(int n, const double* pos, const double* vel, const double* prs,
            const int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    destroy_graphs();
    mem_.release();
    n_ = n;
    tpp_ = op_.tpp > 0 ? op_.tpp : auto_tpp(n);
    if (op_.cell_div == 0) set_div(n >= 500000 ? 2 : 1);  // measured: 2 pays at 1M particles
    Pa_ = mem_.alloc<V4<T>>(n); Pb_ = mem_.alloc<V4<T>>(n); Va_ = mem_.alloc<V4<T>>(n); Vb_ = mem_.alloc<V4<T>>(n);
    Pbuild_ = mem_.alloc<V4<T>>(n); tP_ = mem_.alloc<V4<T>>(n); tV_ = mem_.alloc<V4<T>>(n);
    prs_ = mem_.alloc<T>(n); tp_ = mem_.alloc<T>(n);
    orig_ = mem_.alloc<int>(n); to_ = mem_.alloc<int>(n); cell_ = mem_.alloc<int>(n); rank_ = mem_.alloc<int>(n);
    perm_ = mem_.alloc<int>(n); cnt_ = mem_.alloc<int>(P_.ncell + 1); cs_ = mem_.alloc<int>(P_.ncell + 2);
    flags_ = mem_.alloc<int>(3);
    std::vector<V4<T>> hp(n), hv(n);
    std::vector<T> hpr(n);
    std::vector<int> ho(n);
    for (int i = 0; i < n; ++i) {
      hp[i] = V4<T>{T(pos[3 * i]), T(pos[3 * i + 1]), T(pos[3 * i + 2]), T(types[i])};
      hv[i] = V4<T>{T(vel[3 * i]), T(vel[3 * i + 1]), T(vel[3 * i + 2]), T(0)};
      hpr[i] = T(prs[i]);
      ho[i] = i;
    }
    CK(cudaMemcpyAsync(Pa_, hp.data(), n * sizeof(V4<T>), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(Va_, hv.data(), n * sizeof(V4<T>), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(prs_, hpr.data(), n * sizeof(T), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(orig_, ho.data(), n * sizeof(int), cudaMemcpyHostToDevice, s_));
    CK(cudaMemsetAsync(Pb_, 0, n * sizeof(V4<T>), s_));
    CK(cudaMemsetAsync(Vb_, 0, n * sizeof(V4<T>), s_));
    CK(cudaMemsetAsync(cnt_, 0, (P_.ncell + 1) * sizeof(int), s_));
    CK(cudaMemsetAsync(flags_, 0, 3 * sizeof(int), s_));
    enqueue_rebuild(s_, Pa_, Va_, nullptr);  // initial sort
    CK(cudaStreamSynchronize(s_));
  }
  void prepare() override {
    CK(cudaStreamSynchronize(s_));
    if (op_.graph && !gchunk_) build_graphs();
  }
  void advance(long nsteps) override {
    if (nsteps <= 0) return;
    if (op_.graph) {
      if (!gchunk_) build_graphs();
      const long q = nsteps / op_.chunk, r = nsteps % op_.chunk;
      for (long k = 0; k < q; ++k) CK(cudaGraphLaunch(gchunk_, s_));
      for (long k = 0; k < r; ++k) CK(cudaGraphLaunch(gone_, s_));
    } else {
      for (long k = 0; k < nsteps; ++k) enqueue_step(s_, false);
    }
    enqueue_final_pressure(s_);
    steps_ += nsteps;
  }
  void synchronize() override { CK(cudaStreamSynchronize(s_)); }
  void get_state(double* pos, double* vel, double* prs, int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    std::vector<V4<T>> hp(n_), hv(n_);
    std::vector<T> hpr(n_);
    std::vector<int> ho(n_);
    CK(cudaMemcpyAsync(hp.data(), Pa_, n_ * sizeof(V4<T>), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(hv.data(), Va_, n_ * sizeof(V4<T>), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(hpr.data(), prs_, n_ * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(ho.data(), orig_, n_ * sizeof(int), cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    std::vector<char> seen(n_, 0);
    for (int s = 0; s < n_; ++s) {
      const int i = ho[s];
      if (i < 0 || i >= n_ || seen[i]) throw CudaError("emps_cuda: internal error, permutation is not a bijection");
      seen[i] = 1;
      pos[3 * i] = double(hp[s].x); pos[3 * i + 1] = double(hp[s].y); pos[3 * i + 2] = double(hp[s].z);
      vel[3 * i] = double(hv[s].x); vel[3 * i + 1] = double(hv[s].y); vel[3 * i + 2] = double(hv[s].z);
      prs[i] = double(hpr[s]);
      const T w = hp[s].w;
      types[i] = is_ghost(w) ? int8_t(GHOST) : (is_wall(w) ? int8_t(WALL) : int8_t(FLUID));
    }
  }
  int size() const override { return n_; }
  std::map<std::string, std::string> info() override {
    int fl[3] = {0, 0, 0};
    if (flags_) { CK(cudaStreamSynchronize(s_)); CK(cudaMemcpyAsync(fl, flags_, sizeof fl, cudaMemcpyDeviceToHost, s_)); CK(cudaStreamSynchronize(s_)); }
    std::map<std::string, std::string> m;
    m["variant"] = "cuda";
    m["precision"] = std::is_same<T, double>::value ? "f64" : "f32";
    m["compiler"] = compiler_string();
    m["search"] = "particles sorted by cell (counting sort), cell start array, rows of cells as ranges";
    m["cell_width_m"] = std::to_string(double(P_.h));
    m["cell_div"] = std::to_string(div_);
    m["cells"] = std::to_string(P_.nb[0]) + "x" + std::to_string(P_.nb[1]) + "x" + std::to_string(P_.nb[2]);
    m["tpp"] = std::to_string(tpp_);
    m["block"] = std::to_string(op_.block);
    m["rebuilds"] = std::to_string(fl[2]);
    m["steps"] = std::to_string(steps_);
    m["deterministic"] = op_.deterministic ? "yes (cell runs ordered by original index)" : "no (atomic rank order in cells)";
    m["graph"] = op_.graph ? graph_mode_ : "off (stream launches, flag-gated rebuild)";
    if (!graph_note_.empty()) m["graph_note"] = graph_note_;
    m["chunk"] = std::to_string(op_.chunk);
    return m;
  }

 private:
  static int auto_tpp(int n) {
    // small cases are latency-bound: spread each particle over more threads until about
    // 250k threads are in flight (measured on an H200: dam_break_3d best at 16, MARIN 0.02
    // at 2, MARIN 0.01 at 1)
    int t = 1;
    while (t < 32 && (long)n * t < 250000) t *= 2;
    return t;
  }
  int grid(long work) const { return nblocks(work, op_.block); }
  void set_div(int d) {
    div_ = d;
    P_ = make_dp<T>(sp_, sp_.re * (1.0 + op_.pad) / div_, div_);
  }

  void enqueue_rebuild(cudaStream_t st, V4<T>* Pc, V4<T>* Vc, const int* act) {
    const int B = op_.block;
    k_cells<T><<<grid(n_), B, 0, st>>>(P_, Pc, cell_, rank_, cnt_, n_, act); CKL("k_cells");
    k_scan<<<1, 1024, 0, st>>>(cnt_, cs_, P_.ncell + 1, act); CKL("k_scan");
    k_scatter<<<grid(n_), B, 0, st>>>(cell_, rank_, cs_, perm_, n_, act); CKL("k_scatter");
    if (op_.deterministic) {
      k_segsort<<<grid(P_.ncell), B, 0, st>>>(cs_, perm_, orig_, P_.ncell, act); CKL("k_segsort");
    }
    k_gather<T><<<grid(n_), B, 0, st>>>(perm_, Pc, Vc, prs_, orig_, tP_, tV_, tp_, to_, n_, act); CKL("k_gather");
    k_copyback<T><<<grid(n_), B, 0, st>>>(Pc, Vc, prs_, orig_, Pbuild_, tP_, tV_, tp_, to_, n_, act); CKL("k_copyback");
  }

  // latch the displacement flag; rebuild (conditional node when capturing with cond)
  void enqueue_check(cudaStream_t st, V4<T>* Pc, V4<T>* Vc, bool cond) {
    if (!cond) {
      k_latch<<<1, 1, 0, st>>>(flags_, flags_ + 1, flags_ + 2, 0, 0); CKL("k_latch");
      enqueue_rebuild(st, Pc, Vc, flags_ + 1);
      return;
    }
    cudaStreamCaptureStatus status;
    cudaGraph_t g = nullptr;
    const cudaGraphNode_t* deps = nullptr;
    size_t nd = 0;
    CK(cudaStreamGetCaptureInfo(st, &status, nullptr, &g, &deps, nullptr, &nd));
    cudaGraphConditionalHandle h;
    CK(cudaGraphConditionalHandleCreate(&h, g, 0, cudaGraphCondAssignDefault));
    k_latch<<<1, 1, 0, st>>>(flags_, nullptr, flags_ + 2, h, 1); CKL("k_latch(cond)");
    CK(cudaStreamGetCaptureInfo(st, &status, nullptr, &g, &deps, nullptr, &nd));
    cudaGraphNodeParams cp = {};
    cp.type = cudaGraphNodeTypeConditional;
    cp.conditional.handle = h;
    cp.conditional.type = cudaGraphCondTypeIf;
    cp.conditional.size = 1;
    cudaGraphNode_t node;
    CK(cudaGraphAddNode(&node, g, deps, nullptr, nd, &cp));
    cudaGraph_t body = cp.conditional.phGraph_out[0];
    CK(cudaStreamUpdateCaptureDependencies(st, &node, nullptr, 1, cudaStreamSetCaptureDependencies));
    CK(cudaStreamBeginCaptureToGraph(s2_, body, nullptr, nullptr, 0, cudaStreamCaptureModeRelaxed));
    enqueue_rebuild(s2_, Pc, Vc, nullptr);
    cudaGraph_t b2 = nullptr;
    CK(cudaStreamEndCapture(s2_, &b2));
  }

  void enqueue_step(cudaStream_t st, bool cond) {
    const int B = op_.block;
    const long W = (long)n_ * tpp_;
    EMPS_TPP_DISPATCH(tpp_, (k_visc_pred<T, TP><<<grid(W), B, 0, st>>>(P_, cs_, Pa_, Va_, Pb_, Vb_, Pbuild_, flags_, n_)));
    CKL("k_visc_pred");
    enqueue_check(st, Pb_, Vb_, cond);
    if (sp_.collision) {
      EMPS_TPP_DISPATCH(tpp_, (k_coll_pres<T, TP, true, true><<<grid(W), B, 0, st>>>(P_, cs_, Pb_, Vb_, Va_, prs_, n_)));
    } else {
      EMPS_TPP_DISPATCH(tpp_, (k_coll_pres<T, TP, false, true><<<grid(W), B, 0, st>>>(P_, cs_, Pb_, Vb_, Va_, prs_, n_)));
    }
    CKL("k_coll_pres");
    EMPS_TPP_DISPATCH(tpp_, (k_grad_corr<T, TP><<<grid(W), B, 0, st>>>(P_, cs_, Pb_, Va_, prs_, Pa_, Pbuild_, flags_, n_)));
    CKL("k_grad_corr");
    enqueue_check(st, Pa_, Va_, cond);
  }

  void enqueue_final_pressure(cudaStream_t st) {
    const int B = op_.block;
    const long W = (long)n_ * tpp_;
    EMPS_TPP_DISPATCH(tpp_, (k_coll_pres<T, TP, false, false><<<grid(W), B, 0, st>>>(P_, cs_, Pa_, Va_, nullptr, prs_, n_)));
    CKL("k_pressure");
  }

  cudaGraphExec_t capture(int steps, bool cond) {
    CK(cudaStreamBeginCapture(s_, cudaStreamCaptureModeRelaxed));
    cudaGraph_t g = nullptr;
    try {
      for (int k = 0; k < steps; ++k) enqueue_step(s_, cond);
    } catch (...) {
      cudaGraph_t junk = nullptr;
      cudaStreamCaptureStatus stt;
      if (cudaStreamIsCapturing(s2_, &stt) == cudaSuccess && stt != cudaStreamCaptureStatusNone)
        cudaStreamEndCapture(s2_, &junk);
      cudaStreamEndCapture(s_, &junk);
      if (junk) cudaGraphDestroy(junk);
      cudaGetLastError();
      throw;
    }
    CK(cudaStreamEndCapture(s_, &g));
    cudaGraphExec_t ex = nullptr;
    cudaError_t e = cudaGraphInstantiate(&ex, g, 0);
    cudaGraphDestroy(g);
    check_cuda(e, "cudaGraphInstantiate", __FILE__, __LINE__);
    return ex;
  }

  void build_graphs() {
    if (op_.chunk < 1) throw std::invalid_argument("emps_cuda: chunk must be >= 1");
    if (op_.conditional) {
      try {
        gchunk_ = capture(op_.chunk, true);
        gone_ = capture(1, true);
        graph_mode_ = "CUDA graph, rebuild in conditional nodes";
        return;
      } catch (const CudaError& e) {
        destroy_graphs();
        graph_note_ = std::string("conditional nodes unavailable, fell back: ") + e.what();
      }
    }
    gchunk_ = capture(op_.chunk, false);
    gone_ = capture(1, false);
    graph_mode_ = "CUDA graph, flag-gated rebuild kernels";
  }
  void destroy_graphs() {
    if (gchunk_) cudaGraphExecDestroy(gchunk_);
    if (gone_) cudaGraphExecDestroy(gone_);
    gchunk_ = gone_ = nullptr;
  }

  SimParams sp_; SimOptions op_; DP<T> P_;
  int div_ = 1, tpp_ = 1;
  cudaStream_t s_ = nullptr, s2_ = nullptr;
  cudaGraphExec_t gchunk_ = nullptr, gone_ = nullptr;
  std::string graph_mode_ = "not built", graph_note_;
  DevFree mem_;
  int n_ = 0; long steps_ = 0;
  V4<T> *Pa_ = nullptr, *Pb_ = nullptr, *Va_ = nullptr, *Vb_ = nullptr, *Pbuild_ = nullptr, *tP_ = nullptr, *tV_ = nullptr;
  T *prs_ = nullptr, *tp_ = nullptr;
  int *orig_ = nullptr, *to_ = nullptr, *cell_ = nullptr, *rank_ = nullptr, *perm_ = nullptr, *cnt_ = nullptr, *cs_ = nullptr, *flags_ = nullptr;
};

// ---------------------------------------------------------------- factory and utilities
std::unique_ptr<Engine> make_engine(const SimParams& p, const SimOptions& o) {
  if (o.block < 32 || o.block > 1024 || o.block % 32)
    throw std::invalid_argument("emps_cuda: block must be a multiple of 32 in [32, 1024]");
  if (!(o.tpp == 0 || o.tpp == 1 || o.tpp == 2 || o.tpp == 4 || o.tpp == 8 || o.tpp == 16 ||
        o.tpp == 32))
    throw std::invalid_argument("emps_cuda: tpp must be 0 (automatic), 1, 2, 4, 8, 16 or 32");
  if (o.cell_div < 0 || o.cell_div > 3)
    throw std::invalid_argument("emps_cuda: cell_div must be 0 (automatic), 1, 2 or 3");
  if (o.chunk < 1) throw std::invalid_argument("emps_cuda: chunk must be >= 1");
  if (!(o.pad > 0.0 && o.pad < 1.0)) throw std::invalid_argument("emps_cuda: pad must be in (0, 1)");
  if (o.variant == "cuda-classic") {
    if (o.f32) return std::unique_ptr<Engine>(new ClassicEngine<float>(p, o));
    return std::unique_ptr<Engine>(new ClassicEngine<double>(p, o));
  }
  if (o.variant == "cuda") {
    if (o.f32) return std::unique_ptr<Engine>(new TunedEngine<float>(p, o));
    return std::unique_ptr<Engine>(new TunedEngine<double>(p, o));
  }
  throw std::invalid_argument("emps_cuda: unknown variant '" + o.variant + "'; allowed: cuda, cuda-classic");
}

int device_count(std::string* reason) {
  int n = 0;
  cudaError_t e = cudaGetDeviceCount(&n);
  if (e != cudaSuccess) {
    if (reason) *reason = std::string("cudaGetDeviceCount: ") + cudaGetErrorName(e) + ": " + cudaGetErrorString(e);
    cudaGetLastError();
    return 0;
  }
  if (n == 0 && reason) *reason = "cudaGetDeviceCount returned 0 devices";
  return n;
}

std::map<std::string, std::string> device_info(int device) {
  cudaDeviceProp pr;
  CK(cudaGetDeviceProperties(&pr, device));
  int drv = 0, rt = 0;
  CK(cudaDriverGetVersion(&drv));
  CK(cudaRuntimeGetVersion(&rt));
  std::map<std::string, std::string> m;
  m["name"] = pr.name;
  m["compute_capability"] = std::to_string(pr.major) + "." + std::to_string(pr.minor);
  m["multiprocessors"] = std::to_string(pr.multiProcessorCount);
  m["global_memory_bytes"] = std::to_string(pr.totalGlobalMem);
  m["l2_bytes"] = std::to_string(pr.l2CacheSize);
  m["memory_bus_bits"] = std::to_string(pr.memoryBusWidth);
  m["driver_version"] = std::to_string(drv);
  m["runtime_version"] = std::to_string(rt);
  m["compiler"] = compiler_string();
  return m;
}

double d2d_bandwidth(size_t bytes, int reps, int device) {
  CK(cudaSetDevice(device));
  void *a = nullptr, *b = nullptr;
  CK(cudaMalloc(&a, bytes));
  CK(cudaMalloc(&b, bytes));
  cudaEvent_t e0, e1;
  std::vector<float> ms;
  try {
    CK(cudaMemset(a, 1, bytes));
    CK(cudaMemset(b, 0, bytes));
    CK(cudaEventCreate(&e0));
    CK(cudaEventCreate(&e1));
    for (int w = 0; w < 3; ++w) CK(cudaMemcpy(b, a, bytes, cudaMemcpyDeviceToDevice));
    for (int r = 0; r < reps; ++r) {
      CK(cudaEventRecord(e0));
      CK(cudaMemcpyAsync(r % 2 ? a : b, r % 2 ? b : a, bytes, cudaMemcpyDeviceToDevice));
      CK(cudaEventRecord(e1));
      CK(cudaEventSynchronize(e1));
      float t = 0;
      CK(cudaEventElapsedTime(&t, e0, e1));
      ms.push_back(t);
    }
  } catch (...) {
    cudaFree(a); cudaFree(b);
    throw;
  }
  cudaEventDestroy(e0); cudaEventDestroy(e1);
  cudaFree(a); cudaFree(b);
  std::sort(ms.begin(), ms.end());
  const double med = ms[ms.size() / 2] * 1e-3;
  return 2.0 * double(bytes) / med;
}

}  // namespace emps
