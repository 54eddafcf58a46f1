// tuned_simd.hpp -- the pair loops of the tuned solver that the compiler vectorises (no
// gather: they read contiguous per-list scratch), cloned for AVX2 and the baseline ISA with
// GCC's target_clones and picked at load time, so that the portable build (the wheel's:
// no -march) uses the wider sqrt / div where the CPU has them. Both clones do the same IEEE
// operations in the same order (no FMA: -ffp-contract=off), so they give the same bits.
// EMPS_CLONES_ISA names the clone in use (info: list_weights_isa). Part of the tuned solver
// (emps_tuned.hpp includes it once per variant's namespace).
// Scheme: docs/EMPS-SPEC.md section 2 (the weight w(r) = re / r - 1 and the step-6 factor).
// Deviations: none.
#pragma once

#ifndef EMPS_TUNED_NS
#error "tuned_simd.hpp is part of emps_tuned.hpp: include that instead"
#endif

#include <cmath>
#include <type_traits>

#ifndef EMPS_CLONES_DEFINED
#define EMPS_CLONES_DEFINED
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && !defined(EMPS_NO_CLONES)
#define EMPS_CLONES __attribute__((target_clones("avx2", "default")))
#define EMPS_CLONES_ISA (__builtin_cpu_supports("avx2") ? "avx2" : "baseline")
#else
#define EMPS_CLONES
#define EMPS_CLONES_ISA "baseline"
#endif
#endif

namespace emps {
namespace EMPS_TUNED_NS {

// The weights of an exact list, w = re / sqrt(r^2) - 1 over m contiguous r^2, and their
// in-order sum
#define EMPS_WEIGHTS(T)                                                     \
    EMPS_CLONES static T list_weights(T* w, int m, T re) {                  \
        for (int p = 0; p < m; ++p) w[p] = re / std::sqrt(w[p]) - T(1);     \
        T s = 0;                                                            \
        for (int p = 0; p < m; ++p) s += w[p];                              \
        return s;                                                           \
    }
EMPS_WEIGHTS(double)
EMPS_WEIGHTS(float)
#undef EMPS_WEIGHTS

// a wall's number density: s0 plus the weights of the m contiguous r^2 that are < re^2
// (w = 0 for the others), summed in order; the weights overwrite the r^2
#define EMPS_MASKED_WEIGHTS(T)                                                            \
    EMPS_CLONES static T masked_weights(T* w, int m, T re, T re2, T s0) {                 \
        for (int p = 0; p < m; ++p) {                                                     \
            const T v = re / std::sqrt(w[p]) - T(1);                                      \
            w[p] = w[p] < re2 ? v : T(0);                                                 \
        }                                                                                 \
        T s = s0;                                                                         \
        for (int p = 0; p < m; ++p) s += w[p];                                            \
        return s;                                                                         \
    }
EMPS_MASKED_WEIGHTS(double)
EMPS_MASKED_WEIGHTS(float)
#undef EMPS_MASKED_WEIGHTS

// the gradient's factors f = (p_j - p_hat) / r^2 w in place of p_j, r^2 summed over the
// axes in order from 0 (the one formula of every pass, from axis 0's square)
#define EMPS_GRAD_FACTORS(T, DD)                                                          \
    EMPS_CLONES static void grad_factors_##T##DD(T* f, T* const* d, const T* w, int m,    \
                                                 T phat) {                                \
        for (int p = 0; p < m; ++p) {                                                     \
            T r2 = d[0][p] * d[0][p];                                                     \
            for (int a = 1; a < DD; ++a) r2 += d[a][p] * d[a][p];                         \
            f[p] = (f[p] - phat) / r2 * w[p];                                             \
        }                                                                                 \
    }
EMPS_GRAD_FACTORS(double, 2)
EMPS_GRAD_FACTORS(double, 3)
EMPS_GRAD_FACTORS(float, 2)
EMPS_GRAD_FACTORS(float, 3)
#undef EMPS_GRAD_FACTORS
template <int DD, typename T>
inline void grad_factors(T* f, T* const* d, const T* w, int m, T phat) {
    if constexpr (std::is_same<T, double>::value) {
        if constexpr (DD == 3) grad_factors_double3(f, d, w, m, phat);
        else grad_factors_double2(f, d, w, m, phat);
    } else {
        if constexpr (DD == 3) grad_factors_float3(f, d, w, m, phat);
        else grad_factors_float2(f, d, w, m, phat);
    }
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
