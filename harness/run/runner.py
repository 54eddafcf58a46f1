"""Run one case on one implementation and produce a result record.

Timing rules: setup (construction + copy in), compile/JIT (`prepare`),
warm-up, solver time, and output time (state copy-out + observables) are
measured apart; the solver clock is read only after `synchronize()`. Per-step
times are taken per chunk of steps between outputs; repeats restart from the
initial state and give the median and spread of the solver time. Every repeat's per-step
times are kept as a small fixed-size sample (timings.samples) beside the load average, CPU
frequency and spread around the timed region (timings.noise; harness.store.noise classifies it).

Before anything is allocated: the options are checked (bounded numbers, threads beyond the
machine's cores a recorded warning), the whole run's memory estimate against the budget
(harness.run.memory), and the results folder for writability and room (harness.core.paths), so a run
never finishes only to lose its record. With isolation (the command line's default) the
implementation runs in a spawned child process, timed there as in-process; a child killed
by a signal (segfault, abort, OOM killer) is recorded as `error` with detector `signal`.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import signal
import statistics
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

import impls
from harness.case.case import Case, CaseError, check_option
from harness.case.params import derive_params
from harness.case.scene import build_scene
from harness.core.paths import OutputError, check_output
from harness.run import energy
from harness.run.drive import Driver
from harness.run.observables import Observer
from harness.run.stability import Monitor, courant
from harness.store import machine, noise
from harness.store.results import RECORD_VERSION, append_record, records_file, results_dir
from impls.base import State, Unavailable


class RunError(ValueError):
    """Bad run options (implementation, precision, threads...). No record is written."""


@dataclass
class RunConfig:
    impl: str
    steps: Optional[int] = None          # default: the case's round(end_time / dt)
    threads: int = 1
    precision: Optional[str] = None      # default: the case's run.precision
    repeat: int = 1
    warmup_steps: Optional[int] = None   # default: 1 for slow implementations, else 10
    progress: bool = False               # draw this run's progress (harness.core.progress) on stderr
    strict: bool = False
    record: bool = True
    keep_state: bool = False             # return the final State in the result
    # pressure sensors sampled every `sample_every` steps between outputs (a measurement
    # run: emps validate); False: at the output steps only, so a benchmark is not cut into
    # one-step chunks by its sensors
    sample_sensors: bool = False
    extra: dict = field(default_factory=dict)
    tags: dict = field(default_factory=dict)   # e.g. {"profile": "table1"}
    snapshot_every: int = 0              # > 0: write a VTK snapshot every N steps (first repeat)
    snapshot_dir: Optional[str] = None   # where (harness.run.render.write_snapshot)
    isolate: Optional[bool] = None       # run the implementation in a child process
                                         # (None: runner.ISOLATE, which the command line sets)
    # on_progress(done, total): steps of all repeats done so far, called in this process at
    # every chunk of steps (a plan's progress; never sent to the child)
    on_progress: Optional[Callable] = field(default=None, repr=False, compare=False)


@dataclass
class RunResult:
    record: dict
    state: Optional[State] = None
    series: Optional[dict] = None
    path: Optional[str] = None


def _round(x, sig=7):
    if isinstance(x, float):
        if not math.isfinite(x) or x == 0.0:
            return x
        return float(f"{x:.{sig}g}")
    if isinstance(x, list):
        return [_round(v, sig) for v in x]
    if isinstance(x, dict):
        return {k: _round(v, sig) for k, v in x.items()}
    return x


def _spread(samples: list[float]) -> dict:
    if not samples:
        return {}
    s = sorted(samples)
    q = np.percentile(s, [25, 75]).tolist()
    return {"median": statistics.median(s), "min": s[0], "max": s[-1], "p25": q[0], "p75": q[1],
            "n": len(s)}


def validate_config(case: Case, cfg: RunConfig) -> tuple:
    spec = impls.get(cfg.impl) if isinstance(cfg.impl, str) and cfg.impl in impls.REGISTRY else None
    if spec is None:
        shown = cfg.impl[:80] if isinstance(cfg.impl, str) else cfg.impl
        raise RunError(f"--impl: unknown implementation {shown!r}; allowed: {', '.join(impls.names())}")
    precision = cfg.precision or case.data["run"]["precision"]
    if precision not in spec.precisions:
        raise RunError(f"--precision: {cfg.impl} supports {', '.join(spec.precisions)}, not '{precision}'")
    if case.dim not in spec.dims:
        raise RunError(f"physics.dimension: {cfg.impl} supports {spec.dims}, not {case.dim}")
    cfg.threads = check_option("--threads", cfg.threads)
    cfg.steps = check_option("--steps", cfg.steps)
    cfg.repeat = check_option("--repeat", cfg.repeat)
    cfg.warmup_steps = check_option("--warmup", cfg.warmup_steps)
    if cfg.threads > 1 and not spec.threads:
        raise RunError(f"--threads: {cfg.impl} is single-threaded; allowed: 1")
    if not isinstance(cfg.extra, dict):
        raise RunError(f"impl options: {cfg.extra!r} is not a table")
    for k, v in cfg.extra.items():     # impl.KEY values: finite, then the registry's schema
        if isinstance(v, float) and not math.isfinite(v):
            raise RunError(f"impl.{k} = {v}: not a finite number")
    try:
        spec.check_options(cfg.extra)
    except ValueError as exc:
        raise RunError(str(exc)) from None
    return spec, precision


def oversubscribed(threads: int) -> Optional[str]:
    """A warning when more threads than logical cores are asked for (the timing is then
    oversubscribed; the record says so)."""
    cores = os.cpu_count() or 1
    if threads > cores:
        return (f"--threads = {threads} is more than the {cores} logical cores of this machine: "
                f"the timing is oversubscribed (recorded as impl.oversubscribed)")
    return None


def check_memory(case: Case, spec, precision: str, steps: Optional[int] = None,
                 extra: Optional[dict] = None) -> int:
    """The whole run's memory estimate (harness.run.memory) against the budget; the particle bound."""
    from harness.run import memory
    return memory.check(case, spec, precision, steps, extra)["particles_max"]


