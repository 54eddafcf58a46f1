// tuned_omp.cpp -- variant `openmp`: emps_tuned.hpp compiled with OpenMP, the particle
// loops parallel (num_threads per instance, schedule set at run time; the cell build
// stays serial and is timed as neighbour_build).
// Scheme: docs/EMPS-SPEC.md section 2 (see emps_tuned.hpp). Deviations: none.
#ifndef _OPENMP
#error "tuned_omp.cpp must be compiled with OpenMP"
#endif
#define EMPS_TUNED_NS tuned_omp
#include "emps_tuned.hpp"

namespace emps {
std::unique_ptr<SimBase> make_tuned_omp(const ParamsC& p, const std::string& precision, int threads,
                                        const std::map<std::string, std::string>& opts) {
    return tuned_omp::make(p, precision, threads, opts);
}
int openmp_version() { return _OPENMP; }
}  // namespace emps
