// tuned_step.hpp -- the step of the tuned solver: exact r < re lists with the
// fluid pressure, viscosity + gravity, predictor / corrector with the domain check,
// collision, wall pressure, pressure gradient, and step() running them in order.
// Part of the tuned solver `cpp` / `openmp`: member functions of class Tuned, which
// emps_tuned.hpp declares and then includes this file (once per variant's namespace).
// Scheme: docs/EMPS-SPEC.md section 2 (steps 2-8); the speed devices and
// their rules are described at the top of emps_tuned.hpp. Deviations from the spec: none.
#pragma once

#ifndef EMPS_TUNED_NS
#error "tuned_step.hpp is part of emps_tuned.hpp: include that instead"
#endif

namespace emps {
namespace EMPS_TUNED_NS {

// ---- the step's kernels (inside the parallel region) ----

// exact lists at the current positions: the candidates with r < re, with their
// weights; the fluid number density and pressure on the way; with close = true,
// ncl = the number of pairs closer than rlim (for the collision); with visc = true, the
// viscosity and gravity of step 2 into Ac from the list just made (while it is in the
// cache), the same operations in the same order as viscosity(); with coll = true (and
// close), the collision of step 4 into Uc from the list and its r^2, as collision() does
template <typename Real, int D>
void Tuned<Real, D>::filter(bool close, bool visc, bool coll) {
    const int fb = nw, nfl = nf;
    const Real re_ = re, re2_ = re2, rlim2_ = rlim2;
    const Real* xs[D];
    for (int a = 0; a < D; ++a) xs[a] = X[a].data();
    EMPS_FOR_NOWAIT
    for (int q = 0; q < nfl; ++q) {
        const int k = fb + q;
        if (gh[k]) {
            nl_cnt[q] = 0;
            ncl[q] = 0;
            if (coll)
                for (int a = 0; a < D; ++a) Uc[a][k] = U[a][k];
            continue;
        }
        Real xi[D];
        for (int a = 0; a < D; ++a) xi[a] = X[a][k];
        const size_t base = size_t(q) * ccap;
        const int* cj = &cl_j[base];
        int* nj = &nl_j[base];
        Real* nw_ = &nl_w[base];
        const int mc = cl_cnt[q];
        // branch-free compaction (tuned_simd.hpp), r^2 as sq_dist sums it
        const int m = select_list<D>(simd, cj, mc, xs, xi, re2_, nj, nw_);
        int mclose = 0;
        if (close)   // the collision's pairs lie within re: count them on the exact list
            for (int p = 0; p < m; ++p) mclose += (nw_[p] < rlim2_);
        if (coll) coll_sum(k, nj, m, mclose > 0, nw_);   // nw_ holds r^2 until the weights
        const Real ni = list_weights(nw_, m, re_);
        nl_cnt[q] = m;
        ncl[q] = close ? mclose : 0;
        Pr[k] = (ni > n0) ? rhoA2_f * (ni - n0) : Real(0);
        if (visc) visc_sum(k, nj, nw_, m);
    }
}

// the viscosity and gravity of fluid slot k from its exact list (j, w), into Ac
template <typename Real, int D>
inline void Tuned<Real, D>::visc_sum(int k, const int* nj, const Real* nwt, int m) {
    Real ui[D], acc[D];
    for (int a = 0; a < D; ++a) {
        ui[a] = U[a][k];
        acc[a] = 0;
    }
    for (int p = 0; p < m; ++p) {
        const int j = nj[p];
        const Real w = nwt[p];
        for (int a = 0; a < D; ++a) acc[a] += (U[a][j] - ui[a]) * w;
    }
    for (int a = 0; a < D; ++a) Ac[a][k] = acc[a] * A1 + g[a];
}

// 2. viscosity and gravity (fluid), into Ac, from the exact list at the step's start
// positions (filter() after the last position update): the candidates' walk with w = 0
// for r >= re would add (u_j - u_i) 0 = +-0, which changes no sum, so this is that
// walk's result bit for bit, without the sqrt of the non-neighbours
template <typename Real, int D>
void Tuned<Real, D>::viscosity() {
    const int fb = nw, nfl = nf;
    if (!P.viscosity) {
        EMPS_FOR
        for (int q = 0; q < nfl; ++q)
            for (int a = 0; a < D; ++a) Ac[a][fb + q] = g[a];
        return;
    }
    EMPS_FOR
    for (int q = 0; q < nfl; ++q) {
        const int k = fb + q;
        if (gh[k]) continue;
        const size_t base = size_t(q) * ccap;
        visc_sum(k, &nl_j[base], &nl_w[base], nl_cnt[q]);
    }
}

// 8. pressure of the fluid from the candidates (same sum as filter()'s)
template <typename Real, int D>
void Tuned<Real, D>::pressure_fluid() {
    const int fb = nw, nfl = nf;
    EMPS_FOR_NOWAIT
    for (int q = 0; q < nfl; ++q) {
        const int k = fb + q;
        if (gh[k]) continue;
        Real xi[D];
        for (int a = 0; a < D; ++a) xi[a] = X[a][k];
        const int* cj = &cl_j[size_t(q) * ccap];
        const int mc = cl_cnt[q];
        Real ni = 0;
        for (int p = 0; p < mc; ++p) {
            const int j = cj[p];
            const Real r2 = dist2(j, xi);
            ni += r2 < re2 ? re / std::sqrt(r2) - Real(1) : Real(0);
        }
        Pr[k] = (ni > n0) ? rhoA2_f * (ni - n0) : Real(0);
    }
}

// 3. / 7. predictor (x += u dt) or corrector (x += a dt^2), then the domain check; a
// new ghost's final state goes to the harness-order arrays and its slot is parked at
// +inf. Each thread keeps its two largest squared displacements since the rebuild.
template <typename Real, int D>
void Tuned<Real, D>::move(bool corrector, bool from_uc) {
    const int fb = nw, fe = nw + nf;
    const Real* us[D];
    for (int a = 0; a < D; ++a) us[a] = from_uc ? Uc[a].data() : U[a].data();
    double t1 = 0, t2 = 0;
    const Real inf = std::numeric_limits<Real>::infinity();
    EMPS_FOR_NOWAIT
    for (int k = fb; k < fe; ++k) {
        if (gh[k]) continue;
        bool in = true;
        Real d2 = 0;
        for (int a = 0; a < D; ++a) {
            U[a][k] = us[a][k] + Ac[a][k] * dt;
            X[a][k] += corrector ? Ac[a][k] * dt2 : U[a][k] * dt;
            in = in && (lo[a] <= X[a][k] && X[a][k] <= hi[a]);
            const Real d = X[a][k] - Xb[a][k];
            d2 += d * d;
        }
        if (!in) {
            const int i = ids[k];
            for (int a = 0; a < D; ++a) {
                pos0[size_t(i) * D + a] = double(X[a][k]);
                vel0[size_t(i) * D + a] = 0;
                U[a][k] = 0;
                X[a][k] = inf;
            }
            prs0[i] = 0;
            typ0[i] = GHOST;
            Pr[k] = 0;
            gh[k] = 1;
            continue;
        }
        const double dd = double(d2);
        if (!(dd <= t1)) {
            t2 = t1;
            t1 = dd;
        } else if (!(dd <= t2)) {
            t2 = dd;
        }
    }
    // publish my top two; every thread reads them all after the barrier
    top[thread_id()].d1 = t1;
    top[thread_id()].d2 = t2;
    EMPS_BARRIER
}

// 4. collision from the old velocities into Uc (exact list); step() swaps U and Uc
template <typename Real, int D>
void Tuned<Real, D>::collision() {
    const int fb = nw, nfl = nf;
    EMPS_FOR_NOWAIT
    for (int q = 0; q < nfl; ++q)
        coll_sum(fb + q, &nl_j[size_t(q) * ccap], nl_cnt[q], ncl[q] > 0, nullptr);
}

// the collision of fluid slot k over its exact list nj[0..m) into Uc (any: it has a pair
// closer than rlim); r2s: the list's r^2 (the filter's, the same bits as diff2's), or
// nullptr to compute them
template <typename Real, int D>
inline void Tuned<Real, D>::coll_sum(int k, const int* nj, int m, bool any, const Real* r2s) {
    const Real mi = rho_f;
    Real ui[D], un[D];
    for (int a = 0; a < D; ++a) un[a] = ui[a] = U[a][k];
    if (any) {
        Real xi[D];
        for (int a = 0; a < D; ++a) xi[a] = X[a][k];
        for (int p = 0; p < m; ++p) {
            if (r2s && !(r2s[p] < rlim2)) continue;
            const int j = nj[p];
            Real d[D];
            const Real r2 = diff2(j, xi, d);
            if (!(r2 < rlim2)) continue;
            Real s = 0;
            for (int a = 0; a < D; ++a) s += (ui[a] - U[a][j]) * d[a];
            if (s > 0) {
                const Real mj = j < nw ? rho_w : rho_f;
                const Real f = s * e1 * mj / (mi + mj) / r2;
                for (int a = 0; a < D; ++a) un[a] -= d[a] * f;
            }
        }
    }
    for (int a = 0; a < D; ++a) Uc[a][k] = un[a];
}

// 5. / 8. pressure of the walls near the fluid (the fluid's comes from filter()): the
// walls with a fluid candidate (wnear, split evenly over the team), the others keep the
// static pressure set at the rebuild
template <typename Real, int D>
void Tuned<Real, D>::pressure_walls() {
    const int na = int(wnear.size());
    const int* wn = wnear.data();
    const Real re_ = re, re2_ = re2;
    const Real* xs[D];
    for (int a = 0; a < D; ++a) xs[a] = X[a].data();
    std::vector<Real> scr(size_t(wmax) + 1);   // this thread's r^2 of one wall's candidates
    Real* r2s = scr.data();
    EMPS_FOR
    for (int q = 0; q < na; ++q) {
        const int k = wn[q];
        const int pb = woff[k], pe = woff[k + 1];
        Real xi[D];
        for (int a = 0; a < D; ++a) xi[a] = X[a][k];
        // the gathers into the scratch, then the weights without gathers or branches
        // (vectorised): a candidate with r >= re adds +0, which changes no sum (ni >= 0)
        const int* wc = &wcl[pb];
        const int m = pe - pb;
        for (int p = 0; p < m; ++p) r2s[p] = sq_dist(xs, wc[p], xi);
        const Real ni = masked_weights(r2s, m, re_, re2_, nww[k]);
        Pr[k] = (ni > n0) ? rhoA2_w * (ni - n0) : Real(0);
    }
}

// 6. pressure gradient (exact list), into Ac: one gather pass (r_ij and p_j into a
// per-thread scratch, p_hat on the way), the factors (p_j - p_hat) / r^2 w in a loop
// without gathers (vectorised, cloned like the weights), then the in-order sums; the
// same operations in the same order as a single loop, so the same bits
template <typename Real, int D>
void Tuned<Real, D>::gradient() {
    const int fb = nw, nfl = nf;
    const Real* xs[D];
    for (int a = 0; a < D; ++a) xs[a] = X[a].data();
    const Real* pr = Pr.data();
    std::vector<Real> scr(size_t(D + 1) * ccap + 1);
    Real* dd[D];
    for (int a = 0; a < D; ++a) dd[a] = scr.data() + size_t(a) * ccap;
    Real* fp = scr.data() + size_t(D) * ccap;
    EMPS_FOR
    for (int q = 0; q < nfl; ++q) {
        const int k = fb + q;
        const size_t base = size_t(q) * ccap;
        const int m = nl_cnt[q];
        const int* nj = &nl_j[base];
        Real xi[D], acc[D];
        for (int a = 0; a < D; ++a) {
            xi[a] = xs[a][k];
            acc[a] = 0;
        }
        Real phat = pr[k];
        for (int p = 0; p < m; ++p) {
            const int j = nj[p];
            for (int a = 0; a < D; ++a) dd[a][p] = xs[a][j] - xi[a];
            const Real pj = pr[j];
            fp[p] = pj;
            phat = pj < phat ? pj : phat;
        }
        grad_factors<D>(fp, dd, &nl_w[base], m, phat);
        for (int p = 0; p < m; ++p)
            for (int a = 0; a < D; ++a) acc[a] += dd[a][p] * fp[p];
        for (int a = 0; a < D; ++a) Ac[a][k] = acc[a] * kgrad;
    }
}

template <typename Real, int D>
void Tuned<Real, D>::step(bool final_pressure) {
    // the master's laps time the phases (exactly at 1 thread; with more, a loop
    // without a barrier at its end hands its waiting time to the next phase)
    const int team = guard.team();            // nth, or 1 while a core is taken
    if (int(top.size()) != team) top.assign(team, Top2());
    const bool start_build = !built;
    const long u = nupd;                      // position updates before this step
    const bool fuse = P.viscosity && fuse_visc;
    const bool fcoll = P.collision && fuse_coll;
    // step 2 is a pass of its own unless a list pass at these positions made it
    const bool visc_pass = !(fuse && (start_build || visc_ready));
    tm.start();
    const auto w0 = PhaseTimer::clock::now();
    EMPS_PARALLEL_TEAM {
        if (guard.on) guard.begin(thread_id());
        if (start_build) {                    // 1. (else: the lists of a former step)
            rebuild(u);
            filter(false, fuse);              // exact lists at the start positions (2.)
            EMPS_BARRIER
            EMPS_MASTER tm.lap(PH_NB_LIST);
        }
        if (visc_pass) {
            viscosity();                      // 2.
            EMPS_MASTER tm.lap(PH_VISC);
        }
        move(false);                          // 3.
        EMPS_MASTER tm.lap(PH_MOVE);
        if (need_rebuild()) rebuild(u + 1);
        filter(P.collision, false, fcoll);    // exact lists, fluid pressure (5.), with
        EMPS_MASTER tm.lap(PH_NB_LIST);       // fcoll 4.; nowait:
        pressure_walls();                     // 5. the walls' reads positions only
        EMPS_MASTER tm.lap(PH_PRES);
        if (P.collision && !fcoll) {
            collision();                      // 4. into Uc; nowait: gradient() reads
            EMPS_MASTER tm.lap(PH_COLL);      //    neither U nor Uc
        }
        gradient();                           // 6.
        EMPS_MASTER tm.lap(PH_GRAD);
        move(true, P.collision);              // 7. (velocities after the collision)
        EMPS_MASTER tm.lap(PH_MOVE);
        if (need_rebuild()) rebuild(u + 2);
        if (P.viscosity) {                    // exact lists for the next step's 2. (with
            filter(false, fuse);              // it, fused), the fluid pressure of 8.
            EMPS_MASTER tm.lap(PH_NB_LIST);
        } else if (final_pressure) {
            pressure_fluid();                 // 8.
        }
        if (final_pressure) {
            pressure_walls();                 // 8. (the walls')
            EMPS_MASTER tm.lap(PH_PRES);
        }
        if (guard.on) guard.end(thread_id());
    }
    guard.update(team, std::chrono::duration<double>(PhaseTimer::clock::now() - w0).count());
    built = true;
    visc_ready = fuse;                        // Ac holds the next step's 2.
    nupd = u + 2;
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
