// emps_classic.hpp -- `cpp-classic` and `openmp-classic`: a straightforward C++17 port of
// the classic explicit-MPS sample code loops (MkBkt, VscTrm, UpPcl1, ChkCol, MkPrs,
// PrsGrdTrm, UpPcl2, ChkPcl), one source compiled twice: classic.cpp (serial,
// `cpp-classic`) and classic_omp.cpp (-fopenmp, `openmp-classic`: the paper's OpenMP
// code, `#pragma omp parallel for` on every particle loop, schedule static, the bucket
// build and the rebuild check serial, as in the paper's Algorithm 2).
// AoS arrays Pos[i*D+a], linked-list buckets bfst/blst/nxt of width
// DB = re (1 + CRT_NUM), CRT_NUM = 0.1, built serially once per step; every kernel
// walks the 3x3x3 (2D: 3x3) buckets and computes the distance to every candidate,
// then tests r < re, j != i and Typ[j] != GST, as the classic code does.
// Scheme: docs/EMPS-SPEC.md section 2, step by step. It is the baseline of the benchmark.
// Deviations from the classic code (so that it agrees with the python reference):
// - exact search: the classic code never rebuilds inside a step; here the largest
//   per-axis displacement since the build is checked against the padding
//   0.1 re after the predictor and the corrector, and the buckets are rebuilt when it
//   is exceeded (never in the dam-break cases);
// - the arithmetic follows the spec's (and the python reference's) operation order,
//   e.g. p = rho A2 (n - n0), x += a dt^2 with dt^2 precomputed, collision factor
//   s (1+e) m_j / (m_i + m_j) / r^2; the domain check keeps MIN <= x <= MAX (NaN
//   becomes a ghost); bucket indices are computed in double for both precisions.
// Each particle's sums run over its neighbours in the same order with any thread count,
// so openmp-classic is cpp-classic bit for bit.
#pragma once

#include "emps_common.hpp"

#include <algorithm>
#include <stdexcept>

#ifndef EMPS_CLASSIC_NS
#error "define EMPS_CLASSIC_NS before including emps_classic.hpp"
#endif

#ifdef _OPENMP
#define EMPS_CPFOR _Pragma("omp parallel for num_threads(nth) schedule(static)")
#else
#define EMPS_CPFOR
#endif

namespace emps {
namespace EMPS_CLASSIC_NS {

template <typename Real, int D>
class Classic final : public SimBase {
public:
    explicit Classic(const ParamsC& p, int threads = 1) : P(p), nth(threads) {
        if (p.dim != D) throw std::invalid_argument("dimension mismatch");
        r = Real(p.re);
        r2 = Real(p.re * p.re);
        rlim2 = Real(p.rlim * p.rlim);
        n0 = Real(p.n0);
        A1 = Real(p.A1);
        A2 = Real(p.A2);
        A3 = Real(p.A3);
        DT = Real(p.dt);
        DT2 = Real(p.dt * p.dt);
        COL = Real(1.0 + p.restitution);
        Dns[0] = Real(p.rho_fluid);
        Dns[1] = Real(p.rho_wall);
        for (int a = 0; a < D; ++a) {
            G[a] = Real(p.g[a]);
            MIN[a] = Real(p.dmin[a]);
            MAX[a] = Real(p.dmax[a]);
        }
        // AlcBkt: DB = re (1 + CRT_NUM), one spare bucket on each side
        DB = p.re * (1.0 + CRT_NUM);
        DBinv = 1.0 / DB;
        double nBd[D];
        for (int a = 0; a < D; ++a) nBd[a] = std::floor((p.dmax[a] - p.dmin[a]) * DBinv) + 3;
        check_cell_count(nBd, D, "bucket grid");
        for (int a = 0; a < D; ++a) nB[a] = int(nBd[a]);
        nBx = nB[0];
        nBxy = (D == 3) ? nB[0] * nB[1] : nB[0];
        nBxyz = nBxy * nB[D - 1];
        // displacement allowed since the build (per axis), a hair under the padding
        padding = Real(p.re * CRT_NUM * (1.0 - 1e-6));
        bfst.assign(nBxyz, -1);
        blst.assign(nBxyz, -1);
    }

