// engine_tuned.cu: TunedEngine, the host side of `cuda` (module emps_cuda).
// Particles sorted by cell (counting sort: atomic histogram, one-block scan, scatter; in
// deterministic mode each cell's run is then ordered by original index, so the layout is
// a function of the positions alone), cell start array (end = next start); cells of
// width re (1 + pad) / div searched +-div, each row of cells one contiguous range. With a
// skin (option skin, in l0): Verlet candidate lists built at each rebuild from the cells
// (cells then at least (re + skin) / div wide), read at every use with the exact r < re
// test; rebuilt when a fluid particle moved more than skin / 2 (cuda_bodies.hpp says why
// this bounds cpp's rule). Without: the padded-cell rule (rebuild when a particle moved
// more than the padding). The fluid list (a scan at the rebuild) is what K1 and K3 launch
// over (option fluid_launch). Stages fused where the data allow (kernels_tuned.cuh):
// viscosity + predictor (K1), collision + pressure (K2, they read the same positions),
// gradient + corrector (K3); the end-of-step pressure (K4) once at the end of advance(),
// since the next step's K2 recomputes it before any use (spec step 8 is an output). K1
// and K3 latch the rebuild themselves: it runs inside a conditional graph node (CUDA >=
// 12.4) whose value they set, or, as a fallback, as flag-gated kernels. TPP threads
// cooperate on one particle (fixed-order shuffle reduction). State stays on the device;
// the step loop is captured in a CUDA graph and replayed. Positions are returned in
// original order.
// Scheme: docs/EMPS-SPEC.md section 2. Deviations: none in the arithmetic (IEEE sqrt and
// division, no fast math; nvcc may contract a*b+c into FMA, rounding only); the
// neighbour sums run in cell (or list) order, not the reference's (rounding-level
// differences); step 8's pressure at the end of each advance() call (the same values at
// every output).
#include <cuda_runtime.h>

#include <algorithm>
#include <cstring>
#include <type_traits>
#include <vector>

#include "cuda_util.cuh"
#include "kernels_tuned.cuh"

