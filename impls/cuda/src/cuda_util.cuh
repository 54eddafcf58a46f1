// cuda_util.cuh: the CUDA runtime helpers shared by the engines (engine_tuned.cu,
// engine_classic.cu, emps_cuda.cu): error checks that raise CudaError with the CUDA
// message, the engines' device allocations, the launch grid and the compiler string.
// Scheme: nothing numerical here. Deviations: none.
#pragma once

#include <cuda_runtime.h>

#include <algorithm>
#include <sstream>
#include <string>
#include <vector>

#include "emps_cuda.h"

namespace emps {

inline void check_cuda(cudaError_t e, const char* what, const char* file, int line) {
  if (e != cudaSuccess) {
    std::ostringstream s;
    s << "CUDA error " << cudaGetErrorName(e) << ": " << cudaGetErrorString(e) << " (" << what
      << " at " << file << ":" << line << ")";
    throw CudaError(s.str());
  }
}
#define CK(call) check_cuda((call), #call, __FILE__, __LINE__)
#define CKL(name) check_cuda(cudaGetLastError(), "launch of " name, __FILE__, __LINE__)

// Device allocations of one engine; freed together (destructors cannot throw, so
// cudaFree's status is not checked there).
struct DevFree {
  std::vector<void*> ptrs;
  template <class T> T* alloc(size_t count) {
    void* p = nullptr;
    CK(cudaMalloc(&p, std::max<size_t>(count, 1) * sizeof(T)));
    ptrs.push_back(p);
    return static_cast<T*>(p);
  }
  void release() {
    for (void* p : ptrs) cudaFree(p);
    ptrs.clear();
  }
};

inline std::string compiler_string() {
  std::ostringstream s;
  s << "nvcc " << __CUDACC_VER_MAJOR__ << "." << __CUDACC_VER_MINOR__ << "." << __CUDACC_VER_BUILD__;
  return s.str();
}

inline int nblocks(long work, int block) { return (int)((work + block - 1) / block); }

// the engines, one translation unit each
std::unique_ptr<Engine> make_classic_engine(const SimParams& p, const SimOptions& o);
std::unique_ptr<Engine> make_tuned_engine(const SimParams& p, const SimOptions& o);

}  // namespace emps
