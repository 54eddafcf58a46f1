// tuned_info.hpp -- introspection of the tuned solver: one pass timed alone (kernel),
// the memory its arrays hold, and the details it reports (list lengths, skin, options
// in force). Part of the tuned solver `cpp` / `openmp`: member functions of class Tuned,
// which emps_tuned.hpp declares and then includes this file. Scheme: none of its own
// (docs/EMPS-SPEC.md is followed by tuned_step.hpp). Deviations from the spec: none.
#pragma once

#ifndef EMPS_TUNED_NS
#error "tuned_info.hpp is part of emps_tuned.hpp: include that instead"
#endif

namespace emps {
namespace EMPS_TUNED_NS {

template <typename Real, int D>
double Tuned<Real, D>::kernel(const std::string& name, int reps) {
#ifdef _OPENMP
    set_schedule();
#endif
    static const char* known[] = {"neighbour_build", "neighbour_list", "viscosity", "pressure",
                                  "pressure_list", "gradient", "collision", "cell_sort"};
    int id = -1;
    for (int q = 0; q < 8; ++q)
        if (name == known[q]) id = q;
    if (id < 0) throw std::invalid_argument("unknown kernel '" + name + "'");
    tm.start();
    visc_ready = false;   // the passes below may overwrite Ac
    if (!built) {
        EMPS_PARALLEL {
            rebuild();
            filter(false);
        }
        built = true;
    }
    auto t0 = PhaseTimer::clock::now();
    for (int r = 0; r < reps; ++r) {
        EMPS_PARALLEL {
            switch (id) {
                case 0: rebuild(); break;
                case 1: filter(true); break;
                case 2: viscosity(); break;
                case 3: pressure_fluid(); pressure_walls(); break;
                case 4: pressure_walls(); break;
                case 5: gradient(); break;
                case 6: collision(); break;
                default: cell_sort(); break;
            }
        }
        if (id == 7 || id == 0) {   // the lists refer to the old order: redo them
            EMPS_PARALLEL {
                if (id == 7) build_candidates();
                filter(false);
            }
        }
    }
    return std::chrono::duration<double>(PhaseTimer::clock::now() - t0).count();
}

template <typename Real, int D>
std::size_t Tuned<Real, D>::memory_bytes() const {
    std::size_t b = vbytes(pos0) + vbytes(vel0) + vbytes(prs0) + vbytes(typ0);
    for (int a = 0; a < D; ++a)
        b += vbytes(X[a]) + vbytes(U[a]) + vbytes(Xt[a]) + vbytes(Ut[a]) + vbytes(Uc[a]) +
             vbytes(Ac[a]) + vbytes(Xb[a]);
    b += vbytes(Pr) + vbytes(ids) + vbytes(idt) + vbytes(cell) + vbytes(cellt) +
         vbytes(gh);
    b += vbytes(cnt) + vbytes(wcs) + vbytes(fcs) + vbytes(wnear) + vbytes(fidx);
    b += vbytes(nww) + vbytes(pst) + vbytes(cl_cnt) + vbytes(cl_j) + vbytes(nl_cnt) +
         vbytes(nl_j) + vbytes(nl_w) + vbytes(ncl) + vbytes(wcl) + vbytes(woff) + vbytes(hist) + vbytes(whist);
    return b;
}

template <typename Real, int D>
std::map<std::string, std::string> Tuned<Real, D>::details() const {
    // list lengths now: candidates and neighbours per fluid particle, fluid
    // candidates per wall near the fluid
    long sc = 0, sn = 0, sw = 0, nwa = 0;
    for (int q = 0; q < nf; ++q) {
        sc += cl_cnt[q];
        sn += nl_cnt[q];
    }
    for (int k = 0; k < nw; ++k)
        if (woff[k + 1] > woff[k]) {
            sw += woff[k + 1] - woff[k];
            ++nwa;
        }
    std::string g;
    for (int a = 0; a < D; ++a) g += (a ? "x" : "") + std::to_string(nb[a]);
    return {{"layout", std::string("SoA, walls static first, fluid ") +
                           (reorder ? "renumbered in cell order at every rebuild"
                                    : "in load order (index array sorted by cell)")},
            {"search", skin > 0 ? "Verlet lists within re + skin, rebuilt when the two "
                                  "largest displacements add up to more than the skin; "
                                  "exact r < re lists after every position update"
                                : "candidate lists rebuilt at every position update "
                                  "(skin 0); exact r < re lists from them"},
            {"skin_l0", trim(skin / P.l0)},
            {"skin_m", trim(skin)},
            {"skin_initial_l0", trim(skin_l0)},
            {"skin_steps", std::to_string(skin_steps)},
            {"skin_cost", trim(skin_cost)},
            {"skin_rule", skin_steps <= 0 ? "fixed"
                          : skin_cost > 0
                              ? "re-chosen at each rebuild: the skin of least modelled cost per "
                                "step at the displacement rate since the last rebuild (a "
                                "rebuild costing skin_cost exact-list passes), within [0.05, 1] l0"
                              : "re-chosen at each rebuild: skin_steps x (d1 + d2) per step "
                                "since the last rebuild, within [0.05, 1] l0"},
            {"stencil_reach", std::to_string(pad)},
            {"cells", g},
            {"cell_width_m", std::to_string(cw)},
            {"cells_per_re", std::to_string(M)},
            {"stencil_rows", std::to_string(ns)},
            {"reorder", reorder ? "1" : "0"},
            {"cell_sort", (psort && nth > 1) ? "parallel (per-thread histograms)" : "serial"},
            {"cell_sorts", std::to_string(ncellsort)},
            {"neighbour_list_cap", std::to_string(ccap)},
            {"candidates_per_fluid", trim(nf ? double(sc) / nf : 0.0)},
            {"neighbours_per_fluid", trim(nf ? double(sn) / nf : 0.0)},
            {"neighbour_pairs", std::to_string(sn)},
            {"walls_near_fluid", std::to_string(nwa)},
            {"candidates_per_wall", trim(nwa ? double(sw) / nwa : 0.0)},
            {"final_pressure", eager ? "every step" : "last step of each advance() call"},
            {"viscosity_pass", fuse_visc ? "in the list pass after the corrector" : "own pass"},
            {"collision_pass", fuse_coll ? "in the list pass after the predictor" : "own pass"},
            {"schedule", sched},
            {"list_weights_isa", EMPS_CLONES_ISA},
            {"list_select_isa", simd ? "avx2" : "portable"},
            {"thread_guard", nth == 1 ? "off (1 thread)" : guard_on ? "on" : "off"},
            {"thread_guard_steps", guard.summary()},
            {"thread_guard_drops", std::to_string(guard.drops)}};
}

}  // namespace EMPS_TUNED_NS
}  // namespace emps
