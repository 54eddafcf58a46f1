"""The one plan engine: what `emps bench`, `emps sweep` and the studies built on them share.

A plan is a list of tasks, one run each. The engine decides what is missing from the
records with one run key, executes the rest through `harness.runner.run_case` (one
record per run, written atomically), and resumes an interrupted plan where it stopped:

    key = (case hash, implementation, precision, threads, steps requested, machine id,
           implementation version, profile, solver options)

The implementation version is a fingerprint of the code that ran (see `impl_version`),
so a record made by older solver code never satisfies a plan; a record without it (made
before versions were recorded) satisfies none. `profile` is the bench profile (quick /
full), None for sweeps: a smoke run never stands in for a full one. Bench and sweep only
build task lists; neither has a resume loop of its own.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import impls
from impls.base import Unavailable

from .case import Case, CaseError

_SRC_EXT = (".py", ".cpp", ".hpp", ".h", ".cu", ".cuh", ".txt", ".toml")


def impl_version(name: str) -> str:
    """Fingerprint of the implementation's source folder, or of the files its registry
    entry names in `sources` (and its class's BUILD_ID/VERSION)."""
    spec = impls.get(name)
    root = Path(impls.__file__).resolve().parent / spec.family.replace("-", "_")
    if not root.is_dir():
        root = Path(impls.__file__).resolve().parent / spec.family
    h = hashlib.sha256()
    if spec.sources:                    # implementations sharing a folder, not their files
        files = [root / f for f in sorted(spec.sources)]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise FileNotFoundError(f"impls registry: {name}.sources names missing files {missing}")
    else:
        files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix in _SRC_EXT
                       and "__pycache__" not in p.parts)
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    h.update((Path(impls.__file__).resolve().parent / "base.py").read_bytes())
    ok, _, cls = impls.availability(name)
    if ok and cls is not None:
        bid = getattr(cls, "BUILD_ID", None) or getattr(cls, "VERSION", None)
        if bid:
            h.update(str(bid).encode())
    return h.hexdigest()[:12]


def extra_key(extra: Optional[dict]) -> str:
    return json.dumps(extra or {}, sort_keys=True, separators=(",", ":"), default=str)


def run_key(case_hash: str, impl: str, precision: str, threads: int, steps: int,
            machine_id: str, version: Optional[str], profile: Optional[str],
            extra: Optional[dict]) -> tuple:
    return (case_hash, impl, precision, int(threads), int(steps), machine_id, version, profile,
            extra_key(extra))


def record_key(rec: dict) -> tuple:
    tags = rec.get("tags") or {}
    imp = rec.get("impl", {})
    return run_key(rec.get("case", {}).get("hash"), imp.get("name"), imp.get("precision"),
                   imp.get("threads", 1) or 1, rec.get("steps_requested", -1) or 0,
                   rec.get("machine", {}).get("machine_id"), tags.get("impl_version"),
                   tags.get("profile"), imp.get("extra"))


class RecordIndex:
    """Key -> the latest record with status ok or unstable (a failed run is run again),
    and key -> every such record (repeated runs of one point are timing samples)."""

    def __init__(self, records: list[dict]):
        self.latest: dict = {}
        self.all: dict = {}
        for r in records:
            self.add(r)

    def add(self, rec: dict) -> None:
        if rec.get("status") not in ("ok", "unstable"):
            return
        k = record_key(rec)
        self.all.setdefault(k, []).append(rec)
        if k not in self.latest or rec.get("date", "") >= self.latest[k].get("date", ""):
            self.latest[k] = rec

    def get(self, keys) -> Optional[dict]:
        """The record of the first key (preferred first) that has one."""
        for k in keys:
            if k in self.latest:
                return self.latest[k]
        return None

    def samples(self, key: tuple) -> list:
        return self.all.get(key, [])


@dataclass
class Task:
    """One planned run. `keys`: the run keys that satisfy it, preferred first (a bench run
    may be satisfied by a whole run or by its measured horizon). `config()` returns the
    RunConfig and a note; it is called only when the task must run (e.g. after a pilot)."""
    label: str
    case: Case
    keys: list
    config: Callable
    data: dict = field(default_factory=dict)      # the planner's own (job, point, ...)