namespace emps {

#define EMPS_TPP_DISPATCH(tpp, ...)                                  \
  switch (tpp) {                                                     \
    case 1: { constexpr int TP = 1; __VA_ARGS__; } break;            \
    case 2: { constexpr int TP = 2; __VA_ARGS__; } break;            \
    case 4: { constexpr int TP = 4; __VA_ARGS__; } break;            \
    case 8: { constexpr int TP = 8; __VA_ARGS__; } break;            \
    case 16: { constexpr int TP = 16; __VA_ARGS__; } break;          \
    case 32: { constexpr int TP = 32; __VA_ARGS__; } break;          \
    default: throw std::invalid_argument("emps_cuda: tpp must be 1, 2, 4, 8, 16 or 32"); \
  }

template <class T> class TunedEngine : public Engine {
 public:
  TunedEngine(const SimParams& sp, const SimOptions& op) : sp_(sp), op_(op) {
    CK(cudaSetDevice(op.device));
    set_div(op.cell_div > 0 ? op.cell_div : 1);
    CK(cudaStreamCreateWithFlags(&s_, cudaStreamNonBlocking));
    CK(cudaStreamCreateWithFlags(&s2_, cudaStreamNonBlocking));
  }
  ~TunedEngine() override {
    destroy_graphs();
    mem_.release();
    if (s_) cudaStreamDestroy(s_);
    if (s2_) cudaStreamDestroy(s2_);
  }
  void load(int n, const double* pos, const double* vel, const double* prs,
            const int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    destroy_graphs();
    mem_.release();
    n_ = n;
    tpp_ = op_.tpp > 0 ? op_.tpp : auto_tpp(n);
    if (op_.cell_div == 0) set_div(auto_cell_div(n));  // measured: 2 pays at 1M particles
    Pa_ = mem_.alloc<V4<T>>(n); Pb_ = mem_.alloc<V4<T>>(n); Va_ = mem_.alloc<V4<T>>(n); Vb_ = mem_.alloc<V4<T>>(n);
    Pbuild_ = mem_.alloc<V4<T>>(n); tP_ = mem_.alloc<V4<T>>(n); tV_ = mem_.alloc<V4<T>>(n);
    prs_ = mem_.alloc<T>(n); tp_ = mem_.alloc<T>(n);
    orig_ = mem_.alloc<int>(n); to_ = mem_.alloc<int>(n); cell_ = mem_.alloc<int>(n); rank_ = mem_.alloc<int>(n);
    perm_ = mem_.alloc<int>(n); cnt_ = mem_.alloc<int>(P_.ncell + 1); cs_ = mem_.alloc<int>(P_.ncell + 2);
    flags_ = mem_.alloc<int>(3);
    ff_ = mem_.alloc<int>(n); fst_ = mem_.alloc<int>(n + 1); fidx_ = mem_.alloc<int>(n);
    nf0_ = 0;
    for (int i = 0; i < n; ++i) nf0_ += types[i] == FLUID;
    L_ = CL{};
    if (P_.lists) L_.cnt = mem_.alloc<int>(n);
    std::vector<V4<T>> hp(n), hv(n);
    std::vector<T> hpr(n);
    std::vector<int> ho(n);
    for (int i = 0; i < n; ++i) {
      hp[i] = V4<T>{T(pos[3 * i]), T(pos[3 * i + 1]), T(pos[3 * i + 2]), T(types[i])};
      hv[i] = V4<T>{T(vel[3 * i]), T(vel[3 * i + 1]), T(vel[3 * i + 2]), T(0)};
      hpr[i] = T(prs[i]);
      ho[i] = i;
    }
    CK(cudaMemcpyAsync(Pa_, hp.data(), n * sizeof(V4<T>), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(Va_, hv.data(), n * sizeof(V4<T>), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(prs_, hpr.data(), n * sizeof(T), cudaMemcpyHostToDevice, s_));
    CK(cudaMemcpyAsync(orig_, ho.data(), n * sizeof(int), cudaMemcpyHostToDevice, s_));
    CK(cudaMemsetAsync(Pb_, 0, n * sizeof(V4<T>), s_));
    CK(cudaMemsetAsync(Vb_, 0, n * sizeof(V4<T>), s_));
    CK(cudaMemsetAsync(cnt_, 0, (P_.ncell + 1) * sizeof(int), s_));
    CK(cudaMemsetAsync(flags_, 0, 3 * sizeof(int), s_));
    CK(cudaMemsetAsync(ff_, 0, n * sizeof(int), s_));
    if (!op_.fluid_launch) {   // the "fluid list" is every particle
      std::vector<int> all(n + 1);
      for (int i = 0; i <= n; ++i) all[i] = i;
      CK(cudaMemcpyAsync(fidx_, all.data(), n * sizeof(int), cudaMemcpyHostToDevice, s_));
      CK(cudaMemcpyAsync(fst_ + n, all.data() + n, sizeof(int), cudaMemcpyHostToDevice, s_));
    }
    if (P_.lists) {   // capacity: given, or from the largest count of the first build
      L_.cap = op_.list_cap;
      if (L_.cap == 0) {
        L_.j = nullptr;
        enqueue_rebuild(s_, Pa_, Va_, Pb_, Vb_, nullptr, nullptr);   // counts only
        std::vector<int> hc(n);
        CK(cudaMemcpyAsync(hc.data(), L_.cnt, n * sizeof(int), cudaMemcpyDeviceToHost, s_));
        CK(cudaStreamSynchronize(s_));
        int mx = 0;
        for (int c : hc) mx = std::max(mx, c);
        L_.cap = auto_list_cap(mx);
      }
      L_.j = mem_.alloc<int>(size_t(n) * L_.cap);
      L_.si = tpp_ == 1 ? 1 : L_.cap;
      L_.sk = tpp_ == 1 ? n : 1;
    }
    enqueue_rebuild(s_, Pa_, Va_, Pb_, Vb_, nullptr, nullptr);  // initial sort (and lists)
    CK(cudaStreamSynchronize(s_));
  }
  void prepare() override {
    CK(cudaStreamSynchronize(s_));
    if (op_.graph && !gchunk_) build_graphs();
  }
  void advance(long nsteps) override {
    if (nsteps <= 0) return;
    if (op_.graph) {
      if (!gchunk_) build_graphs();
      const long q = nsteps / op_.chunk, r = nsteps % op_.chunk;
      for (long k = 0; k < q; ++k) CK(cudaGraphLaunch(gchunk_, s_));
      for (long k = 0; k < r; ++k) CK(cudaGraphLaunch(gone_, s_));
    } else {
      for (long k = 0; k < nsteps; ++k) enqueue_step(s_, false);
    }
    enqueue_final_pressure(s_);
    steps_ += nsteps;
  }
  void synchronize() override { CK(cudaStreamSynchronize(s_)); }
  void get_state(double* pos, double* vel, double* prs, int8_t* types) override {
    CK(cudaStreamSynchronize(s_));
    std::vector<V4<T>> hp(n_), hv(n_);
    std::vector<T> hpr(n_);
    std::vector<int> ho(n_);
    CK(cudaMemcpyAsync(hp.data(), Pa_, n_ * sizeof(V4<T>), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(hv.data(), Va_, n_ * sizeof(V4<T>), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(hpr.data(), prs_, n_ * sizeof(T), cudaMemcpyDeviceToHost, s_));
    CK(cudaMemcpyAsync(ho.data(), orig_, n_ * sizeof(int), cudaMemcpyDeviceToHost, s_));
    CK(cudaStreamSynchronize(s_));
    std::vector<char> seen(n_, 0);
    for (int s = 0; s < n_; ++s) {
      const int i = ho[s];
      if (i < 0 || i >= n_ || seen[i]) throw CudaError("emps_cuda: internal error, permutation is not a bijection");
      seen[i] = 1;
      pos[3 * i] = double(hp[s].x); pos[3 * i + 1] = double(hp[s].y); pos[3 * i + 2] = double(hp[s].z);
      vel[3 * i] = double(hv[s].x); vel[3 * i + 1] = double(hv[s].y); vel[3 * i + 2] = double(hv[s].z);
      prs[i] = double(hpr[s]);
      const T w = hp[s].w;
      types[i] = is_ghost(w) ? int8_t(GHOST) : (is_wall(w) ? int8_t(WALL) : int8_t(FLUID));
    }
  }
  int size() const override { return n_; }
  std::map<std::string, std::string> info() override {
    int fl[3] = {0, 0, 0};
    if (flags_) { CK(cudaStreamSynchronize(s_)); CK(cudaMemcpyAsync(fl, flags_, sizeof fl, cudaMemcpyDeviceToHost, s_)); CK(cudaStreamSynchronize(s_)); }
    std::map<std::string, std::string> m;
    m["variant"] = "cuda";
    m["precision"] = std::is_same<T, double>::value ? "f64" : "f32";
    m["compiler"] = compiler_string();
    m["search"] = P_.lists ? "Verlet lists within re + skin (built from the sorted cells), exact r < re at every use"
                           : "particles sorted by cell (counting sort), cell start array, rows of cells as ranges";
    m["skin_l0"] = std::to_string(op_.skin);
    m["skin_m"] = std::to_string(op_.skin * sp_.l0);
    m["rebuild_rule"] = P_.lists ? "a fluid particle moved more than skin / 2 since the rebuild"
                                 : "a particle moved more than the cell padding since the rebuild";
    m["fluid_launch"] = op_.fluid_launch ? "1" : "0";
    if (n_ > 0) {
      std::vector<V4<T>> hp(n_);
      std::vector<int> hcs(P_.ncell + 2), hc(P_.lists ? n_ : 0);
      CK(cudaStreamSynchronize(s_));
      CK(cudaMemcpyAsync(hp.data(), Pa_, n_ * sizeof(V4<T>), cudaMemcpyDeviceToHost, s_));
      CK(cudaMemcpyAsync(hcs.data(), cs_, hcs.size() * sizeof(int), cudaMemcpyDeviceToHost, s_));
      if (P_.lists) CK(cudaMemcpyAsync(hc.data(), L_.cnt, n_ * sizeof(int), cudaMemcpyDeviceToHost, s_));
      CK(cudaStreamSynchronize(s_));
      const WalkStats w = walk_stats(P_, hcs.data(), hp.data(), hc.data(), L_.cap, n_);
      m["candidates_mean"] = std::to_string(w.mean);
      m["candidates_fluid_mean"] = std::to_string(w.fluid_mean);
      m["candidates_max"] = std::to_string(w.max);
      m["list_cap"] = std::to_string(L_.cap);
      m["list_overflow"] = std::to_string(w.overflow);
    }
    m["cell_width_m"] = std::to_string(double(P_.h));
    m["cell_div"] = std::to_string(div_);
    m["cells"] = std::to_string(P_.nb[0]) + "x" + std::to_string(P_.nb[1]) + "x" + std::to_string(P_.nb[2]);
    m["tpp"] = std::to_string(tpp_);
    m["block"] = std::to_string(op_.block);
    m["rebuilds"] = std::to_string(fl[2]);
    m["steps"] = std::to_string(steps_);
    m["deterministic"] = op_.deterministic ? "yes (cell runs ordered by original index)" : "no (atomic rank order in cells)";
    m["graph"] = op_.graph ? graph_mode_ : "off (stream launches, flag-gated rebuild)";
    if (!graph_note_.empty()) m["graph_note"] = graph_note_;
    m["chunk"] = std::to_string(op_.chunk);
    return m;
  }

 private:
  int grid(long work) const { return nblocks(work, op_.block); }
  void set_div(int d) {
    div_ = d;
    const double skin = op_.skin * sp_.l0;
    P_ = make_dp<T>(sp_, tuned_width<T>(sp_, op_.pad, skin, div_), div_, skin);
  }

  // the rebuild on the current buffers Pc / Vc (copied into Po / Vo as well), prs, orig;
  // the lists and the fluid list; gated by *act (null: unconditional); nreb counts
  void enqueue_rebuild(cudaStream_t st, V4<T>* Pc, V4<T>* Vc, V4<T>* Po, V4<T>* Vo, const int* act,
                       int* nreb) {
    const int B = op_.block;
    k_cells<T><<<grid(n_), B, 0, st>>>(P_, Pc, cell_, rank_, cnt_, n_, act, nreb); CKL("k_cells");
    k_scan<<<1, 1024, 0, st>>>(cnt_, cs_, P_.ncell + 1, act); CKL("k_scan");
    k_scatter<<<grid(n_), B, 0, st>>>(cell_, rank_, cs_, perm_, n_, act); CKL("k_scatter");
    if (op_.deterministic) {
      k_segsort<<<grid(P_.ncell), B, 0, st>>>(cs_, perm_, orig_, P_.ncell, act); CKL("k_segsort");
    }
    k_gather<T><<<grid(n_), B, 0, st>>>(perm_, Pc, Vc, prs_, orig_, tP_, tV_, tp_, to_, n_, act); CKL("k_gather");
    k_copyback<T><<<grid(n_), B, 0, st>>>(Pc, Po, Vc, Vo, prs_, orig_, Pbuild_, op_.fluid_launch ? ff_ : nullptr,
                                          tP_, tV_, tp_, to_, n_, act); CKL("k_copyback");
    if (P_.lists) { k_lists<T><<<grid(n_), B, 0, st>>>(P_, cs_, Pc, L_, n_, act); CKL("k_lists"); }
    if (op_.fluid_launch) {
      k_scan<<<1, 1024, 0, st>>>(ff_, fst_, n_, act); CKL("k_scan(fluid)");
      k_fscatter<<<grid(n_), B, 0, st>>>(fst_, fidx_, n_, act); CKL("k_fscatter");
    }
  }

  // a conditional handle of the graph being captured on st (value 0 at each launch)
  cudaGraphConditionalHandle new_handle(cudaStream_t st) {
    cudaStreamCaptureStatus status;
    cudaGraph_t g = nullptr;
    const cudaGraphNode_t* deps = nullptr;
    size_t nd = 0;
    CK(cudaStreamGetCaptureInfo(st, &status, nullptr, &g, &deps, nullptr, &nd));
    cudaGraphConditionalHandle h;
    CK(cudaGraphConditionalHandleCreate(&h, g, 0, cudaGraphCondAssignDefault));
    return h;
  }

  // the rebuild after a position update: a conditional node on h (set by K1 / K3) when
  // capturing with cond, else kernels gated by the flag the update set
  void enqueue_check(cudaStream_t st, V4<T>* Pc, V4<T>* Vc, V4<T>* Po, V4<T>* Vo, bool cond,
                     cudaGraphConditionalHandle h, const int* flag) {
    if (!cond) {
      enqueue_rebuild(st, Pc, Vc, Po, Vo, flag, flags_ + 2);
      return;
    }
    cudaStreamCaptureStatus status;
    cudaGraph_t g = nullptr;
    const cudaGraphNode_t* deps = nullptr;
    size_t nd = 0;
    CK(cudaStreamGetCaptureInfo(st, &status, nullptr, &g, &deps, nullptr, &nd));
    cudaGraphNodeParams cp = {};
    cp.type = cudaGraphNodeTypeConditional;
    cp.conditional.handle = h;
    cp.conditional.type = cudaGraphCondTypeIf;
    cp.conditional.size = 1;
    cudaGraphNode_t node;
    CK(cudaGraphAddNode(&node, g, deps, nullptr, nd, &cp));
    cudaGraph_t body = cp.conditional.phGraph_out[0];
    CK(cudaStreamUpdateCaptureDependencies(st, &node, nullptr, 1, cudaStreamSetCaptureDependencies));
    CK(cudaStreamBeginCaptureToGraph(s2_, body, nullptr, nullptr, 0, cudaStreamCaptureModeRelaxed));
    enqueue_rebuild(s2_, Pc, Vc, Po, Vo, nullptr, flags_ + 2);
    cudaGraph_t b2 = nullptr;
    CK(cudaStreamEndCapture(s2_, &b2));
  }

  // one step: K1, check, K2, K3, check. flags_[0] is K1's rebuild flag (cleared by K2),
  // flags_[1] K3's (cleared by the next K1), flags_[2] the rebuild count
  void enqueue_step(cudaStream_t st, bool cond) {
    const int B = op_.block;
    const long W = (long)n_ * tpp_;
    const long WF = std::max(1L, (long)(op_.fluid_launch ? nf0_ : n_) * tpp_);
    const int* nfl = fst_ + n_;
    cudaGraphConditionalHandle h1 = cond ? new_handle(st) : cudaGraphConditionalHandle(0);
    EMPS_TPP_DISPATCH(tpp_, (k_visc_pred<T, TP><<<grid(WF), B, 0, st>>>(P_, cs_, L_, fidx_, nfl, Pa_, Va_, Pb_, Vb_,
                                                                       Pbuild_, flags_, flags_ + 1, h1, cond ? 1 : 0)));
    CKL("k_visc_pred");
    enqueue_check(st, Pb_, Vb_, Pa_, Va_, cond, h1, flags_);
    if (sp_.collision) {
      EMPS_TPP_DISPATCH(tpp_, (k_coll_pres<T, TP, true, true><<<grid(W), B, 0, st>>>(P_, cs_, L_, Pb_, Vb_, Va_, prs_, n_, flags_)));
    } else {
      EMPS_TPP_DISPATCH(tpp_, (k_coll_pres<T, TP, false, true><<<grid(W), B, 0, st>>>(P_, cs_, L_, Pb_, Vb_, Va_, prs_, n_, flags_)));
    }
    CKL("k_coll_pres");
    cudaGraphConditionalHandle h3 = cond ? new_handle(st) : cudaGraphConditionalHandle(0);
    EMPS_TPP_DISPATCH(tpp_, (k_grad_corr<T, TP><<<grid(WF), B, 0, st>>>(P_, cs_, L_, fidx_, nfl, Pb_, Va_, prs_, Pa_,
                                                                       Pbuild_, flags_ + 1, h3, cond ? 1 : 0)));
    CKL("k_grad_corr");
    enqueue_check(st, Pa_, Va_, Pb_, Vb_, cond, h3, flags_ + 1);
  }

  void enqueue_final_pressure(cudaStream_t st) {
    const int B = op_.block;
    const long W = (long)n_ * tpp_;
    EMPS_TPP_DISPATCH(tpp_, (k_coll_pres<T, TP, false, false><<<grid(W), B, 0, st>>>(P_, cs_, L_, Pa_, Va_, nullptr, prs_, n_, nullptr)));
    CKL("k_pressure");
  }

  cudaGraphExec_t capture(int steps, bool cond) {
    CK(cudaStreamBeginCapture(s_, cudaStreamCaptureModeRelaxed));
    cudaGraph_t g = nullptr;
    try {
      for (int k = 0; k < steps; ++k) enqueue_step(s_, cond);
    } catch (...) {
      cudaGraph_t junk = nullptr;
      cudaStreamCaptureStatus stt;
      if (cudaStreamIsCapturing(s2_, &stt) == cudaSuccess && stt != cudaStreamCaptureStatusNone)
        cudaStreamEndCapture(s2_, &junk);
      cudaStreamEndCapture(s_, &junk);
      if (junk) cudaGraphDestroy(junk);
      cudaGetLastError();
      throw;
    }
    CK(cudaStreamEndCapture(s_, &g));
    cudaGraphExec_t ex = nullptr;
    cudaError_t e = cudaGraphInstantiate(&ex, g, 0);
    cudaGraphDestroy(g);
    check_cuda(e, "cudaGraphInstantiate", __FILE__, __LINE__);
    return ex;
  }

  void build_graphs() {
    if (op_.chunk < 1) throw std::invalid_argument("emps_cuda: chunk must be >= 1");
    if (op_.conditional) {
      try {
        gchunk_ = capture(op_.chunk, true);
        gone_ = capture(1, true);
        graph_mode_ = "CUDA graph, rebuild in conditional nodes";
        return;
      } catch (const CudaError& e) {
        destroy_graphs();
        graph_note_ = std::string("conditional nodes unavailable, fell back: ") + e.what();
      }
    }
    gchunk_ = capture(op_.chunk, false);
    gone_ = capture(1, false);
    graph_mode_ = "CUDA graph, flag-gated rebuild kernels";
  }
  void destroy_graphs() {
    if (gchunk_) cudaGraphExecDestroy(gchunk_);
    if (gone_) cudaGraphExecDestroy(gone_);
    gchunk_ = gone_ = nullptr;
  }

  SimParams sp_; SimOptions op_; DP<T> P_;
  int div_ = 1, tpp_ = 1;
  cudaStream_t s_ = nullptr, s2_ = nullptr;
  cudaGraphExec_t gchunk_ = nullptr, gone_ = nullptr;
  std::string graph_mode_ = "not built", graph_note_;
  DevFree mem_;
  int n_ = 0, nf0_ = 0; long steps_ = 0;
  CL L_;
  V4<T> *Pa_ = nullptr, *Pb_ = nullptr, *Va_ = nullptr, *Vb_ = nullptr, *Pbuild_ = nullptr, *tP_ = nullptr, *tV_ = nullptr;
  T *prs_ = nullptr, *tp_ = nullptr;
  int *orig_ = nullptr, *to_ = nullptr, *cell_ = nullptr, *rank_ = nullptr, *perm_ = nullptr, *cnt_ = nullptr, *cs_ = nullptr, *flags_ = nullptr;
  int *ff_ = nullptr, *fst_ = nullptr, *fidx_ = nullptr;
};

std::unique_ptr<Engine> make_tuned_engine(const SimParams& p, const SimOptions& o) {
  if (o.f32) return std::unique_ptr<Engine>(new TunedEngine<float>(p, o));
  return std::unique_ptr<Engine>(new TunedEngine<double>(p, o));
}

}  // namespace emps
