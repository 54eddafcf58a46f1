// kernels_classic.cuh: the device kernels of `cuda-classic` (ClassicEngine,
// engine_classic.cu): one thread per particle, one kernel per stage, each a thin wrapper
// around its per-particle body in cuda_bodies.hpp (the code the host launcher runs), plus
// the linked-list bucket build (atomicExch, so the order within a bucket is not fixed) and
// the one-thread rebuild latch.
// Scheme: docs/EMPS-SPEC.md section 2 (see cuda_bodies.hpp). Deviations: FMA contraction
// by nvcc (rounding only).
#pragma once

#include <cuda_runtime.h>

#include "cuda_bodies.hpp"
#include "cuda_util.cuh"

namespace emps {

template <class T>
__global__ void c_visc(DP<T> P, const int* bfst, const int* nxt, const T* pos, const T* vel,
                       const int8_t* typ, T* acc, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
  classic_visc(P, bfst, nxt, pos, vel, typ, acc, i);
}

template <class T>
__global__ void c_pred(DP<T> P, T* pos, T* vel, T* prs, int8_t* typ, const T* acc, const T* xb,
                       int* flag, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
  if (classic_pred(P, pos, vel, prs, typ, acc, xb, i)) *flag = 1;
}

static __global__ void c_clear(int* bfst, int nb, const int* active) {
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
  classic_coll(P, bfst, nxt, pos, vel, typ, vel2, i);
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
  classic_pres(P, bfst, nxt, pos, typ, prs, i);
}

template <class T>
__global__ void c_grad(DP<T> P, const int* bfst, const int* nxt, const T* pos, const int8_t* typ,
                       const T* prs, T* acc, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
  classic_grad(P, bfst, nxt, pos, typ, prs, acc, i);
}

template <class T>
__global__ void c_corr(DP<T> P, T* pos, T* vel, T* prs, int8_t* typ, const T* acc, const T* xb,
                       int* flag, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n || typ[i] != FLUID) return;
  if (classic_corr(P, pos, vel, prs, typ, acc, xb, i)) *flag = 1;
}

// the rebuild latch, one thread: flag -> active (the gate of the rebuild kernels); counts
// rebuilds; clears the flag
static __global__ void k_latch(int* flag, int* active, int* nreb) {
  const int f = *flag;
  *flag = 0;
  *active = f;
  *nreb += f;
}

}  // namespace emps