@dataclass
class Outcome:
    task: Task
    action: str                     # reused | ran | dry-run | unavailable | refused | failed
    record: Optional[dict] = None
    message: Optional[str] = None
    seconds: float = 0.0
    path: Optional[str] = None      # the records file a run went to


def execute(tasks: list[Task], index: RecordIndex, *, force: bool = False, dry_run: bool = False,
            log: Optional[Callable[[str], None]] = None,
            forced: Optional[set] = None,
            estimate: Optional[Callable[[Task], Optional[float]]] = None,
            progress: Optional[bool] = None) -> list[Outcome]:
    """The resume loop. A task with a record under one of its keys is reused (unless
    `force`; `forced` collects keys already run again in this invocation, so a point shared
    by several plans is forced once); the others run through run_case, in order. A
    refusal (bad configuration, memory, --strict) or an unavailable implementation is an
    outcome, not an exception: the plan goes on.

    Progress (harness.progress): the whole plan's position and ETA from `estimate(task)`
    (seconds, None when unknown) and the current run's steps, drawn on stderr when it is a
    terminal (`progress` None) or as asked; the log lines are printed above it."""
    from .progress import PlanProgress
    from .runner import RunError, run_case
    log = log or (lambda s: None)

    def reused(t: Task) -> Optional[dict]:
        hit = index.get(t.keys)
        again = force and not dry_run and not (forced is not None and t.keys[0] in forced)
        return hit if hit is not None and not again else None

    todo = [] if dry_run else [t for t in tasks if reused(t) is None]
    pp = PlanProgress([estimate(t) if estimate else None for t in todo],
                      enabled=False if dry_run else progress)
    def say(line: str) -> None:
        pp.log(line, fallback=log)

    out = []
    with pp:
        for n, t in enumerate(tasks, 1):
            tag = f"[{n}/{len(tasks)}] {t.label}"
            hit = reused(t)
            if hit is not None:
                out.append(Outcome(t, "reused", hit))
                say(f"{tag}: up to date (record {hit['id']}, {hit.get('steps')} steps)")
                continue
            if dry_run:
                out.append(Outcome(t, "dry-run"))
                say(f"{tag}: would run")
                continue
            t0 = time.perf_counter()
            pp.begin(t.label)
            try:
                cfg, note = t.config()
                if estimate:                    # a pilot run by config() may know it now
                    pp.revise(estimate(t))
                say(f"{tag}: running {cfg.steps if cfg.steps is not None else t.case.n_steps} steps{note}")
                cfg.on_progress = pp.tick if pp.enabled else None
                res = run_case(t.case, cfg)
            except Unavailable as exc:
                out.append(Outcome(t, "unavailable", message=str(exc)))
                say(f"{tag}: unavailable: {exc}")
                continue
            except (CaseError, RunError) as exc:
                out.append(Outcome(t, "refused", message=str(exc)))
                say(f"{tag}: refused before a record: {exc}")
                continue
            except Exception as exc:  # noqa: BLE001 - a broken configuration must not stop the plan
                out.append(Outcome(t, "failed", message=f"{type(exc).__name__}: {exc}"))
                say(f"{tag}: FAILED before a record: {type(exc).__name__}: {exc}")
                continue
            finally:
                pp.end()
            rec = res.record
            index.add(rec)
            if forced is not None:
                forced.add(t.keys[0])
            ps = rec["timings"].get("per_step_s") or {}
            fail = rec.get("failure")
            o = Outcome(t, "ran", rec, seconds=time.perf_counter() - t0, path=res.path)
            out.append(o)
            say(f"{tag}: {rec['status']}" + (f" ({fail['detector']} at step {fail['step']})" if fail else "")
                + f" in {o.seconds:.1f} s, {ps.get('median', float('nan')) * 1e3:.2f} ms/step, "
                f"record {rec['id']}")
    return out