def record_bytes_estimate(case: Case, steps: int) -> int:
    """Upper bound on one record's size on disk (metadata + series as JSON text)."""
    n_out = steps // case.output_every + 2
    cols = 12 + len(case.data["observables"].get("probes", [])) + 3
    hydro = 64 * 1024 if "hydrostatic" in case.observables else 0
    return 64 * 1024 + hydro + n_out * cols * 26


def _record_path(case: Case, cfg: RunConfig, minfo: Optional[dict] = None) -> Path:
    """The shard of the host that made the record (a worker's records under the worker's)."""
    group = cfg.tags.get("study") or cfg.tags.get("bench") or cfg.tags.get("sweep") or "runs"
    m = minfo or machine.machine_info()
    return records_file(m["machine_slug"], results_dir(), f"{case.name}__{group}", m.get("host_id"))


# The fewest chunks a repeat is timed in (a chunk: the steps between two outputs or checks,
# or n_steps / MIN_CHUNKS steps when those are fewer): the per-step samples of a short run.
MIN_CHUNKS = 10

# Whether run_case runs the implementation in a child process when RunConfig.isolate is None.
# The command line (harness.cli.main) turns it on; EMPS_IN_PROCESS=1 turns it off there.
ISOLATE = False


def run_case(case: Case, cfg: RunConfig) -> RunResult:
    """Run, build the record and (cfg.record) append it to the record store."""
    return store_record(case, cfg, produce_record(case, cfg))


