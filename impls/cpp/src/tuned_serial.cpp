// tuned_serial.cpp -- variant `cpp`: emps_tuned.hpp compiled without OpenMP (its
// pragmas are inert here), so the serial build runs exactly the openmp source.
// Scheme: docs/EMPS-SPEC.md section 2 (see emps_tuned.hpp). Deviations: none.
#ifdef _OPENMP
#error "tuned_serial.cpp must be compiled without OpenMP"
#endif
#define EMPS_TUNED_NS tuned_serial
#include "emps_tuned.hpp"

namespace emps {
std::unique_ptr<SimBase> make_tuned_serial(const ParamsC& p, const std::string& precision,
                                           const std::map<std::string, std::string>& opts) {
    return tuned_serial::make(p, precision, 1, opts);
}
}  // namespace emps
