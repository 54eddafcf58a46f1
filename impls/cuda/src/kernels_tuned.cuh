// kernels_tuned.cuh: the device kernels of `cuda` (TunedEngine, engine_tuned.cu). Each
// is a thin wrapper: it picks particle i (K1 and K3: the thread group's entry of the fluid
// list) and lane = thread % TPP, calls the per-particle body of cuda_bodies.hpp (the same
// code the host launcher runs), reduces the lanes' partial sums with a fixed-order xor
// shuffle, and lane 0 finishes; K1 and K3 also latch the rebuild (no separate latch
// kernel). The rebuild: counting sort by cell, copy-back, Verlet lists, fluid list.
// Scheme: docs/EMPS-SPEC.md section 2 (see cuda_bodies.hpp). Deviations: FMA contraction
// by nvcc (rounding only); the lane sums change the order of a particle's neighbour sum.
#pragma once

#include <cuda_runtime.h>

#include "cuda_bodies.hpp"
#include "cuda_util.cuh"

namespace emps {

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

// K1 and K3 run over the fluid list (thread group q < *nfl takes particle fidx[q]; the
// list is rebuilt with the cells); K2 and K4 over every particle. The rebuild latch is
// folded into K1 and K3: a warp with a particle past the margin sets the rebuild's
// conditional node (use_h) or, for flag-gated rebuild kernels, the flag `set`; the flag
// of the other check is cleared by the next kernel that cannot race with its readers
// (K1 clears K3's flag, K2 clears K1's).

// K1: viscosity + gravity, predictor, domain check, displacement check.
template <class T, int TPP>
__global__ void k_visc_pred(DP<T> P, const int* __restrict__ cs, CL L, const int* __restrict__ fidx,
                            const int* __restrict__ nfl, const V4<T>* __restrict__ Pin,
                            const V4<T>* __restrict__ Vin, V4<T>* __restrict__ Pout,
                            V4<T>* __restrict__ Vout, const V4<T>* __restrict__ Pbuild,
                            int* set, int* clear, cudaGraphConditionalHandle h, int use_h) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  if (t == 0 && clear) *clear = 0;
  const int q = t / TPP, lane = t % TPP;
  const bool valid = q < *nfl;
  const int i = valid ? fidx[q] : 0;
  V4<T> pi = {0, 0, 0, 0}, vi = {0, 0, 0, 0};
  if (valid) { pi = Pin[i]; vi = Vin[i]; }
  const bool fluid = valid && is_fluid(pi.w);
  T ax = 0, ay = 0, az = 0;
  if (fluid && P.visc) visc_lane<T, TPP>(P, cs, L, Pin, Vin, i, pi, vi, lane, ax, ay, az);
  if (TPP > 1) { ax = gsum<TPP>(ax); ay = gsum<TPP>(ay); az = gsum<TPP>(az); }
  bool moved = false;
  if (valid && lane == 0) {
    if (fluid) moved = visc_pred_finish(P, pi, vi, ax, ay, az, Pbuild, i);
    Pout[i] = pi;
    Vout[i] = vi;
  }
  if (__any_sync(0xffffffffu, moved) && (threadIdx.x & 31) == 0) {
    if (use_h) cudaGraphSetConditional(h, 1u);
    else *set = 1;
  }
}

// K2: collision (fluid; COLL) + number density and pressure (every non-ghost).
// Vout gets the new velocities (WRITEV); K4 (end-of-step pressure) is <false, false>.
template <class T, int TPP, bool COLL, bool WRITEV>
__global__ void k_coll_pres(DP<T> P, const int* __restrict__ cs, CL L, const V4<T>* __restrict__ Pin,
                            const V4<T>* __restrict__ Vin, V4<T>* __restrict__ Vout,
                            T* __restrict__ prs, int n, int* clear) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  if (t == 0 && clear) *clear = 0;
  const int i = t / TPP, lane = t % TPP;
  const bool valid = i < n;
  V4<T> pi = {0, 0, 0, 0}, vi = {0, 0, 0, 0};
  if (valid) { pi = Pin[i]; if (COLL || WRITEV) vi = Vin[i]; }
  const bool active = valid && !is_ghost(pi.w);
  const bool do_coll = COLL && valid && is_fluid(pi.w);
  const T mi = valid ? rho_of(P, pi.w) : T(1);
  T ni = 0, cx = 0, cy = 0, cz = 0;
  if (active) coll_pres_lane<T, TPP, COLL>(P, cs, L, Pin, Vin, i, pi, vi, lane, do_coll, mi, ni, cx, cy, cz);
  if (TPP > 1) {
    ni = gsum<TPP>(ni);
    if (COLL) { cx = gsum<TPP>(cx); cy = gsum<TPP>(cy); cz = gsum<TPP>(cz); }
  }
  if (!valid || lane != 0) return;
  prs[i] = pressure_of(P, active, mi, ni);
  if (WRITEV) {
    if (COLL && do_coll) { vi.x -= cx; vi.y -= cy; vi.z -= cz; }
    Vout[i] = vi;
  }
}

