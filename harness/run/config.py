"""A run's options (RunConfig) and their checks before anything is allocated: the
implementation, precision and dimension against the registry, bounded numbers, the
implementation's own options against its schema, threads beyond the machine's cores (a
recorded warning) and the whole run's memory estimate against the budget."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Callable, Optional

from emps_bench.harness.core.errors import BadInput
from emps_bench import impls
from emps_bench.harness.case.case import Case, check_option


class RunError(BadInput):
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
    # pressure sensors sampled every `sample_every` steps between outputs: True, in the first
    # repeat (a measurement run: emps validate); "pass", in an untimed measurement pass before
    # the timed repeats (emps run and emps bench, where the case asks:
    # observables.measurement.sample_in_runs); False, at the output steps only
    sample_sensors: bool | str = False
    extra: dict = field(default_factory=dict)
    tags: dict = field(default_factory=dict)   # e.g. {"profile": "table1"}
    snapshot_every: int = 0              # > 0: write a VTK snapshot every N steps (first repeat)
    snapshot_dir: Optional[str] = None   # where (harness.run.render.write_snapshot)
    isolate: Optional[bool] = None       # run the implementation in a child process
                                         # (None: runner.ISOLATE, which the command line sets)
    # on_progress(done, total): steps of all repeats done so far, called in this process at
    # every chunk of steps (a plan's progress; never sent to the child)
    on_progress: Optional[Callable] = field(default=None, repr=False, compare=False)


def parse_impl_options(pairs: list | None) -> dict:
    """Command-line `--option KEY=VALUE` pairs as RunConfig.extra (the run checks them
    against the implementation's registry schema)."""
    out = {}
    for kv in pairs or []:
        key, sep, value = str(kv).partition("=")
        if not sep or not key.strip():
            raise RunError(f"--option: {str(kv)[:80]!r} is not KEY=VALUE (e.g. --option "
                           "output_pressure=smoothed)")
        out[key.strip()] = value.strip()
    return out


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
    from emps_bench.harness.run import memory
    return memory.check(case, spec, precision, steps, extra)["particles_max"]
