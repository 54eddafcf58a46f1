// module.cpp -- pybind11 bindings of emps_cpp: one Sim class for the four variants
// (cpp-classic: classic.cpp; openmp-classic: classic_omp.cpp; cpp: tuned_serial.cpp;
// openmp: tuned_omp.cpp), state kept
// in C++ between advance() calls (GIL released), float64 copies out, phase times,
// single kernels for the micro-benchmarks, build information.
// Scheme: docs/EMPS-SPEC.md section 2 (in the variant sources). Deviations: none here.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "build_info.hpp"
#include "emps_common.hpp"

namespace py = pybind11;
using namespace emps;

namespace {

ParamsC params_from(const py::dict& d) {
    ParamsC p;
    auto f = [&](const char* k) { return d[k].cast<double>(); };
    p.dim = d["dim"].cast<int>();
    p.l0 = f("l0");
    p.re = f("re");
    p.n0 = f("n0");
    p.lam = f("lam");
    p.A1 = f("A1");
    p.A2 = f("A2");
    p.A3 = f("A3");
    p.rho_fluid = f("rho_fluid");
    p.rho_wall = f("rho_wall");
    p.nu = f("nu");
    p.c = f("c");
    p.dt = f("dt");
    p.restitution = f("restitution");
    p.rlim = f("rlim");
    p.viscosity = d["viscosity"].cast<bool>();
    p.collision = d["collision"].cast<bool>();
    p.gravity = d["gravity"].cast<bool>();
    auto g = d["g"].cast<std::vector<double>>();
    auto lo = d["domain_min"].cast<std::vector<double>>();
    auto hi = d["domain_max"].cast<std::vector<double>>();
    if (p.dim != 2 && p.dim != 3) throw std::invalid_argument("dim: allowed 2, 3");
    if (int(g.size()) != p.dim || int(lo.size()) != p.dim || int(hi.size()) != p.dim)
        throw std::invalid_argument("g, domain_min, domain_max need dim components");
    for (int a = 0; a < p.dim; ++a) {
        p.g[a] = g[a];
        p.dmin[a] = lo[a];
        p.dmax[a] = hi[a];
    }
    check_params(p);
    return p;
}

bool have_openmp() {
#ifdef EMPS_HAVE_OPENMP
    return true;
#else
    return false;
#endif
}

struct Sim {
    std::unique_ptr<SimBase> impl;
    std::string variant, precision;
    int threads = 1;
    bool loaded = false;

    Sim(const std::string& v, const std::string& prec, const py::dict& params, int nthreads,
        const std::map<std::string, std::string>& opts)
        : variant(v), precision(prec), threads(nthreads) {
        ParamsC p = params_from(params);
        if (v == "cpp-classic") {
            impl = make_classic(p, prec);
            threads = 1;
        } else if (v == "cpp") {
            impl = make_tuned_serial(p, prec, opts);
            threads = 1;
        } else if (v == "openmp" || v == "openmp-classic") {
#ifdef EMPS_HAVE_OPENMP
            if (nthreads < 1) throw std::invalid_argument("threads: allowed >= 1");
            if (v == "openmp") impl = make_tuned_omp(p, prec, nthreads, opts);
            else impl = make_classic_omp(p, prec, nthreads);
#else
            throw std::runtime_error(v + ": emps_cpp was built without OpenMP (" +
                                     EMPS_OPENMP_REASON + ")");
#endif
        } else {
            throw std::invalid_argument("variant '" + v +
                                        "': allowed cpp-classic, openmp-classic, cpp, openmp");
        }
    }

    void load(py::array_t<double, py::array::c_style | py::array::forcecast> pos,
              py::array_t<double, py::array::c_style | py::array::forcecast> vel,
              py::array_t<double, py::array::c_style | py::array::forcecast> prs,
              py::array_t<int8_t, py::array::c_style | py::array::forcecast> typ) {
        const int d = impl->dim();
        const py::ssize_t n = typ.shape(0);
        if (pos.ndim() != 2 || pos.shape(0) != n || pos.shape(1) != d)
            throw std::invalid_argument("pos: need shape (N, dim)");
        if (vel.ndim() != 2 || vel.shape(0) != n || vel.shape(1) != d)
            throw std::invalid_argument("vel: need shape (N, dim)");
        if (prs.ndim() != 1 || prs.shape(0) != n) throw std::invalid_argument("prs: need shape (N,)");
        impl->load(pos.data(), vel.data(), prs.data(), typ.data(), int(n));
        loaded = true;
    }

    void need_loaded() const {
        if (!loaded) throw std::runtime_error("load() the state first");
    }

