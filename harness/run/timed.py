"""The timed execution of one run, everything of it that touches the implementation: the
scene, the solver's construction and copy-in, compile/JIT (`prepare`), warm-up, then the
repeats, each timed in chunks of steps between the outputs and checks (the solver clock is
read after `synchronize()`, by harness.run.drive). Outputs, checks and snapshots are made in
the first repeat and timed apart (output time); later repeats restart from the initial state
and only time the solver. Pressure sensors sampled between outputs (RunConfig.sample_sensors):
True samples them in the first repeat, whose chunks they cut (a measurement run: emps
validate); "pass" samples them in an untimed measurement pass before the timed repeats, which
then stop at the outputs and checks only (a case that asks for its sensors in every run:
observables.measurement.sample_in_runs). In this process, or in the child of
harness.run.isolated."""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import CaseError
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene_cached
from emps_bench.harness.run import energy
from emps_bench.harness.run.config import RunError
from emps_bench.harness.run.drive import Driver
from emps_bench.harness.run.observables import Observer, empty_series
from emps_bench.harness.run.record import rounded
from emps_bench.harness.run.stability import Monitor
from emps_bench.harness.store import noise
from emps_bench.impls.base import Unavailable

# The fewest chunks a repeat is timed in (a chunk: the steps between two outputs or checks,
# or n_steps / MIN_CHUNKS steps when those are fewer): the per-step samples of a short run.
MIN_CHUNKS = 10


def spread(samples: list[float]) -> dict:
    """Median, extremes, quartiles and count of a list of times ({} for none)."""
    if not samples:
        return {}
    s = sorted(samples)
    q = np.percentile(s, [25, 75]).tolist()
    return {"median": statistics.median(s), "min": s[0], "max": s[-1], "p25": q[0], "p75": q[1],
            "n": len(s)}


def execute(job: dict, report=None, tick=None) -> dict:
    """Run and time `job` ({case, cfg, precision, n_steps}): the result dict the record is
    built from (harness.run.record.build_record). report(step) tells a parent process how far
    the run got; tick(done, total) the steps of all repeats, for progress. A crash inside the
    implementation is a classified failure (status error, detector exception); bad options,
    an unavailable implementation or a bad case raise."""
    return _Execution(job, report, tick).run()


