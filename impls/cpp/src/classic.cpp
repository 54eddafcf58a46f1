// classic.cpp -- variant `cpp-classic`: emps_classic.hpp compiled without OpenMP (the
// pragmas are inert): the serial port of the classic explicit-MPS sample code.
// Scheme: docs/EMPS-SPEC.md section 2 (see emps_classic.hpp for the deviations from the
// classic code; none from the spec).
#define EMPS_CLASSIC_NS classic_serial
#define EMPS_CLASSIC_OMP false
#include "emps_classic.hpp"

namespace emps {
std::unique_ptr<SimBase> make_classic(const ParamsC& p, const std::string& precision) {
    return classic_serial::make(p, precision, 1);
}
}  // namespace emps
