"""Parameter sweeps: the sweep engine.

`emps sweep CASE --impl NAME --vary FIELD=V1,V2,... [--vary ...]` runs the
product of the values, one `run_case` and one record per point, each tagged
{'sweep': <hash of the sweep definition>}. A FIELD is any case field (the
same dotted names as `--set`), or one of the run options:

    run.precision   -> RunConfig.precision (f64 / f32); not a case override, so a
                       point's case hash is the same as a plain `emps run --precision`
    threads         -> RunConfig.threads (also run.threads)
    impl            -> the implementation (several in one sweep)
    impl.KEY        -> RunConfig.extra[KEY], e.g. impl.fast_math=true,false (taichi)

Resumable, through the one plan engine (harness.plan.plan): a point is skipped when a record
with the same run key exists (case hash, implementation and its version, precision,
threads, solver options, steps, machine; status ok or unstable, so a crashed run is run
again), whatever sweep wrote it. Records are tagged with the study (the sweep's name) and
the point, and land in results/records/<machine>/<case>__<study>.jsonl.

Per point, the metrics and a class (stable, inaccurate, unstable, error) from the record:
harness/studies/sweep_metrics.py. The records are the store: a sweep writes no summary of
its own (`emps sweep --json PATH` writes one where asked).

Studies built on it, each in its own module registering its own subcommand (each
resumable, each writing its reports from records):
    emps sweep            a sweep, printed as a table (and --json / --plot)   harness/studies/sweep_command.py
    emps tradeoff         trade-off sweeps + reports/tradeoff.md              harness/studies/tradeoff.py
    emps stability-map    dt x c x nu map + reports/stability_<case>.md       harness/studies/stability_map.py
    emps still-tank       long still-tank run + its report                    harness/studies/still_tank.py
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

from emps_bench import impls
from emps_bench.harness.case.case import Case, CaseError, check_option, load_case, parse_override
from emps_bench.harness.core.paths import safe_name
from emps_bench.harness.plan import plan
from emps_bench.harness.store import keys, machine
from emps_bench.harness.store.results import load_records
from emps_bench.harness.studies.sweep_metrics import INACCURATE_FRONT_RMS, compute_metrics, fmt_labels

RUN_AXES = {"run.precision": "precision", "precision": "precision", "threads": "threads",
            "run.threads": "threads", "impl": "impl"}


# --------------------------------------------------------------------------- definition
@dataclass
class Axis:
    key: str
    values: list

    @property
    def kind(self) -> str:
        if self.key in RUN_AXES:
            return RUN_AXES[self.key]
        if self.key.startswith("impl."):
            return "extra"
        return "case"


def _split_values(raw: str) -> list[str]:
    """Split on commas outside brackets/quotes: '[0,1],[1,2]' -> ['[0,1]', '[1,2]']."""
    out, depth, cur, quote = [], 0, [], None
    for ch in raw:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    if cur or raw.endswith(","):
        out.append("".join(cur).strip())
    return out


def parse_vary(text: str) -> Axis:
    """'run.dt=1e-4,2e-4' -> Axis('run.dt', [0.0001, 0.0002]); values parsed as TOML."""
    if "=" not in text:
        raise CaseError(f"--vary: '{text}' is not of the form field=v1,v2,...")
    key, raw = text.split("=", 1)
    key = key.strip()
    parts = _split_values(raw.strip())
    if not key or not parts or any(p == "" for p in parts):
        raise CaseError(f"--vary {text}: needs a field and at least one non-empty value")
    values = [parse_override(f"{key}={p}")[1] for p in parts]
    ax = Axis(key, values)
    if ax.kind == "precision":
        for v in values:
            if v not in ("f64", "f32"):
                raise CaseError(f"--vary {key}: '{v}' is not a precision; allowed: f64, f32")
    if ax.kind == "threads":
        values = [check_option("--threads", v) for v in values]
        ax = Axis(key, values)
    if ax.kind == "impl":
        for v in values:
            impls.get(str(v))
    return ax


@dataclass
class Point:
    labels: dict                # axis key -> value (what varies)
    overrides: dict             # case overrides (base + varied)
    impl: str
    precision: Optional[str]
    threads: int
    extra: dict


@dataclass
class Sweep:
    case: str
    impl: str
    axes: list
    base_overrides: dict = field(default_factory=dict)
    threads: int = 1
    precision: Optional[str] = None
    extra: dict = field(default_factory=dict)
    steps: Optional[int] = None
    name: Optional[str] = None
    repeat: int = 1
    timed: bool = True          # False: accuracy points only (not part of its definition)

    def definition(self) -> dict:
        return {"case": self.case, "impl": self.impl,
                "axes": [[a.key, a.values] for a in self.axes],
                "base_overrides": self.base_overrides, "threads": self.threads,
                "precision": self.precision, "extra": self.extra, "steps": self.steps,
                "repeat": self.repeat}

    @property
    def id(self) -> str:
        blob = json.dumps(self.definition(), sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def _coerce(self, key: str, v: Any) -> Any:
        """An int where the case has a float becomes a float (11 -> 11.0), so that
        --vary physics.sound_speed=11 and --set physics.sound_speed=11.0 give one case hash."""
        if isinstance(v, bool) or not isinstance(v, int):
            return v
        if not hasattr(self, "_base"):
            try:
                self._base = load_case(self.case).data
            except CaseError:
                self._base = {}
        node: Any = self._base
        for part in key.split("."):
            if isinstance(node, dict) and part in node:
                node = node[part]
            elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
            else:
                return v
        return float(v) if isinstance(node, float) else v

    def points(self) -> list[Point]:
        pts = []
        base_ov = {k: self._coerce(k, v) for k, v in self.base_overrides.items()}
        for combo in itertools.product(*[a.values for a in self.axes]):
            ov = dict(base_ov)
            impl, prec, thr, extra = self.impl, self.precision, self.threads, dict(self.extra)
            labels = {}
            for ax, v in zip(self.axes, combo):
                labels[ax.key] = v
                k = ax.kind
                if k == "case":
                    v = self._coerce(ax.key, v)
                    labels[ax.key] = v
                    ov[ax.key] = v
                elif k == "precision":
                    prec = v
                elif k == "threads":
                    thr = int(v)
                elif k == "impl":
                    impl = str(v)
                else:
                    extra[ax.key[len("impl."):]] = v
            pts.append(Point(labels, ov, impl, prec, thr, extra))
        return pts


def record_key(rec: dict) -> tuple:
    """The run key of a record (the one plan engine's, harness.plan.plan)."""
    return keys.record_key(rec)


@dataclass
class Entry:
    point: Point
    case: Optional[Case]
    action: str                 # ran | resumed | refused | unavailable | dry-run
    record: Optional[dict] = None
    message: Optional[str] = None
    metrics: dict = field(default_factory=dict)
    samples: list = field(default_factory=list)   # every record of this point (timing samples)


@dataclass
class SweepResult:
    sweep: Sweep
    entries: list

    @property
    def ran(self) -> int:
        return sum(e.action == "ran" for e in self.entries)

    @property
    def resumed(self) -> int:
        return sum(e.action == "resumed" for e in self.entries)


def run_sweep(sw: Sweep, *, dry_run: bool = False, repeat: Optional[int] = None,
              log: Optional[Callable[[str], None]] = None, threshold: float = INACCURATE_FRONT_RMS,
              force: bool = False, forced: Optional[set] = None) -> SweepResult:
    log = log or (lambda s: None)
    index = keys.RecordIndex(load_records())
    tasks = sweep_tasks(sw, repeat)
    outcomes = plan.execute(tasks, index, force=force, dry_run=dry_run, log=log, forced=forced)
    actions = {"reused": "resumed", "failed": "refused"}
    entries = [Entry(o.task.data["point"], o.task.case, actions.get(o.action, o.action), o.record,
                     message=o.message, samples=index.samples(o.task.keys[0]))
               for o in outcomes]
    result = SweepResult(sw, entries)
    compute_metrics(result, threshold=threshold)
    return result


def sweep_tasks(sw: Sweep, repeat: Optional[int] = None) -> list:
    """The plan of a sweep: one task per point (harness.plan.plan)."""
    from emps_bench.harness.run.runner import RunConfig
    repeat = sw.repeat if repeat is None else repeat
    if sw.name is not None:
        safe_name("--name", sw.name)      # a study name (tags, record file): checked before any run
    pts = sw.points()
    # resolve every point first: a bad axis value fails before anything runs
    cases = []
    for p in pts:
        c = load_case(sw.case, p.overrides)
        cases.append(c)
    minfo = machine.machine_info()
    sid = sw.id
    versions = {n: keys.impl_version(n) for n in sorted({p.impl for p in pts})}
    study = sw.name or sw.case
    tasks = []
    for p, case in zip(pts, cases):
        precision = p.precision or case.data["run"]["precision"]
        steps = case.n_steps if sw.steps is None else sw.steps
        key = keys.run_key(case.hash, p.impl, precision, p.threads, steps, minfo["host_id"],
                           versions[p.impl], None, p.extra)

        def config(p=p):
            return RunConfig(impl=p.impl, steps=sw.steps, threads=p.threads, precision=p.precision,
                             repeat=repeat, extra=dict(p.extra),
                             tags={"study": study, "point": p.labels, "sweep": sid,
                                   "sweep_name": study, "sweep_point": p.labels,
                                   "impl_version": versions[p.impl]}), ""
        tasks.append(plan.Task(fmt_labels(p.labels), case, [key], config, {"point": p},
                               timed=sw.timed))
    return tasks


def study_default(study: str) -> str:
    """The implementation a study runs by default (the registry's `studies`)."""
    found = impls.for_study(study)
    return found[0] if found else impls.role_of("baseline")
