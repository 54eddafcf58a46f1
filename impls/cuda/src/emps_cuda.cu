// emps_cuda.cu: the entry points of module emps_cuda (variants `cuda-classic` and
// `cuda`): the engine factory (engine_classic.cu, engine_tuned.cu), device count and
// properties, and a device-to-device bandwidth probe. The kernels' per-particle bodies
// are in cuda_bodies.hpp (shared with the host launcher, host_engine.cpp), the kernels in
// kernels_tuned.cuh and kernels_classic.cuh.
// Scheme: docs/EMPS-SPEC.md section 2 (see the engine files for how each variant follows
// it). Deviations: none here.
#include <cuda_runtime.h>

#include <algorithm>
#include <vector>

#include "cuda_util.cuh"

namespace emps {

std::unique_ptr<Engine> make_engine(const SimParams& p, const SimOptions& o) {
  check_options(o);
  if (o.variant == "cuda-classic") return make_classic_engine(p, o);
  return make_tuned_engine(p, o);
}

int device_count(std::string* reason) {
  int n = 0;
  cudaError_t e = cudaGetDeviceCount(&n);
  if (e != cudaSuccess) {
    if (reason) *reason = std::string("cudaGetDeviceCount: ") + cudaGetErrorName(e) + ": " + cudaGetErrorString(e);
    cudaGetLastError();
    return 0;
  }
  if (n == 0 && reason) *reason = "cudaGetDeviceCount returned 0 devices";
  return n;
}

std::map<std::string, std::string> device_info(int device) {
  cudaDeviceProp pr;
  CK(cudaGetDeviceProperties(&pr, device));
  int drv = 0, rt = 0;
  CK(cudaDriverGetVersion(&drv));
  CK(cudaRuntimeGetVersion(&rt));
  std::map<std::string, std::string> m;
  m["name"] = pr.name;
  m["compute_capability"] = std::to_string(pr.major) + "." + std::to_string(pr.minor);
  m["multiprocessors"] = std::to_string(pr.multiProcessorCount);
  m["global_memory_bytes"] = std::to_string(pr.totalGlobalMem);
  m["l2_bytes"] = std::to_string(pr.l2CacheSize);
  m["memory_bus_bits"] = std::to_string(pr.memoryBusWidth);
  m["driver_version"] = std::to_string(drv);
  m["runtime_version"] = std::to_string(rt);
  m["compiler"] = compiler_string();
  return m;
}

double d2d_bandwidth(size_t bytes, int reps, int device) {
  CK(cudaSetDevice(device));
  void *a = nullptr, *b = nullptr;
  CK(cudaMalloc(&a, bytes));
  CK(cudaMalloc(&b, bytes));
  cudaEvent_t e0, e1;
  std::vector<float> ms;
  try {
    CK(cudaMemset(a, 1, bytes));
    CK(cudaMemset(b, 0, bytes));
    CK(cudaEventCreate(&e0));
    CK(cudaEventCreate(&e1));
    for (int w = 0; w < 3; ++w) CK(cudaMemcpy(b, a, bytes, cudaMemcpyDeviceToDevice));
    for (int r = 0; r < reps; ++r) {
      CK(cudaEventRecord(e0));
      CK(cudaMemcpyAsync(r % 2 ? a : b, r % 2 ? b : a, bytes, cudaMemcpyDeviceToDevice));
      CK(cudaEventRecord(e1));
      CK(cudaEventSynchronize(e1));
      float t = 0;
      CK(cudaEventElapsedTime(&t, e0, e1));
      ms.push_back(t);
    }
  } catch (...) {
    cudaFree(a); cudaFree(b);
    throw;
  }
  cudaEventDestroy(e0); cudaEventDestroy(e1);
  cudaFree(a); cudaFree(b);
  std::sort(ms.begin(), ms.end());
  const double med = ms[ms.size() / 2] * 1e-3;
  return 2.0 * double(bytes) / med;
}

}  // namespace emps
