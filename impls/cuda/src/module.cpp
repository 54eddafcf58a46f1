// module.cpp: pybind11 bindings of the CUDA EMPS engines, compiled twice: into `emps_cuda`
// (the CUDA engines, engine_*.cu) and, with EMPS_CUDA_HOST defined, into `emps_cuda_host`
// (the host launcher, host_engine.cpp: the same kernel bodies in a CPU loop, for tests;
// it adds neighbours() and the option rebuild_every_step, and has no device functions).
// Scheme: docs/EMPS-SPEC.md section 2 (variants cuda-classic and cuda). This file only
// converts arrays and dicts; CUDA errors arrive as emps::CudaError and are raised in
// Python as <module>.CudaError (a RuntimeError) with the CUDA message.
// Deviations: none (2D arrays are padded to 3D with y = 0 here, and cut back on output).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <cstring>
#include <stdexcept>

#include "emps_cuda.h"

namespace py = pybind11;
using emps::Engine;

namespace {

template <class T> T get(const py::dict& d, const char* key, T dflt) {
  if (!d.contains(key)) return dflt;
  return d[key].cast<T>();
}

struct PyEngine {
  std::unique_ptr<Engine> eng;
  int dim = 3;
};

using Arr = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::vector<double> to3(const Arr& a, int n, int dim, const char* what) {
  if (a.ndim() != 2 || a.shape(0) != n || a.shape(1) != dim)
    throw std::invalid_argument(std::string("emps_cuda: ") + what + " must have shape (N, dim)");
  std::vector<double> out(3 * (size_t)n, 0.0);
  const double* p = a.data();
  for (int i = 0; i < n; ++i) {
    if (dim == 3) { out[3 * i] = p[3 * i]; out[3 * i + 1] = p[3 * i + 1]; out[3 * i + 2] = p[3 * i + 2]; }
    else { out[3 * i] = p[2 * i]; out[3 * i + 2] = p[2 * i + 1]; }
  }
  return out;
}

}  // namespace

#ifdef EMPS_CUDA_HOST
#define EMPS_PYMODULE emps_cuda_host
#define EMPS_MAKE_ENGINE emps::make_host_engine
#else
#define EMPS_PYMODULE emps_cuda
#define EMPS_MAKE_ENGINE emps::make_engine
#endif

PYBIND11_MODULE(EMPS_PYMODULE, m) {
#ifdef EMPS_CUDA_HOST
  m.doc() = "host launcher of the CUDA EMPS engines (cuda-classic, cuda): the kernels' bodies "
            "in a C++ loop over the particles, for checking them without a GPU; see impls/cuda";
#else
  m.doc() = "CUDA EMPS engines (cuda-classic, cuda); see impls/cuda";
#endif
  static py::exception<emps::CudaError> cuda_exc(m, "CudaError", PyExc_RuntimeError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const emps::CudaError& e) {
      py::set_error(cuda_exc, e.what());
    }
  });

#ifndef EMPS_CUDA_HOST
  m.def("device_count", []() {
    std::string reason;
    int n = emps::device_count(&reason);
    return py::make_tuple(n, reason);
  }, "(count, reason): number of CUDA devices, and why none when 0");
  m.def("device_info", &emps::device_info, py::arg("device") = 0);
  m.def("d2d_bandwidth", &emps::d2d_bandwidth, py::arg("bytes"), py::arg("reps") = 20,
        py::arg("device") = 0, py::call_guard<py::gil_scoped_release>(),
        "device-to-device cudaMemcpy, bytes read + written per second (median)");
