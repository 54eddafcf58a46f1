"""A core kept busy on purpose while one planned run is timed: the busy-core variant of the
bench plans (a threaded run whose other core is taken, as on a shared machine).

`spinning(n)` starts n processes that spin on one core each (the last cores of this
process's affinity set, pinned where the system allows it), waits until they run, and
stops them when the block ends, however it ends (an exception, a failed run). The run's
record carries tags.conditions {"busy_cores": n} (its run key differs from the plain run's,
harness.store.keys) and tags.busy (the spinners' cores), set by the planner.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from typing import Iterator, Optional

SPIN = "while True:\n    pass\n"
START_WAIT_S = 5.0          # the most a spinner may take to start spinning
STOP_WAIT_S = 5.0           # after terminate(), before kill()

# every spinner started and not yet reaped by this process (pid -> Popen), for tests and
# for a last clean-up
LIVE: dict = {}


def spinner_cores(n: int) -> list[int]:
    """The cores the n spinners take: the last n of this process's affinity set (all cores
    where there is no affinity call); fewer where there are fewer cores."""
    try:
        cores = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = list(range(os.cpu_count() or 1))
    return cores[-n:] if n > 0 else []


def _cpu_s(pid: int) -> Optional[float]:
    """CPU seconds of a process so far (Linux /proc), None where unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _start(core: Optional[int]) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", SPIN], stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    LIVE[p.pid] = p
    if core is not None:
        try:
            os.sched_setaffinity(p.pid, {core})
        except (AttributeError, OSError):
            pass
    return p


def _stop(p: subprocess.Popen) -> None:
    try:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(STOP_WAIT_S)
    finally:
        LIVE.pop(p.pid, None)


@contextlib.contextmanager
def spinning(n: int) -> Iterator[dict]:
    """n spinning processes for the block; yields {"busy_cores": n, "cores": [...],
    "pids": [...]}. They are stopped when the block ends, whatever ends it."""
    cores = spinner_cores(n)
    procs: list = []
    try:
        for i in range(n):
            procs.append(_start(cores[i] if i < len(cores) else None))
        t0 = time.perf_counter()
        while procs and time.perf_counter() - t0 < START_WAIT_S:
            if all((_cpu_s(p.pid) or 0.0) > 0.0 or p.poll() is not None for p in procs):
                break
            time.sleep(0.02)
        dead = [p.pid for p in procs if p.poll() is not None]
        if dead:
            raise RuntimeError(f"busy-core spinner {dead} exited before the run")
        yield {"busy_cores": n, "cores": cores, "pids": [p.pid for p in procs]}
    finally:
        for p in procs:
            _stop(p)