class _Execution:
    def __init__(self, job: dict, report, tick):
        self.case, self.cfg = job["case"], job["cfg"]
        self.precision, self.n_steps = job["precision"], job["n_steps"]
        self.report, self.tick = report, tick
        spec = impls.get(self.cfg.impl)
        self.t_wall0 = time.perf_counter()
        self.scene = build_scene_cached(self.case)
        self.params = derive_params(self.case)
        self.state0 = self.scene.initial_state()
        self.timings: dict = {"scene_s": time.perf_counter() - self.t_wall0}
        self.status, self.failure = "ok", None
        self.observer: Observer | None = None      # built in run(): a failure is classified
        self.monitor: Monitor | None = None
        self.check_every = int(self.case.data["run"]["stability"]["check_every"])
        self.out_every = self.case.output_every
        self.solver = None
        self.final_state = None
        self.solver_totals: list[float] = []
        self.step_samples: list[float] = []       # per-step times of the first repeat's chunks
        self.rep_samples: list[list[float]] = []  # ... of every repeat's (timings.samples, noise)
        self.probes: dict = {}
        self.output_s = 0.0
        self.steps_done = 0
        self.phase: dict = {}
        self.info: dict = {}
        warm = self.cfg.warmup_steps if self.cfg.warmup_steps is not None else (1 if spec.slow else 10)
        self.warm = min(warm, self.n_steps)
        self.meter = energy.meter_for(spec.device)
        self.timed_steps = 0
        cfg = self.cfg
        self.snap = cfg.snapshot_every if cfg.snapshot_dir and cfg.snapshot_every > 0 else 0
        self.write_snapshot = None

    def run(self) -> dict:
        try:
            self.observer = Observer(self.case, self.scene, self.params)
            self.monitor = Monitor(self.case, self.params, self.state0)
        except Exception as exc:  # the observers of an accepted case: a classified failure
            self.status = "error"
            self.failure = {"detector": "observers", "detail": f"{type(exc).__name__}: {exc}",
                            "step": 0, "t": 0.0}
            self._close()
            return self._result()
        try:
            self._open()
            self._timed_repeats()
            self.probes["after"] = noise.probe()
            self.phase = self.solver.phase_times()
            self.info = self.solver.info()
        except (Unavailable, RunError, CaseError):
            raise
        except Exception as exc:  # a crash inside an implementation is a classified failure
            self.status = "error"
            self.failure = {"detector": getattr(exc, "detector", None) or "exception",
                            "detail": f"{type(exc).__name__}: {exc}",
                            "step": self.steps_done, "t": self.steps_done * self.params.dt}
        finally:
            self._close()
        return self._result()

    def _open(self) -> None:
        """The solver built and loaded, compiled (prepare) and warmed up, reloaded."""
        cfg = self.cfg
        try:
            self.solver = Driver(cfg.impl, self.params, self.precision, cfg.threads, cfg.extra)
        except (ValueError, TypeError, OverflowError, KeyError) as exc:
            # an option (impl.KEY) or parameter the implementation refuses: bad input, no record
            raise RunError(f"impl options {dict(cfg.extra)}: {cfg.impl} refused them: "
                           f"{type(exc).__name__}: {exc}") from None
        self.solver.load(self.state0)
        self.timings["setup_s"] = self.solver.setup_s
        self.timings["compile_s"] = self.solver.prepare()
        if self.warm > 0:
            self.timings["warmup_s"] = self.solver.advance(self.warm)
            self.timings["warmup_steps"] = self.warm
            self.solver.load(self.state0)

    def _events(self, samples: bool) -> list[int]:
        """The event steps: outputs, checks, snapshots, sensor samples, the last step."""
        n, snap = self.n_steps, self.snap
        events = (set(range(0, n + 1, self.out_every)) | set(range(0, n + 1, self.check_every))
                  | {n} | (set(range(0, n + 1, snap)) if snap else set())
                  | (self.observer.sample_steps(n) if samples else set()))
        if snap:
            from emps_bench.harness.run.render import write_snapshot
            self.write_snapshot = write_snapshot
        return sorted(events)

    def _timed_repeats(self) -> None:
        sampling = self.cfg.sample_sensors
        separate = sampling == "pass" and bool(self.observer.sample_every)
        events = self._events(samples=bool(sampling) and not separate)
        # a short run is timed in at least MIN_CHUNKS chunks, so even it has per-step samples
        chunk_max = max(1, -(-self.n_steps // MIN_CHUNKS))
        if separate:
            self._measurement_pass(self._events(samples=True), chunk_max)
            if self.status != "ok":
                return
        self.probes["before"] = noise.probe()
        for rep in range(self.cfg.repeat):
            if rep > 0 or separate:
                self.solver.load(self.state0)
            self.rep_samples.append([])
            self.solver_totals.append(self._repeat(rep, events, chunk_max, observe=rep == 0 and not separate))
            if self.status != "ok":
                break

    def _measurement_pass(self, events: list[int], chunk_max: int) -> None:
        """The outputs, checks and sensor samples of the run, untimed (its solver seconds are
        kept apart, as timings.measurement_pass_s); the timed repeats follow it."""
        t0 = time.perf_counter()
        self._initial_output()
        cur = 0
        for ev in events[1:]:
            while cur < ev:
                k = min(ev - cur, chunk_max)
                self.solver.advance(k)
                cur += k
            if self._event(ev):
                break
        self.timings["measurement_pass_s"] = time.perf_counter() - t0

    def _repeat(self, rep: int, events: list[int], chunk_max: int, observe: bool) -> float:
        """One repeat from the initial state; its solver seconds. The first makes the
        outputs and checks (unless a measurement pass made them), and stops at an
        instability; its chunks are the per-step samples."""
        first = rep == 0
        total, cur = 0.0, 0
        if observe:
            self._initial_output()
        for ev in events[1:]:
            while cur < ev:
                k = min(ev - cur, chunk_max)
                if self.cfg.progress and first and self.step_samples:    # a live bar: ~1 s chunks
                    k = max(1, min(k, int(1.0 / max(self.step_samples[-1], 1e-9))))
                total += self._timed_chunk(k, first)
                cur += k
                if self.tick is not None:
                    self.tick(rep * self.n_steps + cur, self.cfg.repeat * self.n_steps)
            if observe and self._event(ev):
                break
        return total

    def _timed_chunk(self, k: int, first: bool) -> float:
        self.meter.begin()
        el = self.solver.advance(k)
        self.meter.end()
        self.timed_steps += k
        if first:
            self.step_samples.append(el / k)
        self.rep_samples[-1].append(el / k)
        return el

    def _initial_output(self) -> None:
        t0 = time.perf_counter()
        st = self.solver.state()
        self.observer.record(0, st)
        if self.snap:
            self.write_snapshot(self.cfg.snapshot_dir, 0, 0.0, st, self.params.dim)
        self.output_s += time.perf_counter() - t0

    def _event(self, ev: int) -> bool:
        """The state at event step `ev`: observed (an output, or the sensors between outputs),
        checked, snapshotted; True when the check found the run unstable."""
        n, dt = self.n_steps, self.params.dt
        is_out = ev % self.out_every == 0 or ev == n
        t0 = time.perf_counter()
        st = self.solver.state()
        if is_out:
            self.observer.record(ev, st)
        else:
            self.observer.sample(ev, st)   # pressure sensors between outputs
        bad = self.monitor.check(ev, st) if (ev % self.check_every == 0 or ev == n) else None
        if self.snap and (ev % self.snap == 0 or ev == n):
            self.write_snapshot(self.cfg.snapshot_dir, ev, ev * dt, st, self.params.dim)
        self.output_s += time.perf_counter() - t0
        self.steps_done = ev
        if self.report is not None:
            self.report(ev)
        self.final_state = st
        if not bad:
            return False
        self.status = "unstable"
        self.failure = {"detector": bad[0], "detail": bad[1], "step": ev, "t": ev * dt}
        if not is_out:
            self.observer.record(ev, st)
        return True

    def _close(self) -> None:
        if self.solver is not None:
            try:
                self.solver.close()
            except Exception as exc:  # the run's result stands; say what failed
                print(f"warning: {self.cfg.impl}: close() failed: {type(exc).__name__}: {exc}",
                      file=sys.stderr)
        self.meter.close()

    def _result(self) -> dict:
        t = self.timings
        t.update({
            "solver_s": spread(self.solver_totals),
            "per_step_s": spread(self.step_samples),
            "output_s": self.output_s,
            "wall_s": time.perf_counter() - self.t_wall0,
            "phases_s": self.phase,
            "energy": rounded(self.meter.summary(self.timed_steps * self.scene.n)),
        })
        if "after" in self.probes and self.step_samples:
            t["samples"] = noise.compact_samples(self.rep_samples)
            t["noise"] = noise.summarize(self.probes["before"], self.probes["after"],
                                         self.rep_samples, self.solver_totals, self.cfg.threads)
        return {"status": self.status, "failure": self.failure, "timings": t, "info": self.info,
                "summary": self.observer.summary() if self.observer else {"outputs": 0},
                "series": self.observer.series if self.observer else empty_series(),
                "steps_done": self.steps_done,
                "final_state": self.final_state if self.cfg.keep_state else None}
