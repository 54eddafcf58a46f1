// emps_tuned.hpp -- `cpp` and `openmp`: the tuned EMPS solver, one source compiled
// twice into the module emps_cpp: tuned_serial.cpp (no OpenMP: the pragmas are inert,
// variant `cpp`) and tuned_omp.cpp (-fopenmp: the same loops run in parallel over
// particles, variant `openmp`). Templated on the real type (double, float) and the
// dimension (2D: a row stencil in x-z only, 3D: in x-y-z). Files by job: this one holds the
// class (state, options, load / state / kernel interface); tuned_lists.hpp the neighbour
// search (cell sort, candidate lists, rebuild trigger); tuned_step.hpp the step's passes.
// Scheme: docs/EMPS-SPEC.md section 2, steps 1-8 in order. The neighbour set is the spec's at
// every use (every non-ghost j != i with r < re, the strict test on the same arithmetic
// as before); the speed devices below change only the order of the neighbour sums.
// Each one is an option (Options.extra), so that its gain can be measured:
// - Verlet (skin) lists, option skin (in l0, 0 .. 2, default 0.15; 0 = rebuild at every
//   position update): at a rebuild, every fluid particle gets the list of its candidates,
//   the particles within re + skin, and every wall near the fluid the list of its fluid
//   candidates (read off the fluid's lists: the test is symmetric). The lists are kept
//   across steps until the two largest fluid displacements since the rebuild add up to
//   more than the skin (any pair's separation changes by at most the sum of both
//   displacements; walls never move), so no pair within re at a later position update
//   can be missing. Rounding is covered by a margin of 16 ulp of the coordinates on the
//   candidate radius. Ghosts are parked at +inf, so they fail r < re at once and drop
//   out of every list without a rebuild (the next rebuild removes them).
// - adaptive skin (option skin_steps = N, 0 .. 10000, default 16; 0: the fixed skin): at
//   each rebuild after the first, the next skin is N x (d1 + d2) / (steps since the last
//   rebuild, position updates / 2), within [0.05, 1] l0; `skin` is the first lists' skin.
//   The cells keep the width of the initial skin; a wider skin widens the stencil (the
//   grid has spare cells for the widest). skin = 0 rebuilds at every position update
//   and never adapts.
// - every use tests r < re exactly (strict, the same arithmetic as a cell search):
//   after every position update one pass keeps the candidates with r < re as (j, w)
//   pairs and sums the fluid number density on the way (after the corrector: the
//   pressure of step 8 and the list of the next step's viscosity, which is the walk of
//   the candidates with w = 0 for r >= re bit for bit: adding (u_j - u_i) 0 = +-0 changes
//   no sum); collision and both gradient passes read the list after the predictor (r_ij
//   and r^2 recomputed by the same operations, bit for bit the pass's);
// - cell build at a rebuild only: counting sort of the live fluid into cells of width
//   (re + skin) / M (option cells_per_re = M, 1 .. 4, default 2), walls stored first and
//   sorted by cell once (walls never move); in `openmp` with more than one thread the
//   sort is parallel (option parallel_sort: per-thread histograms over static chunks, a
//   two-level prefix sum; stable, so the order does not depend on the thread count);
// - renumbering (option reorder, default 1): at every rebuild the fluid arrays are
//   permuted into cell order, so that a particle's neighbours lie close in memory;
//   reorder=0 keeps the fluid in load order and sorts an index array only;
// - precomputed stencil: (2M+1)^(d-1) rows of 2M+1 cells, each row one contiguous index
//   range, cells whose nearest points are >= re + skin apart left out;
// - wall pressure: a wall's wall-wall number density is constant (walls never move and
//   never become ghosts), so it is summed once at load; a wall with no fluid candidate
//   keeps that constant pressure, the others add their fluid neighbours' weights;
// - collision: the list pass counts each particle's pairs closer than rlim, and the
//   collision visits only the particles that have one; it writes new velocities into a
//   second array, which the corrector reads (no copy back);
// - fused viscosity (option fuse_viscosity, default 1): step 2 of the next step is summed
//   inside the exact-list pass after the corrector, particle by particle from the list just
//   made (still in the cache): the same operations in the same order as its own pass, whose
//   time it joins (phase neighbour_list); a step after a load or a kernel call runs the pass;
// - fused collision (option fuse_collision, default 1): step 4 inside the exact-list pass
//   after the predictor, from the list and its r^2 just made (the collision reads the
//   predicted positions and velocities only, and writes Uc, which nothing reads before the
//   corrector): its own pass's operations, time in neighbour_list;
// - step 8 (the end-of-step pressure) is needed only for output, because the next step
//   recomputes the pressure before anything reads it: it is computed at the last step
//   of every advance(n) call (option eager_final_pressure=1: every step);
// - explicit AVX2 selections (option simd, default 1; f64 on a CPU with AVX2; tuned_simd.hpp):
//   the candidate build tests a stencil row's contiguous slots 4 at a time, and the
//   exact-list pass tests 4 candidates at a time, both packing the kept slots by a table;
//   the same r^2 bits and the same compare as the portable loops, so the same lists;
// - one OpenMP parallel region per step, orphaned work-sharing loops inside it, a
//   barrier only where a loop reads what another thread's iterations wrote (5 a step);
// - busy-core guard (option thread_guard, default on; thread_guard.hpp): two steps in a row
//   whose least busy thread had less than 0.7 of the wall time on a core send the run to 1
//   thread for 32 steps (doubling on each failed probe, up to 2048), then a probe (every
//   thread spinning for 1 ms) asks whether the full team gets its cores; the 8 steps after
//   a good probe are on trial: one bad step among them drops the team at once.
// Every particle's sums run in the same order whatever the thread count, so openmp at
// any thread count is cpp bit for bit.
// Deviations from the spec: none. The domain check keeps MIN <= x <= MAX (NaN becomes a
// ghost), as the python reference does.
#pragma once

