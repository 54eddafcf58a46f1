// tuned_simd.hpp -- the vector loops of the tuned solver. (1) The pair loops that the
// compiler vectorises (no gather: they read contiguous per-list scratch), cloned for AVX2
// and the baseline ISA with GCC's target_clones and picked at load time, so that the
// portable build (the wheel's: no -march) uses the wider sqrt / div where the CPU has them
// (info: list_weights_isa). (2) The r^2 < radius^2 selections of the candidate build and of
// the exact-list pass, which the compiler leaves scalar (a compaction): explicit AVX2 code
// for double, chosen at run time (option simd, info: list_select_isa), and the portable
// loops. Every path does the same IEEE operations in the same order (no FMA:
// -ffp-contract=off), so they give the same bits and the same lists. Part of the tuned
// solver (emps_tuned.hpp includes it once per variant's namespace).
// Scheme: docs/EMPS-SPEC.md section 2 (the weight w(r) = re / r - 1, the step-6 factor, the
// neighbour test r < re). Deviations: none.
#pragma once

#ifndef EMPS_TUNED_NS
#error "tuned_simd.hpp is part of emps_tuned.hpp: include that instead"
#endif

#include <cmath>
#include <type_traits>
#if defined(__GNUC__) && defined(__x86_64__) && !defined(EMPS_NO_CLONES)
#include <immintrin.h>
#endif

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
// the candidates of x_i in the slot ranges [sl[s], sl[s] + sn[s]), s < nsp, walked in
// order: the slots with r^2 < rc2 but k into b in walk order, branch-free (b holds 4
// entries more than the ranges); their count. r^2 is summed over the axes in order from
// axis 0's square, as sq_dist does, so the test sees the same bits on either path.
// r^2 of slot j to x_i, summed over the axes in order from axis 0's square: the one
// formula of every neighbour test (the tuned solver's sq_dist is this)
template <int DD, typename T>
inline T sq_dist_to(const T* const* xs, int j, const T* xi) {
    T d = xs[0][j] - xi[0];
    T r = d * d;
    for (int a = 1; a < DD; ++a) {
        d = xs[a][j] - xi[a];
        r += d * d;
    }
    return r;
}

template <int DD, typename T>
inline int select_spans_scalar(const int* sl, const int* sn, int nsp, const T* const* xs,
                               const T* xi, T rc2, int k, int* b) {
    T c[DD];   // x_i in locals, so that the stores through b do not make it reloaded
    for (int a = 0; a < DD; ++a) c[a] = xi[a];
    int m = 0;
    for (int s = 0; s < nsp; ++s) {
        const int l = sl[s], n = sn[s];
        for (int j = l; j < l + n; ++j) {
            const T r = sq_dist_to<DD>(xs, j, c);
            b[m] = j;
            m += (r < rc2) & (j != k);
        }
    }
    return m;
}

// the exact-list compaction's portable loop over the candidates cj[p, mc), appending to
// nj / nr2 from m on (r^2 < re2 kept); the new count
template <int DD, typename T>
inline int select_list_scalar(const int* cj, int p, int mc, const T* const* xs, const T* xi,
                              T re2, int* nj, T* nr2, int m) {
    for (; p < mc; ++p) {
        const int j = cj[p];
        const T r = sq_dist_to<DD>(xs, j, xi);
        nj[m] = j;
        nr2[m] = r;
        m += (r < re2);
    }
    return m;
}

