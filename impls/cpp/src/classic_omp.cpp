// classic_omp.cpp -- variant `openmp-classic`: emps_classic.hpp compiled with OpenMP,
// the paper's OpenMP code: every particle loop `omp parallel for` (num_threads per
// instance, schedule static), the linked-list bucket build serial.
// Scheme: docs/EMPS-SPEC.md section 2 (see emps_classic.hpp). Deviations from the spec: none.
#ifndef _OPENMP
#error "classic_omp.cpp must be compiled with OpenMP"
#endif
#define EMPS_CLASSIC_NS classic_omp
#define EMPS_CLASSIC_OMP true
#include "emps_classic.hpp"

namespace emps {
std::unique_ptr<SimBase> make_classic_omp(const ParamsC& p, const std::string& precision,
                                          int threads) {
    return classic_omp::make(p, precision, threads);
}
}  // namespace emps