#include <algorithm>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <type_traits>

#include "emps_common.hpp"
#include "thread_guard.hpp"
#include "tuned_simd.hpp"

#ifndef EMPS_TUNED_NS
#error "define EMPS_TUNED_NS before including emps_tuned.hpp"
#endif

#ifdef _OPENMP
#include <omp.h>
#define EMPS_PARALLEL _Pragma("omp parallel num_threads(nth)")
#define EMPS_PARALLEL_TEAM _Pragma("omp parallel num_threads(team)")
#define EMPS_FOR _Pragma("omp for schedule(runtime)")
#define EMPS_FOR_NOWAIT _Pragma("omp for schedule(runtime) nowait")
#define EMPS_FOR_STATIC _Pragma("omp for schedule(static)")
#define EMPS_MASTER _Pragma("omp master")
#define EMPS_SINGLE _Pragma("omp single")
#define EMPS_BARRIER _Pragma("omp barrier")
#define EMPS_CRITICAL _Pragma("omp critical")
#else
#define EMPS_PARALLEL
#define EMPS_PARALLEL_TEAM
#define EMPS_FOR
#define EMPS_FOR_NOWAIT
#define EMPS_FOR_STATIC
#define EMPS_MASTER
#define EMPS_SINGLE
#define EMPS_BARRIER
#define EMPS_CRITICAL
#endif

#include "pressure_remedy.hpp"   // option output_pressure (after the macros it uses)