    void load(const double* pos, const double* vel, const double* prs, const int8_t* typ,
              int n) override {
        nP = n;
        Pos.resize(size_t(n) * D);
        Vel.resize(size_t(n) * D);
        Acc.assign(size_t(n) * D, Real(0));
        PosB.resize(size_t(n) * D);
        Prs.resize(n);
        Typ.assign(typ, typ + n);
        nxt.assign(n, -1);
        for (size_t k = 0; k < size_t(n) * D; ++k) {
            Pos[k] = Real(pos[k]);
            Vel[k] = Real(vel[k]);
        }
        for (int i = 0; i < n; ++i) Prs[i] = Real(prs[i]);
        fresh = false;
        nrebuild = 0;
        tm.reset();
    }

    void advance(long nsteps) override {
        auto t_begin = PhaseTimer::clock::now();
        for (long s = 0; s < nsteps; ++s) step();
        tm.total += std::chrono::duration<double>(PhaseTimer::clock::now() - t_begin).count();
        tm.steps += nsteps;
    }

    void get_state(double* pos, double* vel, double* prs, int8_t* typ) override {
        for (size_t k = 0; k < size_t(nP) * D; ++k) {
            pos[k] = double(Pos[k]);
            vel[k] = double(Vel[k]);
        }
        for (int i = 0; i < nP; ++i) {
            prs[i] = double(Prs[i]);
            typ[i] = Typ[i];
        }
    }
    int size() const override { return nP; }
    int dim() const override { return D; }
    const PhaseTimer& timer() const override { return tm; }
    void reset_timer() override { tm.reset(); }
    long rebuilds() const override { return nrebuild; }

    double kernel(const std::string& name, int reps) override {
        auto t0 = PhaseTimer::clock::now();
        if (!fresh) MkBkt();
        for (int k = 0; k < reps; ++k) {
            if (name == "neighbour_build") MkBkt();
            else if (name == "viscosity") VscTrm(Acc.data());
            else if (name == "pressure") MkPrs();
            else if (name == "gradient") PrsGrdTrm(Acc.data());
            else if (name == "collision") ChkCol(true);
            else throw std::invalid_argument("unknown kernel '" + name + "'");
        }
        std::fill(Acc.begin(), Acc.end(), Real(0));
        return std::chrono::duration<double>(PhaseTimer::clock::now() - t0).count();
    }

    std::size_t memory_bytes() const override {
        return vbytes(Pos) + vbytes(Vel) + vbytes(Acc) + vbytes(PosB) + vbytes(Prs) + vbytes(Typ) +
               vbytes(nxt) + vbytes(bfst) + vbytes(blst);
    }
    std::map<std::string, std::string> details() const override {
        std::string nb;
        for (int a = 0; a < D; ++a) nb += (a ? "x" : "") + std::to_string(nB[a]);
        return {{"layout", "AoS"},
                {"parallel_loops", nth > 1 || EMPS_CLASSIC_OMP ? "omp parallel for, schedule(static)" : "none (serial)"},
                {"search", "linked-list buckets bfst/blst/nxt, width re*(1+0.1), built once per step"},
                {"buckets", nb},
                {"bucket_width_m", std::to_string(DB)}};
    }

private:
    static constexpr double CRT_NUM = 0.1;
    ParamsC P;
    int nth = 1;
    int nP = 0;
    std::vector<Real> Pos, Vel, Acc, PosB, Prs;
    std::vector<int8_t> Typ;
    std::vector<int> bfst, blst, nxt;
    Real r, r2, rlim2, n0, A1, A2, A3, DT, DT2, COL, padding;
    Real Dns[2], G[D], MIN[D], MAX[D];
    double DB, DBinv;
    int nB[D], nBx, nBxy, nBxyz;
    bool fresh = false;
    long nrebuild = 0;
    PhaseTimer tm;

    static Real WEI(Real dist, Real re) { return re / dist - Real(1); }

    int bidx(int a, const Real* x) const { return int((double(x[a]) - P.dmin[a]) * DBinv) + 1; }
    int bucket_of(const Real* x) const {
        if (D == 3) return bidx(2, x) * nBxy + bidx(1, x) * nBx + bidx(0, x);
        return bidx(1, x) * nBx + bidx(0, x);
    }

