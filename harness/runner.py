"""Run one case on one implementation and produce a result record.

Timing rules: setup (construction + copy in), compile/JIT (`prepare`),
warm-up, solver time, and output time (state copy-out + observables) are
measured apart; the solver clock is read only after `synchronize()`. Per-step
times are taken per chunk of steps between outputs; repeats restart from the
initial state and give the median and spread of the solver time.
"""

from __future__ import annotations

import datetime as _dt
import math
import statistics
import sys
import time
import uuid
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

import impls
from impls.base import Options, State, Unavailable

from . import machine
from .case import Case, CaseError
from .observables import Observer
from .params import derive_params
from .results import RECORD_VERSION, append_record, records_file, results_dir
from .scene import build_scene, estimate_particles
from .stability import Monitor, courant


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
    progress: bool = False
    strict: bool = False
    record: bool = True
    keep_state: bool = False             # return the final State in the result
    extra: dict = field(default_factory=dict)
    tags: dict = field(default_factory=dict)   # e.g. {"profile": "table1"}
    snapshot_every: int = 0              # > 0: write a VTK snapshot every N steps (first repeat)
    snapshot_dir: Optional[str] = None   # where (harness.render.write_snapshot)
    sample_sensors: bool = False         # sample pressure sensors between outputs (emps validate)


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