namespace emps {
namespace EMPS_TUNED_NS {

inline int thread_id() {
#ifdef _OPENMP
    return omp_get_thread_num();
#else
    return 0;
#endif
}
inline int team_size() {
#ifdef _OPENMP
    return omp_get_num_threads();
#else
    return 1;
#endif
}

inline bool opt_flag(const std::map<std::string, std::string>& o, const char* k, bool def) {
    auto it = o.find(k);
    if (it == o.end()) return def;
    const std::string& v = it->second;
    if (v == "1" || v == "true" || v == "True") return true;
    if (v == "0" || v == "false" || v == "False") return false;
    throw std::invalid_argument(std::string(k) + ": allowed 0, 1 (got '" + v + "')");
}

template <typename Real, int D>
class Tuned final : public SimBase {
public:
    Tuned(const ParamsC& p, int threads, const std::map<std::string, std::string>& opts)
        : P(p), nth(threads < 1 ? 1 : threads) {
        if (p.dim != D) throw std::invalid_argument("dimension mismatch");
        re = Real(p.re);
        re2 = Real(p.re * p.re);
        rlim2 = Real(p.rlim * p.rlim);
        n0 = Real(p.n0);
        A1 = Real(p.A1);
        rhoA2_f = Real(p.rho_fluid) * Real(p.A2);
        rhoA2_w = Real(p.rho_wall) * Real(p.A2);
        kgrad = Real(p.A3) / Real(p.rho_fluid);
        rho_f = Real(p.rho_fluid);
        rho_w = Real(p.rho_wall);
        e1 = Real(1.0 + p.restitution);
        dt = Real(p.dt);
        dt2 = Real(p.dt * p.dt);
        double L = 0;
        for (int a = 0; a < D; ++a) {
            g[a] = Real(p.g[a]);
            lo[a] = Real(p.dmin[a]);
            hi[a] = Real(p.dmax[a]);
            L = std::max(L, std::max(std::fabs(p.dmin[a]), std::fabs(p.dmax[a])));
        }
        auto num = [&](const char* k, double def, double lo_, double hi_) {
            auto it = opts.find(k);
            if (it == opts.end()) return def;
            double v;
            try {
                size_t used = 0;
                v = std::stod(it->second, &used);
                if (used != it->second.size()) throw std::invalid_argument("");
            } catch (const std::exception&) {
                throw std::invalid_argument(std::string(k) + ": not a number: '" + it->second + "'");
            }
            if (!(v >= lo_ && v <= hi_))
                throw std::invalid_argument(std::string(k) + ": allowed " + trim(lo_) + " .. " +
                                            trim(hi_) + " (got " + it->second + ")");
            return v;
        };
        skin_l0 = num("skin", 0.15, 0.0, 2.0);
        skin = skin_l0 * p.l0;
        skin_steps = int(num("skin_steps", 16, 0, 10000));
        if (double(skin_steps) != num("skin_steps", 16, 0, 10000))
            throw std::invalid_argument("skin_steps: allowed an integer 0 .. 10000");
        if (skin <= 0) skin_steps = 0;   // skin 0: rebuilt at every position update, no adaptation
        skin_cost = num("skin_cost", SKIN_COST_DEFAULT, 0.0, 1000.0);
        M = int(num("cells_per_re", 2, 1, 4));
        if (double(M) != num("cells_per_re", 2, 1, 4))
            throw std::invalid_argument("cells_per_re: allowed 1, 2, 3, 4");
        reorder = opt_flag(opts, "reorder", true);
        psort = opt_flag(opts, "parallel_sort", true);
        eager = opt_flag(opts, "eager_final_pressure", false);
        fuse_visc = opt_flag(opts, "fuse_viscosity", true);
        fuse_coll = opt_flag(opts, "fuse_collision", true);
        simd = opt_flag(opts, "simd", true) && simd_available<Real>();
        guard_on = opt_flag(opts, "thread_guard", true);
        // the guard's threshold (direct calls of emps_cpp.Sim only: tests force the
        // fallback with a threshold above 1)
        guard.min_busy = num("thread_guard_min_busy", 0.7, 0.0, 10.0);
        guard.strikes = int(num("thread_guard_strikes", 2, 1, 1000));
        guard.probe_busy = num("thread_guard_probe_busy", -1.0, -1.0, 10.0);
        guard.probation = int(num("thread_guard_probation", 8, 0, 100000));
        guard.reset(nth, guard_on);
        shepard_out = shepard_output_option(opts);   // pressure_remedy.hpp
        auto it = opts.find("schedule");
        sched = it != opts.end() ? it->second : std::string("guided");
        // slots per particle: re + 0.3 l0 holds 56 lattice points in 3D (2D: 20);
        // grown when exceeded
        ccap = int(num("list_cap", D == 3 ? 64 : 24, 1, 4096));
        Lmax = L;
        set_skin(skin);
        // cell width rc / M of the initial skin, with a relative margin far above the
        // rounding of the cell index; fixed for the run (an adapted skin widens the stencil)
        cw = rc / M * (1.0 + 1e-6);
        inv_cw = 1.0 / cw;
        // spare cells each side: the stencil's reach at the largest skin
        pad = M;
        if (skin_steps > 0) {
            const double big = std::max(skin, SKIN_MAX_L0 * p.l0);
            const double rcm = p.re + big + 16.0 * double(std::numeric_limits<Real>::epsilon()) * (L + p.re + big);
            pad = std::max(M, int(std::ceil(rcm / cw)));
        }
    }