    void MkBkt() {
        for (int i = 0; i < nBxyz; i++) bfst[i] = -1;
        for (int i = 0; i < nBxyz; i++) blst[i] = -1;
        for (int i = 0; i < nP; i++) nxt[i] = -1;
        for (int i = 0; i < nP; i++) {
            if (Typ[i] == GHOST) continue;
            int ib = bucket_of(&Pos[size_t(i) * D]);
            int j = blst[ib];
            blst[ib] = i;
            if (j == -1) bfst[ib] = i;
            else nxt[j] = i;
        }
        std::copy(Pos.begin(), Pos.end(), PosB.begin());
        fresh = true;
        ++nrebuild;
    }

    // exact search: rebuild when a particle moved more than the padding since the build
    void ChkBkt() {
        Real dmax = 0;
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            for (int a = 0; a < D; ++a) {
                Real d = std::fabs(Pos[size_t(i) * D + a] - PosB[size_t(i) * D + a]);
                if (!(d <= dmax)) dmax = d;   // NaN also forces a rebuild
            }
        }
        if (!(dmax < padding)) MkBkt();
    }

    void ChkPcl(int i) {
        Real* x = &Pos[size_t(i) * D];
        bool in = true;
        for (int a = 0; a < D; ++a) in = in && (MIN[a] <= x[a] && x[a] <= MAX[a]);
        if (!in) {
            Typ[i] = GHOST;
            Prs[i] = 0;
            for (int a = 0; a < D; ++a) Vel[size_t(i) * D + a] = 0;
        }
    }

    // the classic 3x3x3 bucket walk; f(j, v[D], dist2) for candidates with dist2 < r2,
    // j != i, Typ[j] != GST
    template <class F>
    void walk(int i, Real lim2, F&& f) const {
        const Real* xi = &Pos[size_t(i) * D];
        int ix = bidx(0, xi);
        int iz = bidx(D - 1, xi);
        int iy = (D == 3) ? bidx(1, xi) : 0;
        int ylo = (D == 3) ? iy - 1 : 0, yhi = (D == 3) ? iy + 1 : 0;
        for (int jz = iz - 1; jz <= iz + 1; jz++) {
            for (int jy = ylo; jy <= yhi; jy++) {
                for (int jx = ix - 1; jx <= ix + 1; jx++) {
                    int jb = (D == 3) ? jz * nBxy + jy * nBx + jx : jz * nBx + jx;
                    int j = bfst[jb];
                    if (j == -1) continue;
                    for (;;) {
                        Real v[D];
                        Real dist2 = 0;
                        for (int a = 0; a < D; ++a) {
                            v[a] = Pos[size_t(j) * D + a] - xi[a];
                            dist2 += v[a] * v[a];
                        }
                        if (dist2 < lim2) {
                            if (j != i && Typ[j] != GHOST) f(j, v, dist2);
                        }
                        j = nxt[j];
                        if (j == -1) break;
                    }
                }
            }
        }
    }

    void VscTrm(Real* acc) {
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            Real A[D] = {};
            if (P.viscosity) {
                const Real* vi = &Vel[size_t(i) * D];
                walk(i, r2, [&](int j, const Real*, Real dist2) {
                    Real w = WEI(std::sqrt(dist2), r);
                    for (int a = 0; a < D; ++a) A[a] += (Vel[size_t(j) * D + a] - vi[a]) * w;
                });
            }
            for (int a = 0; a < D; ++a) acc[size_t(i) * D + a] = A[a] * A1 + G[a];
        }
    }

