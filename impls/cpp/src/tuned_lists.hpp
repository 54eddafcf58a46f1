// tuned_lists.hpp -- the neighbour search of the tuned solver: cell sort (serial
// and parallel), Verlet candidate lists of the fluid and of the walls near it, the
// rebuild and its trigger (the two largest displacements against the skin).
// Part of the tuned solver `cpp` / `openmp`: member functions of class Tuned, which
// emps_tuned.hpp declares and then includes this file (once per variant's namespace).
// Scheme: docs/EMPS-SPEC.md section 2 (step 1, the neighbour structure); the speed devices and
// their rules are described at the top of emps_tuned.hpp. Deviations from the spec: none.
#pragma once

#ifndef EMPS_TUNED_NS
#error "tuned_lists.hpp is part of emps_tuned.hpp: include that instead"
#endif

namespace emps {
namespace EMPS_TUNED_NS {

// ---- rebuild: cell sort, candidate lists (inside the parallel region) ----

// counting sort of the live fluid into cells; ghosts are dropped. cnt is all zeros
// between builds; only the cells between the lowest and the highest fluid cell of
// this build and the previous one are rewritten (below them fcs = 0, above them
// fcs = nf), the whole grid when the fluid count changed.
template <typename Real, int D>
void Tuned<Real, D>::cell_sort() {
    const int fb = nw, fe = nw + nf;
    EMPS_FOR_STATIC
    for (int k = fb; k < fe; ++k) {
        if (gh[k]) continue;
        Real x[D];
        for (int a = 0; a < D; ++a) x[a] = X[a][k];
        cell[k] = cell_of(x);
    }
    // implicit barrier
#ifdef _OPENMP
    if (psort && team_size() > 1) {
        cell_sort_parallel();
        return;
    }
#endif
    EMPS_SINGLE
    cell_sort_serial();
}

template <typename Real, int D>
void Tuned<Real, D>::cell_sort_serial() {
    const int fb = nw, fe = nw + nf;
    int cmin = ncells, cmax = -1, live = 0;
    for (int k = fb; k < fe; ++k) {
        if (gh[k]) continue;
        const int c = cell[k];
        cnt[c]++;
        cmin = std::min(cmin, c);
        cmax = std::max(cmax, c);
        ++live;
    }
    int lo_ = std::min(cmin, pmin), hi_ = std::max(cmax, pmax);
    const bool full = !fcs_init || live != fcs[ncells];
    if (full) {
        lo_ = 0;
        hi_ = ncells - 1;
    }
    int s = 0;
    for (int c = lo_; c <= hi_; ++c) {
        const int m = cnt[c];
        fcs[c] = s;
        cnt[c] = s;   // becomes the fill pointer
        s += m;
    }
    if (full) fcs[ncells] = s;
    fcs_init = true;
    if (reorder) {
        for (int k = fb; k < fe; ++k) {
            if (gh[k]) continue;
            const int d = nw + cnt[cell[k]]++;
            move_to(k, d);
        }
        swap_spare();
        for (int q = 0; q < live; ++q) fidx[q] = nw + q;
    } else {
        int dst = nw;
        for (int k = fb; k < fe; ++k) {
            if (gh[k]) continue;
            if (dst != k) compact_to(k, dst);
            fidx[cnt[cell[dst]]++] = dst;
            ++dst;
        }
    }
    for (int k = nw; k < nw + live; ++k) gh[k] = 0;
    nf = live;
    for (int c = lo_; c <= hi_; ++c) cnt[c] = 0;
    pmin = cmin;
    pmax = cmax;
    maxc_ = 0;
    ++ncellsort;
}

template <typename Real, int D>
void Tuned<Real, D>::move_to(int k, int d) {   // reorder: fluid slot k into the spare arrays at d
    idt[d] = ids[k];
    cellt[d] = cell[k];
    for (int a = 0; a < D; ++a) {
        Xt[a][d] = X[a][k];
        Ut[a][d] = U[a][k];
    }
}
template <typename Real, int D>
void Tuned<Real, D>::compact_to(int k, int d) {   // no reorder: slot k down to d <= k in place
    ids[d] = ids[k];
    cell[d] = cell[k];
    for (int a = 0; a < D; ++a) {
        X[a][d] = X[a][k];
        U[a][d] = U[a][k];
    }
}
template <typename Real, int D>
void Tuned<Real, D>::swap_spare() {
    for (int a = 0; a < D; ++a) {
        X[a].swap(Xt[a]);
        U[a].swap(Ut[a]);
    }
    ids.swap(idt);
    cell.swap(cellt);
}

#ifdef _OPENMP
// parallel stable counting sort: thread t counts the live particles of its static
// chunk of slots per cell (hist[t * ncells + c]); the offset of (c, t) is the number
// of live particles in cells < c plus those of cell c in chunks < t, so the order
// within a cell is the slot order, as in the serial sort. The prefix sum runs over
// static blocks of the cells between the lowest and the highest fluid cell of this build
// and the previous one (the serial sort's range: below it fcs = 0, above it fcs = nf; the
// whole grid when the fluid count changed): block totals, a serial scan of nth numbers,
// block offsets.
template <typename Real, int D>
void Tuned<Real, D>::cell_sort_parallel() {
    const int fb = nw, fe = nw + nf;
    const int T = team_size(), t = thread_id();
    EMPS_SINGLE
    {
        if (hist.size() < size_t(T) * ncells + 4 * size_t(T) + 2)
            hist.assign(size_t(T) * ncells + 4 * size_t(T) + 2, 0);
    }
    int* h = hist.data() + size_t(t) * ncells;
    int* blk = hist.data() + size_t(T) * ncells;           // T block totals
    int* lv = blk + T;                                        // T live counts
    int* rng = lv + T;                                        // T (lowest, highest) cells
    // my chunk of slots (the same split as schedule(static))
    const int n = fe - fb;
    const int kb = fb + int((long long)n * t / T), ke = fb + int((long long)n * (t + 1) / T);
    int live = 0, cmin = ncells, cmax = -1;
    for (int k = kb; k < ke; ++k) {
        if (gh[k]) continue;
        const int c = cell[k];
        h[c]++;
        cmin = std::min(cmin, c);
        cmax = std::max(cmax, c);
        ++live;
    }
    lv[t] = live;
    rng[2 * t] = cmin;
    rng[2 * t + 1] = cmax;
    EMPS_BARRIER
    int total = 0, slive = 0, lo_c = ncells, hi_c = -1;
    for (int u = 0; u < T; ++u) {
        if (u < t) slive += lv[u];
        total += lv[u];
        lo_c = std::min(lo_c, rng[2 * u]);
        hi_c = std::max(hi_c, rng[2 * u + 1]);
    }
    int lo_ = std::min(lo_c, pmin), hi_ = std::max(hi_c, pmax);
    if (!fcs_init || total != fcs[ncells]) {
        lo_ = 0;
        hi_ = ncells - 1;
    }
    // block of cells of this thread
    const int nr = std::max(0, hi_ - lo_ + 1);
    const int cb = lo_ + int((long long)nr * t / T), ce = lo_ + int((long long)nr * (t + 1) / T);
    int sum = 0;
    for (int c = cb; c < ce; ++c)
        for (int u = 0; u < T; ++u) sum += hist[size_t(u) * ncells + c];
    blk[t] = sum;
    EMPS_BARRIER
    int s = 0;
    for (int u = 0; u < t; ++u) s += blk[u];
    // offsets: fcs[c] = start of cell c; hist(c, u) becomes the fill pointer
    for (int c = cb; c < ce; ++c) {
        fcs[c] = s;
        for (int u = 0; u < T; ++u) {
            int& x = hist[size_t(u) * ncells + c];
            const int m = x;
            x = s;
            s += m;
        }
    }
    EMPS_BARRIER
    if (reorder) {
        for (int k = kb; k < ke; ++k) {
            if (gh[k]) continue;
            const int d = nw + h[cell[k]]++;
            move_to(k, d);
        }
    } else {
        // stable compaction: my live slots go to nw + slive .. in order, into the
        // spare arrays (a thread's destinations may overlap another's sources)
        int dst = nw + slive;
        for (int k = kb; k < ke; ++k) {
            if (gh[k]) continue;
            move_to(k, dst);
            fidx[h[cell[k]]++] = dst;
            ++dst;
        }
    }
    EMPS_BARRIER
    EMPS_SINGLE
    {
        if (reorder) {
            swap_spare();
            for (int q = 0; q < total; ++q) fidx[q] = nw + q;
        } else {
            swap_spare();
        }
        fcs[ncells] = total;
        nf = total;
        fcs_init = true;
        pmin = lo_c;
        pmax = hi_c;
        maxc_ = 0;
        ++ncellsort;
    }
    // clear my histogram's fill pointers (the cells outside the range were never counted)
    if (lo_ <= hi_) std::fill(h + lo_, h + hi_ + 1, 0);
    EMPS_FOR_STATIC
    for (int k = nw; k < nw + nf; ++k) gh[k] = 0;
}
#endif

// candidate lists of the fluid: every particle within rc (walls then fluid, row by
// row of the stencil); Xb = the positions now. Grows the lists and redoes when a
// particle has more than ccap candidates.
template <typename Real, int D>
void Tuned<Real, D>::build_candidates() {
    const int fb = nw;
    std::vector<int> buf(256), spans(4 * size_t(ns) + 2);
    int* sl = spans.data();
    int* sn = sl + 2 * ns + 1;
    for (;;) {
        int maxc = 0;
        const int nfl = nf;
        EMPS_FOR_NOWAIT
        for (int q = 0; q < nfl; ++q) {
            const int k = fb + q;
            Real xi[D];
            for (int a = 0; a < D; ++a) {
                xi[a] = X[a][k];
                Xb[a][k] = xi[a];
            }
            const int c = cell[k];
            const Real rc2_ = rc2;
            const Real* xs[D];
            for (int a = 0; a < D; ++a) xs[a] = X[a].data();
            int tot = 0, m = 0;
            if (reorder) {
                // the slot ranges of every stencil row in walk order (walls, then fluid in
                // cell order: slot = nw + position in the sort), the empty ones left out
                int nsp = 0;
                for (int s = 0; s < ns; ++s) {
                    const int row = c + roff[s], xr = rxr[s];
                    const int w0 = wcs[row - xr], wn = wcs[row + xr + 1] - w0;
                    const int f0 = nw + fcs[row - xr], fn = nw + fcs[row + xr + 1] - f0;
                    sl[nsp] = w0;
                    sn[nsp] = wn;
                    nsp += wn > 0;
                    sl[nsp] = f0;
                    sn[nsp] = fn;
                    nsp += fn > 0;
                    tot += wn + fn;
                }
                if (int(buf.size()) < tot + 16) buf.resize(2 * (tot + 16));
                m = select_spans<D>(simd, sl, sn, nsp, xs, xi, rc2_, k, buf.data());
            } else {
                for (int s = 0; s < ns; ++s) {
                    const int row = c + roff[s], xr = rxr[s];
                    tot += wcs[row + xr + 1] - wcs[row - xr] + fcs[row + xr + 1] - fcs[row - xr];
                }
                if (int(buf.size()) < 2 * (tot + 16)) buf.resize(4 * (tot + 16));
                m = gather_within(k, c, tot, xs, xi, rc2_, buf.data());
            }
            const int* b = buf.data();
            const size_t base = size_t(q) * ccap;
            const int mm = std::min(m, ccap);
            std::memcpy(&cl_j[base], b, sizeof(int) * size_t(mm));
            cl_cnt[q] = m;
            maxc = std::max(maxc, m);
        }
        EMPS_CRITICAL
        maxc_ = std::max(maxc_, maxc);
        EMPS_BARRIER
        if (maxc_ <= ccap) break;   // every thread reads the same value
        EMPS_BARRIER
        EMPS_SINGLE
        {
            ccap = maxc_ + 16;   // a compressed region: grow and redo
            alloc_lists();
            maxc_ = 0;
        }
    }
}

// the candidates of fluid slot k in cell c without renumbering (option reorder = 0): the
// examined slots of every stencil row in walk order (walls, then the fluid by the index
// array) gathered into one flat list after b's first tot + 16 entries, then tested in one
// loop (select_within) into b; their count
template <typename Real, int D>
int Tuned<Real, D>::gather_within(int k, int c, int tot, const Real* const* xs, const Real* xi,
                                  Real rc2_, int* b) const {
    int* ix = b + tot + 16;
    int n = 0;
    for (int s = 0; s < ns; ++s) {
        const int row = c + roff[s], xr = rxr[s];
        for (int p = wcs[row - xr], pe = wcs[row + xr + 1]; p < pe; ++p) ix[n++] = p;
        for (int p = fcs[row - xr], pe = fcs[row + xr + 1]; p < pe; ++p) ix[n++] = fidx[p];
    }
    return select_within(ix, n, xs, xi, rc2_, k, b);
}

// candidate lists of the walls near the fluid: the fluid particles within rc of
// each wall, read off the fluid's candidate lists (the test is symmetric: r^2 is
// the same number both ways), in fluid slot order, as one CSR array; a wall with
// none keeps (gets back) its static pressure; wnear lists the walls with one. The
// transposition is a counting sort over static chunks of the fluid: thread t counts its
// chunk's entries per wall (whist row t), one scan turns the counts into fill pointers
// (wall k's entries of chunk t after those of the chunks before it), and each thread
// fills its own chunk's, so every wall's list is in fluid slot order at any team size.
template <typename Real, int D>
void Tuned<Real, D>::build_wall_candidates() {
    const int nfl = nf, T = team_size(), t = thread_id();
    EMPS_SINGLE
    {
        if (whist.size() < size_t(T) * nw) whist.assign(size_t(T) * nw, 0);
    }
    int* h = whist.data() + size_t(t) * nw;
    std::fill(h, h + nw, 0);
    const int qb = int((long long)nfl * t / T), qe = int((long long)nfl * (t + 1) / T);
    for (int q = qb; q < qe; ++q) {
        const int* cj = &cl_j[size_t(q) * ccap];
        for (int p = 0, m = cl_cnt[q]; p < m; ++p)
            if (cj[p] < nw) h[cj[p]]++;
    }
    EMPS_BARRIER
    EMPS_SINGLE
    {
        int s = 0;
        wnear.clear();
        for (int k = 0; k < nw; ++k) {
            woff[k] = s;
            for (int u = 0; u < T; ++u) {
                int& x = whist[size_t(u) * nw + k];
                const int m = x;
                x = s;
                s += m;
            }
            if (s > woff[k]) wnear.push_back(k);
            else Pr[k] = pst[k];
        }
        woff[nw] = s;
        wmax = 0;
        for (int k : wnear) wmax = std::max(wmax, woff[k + 1] - woff[k]);
        if (wcl.size() < size_t(s) + 1) wcl.resize(size_t(s) + s / 4 + 1);
    }
    for (int q = qb; q < qe; ++q) {
        const int* cj = &cl_j[size_t(q) * ccap];
        for (int p = 0, m = cl_cnt[q]; p < m; ++p)
            if (cj[p] < nw) wcl[h[cj[p]]++] = nw + q;
    }
    EMPS_BARRIER
}

// rebuild at position update number upd (-1: a kernel call, the skin stays)
template <typename Real, int D>
void Tuned<Real, D>::rebuild(long upd) {
    if (first_build) {   // walls all at their static pressure; lists empty
        EMPS_FOR_STATIC
        for (int k = 0; k < nw; ++k) Pr[k] = pst[k];
        EMPS_SINGLE
        first_build = false;
    }
    cell_sort();
    EMPS_MASTER tm.lap(PH_NB_BUILD);
    EMPS_SINGLE
    {
        maxc_ = 0;
        if (upd >= 0) adapt_skin(upd);
    }
    build_candidates();
    EMPS_SINGLE
    maxc_ = 0;
    build_wall_candidates();
    EMPS_SINGLE
    ++nrebuild;
    EMPS_MASTER tm.lap(PH_VERLET);
}

// the skin of the lists about to be built (skin_steps > 0; one thread): the two largest
// displacements since the last rebuild, d1 + d2, per step since it (position updates / 2)
// is the rate; the next skin is skin_steps x rate (skin_cost = 0) or the balanced skin at
// that rate (skin_cost > 0, emps_common.hpp) within [SKIN_MIN_L0, SKIN_MAX_L0] l0.
// The first lists keep the initial skin. Only the candidate radius and the stencil's
// reach change: the cells, the walk and the r < re test at every use stay as they are.
template <typename Real, int D>
void Tuned<Real, D>::adapt_skin(long upd) {
    const long since = upd - upd_build;
    upd_build = upd;
    if (skin_steps <= 0 || nrebuild == 0 || since <= 0) return;
    double d1, d2;
    top_two(d1, d2);
    const double rate = (std::sqrt(d1) + std::sqrt(d2)) / (0.5 * double(since));
    const double want = skin_cost > 0 ? balanced_skin(rate, skin_cost, P.re, D) : skin_steps * rate;
    const double s = std::min(std::max(want, SKIN_MIN_L0 * P.l0), SKIN_MAX_L0 * P.l0);
    if (s != skin) {
        set_skin(s);
        build_stencil();
    }
}

// the two largest squared displacements since the rebuild over all threads
template <typename Real, int D>
void Tuned<Real, D>::top_two(double& d1, double& d2) const {
    d1 = 0;
    d2 = 0;
    for (const Top2& t : top) {
        for (double d : {t.d1, t.d2}) {
            if (!(d <= d1)) {
                d2 = d1;
                d1 = d;
            } else if (!(d <= d2)) {
                d2 = d;
            }
        }
    }
}

// does any pair within re now possibly lie outside the candidate radius? (after a
// move, every thread reads every thread's top two: all take the same decision)
template <typename Real, int D>
bool Tuned<Real, D>::need_rebuild() const {
    if (skin <= 0) return true;
    double d1, d2;
    top_two(d1, d2);
    return !(std::sqrt(d1) + std::sqrt(d2) <= skin);
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
