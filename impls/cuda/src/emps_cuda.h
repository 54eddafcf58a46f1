// emps_cuda.h: the plain C++ interface between the pybind11 module (module.cpp,
// compiled by the host compiler) and the CUDA engines (emps_cuda.cu, nvcc).
// Scheme: docs/EMPS-SPEC.md section 2 (see emps_cuda.cu for the
// kernels and how each variant follows it). No CUDA type crosses this header.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>

namespace emps {

// Raised for every failed CUDA call or launch; the message carries the CUDA
// error name and string, the call and the source line.
struct CudaError : public std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct SimParams {
  int dim = 3;
  double l0 = 0, re = 0, n0 = 0, A1 = 0, A2 = 0, A3 = 0;
  double rho_fluid = 1000, rho_wall = 1000, dt = 0, restitution = 0.2, rlim = 0;
  bool viscosity = true, collision = true;
  double g[3] = {0, 0, 0};          // 3 components; 2D: (gx, 0, gz)
  double dmin[3] = {0, 0, 0};       // 2D: y component 0
  double dmax[3] = {0, 0, 0};
};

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
  int block = 128;                  // threads per block
  int device = 0;
};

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
};

std::unique_ptr<Engine> make_engine(const SimParams& p, const SimOptions& o);

// 0 and the reason when no device can be used
int device_count(std::string* reason);
std::map<std::string, std::string> device_info(int device);
// device-to-device cudaMemcpy of `bytes`, median of `reps`: bytes read + written per second
double d2d_bandwidth(size_t bytes, int reps, int device);

}  // namespace emps