    void load(const double* pos, const double* vel, const double* prs, const int8_t* typ,
              int n) override {
        N = n;
        set_skin(skin_l0 * P.l0);
        nupd = upd_build = 0;
        guard.reset(nth, guard_on);
        pos0.assign(pos, pos + size_t(n) * D);
        vel0.assign(vel, vel + size_t(n) * D);
        prs0.assign(prs, prs + n);
        typ0.assign(typ, typ + n);
        // grid: the domain plus every loaded non-ghost particle, M spare cells each side
        double nbd[D];
        for (int a = 0; a < D; ++a) {
            gmin[a] = P.dmin[a];
            double gmax = P.dmax[a];
            for (int i = 0; i < n; ++i) {
                if (typ[i] == GHOST) continue;
                double x = pos[size_t(i) * D + a];
                if (std::isfinite(x)) {
                    gmin[a] = std::min(gmin[a], x);
                    gmax = std::max(gmax, x);
                }
            }
            nbd[a] = std::floor((gmax - gmin[a]) * inv_cw) + 1 + 2 * pad;
        }
        check_cell_count(nbd, D, "cell grid");
        for (int a = 0; a < D; ++a) nb[a] = int(nbd[a]);
        stride_row = nb[0];
        stride_pl = (D == 3) ? nb[0] * nb[1] : nb[0];
        ncells = stride_pl * nb[D - 1];
        build_stencil();
        // walls first (sorted by cell, static), then fluid
        std::vector<int> wl, fl;
        for (int i = 0; i < n; ++i) {
            if (typ[i] == WALL) wl.push_back(i);
            else if (typ[i] == FLUID) fl.push_back(i);
        }
        nw = int(wl.size());
        nf = int(fl.size());
        capn = nw + nf;
        for (int a = 0; a < D; ++a) {
            X[a].assign(capn + SPAN_PAD, Real(0));   // select_spans reads past the end
            U[a].assign(capn, Real(0));
            Xt[a].assign(capn + SPAN_PAD, Real(0));
            Ut[a].assign(capn, Real(0));
            Ac[a].assign(capn, Real(0));
            Uc[a].assign(capn, Real(0));
            Xb[a].assign(capn, Real(0));
        }
        Pr.assign(capn, Real(0));
        ids.assign(capn, 0);
        idt.assign(capn, 0);
        cell.assign(capn, 0);
        cellt.assign(capn, 0);
        gh.assign(capn, 0);
        fidx.assign(nf + 1, 0);
        ncl.assign(nf + 1, 0);
        cnt.assign(ncells + 1, 0);
        wcs.assign(ncells + 1, 0);
        fcs.assign(ncells + 1, 0);
        // counting sort of the walls
        {
            std::vector<int> wc(nw);
            for (int k = 0; k < nw; ++k) {
                Real x[D];
                for (int a = 0; a < D; ++a) x[a] = Real(pos[size_t(wl[k]) * D + a]);
                wc[k] = cell_of(x);
                cnt[wc[k]]++;
            }
            int s = 0;
            for (int c = 0; c < ncells; ++c) {
                wcs[c] = s;
                s += cnt[c];
            }
            wcs[ncells] = s;
            std::vector<int> fill(wcs.begin(), wcs.end() - 1);
            for (int k = 0; k < nw; ++k) {
                int d = fill[wc[k]]++;
                int i = wl[k];
                ids[d] = i;
                cell[d] = wc[k];
                for (int a = 0; a < D; ++a) {
                    X[a][d] = Real(pos[size_t(i) * D + a]);
                    U[a][d] = Real(vel[size_t(i) * D + a]);
                }
                Pr[d] = Real(prs[i]);
            }
        }
        for (int k = 0; k < nf; ++k) {
            int d = nw + k, i = fl[k];
            ids[d] = i;
            for (int a = 0; a < D; ++a) {
                X[a][d] = Real(pos[size_t(i) * D + a]);
                U[a][d] = Real(vel[size_t(i) * D + a]);
            }
            Pr[d] = Real(prs[i]);
        }
        for (int k = 0; k < nw; ++k) {   // walls in the spare arrays too (swapped on builds)
            idt[k] = ids[k];
            cellt[k] = cell[k];
            for (int a = 0; a < D; ++a) {
                Xt[a][k] = X[a][k];
                Ut[a][k] = U[a][k];
                Uc[a][k] = U[a][k];
            }
        }
        // static wall-wall number density and pressure
        nww.assign(nw, Real(0));
        pst.assign(nw, Real(0));
        for (int k = 0; k < nw; ++k) {
            Real xi[D];
            for (int a = 0; a < D; ++a) xi[a] = X[a][k];
            Real ni = 0;
            const int c = cell[k];
            for (int s = 0; s < ns; ++s) {
                const int row = c + roff[s], xr = rxr[s];
                for (int j = wcs[row - xr]; j < wcs[row + xr + 1]; ++j) {
                    Real r2 = dist2(j, xi);
                    if (r2 < re2 && j != k) ni += re / std::sqrt(r2) - Real(1);
                }
            }
            nww[k] = ni;
            pst[k] = (ni > n0) ? rhoA2_w * (ni - n0) : Real(0);
        }
        wnear.clear();
        wnear.reserve(nw);
        alloc_lists();
        alloc_wall_lists();
        std::fill(cnt.begin(), cnt.end(), 0);
        fcs_init = false;
        first_build = true;
        pmin = ncells;
        pmax = -1;
        built = false;
        visc_ready = false;
        nrebuild = 0;
        ncellsort = 0;
        tm.reset();
    }

