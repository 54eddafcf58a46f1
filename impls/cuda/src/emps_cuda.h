// emps_cuda.h: the plain C++ interface between the pybind11 module (module.cpp,
// compiled by the host compiler) and the engines: the CUDA ones (emps_cuda.cu,
// engine_*.cu, nvcc) and the host launcher that runs the same kernel bodies on the CPU
// (host_engine.cpp, the system C++ compiler; module emps_cuda_host).
// Scheme: docs/EMPS-SPEC.md section 2 (see the engine files for how each variant follows
// it). No CUDA type crosses this header. Deviations: none here.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "../../cpp/src/emps_common.hpp"   // the parameter block shared with emps_cpp

namespace emps {

// Raised for every failed CUDA call or launch; the message carries the CUDA
// error name and string, the call and the source line.
struct CudaError : public std::runtime_error {
  using std::runtime_error::runtime_error;
};

// The parameter block is the one of the C++ family (emps_common.hpp, ParamsC): vectors
// with `dim` components, vertical last; the CUDA code embeds 2D as (x, 0, z) (embed3()).
using SimParams = ParamsC;

// component of axis a (0..2) of the 3D embedding of a dim-component vector (2D: y is 0)
inline double embed3(const std::array<double, 3>& v, int dim, int a) {
  if (dim == 3) return v[a];
  return a == 0 ? v[0] : (a == 2 ? v[1] : 0.0);
}

struct SimOptions {
  std::string variant = "cuda";     // "cuda" | "cuda-classic"
  bool f32 = false;
  bool deterministic = true;        // cuda: canonical order inside a cell (sorted by original id)
  int tpp = 0;                      // cuda: threads per particle (0: automatic)
  int cell_div = 0;                 // cuda: cells per influence radius (1 or 2; 0: automatic)
  double pad = 0.1;                 // cell width = re (1 + pad) / cell_div
  int chunk = 16;                   // cuda: steps per captured graph
  bool graph = true;                // cuda: capture the step loop in a CUDA graph
  bool conditional = true;          // cuda: rebuilds inside conditional graph nodes
  double skin = 0.0;                // cuda: Verlet skin in l0 (0: walk the cells at every use)
  int list_cap = 0;                 // cuda: candidate slots per particle (0: from the load)
  bool fluid_launch = true;         // cuda: K1 / K3 over the fluid list only
  int block = 128;                  // threads per block
  int device = 0;
  bool always_rebuild = false;      // host launcher only: rebuild at every check (tests)
};

// The option checks every engine applies (the registry in impls/__init__.py checks a
// run's options first; these defend the module when it is called directly).
inline void check_options(const SimOptions& o) {
  if (o.variant != "cuda" && o.variant != "cuda-classic")
    throw std::invalid_argument("emps_cuda: unknown variant '" + o.variant + "'; allowed: cuda, cuda-classic");
  if (o.block < 32 || o.block > 1024 || o.block % 32)
    throw std::invalid_argument("emps_cuda: block must be a multiple of 32 in [32, 1024]");
  if (!(o.tpp == 0 || o.tpp == 1 || o.tpp == 2 || o.tpp == 4 || o.tpp == 8 || o.tpp == 16 ||
        o.tpp == 32))
    throw std::invalid_argument("emps_cuda: tpp must be 0 (automatic), 1, 2, 4, 8, 16 or 32");
  if (o.cell_div < 0 || o.cell_div > 3)
    throw std::invalid_argument("emps_cuda: cell_div must be 0 (automatic), 1, 2 or 3");
  if (o.chunk < 1) throw std::invalid_argument("emps_cuda: chunk must be >= 1");
  if (!(o.pad > 0.0 && o.pad < 1.0)) throw std::invalid_argument("emps_cuda: pad must be in (0, 1)");
  if (!(o.skin >= 0.0 && o.skin <= 2.0)) throw std::invalid_argument("emps_cuda: skin must be in [0, 2] (l0)");
  if (o.list_cap < 0 || o.list_cap > 4096) throw std::invalid_argument("emps_cuda: list_cap must be in [0, 4096]");
}

// Threads per particle when the option leaves it open (tpp 0): small cases are
// latency-bound, so each particle is spread over more threads until about 250k threads
// are in flight (measured on an H200: dam_break_3d best at 16, MARIN 0.02 at 2, MARIN
// 0.01 at 1). Cells per padded radius when open (cell_div 0): 2 from 500k particles.
inline int auto_tpp(int n) {
  int t = 1;
  while (t < 32 && (long)n * t < 250000) t *= 2;
  return t;
}
inline int auto_cell_div(int n) { return n >= 500000 ? 2 : 1; }

class Engine {
 public:
  virtual ~Engine() = default;
  // arrays: pos/vel (n, 3) row-major float64, prs (n,), types (n,) int8
  virtual void load(int n, const double* pos, const double* vel, const double* prs,
                    const int8_t* types) = 0;
  virtual void prepare() = 0;
  virtual void advance(long nsteps) = 0;
  virtual void synchronize() = 0;
  virtual void get_state(double* pos, double* vel, double* prs, int8_t* types) = 0;
  virtual int size() const = 0;
  virtual std::map<std::string, std::string> info() = 0;
  // seconds of device time per kernel name, when profiling is on (classic only)
  virtual std::map<std::string, double> phase_times() { return {}; }
  // the host launcher only: every particle's neighbours as the kernels' walk finds them
  // now (original ids, sorted; CSR); false where not available
  virtual bool neighbours(std::vector<int>* /*off*/, std::vector<int>* /*ids*/) { return false; }
};

std::unique_ptr<Engine> make_engine(const SimParams& p, const SimOptions& o);
// the host launcher (host_engine.cpp): the same bodies, a C++ loop over the particles
std::unique_ptr<Engine> make_host_engine(const SimParams& p, const SimOptions& o);

// 0 and the reason when no device can be used
int device_count(std::string* reason);
std::map<std::string, std::string> device_info(int device);
// device-to-device cudaMemcpy of `bytes`, median of `reps`: bytes read + written per second
double d2d_bandwidth(size_t bytes, int reps, int device);

}  // namespace emps