#if defined(__GNUC__) && defined(__x86_64__) && !defined(EMPS_NO_CLONES)
#define EMPS_SPANS_AVX2 1
// the AVX2 path for double (the CPU checked at run time): r^2 of 4 consecutive slots at a
// time (contiguous loads; up to 3 slots past a range's end are read, the position arrays
// are padded for them, and masked off), the compare's 4-bit mask, and the taken
// slots packed to the front by a table and stored 4 at a time
alignas(16) static const int SPAN_PACK[16][4] = {
    {0, 0, 0, 0}, {0, 0, 0, 0}, {1, 0, 0, 0}, {0, 1, 0, 0}, {2, 0, 0, 0}, {0, 2, 0, 0},
    {1, 2, 0, 0}, {0, 1, 2, 0}, {3, 0, 0, 0}, {0, 3, 0, 0}, {1, 3, 0, 0}, {0, 1, 3, 0},
    {2, 3, 0, 0}, {0, 2, 3, 0}, {1, 2, 3, 0}, {0, 1, 2, 3}};
// slots j0 .. j0 + 3, the first rem (<= 0: none, >= 4: all) of them in the range
template <int DD>
__attribute__((target("avx2"), always_inline)) static inline void
span_block(const double* const* xs, const __m256d* c, __m256d lim, int k, int j0, int rem,
           int* b, int& m) {
    __m256d d = _mm256_sub_pd(_mm256_loadu_pd(xs[0] + j0), c[0]);
    __m256d r = _mm256_mul_pd(d, d);
    for (int a = 1; a < DD; ++a) {
        d = _mm256_sub_pd(_mm256_loadu_pd(xs[a] + j0), c[a]);
        r = _mm256_add_pd(r, _mm256_mul_pd(d, d));
    }
    const int in = rem < 0 ? 0 : (rem > 4 ? 4 : rem);
    int mask = _mm256_movemask_pd(_mm256_cmp_pd(r, lim, _CMP_LT_OQ)) & ((1 << in) - 1);
    if (unsigned(k - j0) < 4u) mask &= ~(1 << (k - j0));
    const __m128i js = _mm_add_epi32(
        _mm_set1_epi32(j0), _mm_load_si128(reinterpret_cast<const __m128i*>(SPAN_PACK[mask])));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(b + m), js);
    m += __builtin_popcount(unsigned(mask));
}
template <int DD>
__attribute__((target("avx2"))) static int select_spans_avx2(const int* sl, const int* sn,
                                                             int nsp, const double* const* xs,
                                                             const double* xi, double rc2,
                                                             int k, int* b) {
    __m256d c[DD];
    for (int a = 0; a < DD; ++a) c[a] = _mm256_set1_pd(xi[a]);
    const __m256d lim = _mm256_set1_pd(rc2);
    int m = 0;
    for (int s = 0; s < nsp; ++s) {
        const int l = sl[s], n = sn[s];
        for (int t = 0; t < n; t += 4) span_block<DD>(xs, c, lim, k, l + t, n - t, b, m);
    }
    return m;
}

// the exact list's compaction, 4 candidates at a time: their positions loaded one by one
// into vectors, r^2, the compare's mask, and the kept slots and r^2 packed to the front by
// tables and stored 4 at a time (within the list's row: m <= p and p + 4 <= mc <= the
// row's length); the last mc % 4 one by one. PACK2 is PACK for the two 32-bit halves of a
// double.
alignas(32) static const int SPAN_PACK2[16][8] = {
    {0, 1, 0, 1, 0, 1, 0, 1}, {0, 1, 0, 1, 0, 1, 0, 1}, {2, 3, 0, 1, 0, 1, 0, 1},
    {0, 1, 2, 3, 0, 1, 0, 1}, {4, 5, 0, 1, 0, 1, 0, 1}, {0, 1, 4, 5, 0, 1, 0, 1},
    {2, 3, 4, 5, 0, 1, 0, 1}, {0, 1, 2, 3, 4, 5, 0, 1}, {6, 7, 0, 1, 0, 1, 0, 1},
    {0, 1, 6, 7, 0, 1, 0, 1}, {2, 3, 6, 7, 0, 1, 0, 1}, {0, 1, 2, 3, 6, 7, 0, 1},
    {4, 5, 6, 7, 0, 1, 0, 1}, {0, 1, 4, 5, 6, 7, 0, 1}, {2, 3, 4, 5, 6, 7, 0, 1},
    {0, 1, 2, 3, 4, 5, 6, 7}};