def produce_record(case: Case, cfg: RunConfig, *, check_store: bool = True) -> RunResult:
    """Validate, run the implementation and build its record, written nowhere: what a run
    does wherever it executes (this process, or a worker of harness.plan.distributed, which
    passes check_store=False: the client's record store is checked and written by the
    client). `store_record` writes it."""
    spec, precision = validate_config(case, cfg)
    isolate = ISOLATE if cfg.isolate is None else bool(cfg.isolate)
    cls = None
    if not isolate:
        ok, reason, cls = impls.availability(cfg.impl)
        if not ok:
            raise Unavailable(f"{cfg.impl} is not available here: {reason}")
    n_steps = case.n_steps if cfg.steps is None else cfg.steps
    check_memory(case, spec, precision, n_steps, cfg.extra)
    if cfg.record and check_store:
        check_record_store(case, cfg)
    scene = build_scene_cached(case)
    limits = courant(case, scene.blocks)
    if limits.warnings and cfg.strict:
        raise CaseError("stability limits (--strict): " + "; ".join(limits.warnings))
    warnings = list(limits.warnings)
    over = oversubscribed(cfg.threads)
    if over:
        warnings.append(over)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)

    hook, bar = cfg.on_progress, None
    if hook is None and cfg.progress:       # one run's own bar (emps run --progress)
        from harness.core.progress import PlanProgress
        bar = PlanProgress([None], enabled=True, plan=False, force_terminal=True)
        bar.__enter__()
        bar.begin(f"{cfg.impl} {cfg.threads}T")
        hook = bar.tick
    import dataclasses
    job = {"case": case, "cfg": dataclasses.replace(cfg, on_progress=None),
           "precision": precision, "n_steps": n_steps}
    try:
        if isolate:
            out = _execute_isolated(job, hook)
        else:
            out = _execute(job, cls, tick=hook)
    finally:
        if bar is not None:
            bar.end()
            bar.__exit__(None, None, None)
    record = build_record(case, cfg, out, precision=precision, n_steps=n_steps,
                          warnings=warnings, oversubscribed_=bool(over))
    return RunResult(record=record, state=out["final_state"] if cfg.keep_state else None,
                     series=out["series"], path=None)


def build_record(case: Case, cfg: RunConfig, out: dict, *, precision: str, n_steps: int,
                 warnings: Optional[list] = None, oversubscribed_: bool = False,
                 minfo: Optional[dict] = None) -> dict:
    """The record of one run from its result `out` (_execute's dict, or a failure without a
    run: `failure_result`); the machine fields are this process's unless `minfo` is given."""
    spec = impls.get(cfg.impl)
    scene = build_scene_cached(case)
    limits = courant(case, scene.blocks)
    params = derive_params(case)
    timings = out["timings"]
    per_step = timings.get("per_step_s") or {}
    full = case.n_steps
    steps_done = out["steps_done"]
    if per_step:
        med = per_step["median"]
        timings["ns_per_particle_step"] = med / scene.n * 1e9
        timings["full_run_s"] = med * full
        timings["full_run_extrapolated"] = steps_done < full
    record = {
        "record_version": RECORD_VERSION,
        "id": uuid.uuid4().hex[:12],
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "status": out["status"],
        "failure": out["failure"],
        "impl": {"name": cfg.impl, "family": spec.family, "device": spec.device,
                 "precision": precision, "threads": cfg.threads, "extra": cfg.extra,
                 "info": out["info"], **({"oversubscribed": True} if oversubscribed_ else {}),
                 **({"origin": spec.origin} if spec.origin else {})},
        "case": {"name": case.name, "hash": case.hash, "overrides": case.overrides,
                 "dim": case.dim, "spacing": case.spacing, "dt": params.dt,
                 "steps_full": full, "Cc": limits.Cc, "Cu_est": limits.Cu_est,
                 "observables": case.observables},
        "particles": {k: v for k, v in scene.counts.items() if k != "lattice"},
        "steps": steps_done,
        "steps_requested": n_steps,
        "repeat": cfg.repeat,
        "timings": timings,
        "observables": out["summary"],
        "series": out["series"],
        "machine": minfo or machine.machine_info(),
        "versions": machine.versions(),
        "source": machine.source_info(),
        # every record names the version of the code that ran (the plan engine's key)
        "tags": {**cfg.tags, "impl_version": cfg.tags.get("impl_version") or version_or_none(cfg.impl)},
    }
    if warnings:
        record["warnings"] = warnings
    return _round(record)


