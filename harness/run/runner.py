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

import dataclasses
import sys
from dataclasses import dataclass
from typing import Optional

from emps_bench import impls
from emps_bench.harness.case.case import Case, CaseError
from emps_bench.harness.case.scene import build_scene_cached
from emps_bench.harness.core.paths import OutputError, check_output
from emps_bench.harness.run.config import (RunConfig, RunError, check_memory,  # noqa: F401 (the run API)
                                oversubscribed, validate_config)
from emps_bench.harness.run.isolated import execute_isolated
from emps_bench.harness.run.record import (RecordWriteError, build_record, record_bytes_estimate,
                                record_path, rescue)
from emps_bench.harness.run.stability import courant
from emps_bench.harness.run.timed import execute
from emps_bench.harness.store.results import append_record, results_dir
from emps_bench.impls.base import State, Unavailable

# Whether run_case runs the implementation in a child process when RunConfig.isolate is None.
# The command line (harness.cli.main) turns it on; EMPS_IN_PROCESS=1 turns it off there.
ISOLATE = False


@dataclass
class RunResult:
    record: dict
    state: Optional[State] = None
    series: Optional[dict] = None
    path: Optional[str] = None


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
    if not isolate:
        ok, reason, _ = impls.availability(cfg.impl)
        if not ok:
            raise Unavailable(f"{cfg.impl} is not available here: {reason}")
    n_steps = case.n_steps if cfg.steps is None else cfg.steps
    check_memory(case, spec, precision, n_steps, cfg.extra)
    if cfg.record and check_store:
        check_record_store(case, cfg)
    warnings, over = _warnings(case, cfg)
    job = {"case": case, "cfg": dataclasses.replace(cfg, on_progress=None),
           "precision": precision, "n_steps": n_steps}
    out = _execute_with_progress(job, cfg, isolate)
    record = build_record(case, cfg, out, precision=precision, n_steps=n_steps,
                          warnings=warnings, oversubscribed_=bool(over))
    return RunResult(record=record, state=out["final_state"] if cfg.keep_state else None,
                     series=out["series"], path=None)


def _warnings(case: Case, cfg: RunConfig) -> tuple[list, Optional[str]]:
    """The stability limits' warnings (an error under --strict) and the oversubscription
    warning, printed; both go into the record."""
    limits = courant(case, build_scene_cached(case).blocks)
    if limits.warnings and cfg.strict:
        raise CaseError("stability limits (--strict): " + "; ".join(limits.warnings))
    warnings = list(limits.warnings)
    over = oversubscribed(cfg.threads)
    if over:
        warnings.append(over)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    return warnings, over


def _execute_with_progress(job: dict, cfg: RunConfig, isolate: bool) -> dict:
    """The run, here or in a child process, its progress to cfg.on_progress or (cfg.progress)
    to a bar of its own (emps run --progress)."""
    hook, bar = cfg.on_progress, None
    if hook is None and cfg.progress:
        from emps_bench.harness.core.progress import PlanProgress
        bar = PlanProgress([None], enabled=True, plan=False, force_terminal=True)
        bar.__enter__()
        bar.begin(f"{cfg.impl} {cfg.threads}T")
        hook = bar.tick
    try:
        return execute_isolated(job, hook) if isolate else execute(job, tick=hook)
    finally:
        if bar is not None:
            bar.end()
            bar.__exit__(None, None, None)


def check_record_store(case: Case, cfg: RunConfig) -> None:
    """The results folder is writable and has room for this run's record (before it runs)."""
    n_steps = case.n_steps if cfg.steps is None else cfg.steps
    check_output(record_path(case, cfg), record_bytes_estimate(case, n_steps), root=results_dir())


def store_record(case: Case, cfg: RunConfig, res: RunResult) -> RunResult:
    """Append the record to the one record store (when cfg.record), in the folder of the
    host that made it (a worker's records under the worker's host)."""
    if not cfg.record:
        return res
    path = record_path(case, cfg, res.record.get("machine") or None)
    try:
        append_record(res.record, path, results_dir())
    except (OSError, OutputError) as exc:
        raise RecordWriteError(rescue(res.record, path, exc)) from None
    res.path = str(path)
    return res