    void advance(long n) {
        need_loaded();
        if (n < 0) throw std::invalid_argument("advance: n >= 0");
        py::gil_scoped_release release;
        impl->advance(n);
    }

    py::tuple state() {
        need_loaded();
        const py::ssize_t n = impl->size(), d = impl->dim();
        py::array_t<double> pos({n, d}), vel({n, d}), prs(n);
        py::array_t<int8_t> typ(n);
        impl->get_state(pos.mutable_data(), vel.mutable_data(), prs.mutable_data(),
                        typ.mutable_data());
        return py::make_tuple(pos, vel, prs, typ);
    }

    py::dict phase_times() const {
        py::dict out;
        if (!impl) return out;
        const PhaseTimer& t = impl->timer();
        for (int p = 0; p < PH_COUNT; ++p) out[phase_name(p)] = t.acc[p];
        out["total"] = t.total;
        out["steps"] = t.steps;
        return out;
    }

    double kernel(const std::string& name, int reps) {
        need_loaded();
        py::gil_scoped_release release;
        return impl->kernel(name, reps);
    }

    py::dict info() const {
        py::dict out;
        out["variant"] = variant;
        out["precision"] = precision;
        out["threads"] = threads;
        out["compiler_id"] = EMPS_CXX_COMPILER_ID;
        out["compiler_version"] = EMPS_CXX_COMPILER_VERSION;
        out["compiler"] = std::string(EMPS_CXX_COMPILER_ID " " EMPS_CXX_COMPILER_VERSION " (") +
                          __VERSION__ + ")";
        out["flags"] = EMPS_CXX_FLAGS;
        out["build_type"] = EMPS_BUILD_TYPE;
#ifdef EMPS_HAVE_OPENMP
        out["openmp_version"] = openmp_version();
        out["openmp_flags"] = EMPS_OPENMP_FLAGS;
#else
        out["openmp_version"] = py::none();
#endif
        out["openmp_active"] = variant == "openmp";
        out["serial_phases"] = std::vector<std::string>{"neighbour_build"};
        if (impl) {
            for (auto& kv : impl->details()) out[kv.first.c_str()] = kv.second;
            out["memory_bytes"] = impl->memory_bytes();
            out["rebuilds"] = impl->rebuilds();
        }
        return out;
    }
};

}  // namespace

PYBIND11_MODULE(emps_cpp, m) {
    m.doc() = "EMPS solvers in C++17: cpp-classic / openmp-classic (the paper's loops, serial and "
              "OpenMP), cpp / openmp (tuned, serial and OpenMP)";
    m.attr("has_openmp") = have_openmp();
#ifdef EMPS_HAVE_OPENMP
    m.attr("openmp_version") = openmp_version();
    m.attr("openmp_reason") = py::none();
#else
    m.attr("openmp_version") = py::none();
    m.attr("openmp_reason") = EMPS_OPENMP_REASON;
#endif
    m.attr("compiler") = std::string(EMPS_CXX_COMPILER_ID " " EMPS_CXX_COMPILER_VERSION);
    m.attr("compiler_version_string") = __VERSION__;
    m.attr("flags") = EMPS_CXX_FLAGS;
    m.attr("variants") = std::vector<std::string>{"cpp-classic", "openmp-classic", "cpp", "openmp"};
    m.attr("kernels") = std::vector<std::string>{"neighbour_build", "viscosity", "pressure", "gradient",
                                                 "collision", "neighbour_list", "pressure_list"};
    py::class_<Sim>(m, "Sim")
        .def(py::init<const std::string&, const std::string&, const py::dict&, int,
                      const std::map<std::string, std::string>&>(),
             py::arg("variant"), py::arg("precision"), py::arg("params"), py::arg("threads") = 1,
             py::arg("options") = std::map<std::string, std::string>{})
        .def("load", &Sim::load, py::arg("pos"), py::arg("vel"), py::arg("prs"), py::arg("types"))
        .def("advance", &Sim::advance, py::arg("nsteps"))
        .def("state", &Sim::state, "(pos, vel, prs, types) float64 / int8 copies, harness order")
        .def("phase_times", &Sim::phase_times)
        .def("reset_phase_times", [](Sim& s) { s.impl->reset_timer(); })
        .def("kernel", &Sim::kernel, py::arg("name"), py::arg("reps") = 1,
             "run one kernel reps times on the current state (no time advance); seconds")
        .def("memory_bytes", [](const Sim& s) { return s.impl->memory_bytes(); })
        .def("info", &Sim::info)
        .def_property_readonly("n", [](const Sim& s) { return s.impl->size(); });
}