    void advance(long nsteps) override {
#ifdef _OPENMP
        set_schedule();
#endif
        auto t_begin = PhaseTimer::clock::now();
        for (long s = 0; s < nsteps; ++s) step(eager || s == nsteps - 1);
        if (shepard_out && nsteps > 0)
            shepard_output_pressure<Real, D>(X, Pr, gh, cl_j, cl_cnt, ccap, nw, nf, re, re2, nth);
        tm.total += std::chrono::duration<double>(PhaseTimer::clock::now() - t_begin).count();
        tm.steps += nsteps;
    }

    void get_state(double* pos, double* vel, double* prs, int8_t* typ) override {
        std::memcpy(pos, pos0.data(), sizeof(double) * size_t(N) * D);
        std::memcpy(vel, vel0.data(), sizeof(double) * size_t(N) * D);
        std::memcpy(prs, prs0.data(), sizeof(double) * size_t(N));
        std::memcpy(typ, typ0.data(), size_t(N));
        for (int k = 0; k < nw + nf; ++k) {
            if (k >= nw && gh[k]) continue;   // a ghost not yet dropped: pos0.. hold it
            const int i = ids[k];
            if (k >= nw) {
                for (int a = 0; a < D; ++a) {
                    pos[size_t(i) * D + a] = double(X[a][k]);
                    vel[size_t(i) * D + a] = double(U[a][k]);
                }
            }
            prs[i] = double(Pr[k]);
        }
    }
    int size() const override { return N; }
    int dim() const override { return D; }
    const PhaseTimer& timer() const override { return tm; }
    void reset_timer() override { tm.reset(); }
    long rebuilds() const override { return nrebuild; }

