// thread_guard.hpp -- the busy-core guard of `openmp`: picks the team size of each step.
// A step's parallel region has a handful of barriers; when another process takes one of
// the cores, the thread that shares it is descheduled for whole time slices and every
// barrier waits for it, so a 2-thread step can take many times a 1-thread step. The
// guard measures each thread's CPU time against the step's wall time (CLOCK_THREAD_CPUTIME_ID;
// waiting threads spin, so on a quiet machine every thread is busy for nearly the whole
// step). A step whose least busy thread ran less than `min_busy` of the wall time sends
// the run to 1 thread for `hold` steps; then one step probes the full team again. A
// failed probe doubles the hold (up to max_hold), a good one resets it. The results do
// not depend on the team size (every sum runs in the same order at any thread count), so
// the guard changes the speed only. Part of the tuned solver (emps_tuned.hpp).
// Scheme: none (no numerics here). Deviations from docs/EMPS-SPEC.md: none.
#pragma once

#include <ctime>
#include <string>
#include <vector>

namespace emps {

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
    long first_hold = 128, max_hold = 4096;
    long hold = 0, next_hold = 128;
    long drops = 0, probes = 0;
    std::vector<long> steps_at;          // steps run at team size t (index t)
    struct alignas(64) Slot { double t0 = 0, cpu = 0; };
    std::vector<Slot> slot;

    void reset(int threads, bool enabled) {
        full = threads < 1 ? 1 : threads;
        on = enabled && full > 1;
        hold = 0;
        next_hold = first_hold;
        drops = probes = 0;
        steps_at.assign(full + 1, 0);
        slot.assign(full, Slot());
    }
    // the team of the next step
    int team() {
        if (!on) return full;
        if (hold > 0) {
            --hold;
            if (hold == 0) ++probes;
            return 1;
        }
        return full;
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
            hold = next_hold;
            next_hold = next_hold * 2 < max_hold ? next_hold * 2 : max_hold;
            ++drops;
        } else {
            next_hold = first_hold;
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

}  // namespace emps