#endif

  py::class_<PyEngine>(m, "Engine")
      .def(py::init([](const py::dict& pd, const py::dict& od) {
        // the parameter block and guard of the C++ family (emps_common.hpp): one struct,
        // one set of checks (every value finite, lengths positive, a non-empty domain)
        emps::SimParams sp;
        sp.dim = pd["dim"].cast<int>();
        if (sp.dim != 2 && sp.dim != 3) throw std::invalid_argument("emps_cuda: dim must be 2 or 3");
        for (auto kv : {std::make_pair("l0", &sp.l0), std::make_pair("re", &sp.re),
                        std::make_pair("n0", &sp.n0), std::make_pair("A1", &sp.A1),
                        std::make_pair("A2", &sp.A2), std::make_pair("A3", &sp.A3),
                        std::make_pair("rho_fluid", &sp.rho_fluid), std::make_pair("rho_wall", &sp.rho_wall),
                        std::make_pair("dt", &sp.dt), std::make_pair("restitution", &sp.restitution),
                        std::make_pair("rlim", &sp.rlim)})
          *kv.second = pd[kv.first].cast<double>();
        sp.viscosity = pd["viscosity"].cast<bool>();
        sp.collision = pd["collision"].cast<bool>();
        for (auto kv : {std::make_pair("g", &sp.g), std::make_pair("domain_min", &sp.dmin),
                        std::make_pair("domain_max", &sp.dmax)}) {
          auto v = pd[kv.first].cast<std::vector<double>>();
          if ((int)v.size() != sp.dim)
            throw std::invalid_argument(std::string("emps_cuda: params.") + kv.first + " must have dim components");
          for (int a = 0; a < sp.dim; ++a) (*kv.second)[a] = v[a];
        }
        emps::check_params(sp);
        emps::SimOptions so;
        so.variant = get<std::string>(od, "variant", so.variant);
        so.f32 = get<std::string>(od, "precision", "f64") == "f32";
        so.deterministic = get<bool>(od, "deterministic", so.deterministic);
        so.tpp = get<int>(od, "tpp", so.tpp);
        so.cell_div = get<int>(od, "cell_div", so.cell_div);
        so.pad = get<double>(od, "pad", so.pad);
        so.chunk = get<int>(od, "chunk", so.chunk);
        so.graph = get<bool>(od, "graph", so.graph);
        so.conditional = get<bool>(od, "conditional", so.conditional);
        so.block = get<int>(od, "block", so.block);
        so.skin = get<double>(od, "skin", so.skin);
        so.list_cap = get<int>(od, "list_cap", so.list_cap);
        so.fluid_launch = get<bool>(od, "fluid_launch", so.fluid_launch);
        so.device = get<int>(od, "device", so.device);
#ifdef EMPS_CUDA_HOST
        so.always_rebuild = get<bool>(od, "rebuild_every_step", so.always_rebuild);
#endif
        auto pe = new PyEngine();
        pe->dim = sp.dim;
        pe->eng = EMPS_MAKE_ENGINE(sp, so);
        return pe;
      }), py::arg("params"), py::arg("options"))
      .def("load", [](PyEngine& self, const Arr& pos, const Arr& vel, const Arr& prs,
                      py::array_t<int8_t, py::array::c_style | py::array::forcecast> types) {
        const int n = (int)types.size();
        auto p3 = to3(pos, n, self.dim, "pos");
        auto v3 = to3(vel, n, self.dim, "vel");
        if (prs.size() != n) throw std::invalid_argument("emps_cuda: prs must have shape (N,)");
        std::vector<double> pr(prs.data(), prs.data() + n);
        std::vector<int8_t> ty(types.data(), types.data() + n);
        py::gil_scoped_release nogil;
        self.eng->load(n, p3.data(), v3.data(), pr.data(), ty.data());
      })
      .def("prepare", [](PyEngine& self) { py::gil_scoped_release g; self.eng->prepare(); })
      .def("advance", [](PyEngine& self, long n) { py::gil_scoped_release g; self.eng->advance(n); })
      .def("synchronize", [](PyEngine& self) { py::gil_scoped_release g; self.eng->synchronize(); })
      .def("state", [](PyEngine& self) {
        const int n = self.eng->size(), dim = self.dim;
        std::vector<double> p3(3 * (size_t)n), v3(3 * (size_t)n), pr(n);
        std::vector<int8_t> ty(n);
        {
          py::gil_scoped_release g;
          self.eng->get_state(p3.data(), v3.data(), pr.data(), ty.data());
        }
        py::array_t<double> pos({(py::ssize_t)n, (py::ssize_t)dim}), vel({(py::ssize_t)n, (py::ssize_t)dim});
        py::array_t<double> prs(n);
        py::array_t<int8_t> types(n);
        double *pp = pos.mutable_data(), *vp = vel.mutable_data();
        for (int i = 0; i < n; ++i) {
          if (dim == 3) {
            for (int a = 0; a < 3; ++a) { pp[3 * i + a] = p3[3 * i + a]; vp[3 * i + a] = v3[3 * i + a]; }
          } else {
            pp[2 * i] = p3[3 * i]; pp[2 * i + 1] = p3[3 * i + 2];
            vp[2 * i] = v3[3 * i]; vp[2 * i + 1] = v3[3 * i + 2];
          }
        }
        std::memcpy(prs.mutable_data(), pr.data(), n * sizeof(double));
        std::memcpy(types.mutable_data(), ty.data(), n);
        return py::make_tuple(pos, vel, prs, types);
      })
      .def("info", [](PyEngine& self) { return self.eng->info(); })
      .def("neighbours", [](PyEngine& self) {
        std::vector<int> off, ids;
        if (!self.eng->neighbours(&off, &ids))
          throw std::runtime_error("neighbours(): only the host launcher (emps_cuda_host) has it");
        return py::make_tuple(py::array_t<int>(off.size(), off.data()), py::array_t<int>(ids.size(), ids.data()));
      }, "(offsets, ids): every particle's neighbours as the kernels' walk finds them now (original ids)")
      .def_property_readonly("size", [](PyEngine& self) { return self.eng->size(); });
}