    // introspection (tuned_info.hpp): one pass timed alone, memory held, list and
    // option details
    double kernel(const std::string& name, int reps) override;
    std::size_t memory_bytes() const override;
    std::map<std::string, std::string> details() const override;

private:
    ParamsC P;
    int nth;
    Real re, re2, rlim2, rc2, n0, A1, rhoA2_f, rhoA2_w, kgrad, rho_f, rho_w, e1, dt, dt2;
    Real g[D], lo[D], hi[D];
    double skin_l0 = 0, skin = 0, tol = 0, rc = 0, Lmax = 0;
    // adaptive skin: at each rebuild the next skin is skin_steps x the displacement rate
    // (the two largest displacements since the last rebuild per step), clamped
    // (skin_cost = 0), or the skin of least modelled cost per step (skin_cost > 0: see
    // balanced_skin in tuned_lists.hpp)
    static constexpr double SKIN_MIN_L0 = 0.05, SKIN_MAX_L0 = 1.0, SKIN_COST_DEFAULT = 7.0;
    int skin_steps = 16, pad = 2;
    double skin_cost = SKIN_COST_DEFAULT;
    long nupd = 0, upd_build = 0;   // position updates so far, and at the last rebuild
    double cw, inv_cw, gmin[D];
    int M = 2, ns = 0;
    int nb[D], stride_row = 0, stride_pl = 0, ncells = 0;
    std::vector<int> roff, rxr;
    bool eager = false, reorder = true, psort = true, guard_on = true, shepard_out = false;
    ThreadGuard guard;   // the team of each step (thread_guard.hpp)
    std::string sched;
    int ccap;
    int wmax = 0;   // the most fluid candidates of one wall (pressure_walls' scratch)

    int N = 0, nw = 0, nf = 0, capn = 0;
    // harness-order state: walls, ghosts (final), initial values
    std::vector<double> pos0, vel0, prs0;
    std::vector<int8_t> typ0;
    // working SoA arrays: [0, nw) walls (sorted by cell), [nw, nw + nf) fluid; Xb: the
    // fluid positions at the last rebuild
    std::vector<Real> X[D], U[D], Xt[D], Ut[D], Uc[D], Ac[D], Xb[D], Pr;
    std::vector<int> ids, idt, cell, cellt, cnt, wcs, fcs, wnear, fidx, hist, whist;
    std::vector<int8_t> gh;
    std::vector<Real> nww, pst;
    // fluid candidate lists (stride ccap) and exact lists (j, w) at the current positions
    // (same stride: never longer); ncl: pairs closer than rlim
    std::vector<int> cl_cnt, cl_j, nl_cnt, nl_j, ncl;
    std::vector<Real> nl_w;
    // wall candidate lists (fluid within rc), CSR by wall slot: woff, wcl
    std::vector<int> wcl, woff;
    bool built = false, fcs_init = false, first_build = true;
    bool fuse_visc = true;     // option fuse_viscosity: step 2 inside the list pass
    bool fuse_coll = true;     // option fuse_collision: step 4 inside the list pass
    bool simd = true;          // option simd: the AVX2 selections (tuned_simd.hpp) where the CPU has them
    bool visc_ready = false;   // Ac holds step 2 of the positions and velocities now
    int maxc_ = 0;   // largest candidate count of a list build (shared)
    int pmin = 0, pmax = -1;   // fluid cell range of the previous build
    long nrebuild = 0, ncellsort = 0;
    // per-thread two largest squared displacements since the rebuild (padded)
    struct alignas(64) Top2 { double d1 = 0, d2 = 0; };
    std::vector<Top2> top;
    PhaseTimer tm;