class Progress:
    def __init__(self, total: int, dt: float, enabled: bool):
        self.total, self.dt, self.enabled = total, dt, enabled
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, done: int, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < 0.5:
            return
        self.last = now
        el = now - self.t0
        rate = done / el if el > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("inf")
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        eta_s = f"{eta:6.0f}s" if math.isfinite(eta) else "     ?"
        sys.stderr.write(f"\r[{bar}] {done}/{self.total} steps  t={done * self.dt:.4g}s  "
                         f"{rate:8.1f} steps/s  ETA {eta_s}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def validate_config(case: Case, cfg: RunConfig) -> tuple:
    spec = impls.get(cfg.impl) if cfg.impl in impls.REGISTRY else None
    if spec is None:
        raise RunError(f"--impl: unknown implementation '{cfg.impl}'; allowed: {', '.join(impls.names())}")
    precision = cfg.precision or case.data["run"]["precision"]
    if precision not in spec.precisions:
        raise RunError(f"--precision: {cfg.impl} supports {', '.join(spec.precisions)}, not '{precision}'")
    if case.dim not in spec.dims:
        raise RunError(f"physics.dimension: {cfg.impl} supports {spec.dims}, not {case.dim}")
    if not isinstance(cfg.threads, int) or cfg.threads < 1:
        raise RunError(f"--threads: must be an integer >= 1, got {cfg.threads}")
    if cfg.threads > 1 and not spec.threads:
        raise RunError(f"--threads: {cfg.impl} is single-threaded; allowed: 1")
    if cfg.steps is not None and cfg.steps < 0:
        raise RunError(f"--steps: must be >= 0, got {cfg.steps}")
    if cfg.repeat < 1:
        raise RunError(f"--repeat: must be >= 1, got {cfg.repeat}")
    return spec, precision


def check_memory(case: Case, spec, precision: str) -> int:
    n_est = estimate_particles(case)
    per = spec.bytes_per_particle * (0.6 if precision == "f32" else 1.0)
    need = int(n_est * per) + 64 * 2**20
    if spec.device == "gpu":
        g = machine.gpus()
        avail = g[0]["memory_free_mib"] * 2**20 if g else None
        where = "GPU memory free"
    else:
        avail = machine.available_memory_bytes()
        where = "memory available"
    if avail is not None and need > 0.8 * avail:
        raise CaseError(f"geometry.spacing = {case.spacing} m gives up to {n_est:,} particles; "
                        f"{spec.name} needs about {need / 2**30:.1f} GiB, more than 80% of the "
                        f"{avail / 2**30:.1f} GiB {where}; allowed: a coarser spacing")
    return n_est


def run_case(case: Case, cfg: RunConfig) -> RunResult:
    spec, precision = validate_config(case, cfg)
    ok, reason, cls = impls.availability(cfg.impl)
    if not ok:
        raise Unavailable(f"{cfg.impl} is not available here: {reason}")
    check_memory(case, spec, precision)
    n_steps = case.n_steps if cfg.steps is None else cfg.steps
    limits = courant(case, build_scene_cached(case).blocks)
    if limits.warnings and cfg.strict:
        raise CaseError("stability limits (--strict): " + "; ".join(limits.warnings))
    for w in limits.warnings:
        print(f"warning: {w}", file=sys.stderr)

    t_wall0 = time.perf_counter()
    scene = build_scene_cached(case)
    params = derive_params(case)
    state0 = State(pos=scene.pos.copy(), vel=scene.vel.copy(), prs=np.zeros(scene.n),
                   types=scene.types.copy())
    options = Options(precision=precision, threads=cfg.threads, extra=dict(cfg.extra))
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
    step_samples: list[float] = []
    output_s = 0.0
    steps_done = 0
    phase: dict = {}
    info: dict = {}
    warm = cfg.warmup_steps if cfg.warmup_steps is not None else (1 if spec.slow else 10)
    warm = min(warm, n_steps)
    try:
        t0 = time.perf_counter()
        solver = cls(params, options)
        solver.load(state0.copy())
        timings["setup_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        solver.prepare()
        solver.synchronize()
        timings["compile_s"] = time.perf_counter() - t0
        if warm > 0:
            t0 = time.perf_counter()
            solver.advance(warm)
            solver.synchronize()
            timings["warmup_s"] = time.perf_counter() - t0
            timings["warmup_steps"] = warm
            solver.load(state0.copy())
        # event steps: outputs and checks
        snap = cfg.snapshot_every if cfg.snapshot_dir and cfg.snapshot_every > 0 else 0
        events = sorted(set(range(0, n_steps + 1, out_every)) | set(range(0, n_steps + 1, check_every))
                        | {n_steps} | (set(range(0, n_steps + 1, snap)) if snap else set())
                        | (observer.sample_steps(n_steps) if cfg.sample_sensors else set()))
        if snap:
            from .render import write_snapshot
        for rep in range(cfg.repeat):
            first = rep == 0
            if rep > 0:
                solver.load(state0.copy())
            prog = Progress(n_steps, params.dt, cfg.progress and first)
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
                    k = ev - cur
                    if prog.enabled and step_samples:
                        k = max(1, min(k, int(1.0 / max(step_samples[-1], 1e-9))))
                    t0 = time.perf_counter()
                    solver.advance(k)
                    solver.synchronize()
                    el = time.perf_counter() - t0
                    total += el
                    if first:
                        step_samples.append(el / k)
                    cur += k
                    prog.update(cur)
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
                if bad:
                    status = "unstable"
                    failure = {"detector": bad[0], "detail": bad[1], "step": ev, "t": ev * params.dt}
                    if not is_out:
                        observer.record(ev, st)
                    final_state = st
                    break
                final_state = st
            prog.update(cur, force=True)
            prog.close()
            solver_totals.append(total)
            if status != "ok":
                break
        phase = solver.phase_times()
        info = solver.info()
    except (Unavailable, RunError, CaseError):
        raise
    except Exception as exc:  # a crash inside an implementation is a classified failure
        status = "error"
        error = f"{type(exc).__name__}: {exc}"
        failure = {"detector": "exception", "detail": error, "step": steps_done,
                   "t": steps_done * params.dt}
    finally:
        if solver is not None:
            try:
                solver.close()
            except Exception:
                pass

    per_step = _spread(step_samples)
    full = case.n_steps
    timings.update({
        "solver_s": _spread(solver_totals),
        "per_step_s": per_step,
        "output_s": output_s,
        "wall_s": time.perf_counter() - t_wall0,
        "phases_s": phase,
    })
    if per_step:
        med = per_step["median"]
        timings["ns_per_particle_step"] = med / scene.n * 1e9
        timings["full_run_s"] = med * full
        timings["full_run_extrapolated"] = steps_done < full
    minfo = machine.machine_info()
    record = {
        "record_version": RECORD_VERSION,
        "id": uuid.uuid4().hex[:12],
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "status": status,
        "failure": failure,
        "impl": {"name": cfg.impl, "family": spec.family, "device": spec.device,
                 "precision": precision, "threads": cfg.threads, "extra": cfg.extra, "info": info},
        "case": {"name": case.name, "hash": case.hash, "overrides": case.overrides,
                 "dim": case.dim, "spacing": case.spacing, "dt": params.dt,
                 "steps_full": full, "Cc": limits.Cc, "Cu_est": limits.Cu_est,
                 "observables": case.observables},
        "particles": {k: v for k, v in scene.counts.items() if k != "lattice"},
        "steps": steps_done,
        "steps_requested": n_steps,
        "repeat": cfg.repeat,
        "timings": timings,
        "observables": observer.summary(),
        "series": observer.series,
        "machine": minfo,
        "versions": machine.versions(),
        "source": machine.source_info(),
        "tags": cfg.tags,
    }
    record = _round(record)
    path = None
    if cfg.record:
        group = cfg.tags.get("bench") or cfg.tags.get("sweep") or "runs"
        p = records_file(minfo["machine_slug"], results_dir(), f"{case.name}__{group}")
        append_record(record, p)
        path = str(p)
    return RunResult(record=record, state=final_state if cfg.keep_state else None,
                     series=observer.series, path=path)


_SCENES: dict = {}


def build_scene_cached(case: Case):
    key = case.hash
    if key not in _SCENES:
        if len(_SCENES) > 8:
            _SCENES.clear()
        _SCENES[key] = build_scene(case)
    return _SCENES[key]