template <int DD>
__attribute__((target("avx2"))) static int select_list_avx2(const int* cj, int mc,
                                                            const double* const* xs,
                                                            const double* xi, double re2,
                                                            int* nj, double* nr2) {
    __m256d c[DD];
    for (int a = 0; a < DD; ++a) c[a] = _mm256_set1_pd(xi[a]);
    const __m256d lim = _mm256_set1_pd(re2);
    int m = 0, p = 0;
    for (; p + 4 <= mc; p += 4) {
        const int j0 = cj[p], j1 = cj[p + 1], j2 = cj[p + 2], j3 = cj[p + 3];
        __m256d d = _mm256_sub_pd(_mm256_set_pd(xs[0][j3], xs[0][j2], xs[0][j1], xs[0][j0]), c[0]);
        __m256d r = _mm256_mul_pd(d, d);
        for (int a = 1; a < DD; ++a) {
            d = _mm256_sub_pd(_mm256_set_pd(xs[a][j3], xs[a][j2], xs[a][j1], xs[a][j0]), c[a]);
            r = _mm256_add_pd(r, _mm256_mul_pd(d, d));
        }
        const int mask = _mm256_movemask_pd(_mm256_cmp_pd(r, lim, _CMP_LT_OQ));
        const __m128i jv = _mm_loadu_si128(reinterpret_cast<const __m128i*>(cj + p));
        const __m128i pj = _mm_castps_si128(_mm_permutevar_ps(
            _mm_castsi128_ps(jv), _mm_load_si128(reinterpret_cast<const __m128i*>(SPAN_PACK[mask]))));
        const __m256 pr = _mm256_permutevar8x32_ps(
            _mm256_castpd_ps(r), _mm256_load_si256(reinterpret_cast<const __m256i*>(SPAN_PACK2[mask])));
        _mm_storeu_si128(reinterpret_cast<__m128i*>(nj + m), pj);
        _mm256_storeu_pd(nr2 + m, _mm256_castps_pd(pr));
        m += __builtin_popcount(unsigned(mask));
    }
    return select_list_scalar<DD>(cj, p, mc, xs, xi, re2, nj, nr2, m);
}
#endif

// the padding select_spans may read past the last slot
constexpr int SPAN_PAD = 4;
// whether the AVX2 selections can run (double, an x86-64 GCC build, a CPU with AVX2)
template <typename T>
inline bool simd_available() {
#ifdef EMPS_SPANS_AVX2
    if constexpr (std::is_same<T, double>::value) return __builtin_cpu_supports("avx2");
#endif
    return false;
}
// avx: simd_available() and the option simd on
template <int DD, typename T>
inline int select_spans(bool avx, const int* sl, const int* sn, int nsp, const T* const* xs,
                        const T* xi, T rc2, int k, int* b) {
#ifdef EMPS_SPANS_AVX2
    if constexpr (std::is_same<T, double>::value)
        if (avx) return select_spans_avx2<DD>(sl, sn, nsp, xs, xi, rc2, k, b);
#endif
    return select_spans_scalar<DD>(sl, sn, nsp, xs, xi, rc2, k, b);
}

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

// the candidates cj[0, mc) with r^2 < re2 to x_i, in order, into nj with their r^2 in nr2;
// their count (the AVX2 path for double where the CPU has it: the same compare of the same
// r^2 bits, so the same lists)
template <int DD, typename T>
inline int select_list(bool avx, const int* cj, int mc, const T* const* xs, const T* xi, T re2,
                       int* nj, T* nr2) {
#ifdef EMPS_SPANS_AVX2
    if constexpr (std::is_same<T, double>::value)
        if (avx) return select_list_avx2<DD>(cj, mc, xs, xi, re2, nj, nr2);
#endif
    return select_list_scalar<DD>(cj, 0, mc, xs, xi, re2, nj, nr2, 0);
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
