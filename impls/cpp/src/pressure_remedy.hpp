// pressure_remedy.hpp -- the output-pressure remedy of the tuned solver `cpp` / `openmp`
// (option output_pressure = shepard; the default, paper, leaves step 8 as the spec has it).
// Each fluid particle's output pressure becomes the Shepard average (Shepard 1968, Proc.
// 23rd ACM National Conference: 517-524) of the step-8 pressures of itself and its
// non-ghost neighbours within re, fluid and wall, with Wendland C2 weights
// W(r) = (1 - r/re)^4 (1 + 4 r/re) (Wendland 1995, Adv. Comput. Math. 4: 389-396; the kernel
// filter SPH codes apply to the density: Colagrossi & Landrini 2003, J. Comput. Phys. 191:
// 448-475). Walls and ghosts keep theirs. Run once at the end of advance(), after step 8 of
// the last step: only the output changes (step 5 of the next step recomputes the pressure),
// so the flow is the paper's bit for bit. The oracle is impls/python/solver.py
// (shepard_pressure): the same sums, self first, then the neighbours with r < re.
// Deviations from docs/EMPS-SPEC.md: the output pressure with the option on (section 2,
// step 8), by design; none with it off.
#pragma once

#ifndef EMPS_TUNED_NS
#error "pressure_remedy.hpp is part of emps_tuned.hpp: include that instead"
#endif

#include <cmath>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

namespace emps {
namespace EMPS_TUNED_NS {

// the option's value: true for shepard, false for paper (the default)
inline bool shepard_output_option(const std::map<std::string, std::string>& opts) {
    auto it = opts.find("output_pressure");
    if (it == opts.end() || it->second == "paper") return false;
    if (it->second == "shepard") return true;
    throw std::invalid_argument("output_pressure: allowed paper, shepard (got '" + it->second + "')");
}

// fluid slots [nw, nw + nf) of the SoA arrays; cl_j / cl_cnt: the fluid candidate lists
// (stride ccap, valid at the current positions, self not in them; a ghost sits at +inf)
template <typename Real, int D>
void shepard_output_pressure(const std::vector<Real>* X, std::vector<Real>& Pr,
                             const std::vector<int8_t>& gh, const std::vector<int>& cl_j,
                             const std::vector<int>& cl_cnt, int ccap, int nw, int nf, Real re,
                             Real re2, int nth) {
    std::vector<Real> out(size_t(nf > 0 ? nf : 0));
    (void)nth;
    EMPS_PARALLEL {
        EMPS_FOR
        for (int q = 0; q < nf; ++q) {
            const int k = nw + q;
            if (gh[k]) {
                out[q] = Pr[k];
                continue;
            }
            Real xi[D];
            for (int a = 0; a < D; ++a) xi[a] = X[a][k];
            Real sw = 1, sp = Pr[k];   // W(0) = 1
            const int* cj = &cl_j[size_t(q) * ccap];
            const int mc = cl_cnt[q];
            for (int p = 0; p < mc; ++p) {
                const int j = cj[p];
                Real r2 = 0;
                for (int a = 0; a < D; ++a) {
                    const Real d = X[a][j] - xi[a];
                    r2 += d * d;
                }
                if (!(r2 < re2)) continue;
                const Real s = std::sqrt(r2) / re, u = Real(1) - s;
                const Real w = u * u * u * u * (Real(1) + Real(4) * s);
                sw += w;
                sp += w * Pr[j];
            }
            out[q] = sp / sw;
        }
        EMPS_FOR_STATIC
        for (int q = 0; q < nf; ++q) Pr[nw + q] = out[q];
    }
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