def check_record_store(case: Case, cfg: RunConfig) -> None:
    """The results folder is writable and has room for this run's record (before it runs)."""
    n_steps = case.n_steps if cfg.steps is None else cfg.steps
    check_output(_record_path(case, cfg), record_bytes_estimate(case, n_steps))


def store_record(case: Case, cfg: RunConfig, res: RunResult) -> RunResult:
    """Append the record to the one record store (when cfg.record), in the folder of the
    host that made it (a worker's records under the worker's host)."""
    if not cfg.record:
        return res
    path = _record_path(case, cfg, res.record.get("machine") or None)
    try:
        append_record(res.record, path)
    except OSError as exc:
        raise RecordWriteError(_rescue(res.record, path, exc)) from None
    res.path = str(path)
    return res


def version_or_none(name: str) -> Optional[str]:
    from harness.store.keys import impl_version
    try:
        return impl_version(name)
    except (OSError, KeyError):       # an implementation outside the registry's folders
        return None


class RecordWriteError(OutputError):
    """The record could not be written after the run (the folder was checked before it);
    the record is saved elsewhere and the message says where."""


def _rescue(record: dict, path: Path, exc: OSError) -> str:
    import json
    import tempfile
    msg = f"record {record['id']}: could not be written to {path} ({exc.strerror or exc})"
    for folder in (tempfile.gettempdir(), str(Path.home())):
        try:
            p = Path(folder) / f"emps-unsaved-{record['id']}.json"
            p.write_text(json.dumps(record, sort_keys=True, allow_nan=True) + "\n")
            return msg + f"; saved to {p} instead (append it to {path.name} once there is room)"
        except OSError:
            continue
    return msg + "; it could not be saved anywhere"