    void UpPcl1() {
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            for (int a = 0; a < D; ++a) Vel[size_t(i) * D + a] += Acc[size_t(i) * D + a] * DT;
            for (int a = 0; a < D; ++a) Pos[size_t(i) * D + a] += Vel[size_t(i) * D + a] * DT;
            for (int a = 0; a < D; ++a) Acc[size_t(i) * D + a] = 0;
            ChkPcl(i);
        }
    }

    // new velocities into Acc (from the old ones), then written back together
    void ChkCol(bool dry = false) {
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            Real mi = Dns[Typ[i]];
            const Real* vi = &Vel[size_t(i) * D];
            Real v2[D];
            for (int a = 0; a < D; ++a) v2[a] = vi[a];
            walk(i, rlim2, [&](int j, const Real* v, Real dist2) {
                const Real* vj = &Vel[size_t(j) * D];
                Real fDT = 0;
                for (int a = 0; a < D; ++a) fDT += (vi[a] - vj[a]) * v[a];
                if (fDT > 0) {
                    Real mj = Dns[Typ[j]];
                    fDT = fDT * COL * mj / (mi + mj) / dist2;
                    for (int a = 0; a < D; ++a) v2[a] -= v[a] * fDT;
                }
            });
            for (int a = 0; a < D; ++a) Acc[size_t(i) * D + a] = v2[a];
        }
        if (dry) return;
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            for (int a = 0; a < D; ++a) Vel[size_t(i) * D + a] = Acc[size_t(i) * D + a];
        }
    }

    void MkPrs() {
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] == GHOST) continue;
            Real ni = 0;
            walk(i, r2, [&](int, const Real*, Real dist2) { ni += WEI(std::sqrt(dist2), r); });
            Real mi = Dns[Typ[i]];
            Prs[i] = (ni > n0) ? mi * A2 * (ni - n0) : Real(0);
        }
    }

    void PrsGrdTrm(Real* acc) {
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            Real A[D] = {};
            Real pre_min = Prs[i];
            walk(i, r2, [&](int j, const Real*, Real) {
                if (pre_min > Prs[j]) pre_min = Prs[j];
            });
            walk(i, r2, [&](int j, const Real* v, Real dist2) {
                Real w = WEI(std::sqrt(dist2), r);
                w = (Prs[j] - pre_min) / dist2 * w;
                for (int a = 0; a < D; ++a) A[a] += v[a] * w;
            });
            Real k = A3 / Dns[FLUID];
            for (int a = 0; a < D; ++a) acc[size_t(i) * D + a] = A[a] * k;
        }
    }

    void UpPcl2() {
        EMPS_CPFOR
        for (int i = 0; i < nP; i++) {
            if (Typ[i] != FLUID) continue;
            for (int a = 0; a < D; ++a) Vel[size_t(i) * D + a] += Acc[size_t(i) * D + a] * DT;
            for (int a = 0; a < D; ++a) Pos[size_t(i) * D + a] += Acc[size_t(i) * D + a] * DT2;
            for (int a = 0; a < D; ++a) Acc[size_t(i) * D + a] = 0;
            ChkPcl(i);
        }
    }

    void step() {
        tm.start();
        MkBkt();                                  // 1.
        tm.lap(PH_NB_BUILD);
        VscTrm(Acc.data());                       // 2.
        tm.lap(PH_VISC);
        UpPcl1();                                 // 3.
        tm.lap(PH_MOVE);
        ChkBkt();
        tm.lap(PH_OTHER);
        if (P.collision) {
            ChkCol();                             // 4.
            tm.lap(PH_COLL);
        }
        MkPrs();                                  // 5.
        tm.lap(PH_PRES);
        PrsGrdTrm(Acc.data());                    // 6.
        tm.lap(PH_GRAD);
        UpPcl2();                                 // 7.
        tm.lap(PH_MOVE);
        ChkBkt();
        tm.lap(PH_OTHER);
        MkPrs();                                  // 8.
        tm.lap(PH_PRES);
    }
};

template <int D>
std::unique_ptr<SimBase> make_dim(const ParamsC& p, bool f32, int threads) {
    if (f32) return std::make_unique<Classic<float, D>>(p, threads);
    return std::make_unique<Classic<double, D>>(p, threads);
}

inline std::unique_ptr<SimBase> make(const ParamsC& p, const std::string& precision, int threads) {
    bool f32 = precision == "f32";
    if (!f32 && precision != "f64") throw std::invalid_argument("precision: allowed f64, f32");
    if (threads < 1) throw std::invalid_argument("threads: allowed >= 1");
    if (p.dim == 3) return make_dim<3>(p, f32, threads);
    if (p.dim == 2) return make_dim<2>(p, f32, threads);
    throw std::invalid_argument("dim: allowed 2, 3");
}

}  // namespace EMPS_CLASSIC_NS
}  // namespace emps
