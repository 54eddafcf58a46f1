"""The one way to drive a solver: construct (options checked against the registry's
schema), load, prepare, advance to event steps, synchronize, read the state, close.

Timing rules, the same for every caller: construction + load is setup, prepare() (with
a synchronize) is compile, and an advance is timed only between its call and the end of
the synchronize() that follows, so asynchronous (GPU) work is inside the clock and the
state copy-out is outside it. `harness.run.runner.run_case` is the record-writing caller;
agreement checks, GPU checks, micro-benchmarks, studies and tests use this class too.
"""

from __future__ import annotations

import time
from typing import Iterable, Optional

from emps_bench import impls
from emps_bench.impls.base import Options, Params, State


class Driver:
    def __init__(self, name: str, params: Params, precision: str = "f64", threads: int = 1,
                 extra: Optional[dict] = None):
        spec = impls.get(name)
        spec.check_options(extra)                   # ValueError naming the option
        cls = impls.solver_class(name)              # Unavailable with the reason
        self.name, self.params = name, params
        t0 = time.perf_counter()
        self.solver = cls(params, Options(precision=precision, threads=threads,
                                          extra=dict(extra or {})))
        self.setup_s = time.perf_counter() - t0
        self.compile_s = 0.0
        self.solver_s = 0.0        # timed advances since the last load()
        self.wall_s = 0.0          # the same by the harness's clock, always
        self.step = 0

    # context manager: close() even when a step raises
    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def load(self, state: State) -> None:
        t0 = time.perf_counter()
        self.solver.load(state.copy())
        self.setup_s += time.perf_counter() - t0
        self.step = 0
        self.solver_s = 0.0
        self.wall_s = 0.0

    def prepare(self) -> float:
        t0 = time.perf_counter()
        self.solver.prepare()
        self.solver.synchronize()
        el = time.perf_counter() - t0
        self.compile_s += el
        return el

    def advance(self, n: int) -> float:
        """n steps; the seconds between the call and the end of synchronize()."""
        if n <= 0:
            return 0.0
        t0 = time.perf_counter()
        self.solver.advance(n)
        self.solver.synchronize()
        el = time.perf_counter() - t0
        self.wall_s += el
        own = self.solver.solver_seconds() if hasattr(self.solver, "solver_seconds") else None
        if own is not None:         # an external program's own clock (its start-up and I/O
            el = float(own)         # stay in wall_s and its info())
        self.step += n
        self.solver_s += el
        return el

    def advance_to(self, step: int) -> float:
        return self.advance(step - self.step)

    def state(self) -> State:
        return self.solver.state()

    def phase_times(self) -> dict:
        return self.solver.phase_times()

    def info(self) -> dict:
        return self.solver.info()

    def close(self) -> None:
        """Releases the solver; an error while closing is reported, not hidden."""
        s, self.solver = getattr(self, "solver", None), None
        if s is not None:
            s.close()


def states_at(name: str, params: Params, state0: State, steps: Iterable[int],
              precision: str = "f64", threads: int = 1, extra: Optional[dict] = None,
              prepare: bool = True) -> tuple[dict, float, dict]:
    """{step: State} after each cumulative step count (sorted), the solver seconds, info()."""
    out = {}
    with Driver(name, params, precision, threads, extra) as d:
        d.load(state0)
        if prepare:
            d.prepare()
        for k in sorted(set(int(s) for s in steps)):
            d.advance_to(k)
            out[k] = d.state()
        return out, d.solver_s, d.info()
