// emps_tuned.hpp -- `cpp` and `openmp`: the tuned EMPS solver, one source compiled
// twice into the module emps_cpp: tuned_serial.cpp (no OpenMP: the pragmas are inert,
// variant `cpp`) and tuned_omp.cpp (-fopenmp: the same loops run in parallel over
// particles, variant `openmp`). Templated on the real type (double, float) and the
// dimension (2D: a row stencil in x-z only, 3D: in x-y-z).
// Scheme: EMPS-SPEC section 2, steps 1-8 in order, with these speed devices (none
// changes the numerics beyond the summation order of the neighbour sums):
// - SoA arrays; walls stored first and sorted by cell once (walls never move), fluid
//   after them, re-sorted by a serial counting sort into cells of width re / M (option
//   cells_per_re = M, default 2: about 20 % faster per step than 1 on dam_break_3d) after every position
//   update (start of step = previous post-corrector build, after the predictor, after
//   the corrector); ghosts are dropped from the arrays at the build that follows;
// - precomputed stencil: (2M+1)^(d-1) rows of 2M+1 cells, each row one contiguous index
//   range (M = 2: 25 rows of 5 cells in 3D, 5 in 2D; M = 1: 9 rows of 3, 2D 3 rows);
// - one neighbour list (j, w) per fluid particle at the predicted positions, built once
//   and reused by collision, pressure and both gradient passes (r_ij and r^2 are
//   recomputed there, by the same operations, so they are bit for bit those of the build);
// - wall pressure: a wall's wall-wall number density is constant (walls never move and
//   never become ghosts), so it is summed once at load; a wall with no fluid particle
//   in its stencil cells keeps that constant pressure, the others add the fluid
//   neighbours' weights to it;
// - step 8 (the end-of-step pressure) is needed only for output, because the next step
//   recomputes the pressure before anything reads it: it is computed at the last step
//   of every advance(n) call (option eager_final_pressure=1 computes it every step).
// Deviations from the spec: none. The domain check keeps MIN <= x <= MAX (NaN becomes a
// ghost), as the python reference does.
#pragma once

#include <algorithm>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "emps_common.hpp"

#ifndef EMPS_TUNED_NS
#error "define EMPS_TUNED_NS before including emps_tuned.hpp"
#endif

// Kernels hold orphaned work-sharing loops; step() opens one parallel region per stretch
// between two serial cell builds (3 per step), so a step forks 3 times, not 10.
#ifdef _OPENMP
#include <omp.h>
#define EMPS_PARALLEL _Pragma("omp parallel num_threads(nth)")
#define EMPS_FOR _Pragma("omp for schedule(runtime)")
#define EMPS_FOR_NOWAIT _Pragma("omp for schedule(runtime) nowait")
#define EMPS_MASTER _Pragma("omp master")
#define EMPS_SINGLE _Pragma("omp single")
#define EMPS_BARRIER _Pragma("omp barrier")
#define EMPS_CRITICAL _Pragma("omp critical")
#else
#define EMPS_PARALLEL
#define EMPS_FOR
#define EMPS_FOR_NOWAIT
#define EMPS_MASTER
#define EMPS_SINGLE
#define EMPS_BARRIER
#define EMPS_CRITICAL
#endif

namespace emps {
namespace EMPS_TUNED_NS {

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
        for (int a = 0; a < D; ++a) {
            g[a] = Real(p.g[a]);
            lo[a] = Real(p.dmin[a]);
            hi[a] = Real(p.dmax[a]);
        }
        auto it = opts.find("cells_per_re");
        M = it != opts.end() ? std::stoi(it->second) : 2;
        if (M < 1 || M > 4) throw std::invalid_argument("cells_per_re: allowed 1 .. 4");
        // cell width re / M with a relative margin far above the rounding of the cell index
        cw = p.re / M * (1.0 + 1e-6);
        inv_cw = 1.0 / cw;
        it = opts.find("eager_final_pressure");
        eager = it != opts.end() && it->second != "0";
        it = opts.find("schedule");
        sched = it != opts.end() ? it->second : std::string("guided");
        it = opts.find("list_cap");
        // slots per particle: a lattice has 32 (2D: 12) neighbours; grown when exceeded
        cap = it != opts.end() ? std::stoi(it->second) : (D == 3 ? 48 : 20);
    }

