// thread_guard.hpp -- the busy-core guard of `openmp`: picks the team size of each step.
// A step's parallel region has a handful of barriers; when another process takes one of
// the cores, the thread that shares it is descheduled for whole time slices and every
// barrier waits for it, so a 2-thread step can take many times a 1-thread step. The
// guard measures each thread's CPU time against the step's wall time (CLOCK_THREAD_CPUTIME_ID;
// waiting threads spin, so on a quiet machine every thread is busy for nearly the whole
// step). `strikes` full-team steps in a row whose least busy thread ran less than `min_busy`
// of the wall time send the run to 1 thread for `hold` steps (one such step alone is a
// hiccup of the host, which a taken core is not: it takes every step); then a probe asks whether the full team gets its
// cores now: every thread spins until probe_s after the probe's start, and a thread that
// was not on a core for `min_busy` of that time fails it (a failed probe costs about one
// time slice, far less than a step with a thread descheduled at each barrier). A failed
// probe doubles the hold (up to max_hold); after a good one the next `probation` steps run
// the full team on trial: a bad one among them drops the team at once (doubling the hold
// again), and only a trial passed in full brings the hold back to first_hold, so a core
// that is free now and then does not cost two slow steps per probe. The results do
// not depend on the team size (every sum runs in the same order at any thread count), so
// the guard changes the speed only. Part of the tuned solver (emps_tuned.hpp).
// Scheme: none (no numerics here). Deviations from docs/EMPS-SPEC.md: none.
#pragma once

#include <chrono>
#include <ctime>
#include <string>
#include <vector>
#ifdef _OPENMP
#include <omp.h>
#endif

#ifndef EMPS_TUNED_NS
#error "thread_guard.hpp is part of emps_tuned.hpp: include that instead"
#endif

namespace emps {
namespace EMPS_TUNED_NS {   // one definition per variant (with and without OpenMP)

inline double thread_cpu_seconds() {
#if defined(CLOCK_THREAD_CPUTIME_ID)
    timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
#else
    return 0.0;
#endif
}

struct ThreadGuard {
    bool on = true;
    int full = 1;              // the requested team
    double min_busy = 0.7;     // least busy thread's CPU time / wall time of a good step
    double probe_busy = -1;    // the same for a good probe (< 0: min_busy)
    long first_hold = 32, max_hold = 2048;
    int strikes = 2, bad = 0;      // bad full-team steps needed in a row, and seen so far
    int probation = 8, trial = 0;  // full-team steps on trial after a good probe, and left
    double probe_s = 1e-3;
    long hold = 0, next_hold = 32;
    long drops = 0, probes = 0;
    std::vector<long> steps_at;          // steps run at team size t (index t)
    struct alignas(64) Slot { double t0 = 0, cpu = 0; };
    std::vector<Slot> slot;

    void reset(int threads, bool enabled) {
        full = threads < 1 ? 1 : threads;
        on = enabled && full > 1;
        hold = 0;
        bad = 0;
        trial = 0;
        next_hold = first_hold;
        drops = probes = 0;
        steps_at.assign(full + 1, 0);
        slot.assign(full, Slot());
    }
    // the team of the next step
    int team() {
        if (!on) return full;
        if (hold > 0) {
            if (--hold > 0) return 1;
            ++probes;
            if (!probe_ok()) {
                fail();
                return 1;
            }
            trial = probation;
        }
        return full;
    }
    void fail() {
        hold = next_hold;
        next_hold = next_hold * 2 < max_hold ? next_hold * 2 : max_hold;
        ++drops;
    }
    // does every thread of the full team get a core now?
    bool probe_ok() {
#ifdef _OPENMP
        using clk = std::chrono::steady_clock;
        for (Slot& x : slot) x.cpu = 0;
        const auto w0 = clk::now();
#pragma omp parallel num_threads(full)
        {
            const int t = omp_get_thread_num();
            const double c0 = thread_cpu_seconds();
            while (std::chrono::duration<double>(clk::now() - w0).count() < probe_s) {
            }
            slot[t].cpu = thread_cpu_seconds() - c0;
        }
        const double wall = std::chrono::duration<double>(clk::now() - w0).count();
        const double need = probe_busy < 0 ? min_busy : probe_busy;
        for (int t = 0; t < full; ++t)
            if (slot[t].cpu < need * wall) return false;
        return true;
#else
        return false;
#endif
    }
    // inside the region, each thread at its start and its end
    void begin(int t) { slot[t].t0 = thread_cpu_seconds(); }
    void end(int t) { slot[t].cpu = thread_cpu_seconds() - slot[t].t0; }
    // after the region: the step ran `team` threads for `wall` seconds
    void update(int team, double wall) {
        steps_at[team]++;
        if (!on || team != full || !(wall > 0)) return;
        double least = slot[0].cpu;
        for (int t = 1; t < team; ++t) least = slot[t].cpu < least ? slot[t].cpu : least;
        if (least < min_busy * wall) {
            if (trial > 0 || ++bad >= strikes) {   // on trial: at once
                bad = 0;
                trial = 0;
                fail();
            }
        } else {
            bad = 0;
            if (trial > 0) --trial;
            if (trial == 0) next_hold = first_hold;
        }
    }
    std::string summary() const {
        std::string s;
        for (size_t t = 1; t < steps_at.size(); ++t) {
            if (!steps_at[t]) continue;
            s += (s.empty() ? "" : ", ") + std::to_string(steps_at[t]) + " steps at " +
                 std::to_string(t) + (t == 1 ? " thread" : " threads");
        }
        return s.empty() ? "no steps" : s;
    }
};

}  // namespace EMPS_TUNED_NS
}  // namespace emps
