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

void get3(const py::dict& d, const char* key, double out[3], int dim) {
  auto v = d[key].cast<std::vector<double>>();
  if ((int)v.size() != dim) throw std::invalid_argument(std::string("emps_cuda: params.") + key + " must have dim components");
  if (dim == 3) { out[0] = v[0]; out[1] = v[1]; out[2] = v[2]; }
  else { out[0] = v[0]; out[1] = 0.0; out[2] = v[1]; }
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
        emps::SimParams sp;
        sp.dim = pd["dim"].cast<int>();
        if (sp.dim != 2 && sp.dim != 3) throw std::invalid_argument("emps_cuda: dim must be 2 or 3");
        sp.l0 = pd["l0"].cast<double>();
        sp.re = pd["re"].cast<double>();
        sp.n0 = pd["n0"].cast<double>();
        sp.A1 = pd["A1"].cast<double>();
        sp.A2 = pd["A2"].cast<double>();
        sp.A3 = pd["A3"].cast<double>();
        sp.rho_fluid = pd["rho_fluid"].cast<double>();
        sp.rho_wall = pd["rho_wall"].cast<double>();
        sp.dt = pd["dt"].cast<double>();
        sp.restitution = pd["restitution"].cast<double>();
        sp.rlim = pd["rlim"].cast<double>();
        sp.viscosity = pd["viscosity"].cast<bool>();
        sp.collision = pd["collision"].cast<bool>();
        get3(pd, "g", sp.g, sp.dim);
        get3(pd, "domain_min", sp.dmin, sp.dim);
        get3(pd, "domain_max", sp.dmax, sp.dim);
        {  // every parameter finite, lengths positive (the harness checks first)
          const double v[] = {sp.l0, sp.re, sp.n0, sp.A1, sp.A2, sp.A3, sp.rho_fluid, sp.rho_wall,
                              sp.dt, sp.restitution, sp.rlim};
          for (double x : v)
            if (!std::isfinite(x)) throw std::invalid_argument("emps_cuda: params must be finite");
          for (int a = 0; a < 3; ++a) {   // 2D sits in (x, 0, z): its y axis is flat
            if (!std::isfinite(sp.g[a]) || !std::isfinite(sp.dmin[a]) || !std::isfinite(sp.dmax[a]))
              throw std::invalid_argument("emps_cuda: g and the domain must be finite");
            if (!(sp.dim == 2 && a == 1) && !(sp.dmax[a] > sp.dmin[a]))
              throw std::invalid_argument("emps_cuda: the domain must not be empty");
          }
          if (!(sp.l0 > 0) || !(sp.re > 0) || !(sp.dt > 0))
            throw std::invalid_argument("emps_cuda: l0, re and dt must be > 0");
        }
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