    void load(const double* pos, const double* vel, const double* prs, const int8_t* typ,
              int n) override {
        N = n;
        pos0.assign(pos, pos + size_t(n) * D);
        vel0.assign(vel, vel + size_t(n) * D);
        prs0.assign(prs, prs + n);
        typ0.assign(typ, typ + n);
        // grid: the domain plus every loaded non-ghost particle, one spare cell each side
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
            nbd[a] = std::floor((gmax - gmin[a]) * inv_cw) + 1 + 2 * M;
        }
        check_cell_count(nbd, D, "cell grid");
        for (int a = 0; a < D; ++a) nb[a] = int(nbd[a]);
        stride_row = nb[0];
        stride_pl = (D == 3) ? nb[0] * nb[1] : nb[0];
        ncells = stride_pl * nb[D - 1];
        // precomputed stencil: rows (dz, dy) of cells dx = -xr .. xr, one contiguous range
        // each; cells whose nearest points are >= re apart are left out
        roff.clear();
        rxr.clear();
        {
            const double re2d = P.re * P.re;
            auto gap = [](int d) { d = d < 0 ? -d : d; return d > 0 ? d - 1 : 0; };
            const int ylo = (D == 3) ? -M : 0, yhi = (D == 3) ? M : 0;
            for (int dz = -M; dz <= M; ++dz)
                for (int dy = ylo; dy <= yhi; ++dy) {
                    int xr = -1;
                    for (int dx = 0; dx <= M; ++dx) {
                        double k = double(gap(dz) * gap(dz) + gap(dy) * gap(dy) + gap(dx) * gap(dx));
                        if (k * cw * cw < re2d) xr = dx;
                    }
                    if (xr < 0) continue;
                    roff.push_back(dz * ((D == 3) ? stride_pl : stride_row) + dy * stride_row);
                    rxr.push_back(xr);
                }
            ns = int(roff.size());
        }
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
            X[a].assign(capn, Real(0));
            U[a].assign(capn, Real(0));
            Xt[a].assign(capn, Real(0));
            Ut[a].assign(capn, Real(0));
            Ac[a].assign(capn, Real(0));
            Uc[a].assign(capn, Real(0));
        }
        Pr.assign(capn, Real(0));
        ids.assign(capn, 0);
        idt.assign(capn, 0);
        cell.assign(capn, 0);
        cellt.assign(capn, 0);
        gh.assign(capn, 0);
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
            wcells.clear();
            for (int c = 0; c < ncells; ++c)
                if (wcs[c + 1] > wcs[c]) wcells.push_back(c);
            wact.assign(wcells.size(), 1);   // first pressure pass writes every wall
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
        nl_cnt.assign(nf, 0);
        alloc_list();
        std::fill(cnt.begin(), cnt.end(), 0);
        fcs_init = false;
        pmin = ncells;
        pmax = -1;
        fresh = false;
        nrebuild = 0;
        tm.reset();
    }

    void advance(long nsteps) override {
#ifdef _OPENMP
        set_schedule();
#endif
        auto t_begin = PhaseTimer::clock::now();
        for (long s = 0; s < nsteps; ++s) step(eager || s == nsteps - 1);
        tm.total += std::chrono::duration<double>(PhaseTimer::clock::now() - t_begin).count();
        tm.steps += nsteps;
    }

    void get_state(double* pos, double* vel, double* prs, int8_t* typ) override {
        std::memcpy(pos, pos0.data(), sizeof(double) * size_t(N) * D);
        std::memcpy(vel, vel0.data(), sizeof(double) * size_t(N) * D);
        std::memcpy(prs, prs0.data(), sizeof(double) * size_t(N));
        std::memcpy(typ, typ0.data(), size_t(N));
        for (int k = 0; k < nw + nf; ++k) {
            const int i = ids[k];
            if (k >= nw) {
                for (int a = 0; a < D; ++a) {
                    pos[size_t(i) * D + a] = double(X[a][k]);
                    vel[size_t(i) * D + a] = double(U[a][k]);
                }
            }
            prs[i] = double(Pr[k]);
            // particles flagged ghost but not yet dropped (only between a move and a
            // build, never at the end of a step)
            if (k >= nw && gh[k]) {
                typ[i] = GHOST;
                prs[i] = 0;
                for (int a = 0; a < D; ++a) vel[size_t(i) * D + a] = 0;
            }
        }
    }
    int size() const override { return N; }
    int dim() const override { return D; }
    const PhaseTimer& timer() const override { return tm; }
    void reset_timer() override { tm.reset(); }
    long rebuilds() const override { return nrebuild; }

    double kernel(const std::string& name, int reps) override {
#ifdef _OPENMP
        set_schedule();
#endif
        if (!fresh) build();
        static const char* known[] = {"neighbour_build", "neighbour_list", "viscosity", "pressure",
                                      "pressure_list", "gradient", "collision"};
        int id = -1;
        for (int q = 0; q < 7; ++q)
            if (name == known[q]) id = q;
        if (id < 0) throw std::invalid_argument("unknown kernel '" + name + "'");
        if (id >= 4) {
            maxc_ = 0;
            EMPS_PARALLEL { build_list(); }
        }
        auto t0 = PhaseTimer::clock::now();
        for (int r = 0; r < reps; ++r) {
            if (id == 0) {
                build();
                continue;
            }
            maxc_ = 0;
            EMPS_PARALLEL {
                switch (id) {
                    case 1: build_list(); break;
                    case 2: viscosity(); break;
                    case 3: pressure_cells(); break;
                    case 4: pressure_list(); break;
                    case 5: gradient(); break;
                    default: collision(); break;
                }
            }
        }
        return std::chrono::duration<double>(PhaseTimer::clock::now() - t0).count();
    }

    std::size_t memory_bytes() const override {
        std::size_t b = vbytes(pos0) + vbytes(vel0) + vbytes(prs0) + vbytes(typ0);
        for (int a = 0; a < D; ++a)
            b += vbytes(X[a]) + vbytes(U[a]) + vbytes(Xt[a]) + vbytes(Ut[a]) + vbytes(Uc[a]) + vbytes(Ac[a]);
        b += vbytes(Pr) + vbytes(ids) + vbytes(idt) + vbytes(cell) + vbytes(cellt) + vbytes(gh);
        b += vbytes(cnt) + vbytes(wcs) + vbytes(fcs) + vbytes(wcells) + vbytes(wact);
        b += vbytes(nww) + vbytes(pst) + vbytes(nl_cnt) + vbytes(nl_j) + vbytes(nl_w);
        return b;
    }

    std::map<std::string, std::string> details() const override {
        std::string g;
        for (int a = 0; a < D; ++a) g += (a ? "x" : "") + std::to_string(nb[a]);
        return {{"layout", "SoA, walls static first, fluid counting-sorted by cell"},
                {"search", "cell lists (counting sort, width re/cells_per_re), 2 rebuilds per step, "
                           "neighbour list at the predicted positions"},
                {"cells", g},
                {"cell_width_m", std::to_string(cw)},
                {"cells_per_re", std::to_string(M)},
                {"stencil_rows", std::to_string(ns)},
                {"neighbour_list_cap", std::to_string(cap)},
                {"final_pressure", eager ? "every step" : "last step of each advance() call"},
                {"schedule", sched}};
    }

