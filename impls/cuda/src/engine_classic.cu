// engine_classic.cu: ClassicEngine, the host side of `cuda-classic` (module emps_cuda):
// device arrays as the paper's CUDA code (xyz interleaved), one kernel per stage
// (kernels_classic.cuh) launched from the host every step, linked-list buckets of width
// re (1 + pad) rebuilt only when a particle moved more than the padding since the build
// (device-side flag latched by k_latch, no host round trip), so the search stays exact.
// Scheme: docs/EMPS-SPEC.md section 2, steps 1-8 in order: viscosity + gravity;
// predictor + domain check; collision (new velocities from old ones, copied back
// together); pressure of every non-ghost; gradient with p_hat = min(p_i, p_j); corrector
// + domain check; pressure again. Deviations: none in the arithmetic beyond FMA
// contraction; neighbour sums in bucket-link order (atomicExch: run to run it varies),
// which moves results by rounding only.
#include <cuda_runtime.h>

#include <cstring>
#include <type_traits>
#include <vector>

#include "cuda_util.cuh"
#include "kernels_classic.cuh"

namespace emps {

template <class T> class ClassicEngine : public Engine {
 public:
  ClassicEngine(const SimParams& sp, const SimOptions& op) : sp_(sp), op_(op) {
    CK(cudaSetDevice(op.device));
    P_ = make_dp<T>(sp, sp.re * (1.0 + op.pad), 1);
    CK(cudaStreamCreateWithFlags(&s_, cudaStreamNonBlocking));
  }
  ~ClassicEngine() override {
    mem_.release();
    if (s_) cudaStreamDestroy(s_);
  }
  void load(int n, const double* pos, const double* vel, const double* prs,
            const int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    mem_.release();
    n_ = n;
    const size_t n3 = 3 * (size_t)n;
    pos_ = mem_.alloc<T>(n3); vel_ = mem_.alloc<T>(n3); vel2_ = mem_.alloc<T>(n3); acc_ = mem_.alloc<T>(n3);
    xb_ = mem_.alloc<T>(n3); prs_ = mem_.alloc<T>(n); typ_ = mem_.alloc<int8_t>(n);
    nxt_ = mem_.alloc<int>(n); bfst_ = mem_.alloc<int>(P_.ncell); flags_ = mem_.alloc<int>(3);
    std::vector<T> h(n3);
    for (size_t k = 0; k < n3; ++k) h[k] = T(pos[k]);
    CK(cudaMemcpyAsync(pos_, h.data(), n3 * sizeof(T), cudaMemcpyHostToDevice, s_));
    CK(cudaStreamSynchronize(s_));  // h is reused below
    for (size_t k = 0; k < n3; ++k) h[k] = T(vel[k]);
    CK(cudaMemcpyAsync(vel_, h.data(), n3 * sizeof(T), cudaMemcpyHostToDevice, s_));
    std::vector<T> hp(n);
    for (int k = 0; k < n; ++k) hp[k] = T(prs[k]);
    CK(cudaMemcpyAsync(prs_, hp.data(), n * sizeof(T), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(typ_, types, n, cudaMemcpyHostToDevice, s_));
    CK(cudaMemsetAsync(acc_, 0, n3 * sizeof(T), s_));
    CK(cudaMemsetAsync(vel2_, 0, n3 * sizeof(T), s_));
    const int init[3] = {0, 1, 0};  // flag, active (build now), rebuild count
    CK(cudaMemcpyAsync(flags_, init, sizeof init, cudaMemcpyHostToDevice, s_));
    rebuild();  // same stream as the uploads
    CK(cudaStreamSynchronize(s_));
  }
  void prepare() override { CK(cudaStreamSynchronize(s_)); }
  void advance(long nsteps) override {
    const int B = op_.block, G = nblocks(n_, B);
    for (long st = 0; st < nsteps; ++st) {
      c_visc<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, vel_, typ_, acc_, n_); CKL("c_visc");
      c_pred<T><<<G, B, 0, s_>>>(P_, pos_, vel_, prs_, typ_, acc_, xb_, flags_, n_); CKL("c_pred");
      latch_and_rebuild();
      if (sp_.collision) {
        c_coll<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, vel_, typ_, vel2_, n_); CKL("c_coll");
        c_copy<T><<<nblocks(3L * n_, B), B, 0, s_>>>(vel_, vel2_, 3 * n_); CKL("c_copy");
      }
      c_pres<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, typ_, prs_, n_); CKL("c_pres");
      c_grad<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, typ_, prs_, acc_, n_); CKL("c_grad");
      c_corr<T><<<G, B, 0, s_>>>(P_, pos_, vel_, prs_, typ_, acc_, xb_, flags_, n_); CKL("c_corr");
      latch_and_rebuild();
      c_pres<T><<<G, B, 0, s_>>>(P_, bfst_, nxt_, pos_, typ_, prs_, n_); CKL("c_pres");
    }
    steps_ += nsteps;
  }
  void synchronize() override { CK(cudaStreamSynchronize(s_)); }
  void get_state(double* pos, double* vel, double* prs, int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    const size_t n3 = 3 * (size_t)n_;
    std::vector<T> h(n3);
    CK(cudaMemcpyAsync(h.data(), pos_, n3 * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    for (size_t k = 0; k < n3; ++k) pos[k] = double(h[k]);
    CK(cudaMemcpyAsync(h.data(), vel_, n3 * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    for (size_t k = 0; k < n3; ++k) vel[k] = double(h[k]);
    std::vector<T> hp(n_);
    CK(cudaMemcpyAsync(hp.data(), prs_, n_ * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(types, typ_, n_, cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    for (int k = 0; k < n_; ++k) prs[k] = double(hp[k]);
  }
  int size() const override { return n_; }
  std::map<std::string, std::string> info() override {
    int fl[3] = {0, 0, 0};
    if (flags_) { CK(cudaStreamSynchronize(s_)); CK(cudaMemcpyAsync(fl, flags_, sizeof fl, cudaMemcpyDeviceToHost, s_)); CK(cudaStreamSynchronize(s_)); }
    std::map<std::string, std::string> m;
    m["variant"] = "cuda-classic";
    m["precision"] = std::is_same<T, double>::value ? "f64" : "f32";
    m["compiler"] = compiler_string();
    m["search"] = "linked-list buckets (bfst/nxt, atomicExch), 3x3x3 buckets";
    m["bucket_width_m"] = std::to_string(double(P_.h));
    m["buckets"] = std::to_string(P_.nb[0]) + "x" + std::to_string(P_.nb[1]) + "x" + std::to_string(P_.nb[2]);
    m["rebuilds"] = std::to_string(fl[2]);
    m["steps"] = std::to_string(steps_);
    m["block"] = std::to_string(op_.block);
    m["launch"] = "one kernel per stage, host loop, no graph";
    m["deterministic"] = "no (atomicExch bucket order)";
    return m;
  }

 private:
  void rebuild() {
    const int B = op_.block;
    const int* act = flags_ + 1;
    c_clear<<<nblocks(P_.ncell, B), B, 0, s_>>>(bfst_, P_.ncell, act); CKL("c_clear");
    c_insert<T><<<nblocks(n_, B), B, 0, s_>>>(P_, pos_, typ_, bfst_, nxt_, xb_, n_, act); CKL("c_insert");
  }
  void latch_and_rebuild() {
    k_latch<<<1, 1, 0, s_>>>(flags_, flags_ + 1, flags_ + 2); CKL("k_latch");
    rebuild();
  }
  SimParams sp_; SimOptions op_; DP<T> P_;
  cudaStream_t s_ = nullptr;
  DevFree mem_;
  int n_ = 0; long steps_ = 0;
  T *pos_ = nullptr, *vel_ = nullptr, *vel2_ = nullptr, *acc_ = nullptr, *xb_ = nullptr, *prs_ = nullptr;
  int8_t* typ_ = nullptr;
  int *nxt_ = nullptr, *bfst_ = nullptr, *flags_ = nullptr;
};

std::unique_ptr<Engine> make_classic_engine(const SimParams& p, const SimOptions& o) {
  if (o.f32) return std::unique_ptr<Engine>(new ClassicEngine<float>(p, o));
  return std::unique_ptr<Engine>(new ClassicEngine<double>(p, o));
}

}  // namespace emps
