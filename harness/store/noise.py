"""How quiet the machine was while a run was timed, and the run's compact per-step samples.

Every record keeps, in `timings.noise`, the load average and the CPU frequency read just
before and just after the timed repeats, the cores that other work kept busy meanwhile
(`other_cores`: the machine's busy CPU time over the timed region, from /proc/stat, less the
run's own process CPU time, per second of wall time), `steal_cores` (the CPU time a hypervisor
gave to other guests while this machine's vCPUs wanted it, per second of wall time: on a virtual
machine the host's noise, which no process here causes; part of other_cores), the spread of
its per-step samples and
of its repeats, and `unstable`: None, or a short reason ("other work used 1.3 of 2 cores (2
threads of its own)") when the timing is not to be trusted. `classify` is the one place
that decides.

`core_taken` says, for a threaded run, whether a core was taken while it was timed: by the
harness's own spinner (a busy-core run, tags.conditions) or by other work; a busy-core run's
instability is judged without the cores kept busy on purpose (`unstable_reason`).

`timings.samples` keeps what a later comparison (`emps compare`) needs: a fixed-size,
evenly spaced sample of the per-step times of every repeat (each the mean step time of one
chunk of steps between outputs, rounded to float32-like precision) and each repeat's median.
"""

from __future__ import annotations

import glob
import math
import os
from pathlib import Path
from typing import Optional

import numpy as np

# --- thresholds of `classify` -----------------------------------------------------------
# Busy while timed: the cores other work kept busy during the timed region plus the run's own
# threads exceed the logical cores by more than OTHER_SLACK (measured, no lag). Where that
# measure is missing (no /proc/stat, older records) the load average decides, below.
OTHER_SLACK = 0.25
# The machine is busy when the load of other work plus the run's own threads exceeds its
# logical cores by more than LOAD_SLACK (the 1-minute load average lags and includes the
# run's own warm-up, hence the slack). Other work: the load before the timed region, or the
# load after it less the run's own threads, whichever is larger.
LOAD_SLACK = 0.5
# Repeats of one run whose solver times differ by more than this fraction of their median.
REPEAT_SPREAD_MAX = 0.30
# Median change between successive per-step samples, over their median: a measure of jitter
# that the flow's slow trend (the cost per step grows as the column collapses) does not raise.
JITTER_MAX = 0.25
# The hypervisor kept more than this many cores' worth of time from the machine (steal time).
STEAL_MAX = 0.05
# CPU frequency falling by more than this fraction during the timed region (throttling).
FREQ_DROP_MAX = 0.10
# A threaded run had a core taken while timed: other work kept at least this much of a core
# busy (core_taken; `emps bench` says so under its table).
CORE_TAKEN = 0.5

# --- compact samples ----------------------------------------------------------------------
SAMPLE_MAX = 64          # per-step samples kept per record
SAMPLE_DIGITS = 5        # significant digits kept (about float32's resolution of timings)


def load_average() -> Optional[float]:
    """The 1-minute load average; None where the system has none."""
    try:
        return round(float(os.getloadavg()[0]), 2)
    except (OSError, AttributeError):
        return None


def cpu_freq_mhz() -> Optional[float]:
    """Mean current CPU frequency in MHz (cpufreq, else /proc/cpuinfo); None where unknown."""
    vals = []
    for p in glob.glob("/sys/devices/system/cpu/cpu[0-9]*/cpufreq/scaling_cur_freq"):
        try:
            vals.append(float(Path(p).read_text().strip()) / 1000.0)
        except (OSError, ValueError):
            continue
    if not vals:
        try:
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.lower().startswith("cpu mhz"):
                    try:
                        vals.append(float(line.split(":", 1)[1]))
                    except ValueError:
                        continue
        except OSError:
            pass
    vals = [v for v in vals if math.isfinite(v) and v > 0]
    return round(sum(vals) / len(vals), 1) if vals else None