    static std::string trim(double v) {
        char buf[32];
        std::snprintf(buf, sizeof buf, "%g", v);
        return buf;
    }

#ifdef _OPENMP
    void set_schedule() {
        omp_sched_t kind = omp_sched_static;
        int chunk = 0;
        std::string s = sched;
        auto comma = s.find(',');
        if (comma != std::string::npos) {
            chunk = std::stoi(s.substr(comma + 1));
            s = s.substr(0, comma);
        }
        if (s == "dynamic") kind = omp_sched_dynamic;
        else if (s == "guided") kind = omp_sched_guided;
        else if (s == "static") kind = omp_sched_static;
        else throw std::invalid_argument("schedule: allowed static, dynamic, guided[,chunk]");
        omp_set_schedule(kind, chunk);
    }
#endif

    void alloc_lists() {
        cl_cnt.assign(nf + 1, 0);
        nl_cnt.assign(nf + 1, 0);
        cl_j.assign(size_t(nf) * ccap + 1, 0);
        nl_j.assign(size_t(nf) * ccap + 1, 0);
        nl_w.assign(size_t(nf) * ccap + 1, Real(0));
    }
    void alloc_wall_lists() {
        wcl.assign(size_t(nw) * 8 + 1, 0);
        woff.assign(nw + 1, 0);
    }

    int cidx(int a, Real x) const {
        int c = int((double(x) - gmin[a]) * inv_cw) + pad;
        return std::min(std::max(c, pad), nb[a] - 1 - pad);   // clamp: only a NaN start needs it
    }
    // the skin now: candidate radius rc = re + skin + a rounding margin (coordinates up
    // to L, 16 ulp)
    void set_skin(double s) {
        skin = s;
        tol = 16.0 * double(std::numeric_limits<Real>::epsilon()) * (Lmax + P.re + skin);
        rc = P.re + skin + tol;
        rc2 = Real(rc * rc);
    }
    // precomputed stencil: rows (dz, dy) of cells dx = -xr .. xr, one contiguous range
    // each, reaching R = ceil(rc / cw) cells; cells whose nearest points are >= rc apart
    // are left out
    void build_stencil() {
        roff.clear();
        rxr.clear();
        auto gap = [](int d) { d = d < 0 ? -d : d; return d > 0 ? d - 1 : 0; };
        const int R = std::min(pad, std::max(1, int(std::ceil(rc / cw))));
        const int ylo = (D == 3) ? -R : 0, yhi = (D == 3) ? R : 0;
        for (int dz = -R; dz <= R; ++dz)
            for (int dy = ylo; dy <= yhi; ++dy) {
                int xr = -1;
                for (int dx = 0; dx <= R; ++dx) {
                    double k = double(gap(dz) * gap(dz) + gap(dy) * gap(dy) + gap(dx) * gap(dx));
                    if (k * cw * cw < rc * rc) xr = dx;
                }
                if (xr < 0) continue;
                roff.push_back(dz * ((D == 3) ? stride_pl : stride_row) + dy * stride_row);
                rxr.push_back(xr);
            }
        ns = int(roff.size());
    }
    int cell_of(const Real* x) const {
        if (D == 3) return (cidx(2, x[2]) * nb[1] + cidx(1, x[1])) * nb[0] + cidx(0, x[0]);
        return cidx(1, x[1]) * nb[0] + cidx(0, x[0]);
    }
    // r^2 = |x_j - x_i|^2, summed over the axes in order (the one formula of every pass,
    // so each pass sees the same bits)
    // (the sum starts from axis 0's square, which is 0 + d0^2 bit for bit: d0^2 >= +0)
    static Real sq_dist(const Real* const* xs, int j, const Real* xi) {
        return sq_dist_to<D>(xs, j, xi);   // tuned_simd.hpp
    }
    // the slots ix[0, n) but k within rc of x_i (sq_dist(...) < rc2), into b in order;
    // their count. Not inlined into the list build: there x_i was spilled and read back
    // from the stack after every store to b, which ran the build about 1.5x slower
    __attribute__((noinline)) static int select_within(const int* ix, int n,
                                                       const Real* const* xs, const Real* xi,
                                                       Real rc2, int k, int* b) {
        int m = 0;
        for (int p = 0; p < n; ++p) {
            const int j = ix[p];
            const Real r2 = sq_dist(xs, j, xi);
            b[m] = j;
            m += (r2 < rc2) & (j != k);
        }
        return m;
    }
    Real dist2(int j, const Real* xi) const {
        const Real* xs[D];
        for (int a = 0; a < D; ++a) xs[a] = X[a].data();
        return sq_dist(xs, j, xi);
    }
    Real diff2(int j, const Real* xi, Real* d) const {   // the same, keeping r_ij in d
        for (int a = 0; a < D; ++a) d[a] = X[a][j] - xi[a];
        Real r2 = d[0] * d[0];
        for (int a = 1; a < D; ++a) r2 += d[a] * d[a];
        return r2;
    }


