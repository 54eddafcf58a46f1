// host_engine.cpp: the host launcher of the CUDA engines (module emps_cuda_host), built by
// the system C++ compiler, with or without nvcc. It runs the per-particle bodies of the
// CUDA kernels (cuda_bodies.hpp, the very functions the device kernels call) in plain
// C++ loops over the particles, in the engines' stage order, so that the kernels' logic
// is tested on a machine without a GPU: for `cuda`, the counting sort by cell (ranks in
// index order where the device takes atomic order), the deterministic per-cell order, the
// copy into both buffers, the Verlet lists (skin) and the fluid list of a rebuild, the
// rebuild latch as K1 and K3 set and clear it (sequentially: flag 0 set by K1 and cleared
// by K2, flag 1 set by K3 and cleared by the next K1), K1 and K3 over the fluid list, K2
// over every particle, K4 at the end of advance(), with the TPP lanes of a particle
// emulated one after another and reduced in the device's xor-shuffle order; for `cuda-classic`, the
// linked-list buckets (inserted in index order where the device's atomicExch order
// varies) and its one-stage-per-kernel loop. Not a benchmarked implementation: it is a
// check of the CUDA code, and it is slow.
// Scheme: docs/EMPS-SPEC.md section 2, as the CUDA engines (engine_tuned.cu,
// engine_classic.cu). Deviations: those of the engines; no FMA contraction here, so the
// host and the device results differ by rounding.
#include <algorithm>
#include <cstring>
#include <string>
#include <type_traits>
#include <vector>

#include "cuda_bodies.hpp"
#include "emps_cuda.h"