def cpu_times() -> Optional[tuple]:
    """(seconds of busy CPU time of the whole machine since boot, this process's CPU time,
    wall clock, seconds of steal time since boot) now; None without /proc/stat. Busy time
    counts steal time (the vCPUs were wanted, the host ran another guest)."""
    import time
    try:
        with open("/proc/stat", "rb") as f:
            head = f.readline(4096).split()
        if not head or head[0] != b"cpu":
            return None
        ticks = [int(x) for x in head[1:11]]
        idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)        # idle + iowait
        busy = sum(ticks[:8]) - idle                                   # no guest time twice
        steal = ticks[7] if len(ticks) > 7 else 0
        hz = os.sysconf("SC_CLK_TCK")
        return (busy / hz, time.process_time(), time.perf_counter(), steal / hz)
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def probe() -> dict:
    """Load average, CPU frequency and CPU times now."""
    return {"load": load_average(), "freq_mhz": cpu_freq_mhz(), "cpu": cpu_times()}


def other_cores(before: Optional[tuple], after: Optional[tuple]) -> Optional[float]:
    """Cores kept busy by other work between two cpu_times() (None when unknown or the
    interval is too short for the kernel's tick)."""
    if not before or not after:
        return None
    wall = after[2] - before[2]
    if wall < 0.2:
        return None
    return max(0.0, ((after[0] - before[0]) - (after[1] - before[1])) / wall)


def steal_cores(before: Optional[tuple], after: Optional[tuple]) -> Optional[float]:
    """Cores' worth of steal time between two cpu_times() (None when unknown, or the
    interval is too short for the kernel's tick)."""
    if not before or not after or len(before) < 4 or len(after) < 4:
        return None
    wall = after[2] - before[2]
    if wall < 0.2:
        return None
    return max(0.0, (after[3] - before[3]) / wall)


def _rel(num: float, med: float) -> Optional[float]:
    return float(num / med) if med > 0 and math.isfinite(num) else None


def spread_rel(samples: list[float]) -> Optional[float]:
    """(p90 - p10) / median of the per-step samples."""
    if len(samples) < 2:
        return None
    p10, p50, p90 = np.percentile(samples, [10, 50, 90])
    return _rel(p90 - p10, p50)


def jitter_rel(per_repeat: list[list[float]]) -> Optional[float]:
    """Median |difference| between successive samples of one repeat, over the median sample."""
    diffs = [abs(b - a) for rep in per_repeat for a, b in zip(rep, rep[1:])]
    allv = [x for rep in per_repeat for x in rep]
    if not diffs or not allv:
        return None
    return _rel(float(np.median(diffs)), float(np.median(allv)))


def repeat_spread_rel(totals: list[float]) -> Optional[float]:
    """(max - min) / median of the repeats' solver times (None for one repeat)."""
    if len(totals) < 2:
        return None
    return _rel(max(totals) - min(totals), float(np.median(totals)))


def classify(noise: dict, cores: Optional[int], threads: int = 1) -> Optional[str]:
    """None when the timing looks trustworthy, else a short reason (reasons joined by '; ')."""
    why = []
    lb, la = noise.get("load_before"), noise.get("load_after")
    cores = cores or os.cpu_count() or 1
    oc = noise.get("other_cores")
    others = max([x for x in (lb, (la - threads) if la is not None else None) if x is not None],
                 default=None)
    if oc is not None:
        if oc + threads > cores + OTHER_SLACK:
            why.append(f"other work used {oc:.1f} of {cores} cores ({threads} thread"
                       f"{'s' if threads != 1 else ''} of its own)")
    elif others is not None and max(others, 0.0) + threads > cores + LOAD_SLACK:
        load = max(x for x in (lb, la) if x is not None)
        why.append(f"load {load:.1f} on {cores} cores ({threads} thread"
                   f"{'s' if threads != 1 else ''} of its own)")
    st = noise.get("steal_cores")
    if isinstance(st, (int, float)) and st > STEAL_MAX:
        why.append(f"the hypervisor took {st:.2f} of {cores} cores (steal time)")
    rs = noise.get("repeat_spread_rel")
    if rs is not None and rs > REPEAT_SPREAD_MAX:
        why.append(f"repeats differ by {rs:.0%} of their median")
    jt = noise.get("jitter_rel")
    if jt is not None and jt > JITTER_MAX:
        why.append(f"per-step jitter {jt:.0%} of the median")
    fb, fa = noise.get("freq_mhz_before"), noise.get("freq_mhz_after")
    if fb and fa and fa < fb * (1.0 - FREQ_DROP_MAX):
        why.append(f"CPU frequency fell from {fb:.0f} to {fa:.0f} MHz")
    return "; ".join(why) or None