    // ---- neighbour lists (tuned_lists.hpp): cell sort, candidate lists, rebuild trigger;
    // called inside the step's parallel region
    void cell_sort();
    void cell_sort_serial();
#ifdef _OPENMP
    void cell_sort_parallel();
#endif
    void move_to(int k, int d);      // reorder: fluid slot k into the spare arrays at d
    void compact_to(int k, int d);   // no reorder: slot k down to d <= k in place
    void swap_spare();
    void build_candidates();
    int gather_within(int k, int c, int tot, const Real* const* xs, const Real* xi, Real rc2_,
                      int* b) const;
    void build_wall_candidates();
    void rebuild(long upd = -1);
    void adapt_skin(long upd);
    void top_two(double& d1, double& d2) const;
    bool need_rebuild() const;

    // ---- the step (tuned_step.hpp): exact lists, viscosity, predictor / corrector,
    // collision, pressure, gradient, and the step that runs them in order
    void filter(bool close, bool visc = false, bool coll = false);
    void visc_sum(int k, const int* nj, const Real* nwt, int m);
    void coll_sum(int k, const int* nj, int m, bool any, const Real* r2s);
    void viscosity();
    void pressure_fluid();
    void move(bool corrector, bool from_uc = false);
    void collision();
    void pressure_walls();
    void gradient();
    void step(bool final_pressure);
};

}  // namespace EMPS_TUNED_NS
}  // namespace emps

#include "tuned_lists.hpp"
#include "tuned_step.hpp"
#include "tuned_info.hpp"

namespace emps {
namespace EMPS_TUNED_NS {

template <int D>
std::unique_ptr<SimBase> make_d(const ParamsC& p, const std::string& precision, int threads,
                                const std::map<std::string, std::string>& opts) {
    if (precision == "f32") return std::make_unique<Tuned<float, D>>(p, threads, opts);
    if (precision == "f64") return std::make_unique<Tuned<double, D>>(p, threads, opts);
    throw std::invalid_argument("precision: allowed f64, f32");
}

inline std::unique_ptr<SimBase> make(const ParamsC& p, const std::string& precision, int threads,
                                     const std::map<std::string, std::string>& opts) {
    if (p.dim == 3) return make_d<3>(p, precision, threads, opts);
    if (p.dim == 2) return make_d<2>(p, precision, threads, opts);
    throw std::invalid_argument("dim: allowed 2, 3");
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
