// emps_common.hpp -- shared pieces of the C++ EMPS module `emps_cpp`: the parameter
// block, the solver interface every variant implements (cpp-classic, cpp, openmp),
// and the phase timer used for phase_times() / the Amdahl fraction.
// Scheme: docs/EMPS-SPEC.md section 2 (nothing numerical lives here).
// Deviations: none.
#pragma once

#include <array>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <map>
#include <stdexcept>
#include <memory>
#include <string>
#include <vector>

namespace emps {

constexpr int8_t FLUID = 0, WALL = 1, GHOST = -1;

// Everything the scheme needs (impls/base.py Params), SI units. Vectors hold `dim`
// components, vertical last (2D: x, z).
struct ParamsC {
    int dim = 3;
    double l0 = 0, re = 0, n0 = 0, lam = 0, A1 = 0, A2 = 0, A3 = 0;
    double rho_fluid = 1000, rho_wall = 1000, nu = 0, c = 0;
    std::array<double, 3> g{0, 0, 0};
    double dt = 0, restitution = 0, rlim = 0;
    bool viscosity = true, collision = true, gravity = true;
    std::array<double, 3> dmin{0, 0, 0}, dmax{0, 0, 0};
};

// The native layer defends itself (the harness checks first): every parameter finite, the
// lengths positive, and a cell grid whose count fits an int with room to spare.
// The balanced skin of the Verlet lists (the adaptive skin's rule when its cost option is
// set): with displacement rate v (d1 + d2 per step, m) the lists last s / v steps; a step
// runs two exact-list passes over the candidates, a rebuild costs `cost` such passes, and
// the candidates grow as (re + s)^d. The cost per step, (re + s)^d (2 + cost v / s), is
// least where 2d s^2 + (d - 1) cost v s - cost v re = 0; that root is returned (m).
inline double balanced_skin(double v, double cost, double re, int d) {
    const double b = cost * v;
    if (!(b > 0)) return 0.0;
    const double p = (d - 1) * b;
    return (std::sqrt(p * p + 8.0 * d * b * re) - p) / (4.0 * d);
}

inline void check_params(const ParamsC& p) {
    const double v[] = {p.l0, p.re, p.n0, p.lam, p.A1, p.A2, p.A3, p.rho_fluid, p.rho_wall,
                        p.nu, p.c, p.dt, p.restitution, p.rlim, p.g[0], p.g[1], p.g[2],
                        p.dmin[0], p.dmin[1], p.dmin[2], p.dmax[0], p.dmax[1], p.dmax[2]};
    for (double x : v)
        if (!std::isfinite(x)) throw std::invalid_argument("params: every value must be finite");
    if (!(p.l0 > 0) || !(p.re > 0) || !(p.dt > 0))
        throw std::invalid_argument("params: l0, re and dt must be > 0");
    for (int a = 0; a < p.dim; ++a)
        if (!(p.dmax[a] > p.dmin[a])) throw std::invalid_argument("params: empty domain");
}

// Cells per axis (as doubles, before any int conversion); throws when their product or
// any one of them would not fit comfortably in an int.
inline void check_cell_count(const double* per_axis, int d, const char* what) {
    double total = 1.0;
    for (int a = 0; a < d; ++a) {
        if (!std::isfinite(per_axis[a]) || per_axis[a] < 1 || per_axis[a] > 1.0e9)
            throw std::length_error(std::string(what) + ": cell count per axis out of range");
        total *= per_axis[a];
    }
    if (total > 1.0e9)
        throw std::length_error(std::string(what) + ": " + std::to_string(total) +
                                " cells, more than the limit of 1e9");
}

// Phases timed inside advance(); cumulative seconds since load().
enum Phase {
    PH_NB_BUILD = 0,   // cell / bucket build (counting sort; serial in the classic variants)
    PH_NB_LIST,        // exact neighbour lists (r < re) from the candidate lists (cpp/openmp)
    PH_VERLET,         // candidate (Verlet) lists within re + skin, at a rebuild (cpp/openmp)
    PH_VISC,           // viscosity + gravity
    PH_MOVE,           // predictor, corrector, domain checks
    PH_COLL,           // collision
    PH_PRES,           // pressure (steps 5 and 8)
    PH_GRAD,           // pressure gradient
    PH_OTHER,          // ghost bookkeeping, displacement checks
    PH_COUNT
};
inline const char* phase_name(int p) {
    static const char* names[PH_COUNT] = {"neighbour_build", "neighbour_list", "verlet_build",
                                          "viscosity", "move",
                                          "collision", "pressure", "gradient", "other"};
    return names[p];
}

struct PhaseTimer {
    using clock = std::chrono::steady_clock;
    double acc[PH_COUNT] = {};
    double total = 0;        // seconds inside advance()
    long steps = 0;
    clock::time_point t0;
    void reset() {
        for (double& a : acc) a = 0;
        total = 0;
        steps = 0;
    }
    void start() { t0 = clock::now(); }
    // add the time since the last start()/lap() to phase p, and restart
    void lap(int p) {
        auto t1 = clock::now();
        acc[p] += std::chrono::duration<double>(t1 - t0).count();
        t0 = t1;
    }
};

// The interface the pybind11 module exposes (one object per solver instance).
class SimBase {
public:
    virtual ~SimBase() = default;
    virtual void load(const double* pos, const double* vel, const double* prs, const int8_t* typ,
                      int n) = 0;
    virtual void advance(long nsteps) = 0;
    // float64 copies in the harness's particle order
    virtual void get_state(double* pos, double* vel, double* prs, int8_t* typ) = 0;
    virtual int size() const = 0;
    virtual int dim() const = 0;
    virtual const PhaseTimer& timer() const = 0;
    virtual void reset_timer() = 0;
    // run one kernel `reps` times on the current state (micro-benchmarks); returns
    // seconds. Kernels: neighbour_build, viscosity, pressure, gradient (+ variant extras).
    // None of them advances time; `pressure` recomputes p from the current positions
    // (as step 8 does), the others write scratch only.
    virtual double kernel(const std::string& name, int reps) = 0;
    virtual std::size_t memory_bytes() const = 0;
    virtual std::map<std::string, std::string> details() const = 0;
    virtual long rebuilds() const = 0;   // cell/bucket builds so far
};

// vector bytes helper
template <class V>
inline std::size_t vbytes(const V& v) {
    return v.capacity() * sizeof(typename V::value_type);
}

std::unique_ptr<SimBase> make_classic(const ParamsC& p, const std::string& precision);
std::unique_ptr<SimBase> make_classic_omp(const ParamsC& p, const std::string& precision,
                                          int threads);
std::unique_ptr<SimBase> make_tuned_serial(const ParamsC& p, const std::string& precision,
                                           const std::map<std::string, std::string>& opts);
#ifdef EMPS_HAVE_OPENMP
std::unique_ptr<SimBase> make_tuned_omp(const ParamsC& p, const std::string& precision, int threads,
                                        const std::map<std::string, std::string>& opts);
int openmp_version();
#endif

}  // namespace emps