def summarize(before: dict, after: dict, per_repeat: list[list[float]], totals: list[float],
              threads: int, cores: Optional[int] = None) -> dict:
    """The record's timings.noise from the probes around the timed region and its samples."""
    allv = [x for rep in per_repeat for x in rep]
    noise = {"load_before": before.get("load"), "load_after": after.get("load"),
             "freq_mhz_before": before.get("freq_mhz"), "freq_mhz_after": after.get("freq_mhz"),
             "cores": cores or os.cpu_count(),
             "other_cores": other_cores(before.get("cpu"), after.get("cpu")),
             "steal_cores": steal_cores(before.get("cpu"), after.get("cpu")),
             "spread_rel": spread_rel(allv), "jitter_rel": jitter_rel(per_repeat),
             "repeat_spread_rel": repeat_spread_rel(totals)}
    noise = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in noise.items()}
    noise["unstable"] = classify(noise, noise["cores"], threads)
    return noise


def _short(x: float) -> float:
    return float(f"{float(np.float32(x)):.{SAMPLE_DIGITS}g}")


def compact_samples(per_repeat: list[list[float]]) -> dict:
    """At most SAMPLE_MAX per-step samples, evenly spaced over all repeats (in order), and
    each repeat's median; `n`: how many samples there were."""
    allv = [x for rep in per_repeat for x in rep]
    if not allv:
        return {}
    if len(allv) > SAMPLE_MAX:
        idx = np.unique(np.linspace(0, len(allv) - 1, SAMPLE_MAX).round().astype(int))
        kept = [allv[i] for i in idx]
    else:
        kept = allv
    return {"per_step_s": [_short(x) for x in kept],
            "repeat_median_s": [_short(float(np.median(rep))) for rep in per_repeat if rep],
            "n": len(allv)}


def busy_cores(rec: dict) -> int:
    """The cores the harness kept busy on purpose while the run was timed (its busy-core
    variant: tags.conditions.busy_cores), 0 for a plain run."""
    c = ((rec.get("tags") or {}).get("conditions") or {})
    v = c.get("busy_cores") if isinstance(c, dict) else None
    return int(v) if isinstance(v, int) and not isinstance(v, bool) and v > 0 else 0


def unstable_reason(rec: dict) -> Optional[str]:
    """A record's `timings.noise.unstable` (None for a quiet run or an older record). For a
    busy-core run the cores the harness kept busy on purpose are not other work: its noise is
    classified again without them."""
    n = (rec.get("timings") or {}).get("noise") or {}
    if not isinstance(n, dict):
        return None
    b = busy_cores(rec)
    if b and n:
        less = dict(n)
        for k in ("other_cores", "load_before", "load_after"):
            if isinstance(less.get(k), (int, float)):
                less[k] = max(0.0, less[k] - b)
        threads = int(((rec.get("impl") or {}).get("threads")) or 1)
        return classify(less, less.get("cores"), threads)
    u = n.get("unstable")
    return u if isinstance(u, str) and u else None


def core_taken(rec: dict) -> Optional[str]:
    """For a threaded run (more than one thread): whether a core was taken while it was
    timed, and by what: the harness's own spinner (busy_cores), or other work keeping at
    least CORE_TAKEN of a core busy (other_cores; where that is missing, the load before
    the run); None for a 1-thread run or a quiet one."""
    threads = int(((rec.get("impl") or {}).get("threads")) or 1)
    if threads <= 1:
        return None
    n = (rec.get("timings") or {}).get("noise") or {}
    n = n if isinstance(n, dict) else {}
    b = busy_cores(rec)
    oc = n.get("other_cores")
    cores = n.get("cores") or os.cpu_count() or 1
    if b:
        extra = (f"; other work besides: {oc - b:.1f} cores"
                 if isinstance(oc, (int, float)) and oc - b >= CORE_TAKEN else "")
        return f"{b} of {cores} cores kept busy on purpose (the harness's spinner){extra}"
    if isinstance(oc, (int, float)):
        return f"other work kept {oc:.1f} of {cores} cores busy" if oc >= CORE_TAKEN else None
    lb = n.get("load_before")
    if isinstance(lb, (int, float)) and lb >= CORE_TAKEN:
        return f"load {lb:.1f} on {cores} cores before the run"
    return None