namespace emps {
namespace {

// lane 0's value after the device's xor-shuffle reductions (gsum / gmin)
template <int TPP, class T> T lane_sum(T* v) {
  for (int o = TPP / 2; o > 0; o >>= 1) {
    T nv[TPP];
    for (int l = 0; l < TPP; ++l) nv[l] = v[l] + v[l ^ o];
    for (int l = 0; l < TPP; ++l) v[l] = nv[l];
  }
  return v[0];
}
template <int TPP, class T> T lane_min(T* v) {
  for (int o = TPP / 2; o > 0; o >>= 1) {
    T nv[TPP];
    for (int l = 0; l < TPP; ++l) nv[l] = v[l ^ o] < v[l] ? v[l ^ o] : v[l];
    for (int l = 0; l < TPP; ++l) v[l] = nv[l];
  }
  return v[0];
}

#define EMPS_HOST_TPP(tpp, CALL)                                  \
  switch (tpp) {                                                  \
    case 1: CALL<1>(); break;                                     \
    case 2: CALL<2>(); break;                                     \
    case 4: CALL<4>(); break;                                     \
    case 8: CALL<8>(); break;                                     \
    case 16: CALL<16>(); break;                                   \
    default: CALL<32>(); break;                                   \
  }

template <class T> std::string prec_name() { return std::is_same<T, double>::value ? "f64" : "f32"; }

// ---------------------------------------------------------------- tuned (cuda)
template <class T> class HostTuned : public Engine {
 public:
  HostTuned(const SimParams& sp, const SimOptions& op) : sp_(sp), op_(op) { set_div(op.cell_div > 0 ? op.cell_div : 1); }

  void load(int n, const double* pos, const double* vel, const double* prs, const int8_t* types) override {
    n_ = n;
    tpp_ = op_.tpp > 0 ? op_.tpp : auto_tpp(n);
    if (op_.cell_div == 0) set_div(auto_cell_div(n));
    Pa_.assign(n, V4<T>{0, 0, 0, 0}); Pb_ = Va_ = Vb_ = Pbuild_ = tP_ = tV_ = Pa_;
    prs_.assign(n, T(0)); tp_ = prs_;
    orig_.assign(n, 0); to_ = cell_ = rank_ = perm_ = ff_ = fidx_ = orig_;
    fst_.assign(n + 1, 0);
    cnt_.assign(P_.ncell + 1, 0); cs_.assign(P_.ncell + 2, 0);
    nf0_ = 0;
    for (int i = 0; i < n; ++i) {
      Pa_[i] = V4<T>{T(pos[3 * i]), T(pos[3 * i + 1]), T(pos[3 * i + 2]), T(types[i])};
      Va_[i] = V4<T>{T(vel[3 * i]), T(vel[3 * i + 1]), T(vel[3 * i + 2]), T(0)};
      prs_[i] = T(prs[i]);
      orig_[i] = i;
      nf0_ += types[i] == FLUID;
    }
    if (!op_.fluid_launch) {   // the "fluid list" is every particle
      for (int i = 0; i < n; ++i) fidx_[i] = i;
      fst_[n] = n;
    }
    flag_[0] = flag_[1] = 0; nreb_ = 0;
    L_ = CL{};
    lcnt_.assign(P_.lists ? n : 0, 0);
    L_.cnt = lcnt_.data();
    if (P_.lists) {   // capacity: given, or from the largest count of the first build
      L_.cap = op_.list_cap;
      if (L_.cap == 0) {
        rebuild(Pa_, Va_, Pb_, Vb_);   // counts only
        int mx = 0;
        for (int c : lcnt_) mx = std::max(mx, c);
        L_.cap = auto_list_cap(mx);
      }
      lj_.assign(size_t(n) * L_.cap, -1);
      L_.j = lj_.data();
      L_.si = tpp_ == 1 ? 1 : L_.cap;
      L_.sk = tpp_ == 1 ? n : 1;
    }
    rebuild(Pa_, Va_, Pb_, Vb_);   // initial sort (and lists)
  }
  void prepare() override {}
  // the device's step: K1 (clears flag 1, sets flag 0), check 0, K2 (clears flag 0), K3
  // (sets flag 1), check 1; K4 at the end
  void advance(long nsteps) override {
    if (nsteps <= 0) return;
    for (long s = 0; s < nsteps; ++s) {
      flag_[1] = 0;
      EMPS_HOST_TPP(tpp_, k1);
      check(0, Pb_, Vb_, Pa_, Va_);
      flag_[0] = 0;
      if (sp_.collision) { EMPS_HOST_TPP(tpp_, k2_coll); } else { EMPS_HOST_TPP(tpp_, k2_nocoll); }
      EMPS_HOST_TPP(tpp_, k3);
      check(1, Pa_, Va_, Pb_, Vb_);
    }
    EMPS_HOST_TPP(tpp_, k4);
    steps_ += nsteps;
  }
  void synchronize() override {}
  void get_state(double* pos, double* vel, double* prs, int8_t* types) override {
    for (int s = 0; s < n_; ++s) {
      const int i = orig_[s];
      pos[3 * i] = double(Pa_[s].x); pos[3 * i + 1] = double(Pa_[s].y); pos[3 * i + 2] = double(Pa_[s].z);
      vel[3 * i] = double(Va_[s].x); vel[3 * i + 1] = double(Va_[s].y); vel[3 * i + 2] = double(Va_[s].z);
      prs[i] = double(prs_[s]);
      const T w = Pa_[s].w;
      types[i] = is_ghost(w) ? int8_t(GHOST) : (is_wall(w) ? int8_t(WALL) : int8_t(FLUID));
    }
  }
  int size() const override { return n_; }
  std::map<std::string, std::string> info() override {
    std::map<std::string, std::string> m;
    m["variant"] = "cuda";
    m["precision"] = prec_name<T>();
    m["launch"] = "host launcher: the cuda kernels' bodies in a C++ loop over the particles";
    m["search"] = P_.lists ? "Verlet lists within re + skin (built from the sorted cells), exact r < re at every use"
                           : "particles sorted by cell (counting sort), cell start array, rows of cells as ranges";
    m["cell_width_m"] = std::to_string(double(P_.h));
    m["cell_div"] = std::to_string(div_);
    m["cells"] = std::to_string(P_.nb[0]) + "x" + std::to_string(P_.nb[1]) + "x" + std::to_string(P_.nb[2]);
    m["tpp"] = std::to_string(tpp_);
    m["rebuilds"] = std::to_string(nreb_);
    m["steps"] = std::to_string(steps_);
    m["deterministic"] = op_.deterministic ? "yes (cell runs ordered by original index)" : "no (rank order in cells)";
    m["rebuild_every_step"] = op_.always_rebuild ? "1" : "0";
    m["skin_l0"] = std::to_string(op_.skin);
    m["skin_m"] = std::to_string(op_.skin * sp_.l0);
    m["rebuild_rule"] = P_.lists ? "a fluid particle moved more than skin / 2 since the rebuild"
                                 : "a particle moved more than the cell padding since the rebuild";
    m["fluid_launch"] = op_.fluid_launch ? "1" : "0";
    m["fluid_list"] = std::to_string(fst_[n_]);
    const WalkStats w = walk_stats(P_, cs_.data(), Pa_.data(), lcnt_.data(), L_.cap, n_);
    m["candidates_mean"] = std::to_string(w.mean);
    m["candidates_fluid_mean"] = std::to_string(w.fluid_mean);
    m["candidates_max"] = std::to_string(w.max);
    m["list_cap"] = std::to_string(L_.cap);
    m["list_overflow"] = std::to_string(w.overflow);
    return m;
  }
  // the neighbours the kernels' walk (lists or cells) finds now, for every particle
  // (original ids, CSR)
  bool neighbours(std::vector<int>* off, std::vector<int>* ids) override {
    off->assign(n_ + 1, 0);
    std::vector<std::vector<int>> by(n_);
    for (int i = 0; i < n_; ++i) {
      const V4<T> pi = Pa_[i];
      if (is_ghost(pi.w)) continue;
      std::vector<int>& out = by[orig_[i]];
      auto f = [&](int j, const V4<T>&, T, T, T, T) { out.push_back(orig_[j]); };
      for (int lane = 0; lane < tpp_; ++lane) visit_any(i, pi, lane, f);
      std::sort(out.begin(), out.end());
    }
    ids->clear();
    for (int i = 0; i < n_; ++i) {
      ids->insert(ids->end(), by[i].begin(), by[i].end());
      (*off)[i + 1] = int(ids->size());
    }
    return true;
  }

 private:
  void set_div(int d) {
    div_ = d;
    const double skin = op_.skin * sp_.l0;
    P_ = make_dp<T>(sp_, tuned_width<T>(sp_, op_.pad, skin, div_), div_, skin);
  }
  template <class F> void visit_any(int i, const V4<T>& pi, int lane, F& f) {
    const int* cs = cs_.data();
    const V4<T>* pos = Pa_.data();
    switch (tpp_) {
      case 1: tuned_visit<T, 1>(P_, cs, L_, pos, i, pi.x, pi.y, pi.z, lane, f); break;
      case 2: tuned_visit<T, 2>(P_, cs, L_, pos, i, pi.x, pi.y, pi.z, lane, f); break;
      case 4: tuned_visit<T, 4>(P_, cs, L_, pos, i, pi.x, pi.y, pi.z, lane, f); break;
      case 8: tuned_visit<T, 8>(P_, cs, L_, pos, i, pi.x, pi.y, pi.z, lane, f); break;
      case 16: tuned_visit<T, 16>(P_, cs, L_, pos, i, pi.x, pi.y, pi.z, lane, f); break;
      default: tuned_visit<T, 32>(P_, cs, L_, pos, i, pi.x, pi.y, pi.z, lane, f); break;
    }
  }

  // the rebuild of engine_tuned.cu (k_cells, k_scan, k_scatter, k_segsort, k_gather,
  // k_copyback, k_lists, k_scan of the fluid flags, k_fscatter) on Pc / Vc (copied into
  // Po / Vo as well), prs and orig
  void rebuild(std::vector<V4<T>>& Pc, std::vector<V4<T>>& Vc, std::vector<V4<T>>& Po,
               std::vector<V4<T>>& Vo) {
    const int m = P_.ncell + 1;
    for (int i = 0; i < n_; ++i) {
      const int c = sort_key(P_, Pc[i]);
      cell_[i] = c;
      rank_[i] = cnt_[c]++;
    }
    int s = 0;
    for (int c = 0; c < m; ++c) { cs_[c] = s; s += cnt_[c]; cnt_[c] = 0; }
    cs_[m] = s;
    for (int i = 0; i < n_; ++i) perm_[cs_[cell_[i]] + rank_[i]] = i;
    if (op_.deterministic)
      for (int c = 0; c < P_.ncell; ++c) segsort_cell(cs_.data(), perm_.data(), orig_.data(), c);
    for (int d = 0; d < n_; ++d) {
      const int q = perm_[d];
      tP_[d] = Pc[q]; tV_[d] = Vc[q]; tp_[d] = prs_[q]; to_[d] = orig_[q];
    }
    for (int d = 0; d < n_; ++d) {
      Pc[d] = Po[d] = Pbuild_[d] = tP_[d]; Vc[d] = Vo[d] = tV_[d]; prs_[d] = tp_[d]; orig_[d] = to_[d];
      ff_[d] = is_fluid(tP_[d].w) ? 1 : 0;
    }
    if (P_.lists)
      for (int d = 0; d < n_; ++d) build_list(P_, cs_.data(), Pc.data(), d, L_);
    if (op_.fluid_launch) {
      int f = 0;
      for (int d = 0; d < n_; ++d) { fst_[d] = f; f += ff_[d]; }
      fst_[n_] = f;
      for (int d = 0; d < n_; ++d)
        if (fst_[d + 1] > fst_[d]) fidx_[fst_[d]] = d;
    }
  }
  // the rebuild after a position update, gated by the update's flag k
  void check(int k, std::vector<V4<T>>& Pc, std::vector<V4<T>>& Vc, std::vector<V4<T>>& Po,
             std::vector<V4<T>>& Vo) {
    const int f = op_.always_rebuild ? 1 : flag_[k];
    nreb_ += f;
    if (f) rebuild(Pc, Vc, Po, Vo);
  }

  // K1 over the fluid list: Pa, Va -> Pb, Vb
  template <int TPP> void k1() {
    const V4<T>* Pin = Pa_.data(); const V4<T>* Vin = Va_.data();
    for (int q = 0; q < fst_[n_]; ++q) {
      const int i = fidx_[q];
      V4<T> pi = Pin[i], vi = Vin[i];
      const bool fluid = is_fluid(pi.w);
      T ax[TPP] = {}, ay[TPP] = {}, az[TPP] = {};
      if (fluid && P_.visc)
        for (int l = 0; l < TPP; ++l)
          visc_lane<T, TPP>(P_, cs_.data(), L_, Pin, Vin, i, pi, vi, l, ax[l], ay[l], az[l]);
      const T sx = lane_sum<TPP>(ax), sy = lane_sum<TPP>(ay), sz = lane_sum<TPP>(az);
      if (fluid && visc_pred_finish(P_, pi, vi, sx, sy, sz, Pbuild_.data(), i)) flag_[0] = 1;
      Pb_[i] = pi;
      Vb_[i] = vi;
    }
  }
  // K2 (COLL, WRITEV) on Pb, Vb -> Va, prs; K4 is <false, false> on Pa, Va
  template <int TPP, bool COLL, bool WRITEV> void k2(const V4<T>* Pin, const V4<T>* Vin, V4<T>* Vout) {
    for (int i = 0; i < n_; ++i) {
      const V4<T> pi = Pin[i];
      V4<T> vi = {0, 0, 0, 0};
      if (COLL || WRITEV) vi = Vin[i];
      const bool active = !is_ghost(pi.w);
      const bool do_coll = COLL && is_fluid(pi.w);
      const T mi = rho_of(P_, pi.w);
      T ni[TPP] = {}, cx[TPP] = {}, cy[TPP] = {}, cz[TPP] = {};
      if (active)
        for (int l = 0; l < TPP; ++l)
          coll_pres_lane<T, TPP, COLL>(P_, cs_.data(), L_, Pin, Vin, i, pi, vi, l, do_coll, mi, ni[l], cx[l], cy[l], cz[l]);
      const T sn = lane_sum<TPP>(ni);
      prs_[i] = pressure_of(P_, active, mi, sn);
      if (WRITEV) {
        if (COLL && do_coll) {
          vi.x -= lane_sum<TPP>(cx); vi.y -= lane_sum<TPP>(cy); vi.z -= lane_sum<TPP>(cz);
        }
        Vout[i] = vi;
      }
    }
  }
  template <int TPP> void k2_coll() { k2<TPP, true, true>(Pb_.data(), Vb_.data(), Va_.data()); }
  template <int TPP> void k2_nocoll() { k2<TPP, false, true>(Pb_.data(), Vb_.data(), Va_.data()); }
  template <int TPP> void k4() { k2<TPP, false, false>(Pa_.data(), Va_.data(), nullptr); }
  // K3 over the fluid list: Pb, Va (in place), prs -> Pa
  template <int TPP> void k3() {
    const V4<T>* Pin = Pb_.data();
    for (int q = 0; q < fst_[n_]; ++q) {
      const int i = fidx_[q];
      V4<T> pi = Pin[i];
      const bool fluid = is_fluid(pi.w);
      T ph[TPP];
      for (int l = 0; l < TPP; ++l) ph[l] = prs_[i];
      if (fluid)
        for (int l = 0; l < TPP; ++l) phat_lane<T, TPP>(P_, cs_.data(), L_, Pin, prs_.data(), i, pi, l, ph[l]);
      const T phat = lane_min<TPP>(ph);
      T ax[TPP] = {}, ay[TPP] = {}, az[TPP] = {};
      if (fluid)
        for (int l = 0; l < TPP; ++l)
          grad_lane<T, TPP>(P_, cs_.data(), L_, Pin, prs_.data(), i, pi, l, phat, ax[l], ay[l], az[l]);
      if (fluid) {
        V4<T> vi = Va_[i];
        if (grad_corr_finish(P_, pi, vi, lane_sum<TPP>(ax), lane_sum<TPP>(ay), lane_sum<TPP>(az),
                             Pbuild_.data(), i))
          flag_[1] = 1;
        Va_[i] = vi;
      }
      Pa_[i] = pi;
    }
  }

  SimParams sp_; SimOptions op_; DP<T> P_;
  int div_ = 1, tpp_ = 1, n_ = 0, nf0_ = 0, flag_[2] = {0, 0};
  long nreb_ = 0, steps_ = 0;
  CL L_;
  std::vector<V4<T>> Pa_, Pb_, Va_, Vb_, Pbuild_, tP_, tV_;
  std::vector<T> prs_, tp_;
  std::vector<int> orig_, to_, cell_, rank_, perm_, cnt_, cs_, ff_, fst_, fidx_, lcnt_, lj_;
};

// ---------------------------------------------------------------- classic (cuda-classic)
template <class T> class HostClassic : public Engine {
 public:
  HostClassic(const SimParams& sp, const SimOptions& op) : sp_(sp), op_(op) {
    P_ = make_dp<T>(sp, sp.re * (1.0 + op.pad), 1);
  }
  void load(int n, const double* pos, const double* vel, const double* prs, const int8_t* types) override {
    n_ = n;
    const size_t n3 = 3 * size_t(n);
    pos_.assign(pos, pos + n3);   // converted to T
    vel_.assign(vel, vel + n3);
    vel2_.assign(n3, T(0)); acc_.assign(n3, T(0)); xb_.assign(n3, T(0));
    prs_.assign(prs, prs + n);
    typ_.assign(types, types + n);
    nxt_.assign(n, -1); bfst_.assign(P_.ncell, -1);
    flag_ = 0; nreb_ = 0;
    rebuild();
  }
  void prepare() override {}
  void advance(long nsteps) override {
    const DP<T>& P = P_;
    for (long st = 0; st < nsteps; ++st) {
      for (int i = 0; i < n_; ++i)
        if (typ_[i] == FLUID) classic_visc(P, bfst_.data(), nxt_.data(), pos_.data(), vel_.data(), typ_.data(), acc_.data(), i);
      for (int i = 0; i < n_; ++i)
        if (typ_[i] == FLUID && classic_pred(P, pos_.data(), vel_.data(), prs_.data(), typ_.data(), acc_.data(), xb_.data(), i)) flag_ = 1;
      latch_and_rebuild();
      if (sp_.collision) {
        for (int i = 0; i < n_; ++i) classic_coll(P, bfst_.data(), nxt_.data(), pos_.data(), vel_.data(), typ_.data(), vel2_.data(), i);
        vel_ = vel2_;
      }
      pressure();
      for (int i = 0; i < n_; ++i)
        if (typ_[i] == FLUID) classic_grad(P, bfst_.data(), nxt_.data(), pos_.data(), typ_.data(), prs_.data(), acc_.data(), i);
      for (int i = 0; i < n_; ++i)
        if (typ_[i] == FLUID && classic_corr(P, pos_.data(), vel_.data(), prs_.data(), typ_.data(), acc_.data(), xb_.data(), i)) flag_ = 1;
      latch_and_rebuild();
      pressure();
    }
    steps_ += nsteps;
  }
  void synchronize() override {}
  void get_state(double* pos, double* vel, double* prs, int8_t* types) override {
    for (size_t k = 0; k < 3 * size_t(n_); ++k) { pos[k] = double(pos_[k]); vel[k] = double(vel_[k]); }
    for (int i = 0; i < n_; ++i) { prs[i] = double(prs_[i]); types[i] = typ_[i]; }
  }
  int size() const override { return n_; }
  std::map<std::string, std::string> info() override {
    std::map<std::string, std::string> m;
    m["variant"] = "cuda-classic";
    m["precision"] = prec_name<T>();
    m["launch"] = "host launcher: the cuda-classic kernels' bodies in a C++ loop over the particles";
    m["search"] = "linked-list buckets (bfst/nxt, inserted in index order), 3x3x3 buckets";
    m["bucket_width_m"] = std::to_string(double(P_.h));
    m["buckets"] = std::to_string(P_.nb[0]) + "x" + std::to_string(P_.nb[1]) + "x" + std::to_string(P_.nb[2]);
    m["rebuilds"] = std::to_string(nreb_);
    m["steps"] = std::to_string(steps_);
    m["rebuild_every_step"] = op_.always_rebuild ? "1" : "0";
    return m;
  }
  bool neighbours(std::vector<int>* off, std::vector<int>* ids) override {
    off->assign(n_ + 1, 0);
    ids->clear();
    for (int i = 0; i < n_; ++i) {
      std::vector<int> out;
      if (typ_[i] != GHOST) {
        auto f = [&](int j, T, T, T, T) { out.push_back(j); };
        classic_walk(P_, bfst_.data(), nxt_.data(), pos_.data(), typ_.data(), i, pos_[3 * i], pos_[3 * i + 1], pos_[3 * i + 2], f);
        std::sort(out.begin(), out.end());
      }
      ids->insert(ids->end(), out.begin(), out.end());
      (*off)[i + 1] = int(ids->size());
    }
    return true;
  }

 private:
  void pressure() {
    for (int i = 0; i < n_; ++i) classic_pres(P_, bfst_.data(), nxt_.data(), pos_.data(), typ_.data(), prs_.data(), i);
  }
  void rebuild() {   // c_clear + c_insert (the device's atomicExch, in index order)
    std::fill(bfst_.begin(), bfst_.end(), -1);
    for (int i = 0; i < n_; ++i) {
      if (typ_[i] == GHOST) { nxt_[i] = -1; continue; }
      const T x = pos_[3 * i], y = pos_[3 * i + 1], z = pos_[3 * i + 2];
      xb_[3 * i] = x; xb_[3 * i + 1] = y; xb_[3 * i + 2] = z;
      int& head = bfst_[cell_of(P_, x, y, z)];
      nxt_[i] = head;
      head = i;
    }
  }
  void latch_and_rebuild() {
    const int f = op_.always_rebuild ? 1 : flag_;
    flag_ = 0;
    nreb_ += f;
    if (f) rebuild();
  }
  SimParams sp_; SimOptions op_; DP<T> P_;
  int n_ = 0, flag_ = 0;
  long nreb_ = 0, steps_ = 0;
  std::vector<T> pos_, vel_, vel2_, acc_, xb_, prs_;
  std::vector<int8_t> typ_;
  std::vector<int> nxt_, bfst_;
};

}  // namespace

std::unique_ptr<Engine> make_host_engine(const SimParams& p, const SimOptions& o) {
  check_options(o);
  if (o.variant == "cuda-classic") {
    if (o.f32) return std::unique_ptr<Engine>(new HostClassic<float>(p, o));
    return std::unique_ptr<Engine>(new HostClassic<double>(p, o));
  }
  if (o.f32) return std::unique_ptr<Engine>(new HostTuned<float>(p, o));
  return std::unique_ptr<Engine>(new HostTuned<double>(p, o));
}

}  // namespace emps