private:
    ParamsC P;
    int nth;
    Real re, re2, rlim2, n0, A1, rhoA2_f, rhoA2_w, kgrad, rho_f, rho_w, e1, dt, dt2;
    Real g[D], lo[D], hi[D];
    double cw, inv_cw, gmin[D];
    int M = 2, ns = 0;
    int nb[D], stride_row = 0, stride_pl = 0, ncells = 0;
    std::vector<int> roff, rxr;
    bool eager = false;
    std::string sched;
    int cap;

    int N = 0, nw = 0, nf = 0, capn = 0;
    // harness-order state: walls, ghosts (final), initial values
    std::vector<double> pos0, vel0, prs0;
    std::vector<int8_t> typ0;
    // working SoA arrays: [0, nw) walls, [nw, nw + nf) live fluid sorted by cell
    std::vector<Real> X[D], U[D], Xt[D], Ut[D], Uc[D], Ac[D], Pr;
    std::vector<int> ids, idt, cell, cellt, cnt, wcs, fcs, wcells;
    std::vector<int8_t> gh, wact;
    std::vector<Real> nww, pst;
    // neighbour list of the fluid at the predicted positions, stride cap
    std::vector<int> nl_cnt, nl_j;
    std::vector<Real> nl_w;
    bool fresh = false, fcs_init = false;
    int maxc_ = 0;   // largest neighbour count of a list build (shared)
    int pmin = 0, pmax = -1;   // fluid cell range of the previous build
    long nrebuild = 0;
    PhaseTimer tm;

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

    void alloc_list() {
        nl_j.assign(size_t(nf) * cap, 0);
        nl_w.assign(size_t(nf) * cap, Real(0));
    }

    int cidx(int a, Real x) const {
        int c = int((double(x) - gmin[a]) * inv_cw) + M;
        return std::min(std::max(c, M), nb[a] - 1 - M);   // clamp: only a NaN start needs it
    }
    int cell_of(const Real* x) const {
        if (D == 3) return (cidx(2, x[2]) * nb[1] + cidx(1, x[1])) * nb[0] + cidx(0, x[0]);
        return cidx(1, x[1]) * nb[0] + cidx(0, x[0]);
    }
    Real dist2(int j, const Real* xi) const {
        Real r2 = 0;
        for (int a = 0; a < D; ++a) {
            Real d = X[a][j] - xi[a];
            r2 += d * d;
        }
        return r2;
    }

    // every neighbour j of fluid slot k (walls then fluid, row by row); f(j, d[D], r2)
    template <class F>
    inline void neighbours(int k, const Real* xi, F&& f) const {
        const int c = cell[k];
        for (int s = 0; s < ns; ++s) {
            const int row = c + roff[s], xr = rxr[s];
            for (int j = wcs[row - xr], je = wcs[row + xr + 1]; j < je; ++j) {
                Real d[D], r2 = 0;
                for (int a = 0; a < D; ++a) {
                    d[a] = X[a][j] - xi[a];
                    r2 += d[a] * d[a];
                }
                if (r2 < re2) f(j, d, r2);
            }
            for (int j = fcs[row - xr], je = fcs[row + xr + 1]; j < je; ++j) {
                Real d[D], r2 = 0;
                for (int a = 0; a < D; ++a) {
                    d[a] = X[a][j] - xi[a];
                    r2 += d[a] * d[a];
                }
                if (r2 < re2 && j != k) f(j, d, r2);
            }
        }
    }

    // 1. serial counting sort of the live fluid into cells; ghosts are dropped
    // cnt is all zeros between builds; only the cells between the lowest and the highest
    // fluid cell of this build and the previous one are rewritten (below them fcs = nw,
    // above them fcs = nw + nf), the whole grid when the fluid count changed
    void build() {
        const int fe = nw + nf;
        int cmin = ncells, cmax = -1, live = 0;
        for (int k = nw; k < fe; ++k) {
            if (gh[k]) continue;
            Real x[D];
            for (int a = 0; a < D; ++a) x[a] = X[a][k];
            int c = cell_of(x);
            cell[k] = c;
            cnt[c]++;
            cmin = std::min(cmin, c);
            cmax = std::max(cmax, c);
            ++live;
        }
        int lo = std::min(cmin, pmin), hi = std::max(cmax, pmax);
        const bool full = !fcs_init || live != fcs[ncells] - nw;
        if (full) {
            lo = 0;
            hi = ncells - 1;
        }
        int s = nw;
        for (int c = lo; c <= hi; ++c) {
            int m = cnt[c];
            fcs[c] = s;
            cnt[c] = s;   // becomes the fill pointer
            s += m;
        }
        if (full) fcs[ncells] = s;
        fcs_init = true;
        for (int k = nw; k < fe; ++k) {
            if (gh[k]) {   // retire: its final state goes to the harness-order arrays
                const int i = ids[k];
                for (int a = 0; a < D; ++a) {
                    pos0[size_t(i) * D + a] = double(X[a][k]);
                    vel0[size_t(i) * D + a] = 0;
                }
                prs0[i] = 0;
                typ0[i] = GHOST;
                gh[k] = 0;
                continue;
            }
            const int d = cnt[cell[k]]++;
            idt[d] = ids[k];
            cellt[d] = cell[k];
            for (int a = 0; a < D; ++a) {
                Xt[a][d] = X[a][k];
                Ut[a][d] = U[a][k];
            }
        }
        nf = live;
        for (int c = lo; c <= hi; ++c) cnt[c] = 0;
        pmin = cmin;
        pmax = cmax;
        for (int a = 0; a < D; ++a) {
            X[a].swap(Xt[a]);
            U[a].swap(Ut[a]);
        }
        ids.swap(idt);
        cell.swap(cellt);
        fresh = true;
        ++nrebuild;
    }

    // 2. viscosity and gravity (fluid), into Ac
    void viscosity() {
        const int fb = nw, fe = nw + nf;
        if (!P.viscosity) {
            EMPS_FOR
            for (int k = fb; k < fe; ++k)
                for (int a = 0; a < D; ++a) Ac[a][k] = g[a];
            return;
        }
        EMPS_FOR
        for (int k = fb; k < fe; ++k) {
            Real xi[D], ui[D], acc[D];
            for (int a = 0; a < D; ++a) {
                xi[a] = X[a][k];
                ui[a] = U[a][k];
                acc[a] = 0;
            }
            neighbours(k, xi, [&](int j, const Real*, Real r2) {
                const Real w = re / std::sqrt(r2) - Real(1);
                for (int a = 0; a < D; ++a) acc[a] += (U[a][j] - ui[a]) * w;
            });
            for (int a = 0; a < D; ++a) Ac[a][k] = acc[a] * A1 + g[a];
        }
    }

    bool outside(int k) const {
        bool in = true;
        for (int a = 0; a < D; ++a) in = in && (lo[a] <= X[a][k] && X[a][k] <= hi[a]);
        return !in;
    }

    // 3. / 7. predictor (x += u dt) or corrector (x += a dt^2), then the domain check
    void move(bool corrector) {
        const int fb = nw, fe = nw + nf;
        EMPS_FOR
        for (int k = fb; k < fe; ++k) {
            for (int a = 0; a < D; ++a) {
                U[a][k] += Ac[a][k] * dt;
                X[a][k] += corrector ? Ac[a][k] * dt2 : U[a][k] * dt;
            }
            if (outside(k)) {
                gh[k] = 1;
                for (int a = 0; a < D; ++a) U[a][k] = 0;
                Pr[k] = 0;
            }
        }
    }

    // neighbour list of every fluid particle at the current positions (inside a parallel
    // region; maxc_ = 0 on entry)
    void build_list() {
        const int fb = nw, fe = nw + nf;
        for (;;) {
            int maxc = 0;
            EMPS_FOR_NOWAIT
            for (int k = fb; k < fe; ++k) {
                Real xi[D];
                for (int a = 0; a < D; ++a) xi[a] = X[a][k];
                const size_t base = size_t(k - fb) * cap;
                int m = 0;
                neighbours(k, xi, [&](int j, const Real* d, Real r2) {
                    if (m < cap) {
                        nl_j[base + m] = j;
                        nl_w[base + m] = re / std::sqrt(r2) - Real(1);
                    }
                    ++m;
                });
                nl_cnt[k - fb] = m;
                maxc = std::max(maxc, m);
            }
            EMPS_CRITICAL
            maxc_ = std::max(maxc_, maxc);
            EMPS_BARRIER
            if (maxc_ <= cap) break;   // every thread reads the same value
            EMPS_BARRIER
            EMPS_SINGLE
            {
                cap = maxc_ + 16;   // a compressed region: grow and redo
                alloc_list();
                maxc_ = 0;
            }
        }
    }

    // 4. collision from the old velocities into Uc (list); step() swaps U and Uc after
    void collision() {
        const int fb = nw, fe = nw + nf;
        const Real mi = rho_f;
        EMPS_FOR
        for (int k = fb; k < fe; ++k) {
            Real xi[D], ui[D], un[D];
            for (int a = 0; a < D; ++a) {
                xi[a] = X[a][k];
                un[a] = ui[a] = U[a][k];
            }
            const size_t base = size_t(k - fb) * cap;
            const int m = nl_cnt[k - fb];
            for (int q = 0; q < m; ++q) {
                const int j = nl_j[base + q];
                Real d[D], r2 = 0;
                for (int a = 0; a < D; ++a) {
                    d[a] = X[a][j] - xi[a];
                    r2 += d[a] * d[a];
                }
                if (!(r2 < rlim2)) continue;
                Real s = 0;
                for (int a = 0; a < D; ++a) s += (ui[a] - U[a][j]) * d[a];
                if (s > 0) {
                    const Real mj = j < nw ? rho_w : rho_f;
                    const Real f = s * e1 * mj / (mi + mj) / r2;
                    for (int a = 0; a < D; ++a) un[a] -= d[a] * f;
                }
            }
            for (int a = 0; a < D; ++a) Uc[a][k] = un[a];
        }
    }

    // pressure of the walls: constant when no fluid is within the 27 (9) cells
    void pressure_walls() {
        const int nwc = int(wcells.size());
        EMPS_FOR
        for (int q = 0; q < nwc; ++q) {
            const int c = wcells[q];
            bool any = false;
            for (int s = 0; s < ns; ++s) {
                const int row = c + roff[s], xr = rxr[s];
                any = any || fcs[row + xr + 1] > fcs[row - xr];
            }
            if (!any) {
                if (wact[q]) {
                    for (int k = wcs[c]; k < wcs[c + 1]; ++k) Pr[k] = pst[k];
                    wact[q] = 0;
                }
                continue;
            }
            wact[q] = 1;
            for (int k = wcs[c]; k < wcs[c + 1]; ++k) {
                Real xi[D];
                for (int a = 0; a < D; ++a) xi[a] = X[a][k];
                Real ni = nww[k];
                for (int s = 0; s < ns; ++s) {
                    const int row = c + roff[s], xr = rxr[s];
                    for (int j = fcs[row - xr], je = fcs[row + xr + 1]; j < je; ++j) {
                        Real r2 = 0;
                        for (int a = 0; a < D; ++a) {
                            Real d = X[a][j] - xi[a];
                            r2 += d * d;
                        }
                        if (r2 < re2) ni += re / std::sqrt(r2) - Real(1);
                    }
                }
                Pr[k] = (ni > n0) ? rhoA2_w * (ni - n0) : Real(0);
            }
        }
    }

    // 5. pressure at the predicted positions: fluid from the list
    void pressure_list() {
        const int fb = nw, fe = nw + nf;
        EMPS_FOR_NOWAIT
        for (int k = fb; k < fe; ++k) {
            const size_t base = size_t(k - fb) * cap;
            const int m = nl_cnt[k - fb];
            Real ni = 0;
            for (int q = 0; q < m; ++q) ni += nl_w[base + q];
            Pr[k] = (ni > n0) ? rhoA2_f * (ni - n0) : Real(0);
        }
        pressure_walls();
    }

    // 8. pressure from the cells (the end-of-step pressure)
    void pressure_cells() {
        const int fb = nw, fe = nw + nf;
        EMPS_FOR_NOWAIT
        for (int k = fb; k < fe; ++k) {
            Real xi[D];
            for (int a = 0; a < D; ++a) xi[a] = X[a][k];
            Real ni = 0;
            neighbours(k, xi, [&](int, const Real*, Real r2) { ni += re / std::sqrt(r2) - Real(1); });
            Pr[k] = (ni > n0) ? rhoA2_f * (ni - n0) : Real(0);
        }
        pressure_walls();
    }

    // 6. pressure gradient (list), into Ac
    void gradient() {
        const int fb = nw, fe = nw + nf;
        EMPS_FOR
        for (int k = fb; k < fe; ++k) {
            const size_t base = size_t(k - fb) * cap;
            const int m = nl_cnt[k - fb];
            Real phat = Pr[k];
            for (int q = 0; q < m; ++q) {
                const Real pj = Pr[nl_j[base + q]];
                if (pj < phat) phat = pj;
            }
            Real xi[D], acc[D];
            for (int a = 0; a < D; ++a) {
                xi[a] = X[a][k];
                acc[a] = 0;
            }
            for (int q = 0; q < m; ++q) {
                const int j = nl_j[base + q];
                Real d[D], r2 = 0;
                for (int a = 0; a < D; ++a) {
                    d[a] = X[a][j] - xi[a];
                    r2 += d[a] * d[a];
                }
                const Real f = (Pr[j] - phat) / r2 * nl_w[base + q];
                for (int a = 0; a < D; ++a) acc[a] += d[a] * f;
            }
            for (int a = 0; a < D; ++a) Ac[a][k] = acc[a] * kgrad;
        }
    }

    void step(bool final_pressure) {
        // every work-sharing loop ends in a barrier, so the master's laps time the phases
        tm.start();
        if (!fresh) build();                      // 1. (else: the previous post-corrector build)
        tm.lap(PH_NB_BUILD);
        EMPS_PARALLEL {
            viscosity();                          // 2.
            EMPS_MASTER tm.lap(PH_VISC);
            move(false);                          // 3.
        }
        tm.lap(PH_MOVE);
        build();
        tm.lap(PH_NB_BUILD);
        maxc_ = 0;
        EMPS_PARALLEL {
            build_list();
            EMPS_MASTER tm.lap(PH_NB_LIST);
            if (P.collision) {
                collision();                      // 4.
                EMPS_SINGLE
                for (int a = 0; a < D; ++a) U[a].swap(Uc[a]);   // walls are in both arrays
                EMPS_MASTER tm.lap(PH_COLL);
            }
            pressure_list();                      // 5.
            EMPS_MASTER tm.lap(PH_PRES);
            gradient();                           // 6.
            EMPS_MASTER tm.lap(PH_GRAD);
            move(true);                           // 7.
        }
        tm.lap(PH_MOVE);
        build();
        tm.lap(PH_NB_BUILD);
        if (final_pressure) {
            EMPS_PARALLEL { pressure_cells(); }   // 8.
            tm.lap(PH_PRES);
        }
    }
};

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