// K3: pressure gradient (p_hat pass, then the sum) + corrector + checks.
// Reads and writes only its own velocity in V (in place); positions Pin -> Pout.
template <class T, int TPP>
__global__ void k_grad_corr(DP<T> P, const int* __restrict__ cs, CL L, const int* __restrict__ fidx,
                            const int* __restrict__ nfl, const V4<T>* __restrict__ Pin,
                            V4<T>* __restrict__ V, const T* __restrict__ prs,
                            V4<T>* __restrict__ Pout, const V4<T>* __restrict__ Pbuild, int* set,
                            cudaGraphConditionalHandle h, int use_h) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  const int q = t / TPP, lane = t % TPP;
  const bool valid = q < *nfl;
  const int i = valid ? fidx[q] : 0;
  V4<T> pi = {0, 0, 0, 0};
  T phat = 0;
  if (valid) { pi = Pin[i]; phat = prs[i]; }
  const bool fluid = valid && is_fluid(pi.w);
  if (fluid) phat_lane<T, TPP>(P, cs, L, Pin, prs, i, pi, lane, phat);
  if (TPP > 1) phat = gmin<TPP>(phat);
  T ax = 0, ay = 0, az = 0;
  if (fluid) grad_lane<T, TPP>(P, cs, L, Pin, prs, i, pi, lane, phat, ax, ay, az);
  if (TPP > 1) { ax = gsum<TPP>(ax); ay = gsum<TPP>(ay); az = gsum<TPP>(az); }
  bool moved = false;
  if (valid && lane == 0) {
    if (fluid) {
      V4<T> vi = V[i];
      moved = grad_corr_finish(P, pi, vi, ax, ay, az, Pbuild, i);
      V[i] = vi;
    }
    Pout[i] = pi;
  }
  if (__any_sync(0xffffffffu, moved) && (threadIdx.x & 31) == 0) {
    if (use_h) cudaGraphSetConditional(h, 1u);
    else *set = 1;
  }
}

// ---- rebuild (counting sort by cell); `active` null: unconditional; nreb (not null)
// counts the rebuilds
template <class T>
__global__ void k_cells(DP<T> P, const V4<T>* __restrict__ pos, int* __restrict__ cell,
                        int* __restrict__ rank, int* cnt, int n, const int* active, int* nreb) {
  if (active && !*active) return;
  if (nreb && blockIdx.x == 0 && threadIdx.x == 0) ++*nreb;
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const int c = sort_key(P, pos[i]);
  cell[i] = c;
  rank[i] = atomicAdd(cnt + c, 1);
}

// One block: start[c] = sum of cnt[0..c), c = 0..m; zeroes cnt for the next build.
static __global__ void k_scan(int* __restrict__ cnt, int* __restrict__ start, int m, const int* active) {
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

static __global__ void k_scatter(const int* __restrict__ cell, const int* __restrict__ rank,
                          const int* __restrict__ start, int* __restrict__ perm, int n,
                          const int* active) {
  if (active && !*active) return;
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  perm[start[cell[i]] + rank[i]] = i;
}

// Deterministic mode: order each cell's run by original index (ghost run left as is).
static __global__ void k_segsort(const int* __restrict__ start, int* __restrict__ perm,
                          const int* __restrict__ orig, int ncell, const int* active) {
  if (active && !*active) return;
  const int c = blockIdx.x * blockDim.x + threadIdx.x;
  if (c >= ncell) return;
  segsort_cell(start, perm, orig, c);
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

// the gathered arrays back into both position and velocity buffers (K1 and K3 write the
// fluid only), the build positions; ff: 1 for a fluid particle (the fluid list's scan)
template <class T>
__global__ void k_copyback(V4<T>* __restrict__ P, V4<T>* __restrict__ P2, V4<T>* __restrict__ V,
                           V4<T>* __restrict__ V2, T* __restrict__ p, int* __restrict__ orig,
                           V4<T>* __restrict__ Pb, int* __restrict__ ff,
                           const V4<T>* __restrict__ tP, const V4<T>* __restrict__ tV,
                           const T* __restrict__ tp, const int* __restrict__ to, int n,
                           const int* active) {
  if (active && !*active) return;
  const int d = blockIdx.x * blockDim.x + threadIdx.x;
  if (d >= n) return;
  const V4<T> q = tP[d], v = tV[d];
  P[d] = q; P2[d] = q; Pb[d] = q; V[d] = v; V2[d] = v; p[d] = tp[d]; orig[d] = to[d];
  if (ff) ff[d] = is_fluid(q.w) ? 1 : 0;
}

// Verlet lists: every particle's candidates at the rebuild's positions
template <class T>
__global__ void k_lists(DP<T> P, const int* __restrict__ cs, const V4<T>* __restrict__ pos, CL L,
                        int n, const int* active) {
  if (active && !*active) return;
  const int d = blockIdx.x * blockDim.x + threadIdx.x;
  if (d >= n) return;
  build_list(P, cs, pos, d, L);
}

// the fluid list from the scan of ff (fst[d] = fluid particles before d; fst[n] = count)
static __global__ void k_fscatter(const int* __restrict__ fst, int* __restrict__ fidx, int n,
                                  const int* active) {
  if (active && !*active) return;
  const int d = blockIdx.x * blockDim.x + threadIdx.x;
  if (d >= n) return;
  if (fst[d + 1] > fst[d]) fidx[fst[d]] = d;
}

}  // namespace emps