def _execute(job: dict, cls, report=None, tick=None) -> dict:
    """Build the scene, run the implementation, time it: everything of one run that touches
    the implementation. In-process, or in the child of _execute_isolated (report(step) tells
    the parent how far the run got; tick(done, total) the steps of all repeats, for progress)."""
    case, cfg, precision, n_steps = job["case"], job["cfg"], job["precision"], job["n_steps"]
    spec = impls.get(cfg.impl)
    t_wall0 = time.perf_counter()
    scene = build_scene_cached(case)
    params = derive_params(case)
    state0 = scene.initial_state()
    t_scene = time.perf_counter() - t_wall0

    timings: dict = {"scene_s": t_scene}
    status, failure, error = "ok", None, None
    observer = Observer(case, scene, params)
    monitor = Monitor(case, params, state0)
    check_every = int(case.data["run"]["stability"]["check_every"])
    out_every = case.output_every
    solver = None
    final_state = None
    solver_totals: list[float] = []
    step_samples: list[float] = []       # per-step times of the first repeat's chunks
    rep_samples: list[list[float]] = []  # ... of every repeat's (timings.samples, noise)
    probes: dict = {}
    output_s = 0.0
    steps_done = 0
    phase: dict = {}
    info: dict = {}
    warm = cfg.warmup_steps if cfg.warmup_steps is not None else (1 if spec.slow else 10)
    warm = min(warm, n_steps)
    meter = energy.meter_for(spec.device)
    timed_steps = 0
    try:
        try:
            solver = Driver(cfg.impl, params, precision, cfg.threads, cfg.extra)
        except (ValueError, TypeError, OverflowError, KeyError) as exc:
            # an option (impl.KEY) or parameter the implementation refuses: bad input, no record
            raise RunError(f"impl options {dict(cfg.extra)}: {cfg.impl} refused them: "
                           f"{type(exc).__name__}: {exc}") from None
        solver.load(state0)
        timings["setup_s"] = solver.setup_s
        timings["compile_s"] = solver.prepare()
        if warm > 0:
            timings["warmup_s"] = solver.advance(warm)
            timings["warmup_steps"] = warm
            solver.load(state0)
        # event steps: outputs and checks
        snap = cfg.snapshot_every if cfg.snapshot_dir and cfg.snapshot_every > 0 else 0
        events = sorted(set(range(0, n_steps + 1, out_every)) | set(range(0, n_steps + 1, check_every))
                        | {n_steps} | (set(range(0, n_steps + 1, snap)) if snap else set())
                        | (observer.sample_steps(n_steps) if cfg.sample_sensors else set()))
        if snap:
            from harness.run.render import write_snapshot
        # a short run is timed in at least MIN_CHUNKS chunks, so even it has per-step samples
        chunk_max = max(1, -(-n_steps // MIN_CHUNKS))
        probes["before"] = noise.probe()
        for rep in range(cfg.repeat):
            first = rep == 0
            if rep > 0:
                solver.load(state0)
            rep_samples.append([])
            total = 0.0
            cur = 0
            if first:
                t0 = time.perf_counter()
                st = solver.state()
                observer.record(0, st)
                if snap:
                    write_snapshot(cfg.snapshot_dir, 0, 0.0, st, params.dim)
                output_s += time.perf_counter() - t0
            for ev in events[1:]:
                while cur < ev:
                    k = min(ev - cur, chunk_max)
                    if cfg.progress and first and step_samples:    # a live bar: ~1 s chunks
                        k = max(1, min(k, int(1.0 / max(step_samples[-1], 1e-9))))
                    meter.begin()
                    el = solver.advance(k)
                    meter.end()
                    total += el
                    timed_steps += k
                    if first:
                        step_samples.append(el / k)
                    rep_samples[-1].append(el / k)
                    cur += k
                    if tick is not None:
                        tick(rep * n_steps + cur, cfg.repeat * n_steps)
                if not first:
                    continue
                is_out = ev % out_every == 0 or ev == n_steps
                t0 = time.perf_counter()
                st = solver.state()
                if is_out:
                    observer.record(ev, st)
                else:
                    observer.sample(ev, st)   # pressure sensors between outputs
                bad = monitor.check(ev, st) if (ev % check_every == 0 or ev == n_steps) else None
                if snap and (ev % snap == 0 or ev == n_steps):
                    write_snapshot(cfg.snapshot_dir, ev, ev * params.dt, st, params.dim)
                output_s += time.perf_counter() - t0
                steps_done = ev
                if report is not None:
                    report(ev)
                if bad:
                    status = "unstable"
                    failure = {"detector": bad[0], "detail": bad[1], "step": ev, "t": ev * params.dt}
                    if not is_out:
                        observer.record(ev, st)
                    final_state = st
                    break
                final_state = st
            solver_totals.append(total)
            if status != "ok":
                break
        probes["after"] = noise.probe()
        phase = solver.phase_times()
        info = solver.info()
    except (Unavailable, RunError, CaseError):
        raise
    except Exception as exc:  # a crash inside an implementation is a classified failure
        status = "error"
        error = f"{type(exc).__name__}: {exc}"
        failure = {"detector": getattr(exc, "detector", None) or "exception", "detail": error, "step": steps_done,
                   "t": steps_done * params.dt}
    finally:
        if solver is not None:
            try:
                solver.close()
            except Exception as exc:  # the run's result stands; say what failed
                print(f"warning: {cfg.impl}: close() failed: {type(exc).__name__}: {exc}",
                      file=sys.stderr)
        meter.close()

    timings.update({
        "solver_s": _spread(solver_totals),
        "per_step_s": _spread(step_samples),
        "output_s": output_s,
        "wall_s": time.perf_counter() - t_wall0,
        "phases_s": phase,
        "energy": _round(meter.summary(timed_steps * scene.n)),
    })
    if "after" in probes and step_samples:
        timings["samples"] = noise.compact_samples(rep_samples)
        timings["noise"] = noise.summarize(probes["before"], probes["after"], rep_samples,
                                           solver_totals, cfg.threads)
    return {"status": status, "failure": failure, "timings": timings, "info": info,
            "summary": observer.summary(), "series": observer.series, "steps_done": steps_done,
            "final_state": final_state if cfg.keep_state else None}


def _child(conn, job: dict) -> None:
    """Entry point of the child process: availability, then _execute; the result goes back
    through conn. A signal that kills it leaves the parent to record the failure."""
    try:
        ok, reason, cls = impls.availability(job["cfg"].impl)
        if not ok:
            conn.send(("unavailable", reason))
            return
        conn.send(("started", os.getpid()))
        out = _execute(job, cls, report=lambda step: conn.send(("step", step)),
                       tick=lambda done, total: conn.send(("tick", (done, total))))
        conn.send(("done", out))
    except (Unavailable, RunError, CaseError) as exc:
        conn.send(("refused", (type(exc).__name__, str(exc))))
    except KeyboardInterrupt:
        pass
    except Exception as exc:       # outside the solver's run (scene, observers): still classified
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(code).name
    except ValueError:
        return f"signal {code}"


def _execute_isolated(job: dict, tick=None) -> dict:
    """_execute in a spawned child process: a segfault, an abort or the OOM killer inside the
    implementation becomes an `error` result naming the signal, never a lost run. The child's
    progress comes back as messages, passed to tick(done, total)."""
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, job), name=f"emps-{job['cfg'].impl}")
    proc.start()
    child.close()
    result, step, started, crash = None, 0, False, None
    try:
        while True:
            try:
                if parent.poll(0.2):
                    kind, payload = parent.recv()
                    if kind == "step":
                        step = payload
                    elif kind == "tick":
                        if tick is not None:
                            tick(*payload)
                    elif kind == "started":
                        started = True
                    elif kind == "done":
                        result = payload
                        break
                    elif kind == "unavailable":
                        raise Unavailable(f"{job['cfg'].impl} is not available here: {payload}")
                    elif kind == "error":
                        crash = payload
                        break
                    elif kind == "refused":
                        raise {"CaseError": CaseError, "Unavailable": Unavailable}.get(
                            payload[0], RunError)(payload[1])
                elif not proc.is_alive():
                    if not parent.poll(0):
                        break
            except (EOFError, OSError):
                break
        proc.join()
    except BaseException:
        if proc.is_alive():
            proc.terminate()
            proc.join(5)
            if proc.is_alive():
                proc.kill()
                proc.join()
        raise
    finally:
        parent.close()
    if result is not None:
        return result
    code = proc.exitcode
    if crash is not None:
        detector, detail = "exception", crash
    elif code is not None and code < 0:
        detector, detail = "signal", (f"the implementation's process was killed by "
                                      f"{_signal_name(-code)} (signal {-code})")
    else:
        detector, detail = "exit", f"the implementation's process exited with status {code}"
    if not started and crash is None:
        detail += " before the run started"
    return failure_result(job["case"], detector, detail, step)


def failure_result(case: Case, detector: str, detail: str, step: int = 0, **more) -> dict:
    """The result of a run that died without reporting one (its process killed, its worker
    lost): status error, the classified failure, empty observables."""
    empty = Observer(case, build_scene_cached(case), derive_params(case))
    return {"status": "error", "failure": {"detector": detector, "detail": detail, "step": step,
                                           "t": step * case.dt, **more},
            "timings": {"solver_s": {}, "per_step_s": {}, "output_s": 0.0, "phases_s": {}},
            "info": {}, "summary": empty.summary(), "series": empty.series, "steps_done": step,
            "final_state": None}


_SCENES: dict = {}


def build_scene_cached(case: Case):
    key = case.hash
    if key not in _SCENES:
        if len(_SCENES) > 8:
            _SCENES.clear()
        _SCENES[key] = build_scene(case)
    return _SCENES[key]
