"""`emps bench NAME`: make-style benchmark plans.

    emps bench default|classic|table1|table2|scaling|resolution|marin|size|all
               [--profile default|quick|full] [--impls a,b] [--threads 1,2] [--force]
               [--case CASE] [--steps N] [--repeat N] [--dry-run]

A plan is a list of runs (case + overrides, implementation, threads, precision,
steps). A run is done when a record with the same key exists in results/:
case hash, implementation, precision, threads, steps, machine_id, the
implementation's version (a fingerprint of its source folder, plus a BUILD_ID /
VERSION attribute of its Solver class if it has one), the profile and the
solver options (e.g. phase_timing). Only missing runs are run, one record per
run, written atomically: an interrupted bench resumes where it stopped.
Records whose case hash is not the current one never match (stale).

Profiles: `default` (the profile of `emps bench default` and `make bench`: every
implementation over one short horizon, equal steps for all, the slow reference over a few,
one repeat, no speed-device or phase runs: a first result in minutes), `quick` (few steps,
smaller cases; CI) and `full` (the paper's lengths; the profile of every other plan, and
`emps bench default --profile full`). In `full`, a run whose estimated time (from an earlier record on this
machine, or a short unrecorded pilot) exceeds the time budget measures a fixed
number of steps instead and is extrapolated to the full length; the record says
so (timings.full_run_extrapolated, tags.extrapolated) and so do the reports.
The choice is made once per implementation and case, by its fewest-thread run
(the slowest), and holds for every thread count, so 1T and NT runs cover the
same steps and their speedup compares like with like.
Slow implementations (python) always measure a few steps and are extrapolated.

The plans of the side-by-side table (default, classic, table1) add a busy-core run: a
threaded implementation at its most threads while a second process spins on one core
(harness.plan.busy; started for that run only, stopped afterwards however it ends; tags
conditions {"busy_cores": 1}, a run key of its own). `size` runs cpp (1T) and openmp (all
cores) from dam_break_3d to MARIN at 0.01 m over one short horizon, skipping a size the
memory cannot hold (with the reason), for ns per particle-step against particle count.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from emps_bench.harness.core.errors import BadInput
from emps_bench import impls
from emps_bench.harness.case.case import Case, check_option, load_case, option_type
from emps_bench.harness.core import reasons
from emps_bench.harness.plan import plan
from emps_bench.harness.plan.bench_plans import NAMES, Ctx, Job, make_plan
from emps_bench.harness.plan.bench_table import core_lines, print_comparison
from emps_bench.harness.plan.size_table import print_size
from emps_bench.harness.plan.busy import spinner_cores, spinning
from emps_bench.harness.plan.published import print_beside
from emps_bench.harness.plan.distributed import add_cluster_args
from emps_bench.harness.plan.profiles import PROFILES, default_profile
from emps_bench.harness.run.measure import sampling_of_runs
from emps_bench.harness.store import keys, machine
from emps_bench.harness.core.paths import OutputError, confined, write_output
from emps_bench.harness.store.availability import read_availability
from emps_bench.harness.store.results import load_records, results_dir

# the plans whose runs make Table 1 and the side-by-side table
TABLE1_GROUPS = ("default", "classic", "table1")
PILOT_STEPS = 20


# --- implementation versions and availability ----------------------------------



def write_availability(checked: dict, root: Path | None = None) -> Path:
    """results/availability/<machine_slug>/<host_id>.json: which implementations can run on
    this host and why not (the published files of other hosts are never rewritten)."""
    m = machine.machine_info()
    base = root or results_dir()
    path = confined(base, "availability", m["machine_slug"], f"{m['host_id']}.json")
    data, why = read_availability(path) if os.path.lexists(path) else ({}, None)
    if why:
        print(f"emps: warning: {path}: {why}; rewritten", file=sys.stderr)
        data = {}
    data.setdefault("impls", {}).update(checked)
    data["machine"] = {k: m.get(k) for k in ("machine_id", "machine_slug", "host_id", "host_name", "cpu_model",
                                             "logical_cores", "gpus")}
    data["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    try:                                 # before any run: a folder that refuses it is bad input
        return write_output(path, json.dumps(data, indent=1, sort_keys=True) + "\n", root=base)
    except OSError as exc:
        raise OutputError(f"availability file {path}: cannot be written ({exc.strerror or exc}); "
                          "allowed: a writable results folder (EMPS_RESULTS_DIR)") from None


# --- step counts, estimates, running --------------------------------------------

def _step_options(job: Job, spec, full: int, p: dict) -> list[int]:
    """The step counts a job may measure, preferred first (two: the whole run, or the
    profile's measure_steps when the whole run would exceed the time budget)."""
    if job.steps is not None:
        return [min(job.steps, full)]
    if spec.slow:
        return [min(p["slow_steps"], full)]
    if p["steps"] is not None:
        return [min(p["steps"], full)]
    if job.extrapolate_ok and p["budget_s"]:
        return [full, min(p["measure_steps"], full)]
    return [full]


def _family(job: Job) -> tuple:
    """Runs that differ only in their thread count, or in a core kept busy (they share one
    horizon: the busy-core run's speed is compared with the 1-thread run's)."""
    group = job.group[:-len("-busy")] if job.conditions and job.group.endswith("-busy") \
        else job.group
    return (group, job.case, json.dumps(job.overrides, sort_keys=True), job.impl,
            job.precision, keys.extra_key(job.extra))


def _earlier(records: list[dict], job: Job, case, precision: str, mid: str,
             profile: Optional[str] = None, any_profile: bool = False):
    """The records of this machine with per-step times, newest first, of the job's case,
    implementation, threads, precision, solver options and profile (any_profile: of any),
    whatever their steps and code version."""
    key = keys.run_key(case.hash, job.impl, precision, job.threads, 0, mid, None, profile,
                       job.extra, job.conditions)
    ignore = ("steps", "impl_version") + (("profile",) if any_profile else ())
    for r in reversed(records):
        if (r.get("timings") or {}).get("per_step_s") and keys.matches(r, key, ignore):
            yield r


def _estimate_step_s(job: Job, case, precision: str, records: list[dict], mid: str,
                     profile: Optional[str] = None) -> tuple:
    """Seconds per step for the budget rule: the latest whole (ok) run here of the same
    profile and solver options (a phase-timing or device-off run costs more per step than
    the plain one), else a pilot run."""
    for r in _earlier(records, job, case, precision, mid, profile):
        if r.get("status") == "ok":
            return r["timings"]["per_step_s"]["median"], f"record {r['id']}"
    from emps_bench.harness.run.runner import RunConfig, run_case
    res = run_case(case, RunConfig(impl=job.impl, steps=min(PILOT_STEPS, case.n_steps),
                                   threads=job.threads, precision=precision, record=False,
                                   extra=dict(job.extra)))
    ps = res.record["timings"].get("per_step_s") or {}
    return ps.get("median", 0.0), f"pilot of {PILOT_STEPS} steps"


def _estimate_run_s(q: "Planned", records: list[dict], mid: str, p: dict,
                    repeat: int) -> Optional[float]:
    """Seconds one planned run will take, for the plan's ETA: the latest record of this machine
    of the same implementation, threads, precision, options and case (its cost per step and
    its overhead beyond the timed steps), over the steps the run will measure; None without
    such a record."""
    for r in _earlier(records, q.job, q.case, q.precision, mid, any_profile=True):
        t = r["timings"]
        ps = t["per_step_s"].get("median")
        if not ps:
            continue
        steps = q.opts[0]
        if len(q.opts) > 1 and p.get("budget_s") and ps * q.case.n_steps * repeat > p["budget_s"]:
            steps = q.opts[1]
        solver = (t.get("solver_s") or {}).get("median") or ps * (r.get("steps") or 0)
        overhead = max(0.0, (t.get("wall_s") or 0.0) - solver * (r.get("repeat") or 1)
                       - (t.get("warmup_s") or 0.0))
        return ps * (steps * repeat + q.warmup(p)) + overhead
    return None


@dataclass
class Planned:
    """A job of the plan, resolved: its case, precision, the step counts it may measure
    (preferred first), their run keys and the record that satisfies one now (if any)."""
    job: Job
    spec: impls.ImplSpec
    case: Case
    precision: str
    opts: list
    keys: list
    hit: Optional[dict]

    def warmup(self, p: dict) -> int:
        return 1 if self.spec.slow else p["warmup"]


def _resolve(job: Job, ctx: Ctx, versions: dict, mid: str, index) -> Planned:
    spec = impls.get(job.impl)
    case = load_case(job.case, job.overrides)
    precision = job.precision or case.data["run"]["precision"]
    opts = _step_options(job, spec, case.n_steps, ctx.p)
    run_keys = [keys.run_key(case.hash, job.impl, precision, job.threads, st, mid,
                             versions[job.impl], ctx.profile, job.extra, job.conditions)
                for st in opts]
    return Planned(job, spec, case, precision, opts, run_keys, index.get(run_keys))


class Horizons:
    """The steps of each family (one implementation's runs of one case at its thread counts),
    chosen once, by the run with the fewest threads (the slowest), so 1T and NT cover the same
    steps and their speedup compares like with like (the cost per step grows as the flow
    develops): an earlier record's horizon, else the whole run when its estimate fits the
    budget, else the profile's measure_steps."""

    def __init__(self, ctx: Ctx, planned: list[Planned], records: list[dict], mid: str):
        self.ctx, self.planned, self.records, self.mid = ctx, planned, records, mid
        self.steps: dict = {}          # family -> (steps, why)
        self.step_s: dict = {}         # family -> seconds per step of its pilot (or earlier record)

    def of(self, q: Planned) -> tuple[int, str]:
        if len(q.opts) == 1:
            return q.opts[0], ""
        fam = _family(q.job)
        if fam not in self.steps:
            lead = min((x for x in self.planned if _family(x.job) == fam), key=lambda x: x.job.threads)
            self.steps[fam] = self._choose(fam, lead, q.case, q.precision)
        return self.steps[fam]

    def _choose(self, fam: tuple, lead: Planned, case, precision: str) -> tuple[int, str]:
        ctx, p = self.ctx, self.ctx.p
        if lead.hit is not None and not ctx.force:
            return lead.hit["steps"], (f" (the horizon of the {lead.job.threads}T record "
                                       f"{lead.hit['id']})" if lead.hit["steps"] < case.n_steps else "")
        est, src = _estimate_step_s(lead.job, case, precision, self.records, self.mid,
                                    profile=ctx.profile)
        self.step_s[fam] = est
        total = est * case.n_steps * (ctx.repeat or p["repeat"])
        if total > p["budget_s"]:
            return lead.opts[1], (
                f" (estimated {total:.0f} s for {lead.job.threads}T > budget "
                f"{p['budget_s']:.0f} s from {src}: {lead.opts[1]} steps measured at every "
                f"thread count, extrapolated to {case.n_steps})")
        return lead.opts[0], ""


def _task(q: Planned, ctx: Ctx, versions: dict, horizons: Horizons, estimate_s) -> plan.Task:
    """The plan engine's task of a resolved job; its RunConfig made when it must run."""
    from emps_bench.harness.run.runner import RunConfig
    p, repeat = ctx.p, ctx.repeat or ctx.p["repeat"]
    data = {"job": q.job, "estimate_s": estimate_s}

    def config():
        steps, why = horizons.of(q)
        est = horizons.step_s.get(_family(q.job))
        if est and data.get("estimate_s") is None:      # the plan's ETA learns from the pilot
            data["estimate_s"] = est * (steps * repeat + q.warmup(p))
        tags = {"profile": ctx.profile, "bench": ctx.name, "study": ctx.name,
                "group": q.job.group, "point": q.job.point(), "impl_version": versions[q.job.impl],
                "extrapolated": steps < q.case.n_steps}
        if q.job.conditions:
            tags["conditions"] = dict(q.job.conditions)
            tags["busy"] = {"cores": spinner_cores(q.job.conditions.get("busy_cores", 0))}
        return RunConfig(impl=q.job.impl, steps=steps, threads=q.job.threads, precision=q.precision,
                         repeat=repeat, warmup_steps=q.warmup(p), extra=dict(q.job.extra),
                         tags=tags, sample_sensors=sampling_of_runs(q.case)), why
    n_busy = q.job.conditions.get("busy_cores", 0)
    around = (lambda: spinning(n_busy)) if n_busy else None
    return plan.Task(q.job.label(), q.case, q.keys, config, data, around=around)


def _check_impls(ctx: Ctx, jobs: list[Job], dry_run: bool) -> dict:
    """Availability of every implementation of the plan (written to results/availability
    unless a dry run) and their versions."""
    checked = {}
    for name in set(j.impl for j in jobs) | set(ctx.notrun):
        ok, reason, _ = impls.availability(name)
        checked[name] = {"ok": ok, "reason": reason}
    # the source fingerprints now, when availability() has imported the code that will run:
    # a file edited while the bench runs must not lend its version to records of the old code
    versions = {name: keys.impl_version(name) for name in sorted(set(j.impl for j in jobs))}
    if checked and not dry_run:
        write_availability(checked)
    return versions


def run_bench(ctx: Ctx, dry_run: bool = False, out=None) -> dict:
    """The plan, with the results folder claimed for it before its records are read (a
    second bench on the folder waits for this one and then reuses its records, or with
    --no-wait skips); a dry run claims nothing."""
    out = out or sys.stdout    # looked up per call: a default bound at import outlives its stream
    jobs = make_plan(ctx)
    if not dry_run:
        plan.check_claim_file()
    versions = _check_impls(ctx, jobs, dry_run)     # its availability file checked and written first
    if dry_run:
        return _run_bench(ctx, jobs, versions, dry_run, out)
    with plan.claim_results(ctx.wait_s, ctx.no_wait, what=f"emps bench {ctx.name}",
                            say=lambda m: print(m, file=out, flush=True)):
        return _run_bench(ctx, jobs, versions, dry_run, out)


def _run_bench(ctx: Ctx, jobs: list, versions: dict, dry_run: bool, out) -> dict:
    # run keys, earlier records for the horizon and the ETA: this host's only (harness.store.machine)
    mid = machine.machine_info()["host_id"]
    records = load_records()
    index = keys.RecordIndex(records)
    print(f"emps bench {ctx.name} --profile {ctx.profile}: {len(jobs)} runs planned on "
          f"{machine.machine_info()['cpu_model']} ({ctx.ncores} cores"
          + (f", {', '.join(g['name'] for g in machine.gpus())}" if machine.gpus() else "") + ")",
          file=out, flush=True)
    for line in reasons.lines(ctx.notrun):
        print(f"  {line}", file=out)
    for line in ctx.skipped:
        print(f"  {line}", file=out)
    # every job's step options and existing record first: a family's horizon needs them all
    planned = [_resolve(job, ctx, versions, mid, index) for job in jobs]
    horizons = Horizons(ctx, planned, records, mid)
    rep = ctx.repeat or ctx.p["repeat"]
    tasks = [_task(q, ctx, versions, horizons, _estimate_run_s(q, records, mid, ctx.p, rep))
             for q in planned]
    todo = [t for t in tasks if ctx.force or index.get(t.keys) is None]
    known = [t.data["estimate_s"] for t in todo if t.data["estimate_s"] is not None]
    if todo and known:
        from emps_bench.harness.core.progress import fmt_s
        print(f"  estimated {fmt_s(sum(known))} for {len(known)} of the {len(todo)} runs to do "
              f"(from earlier records of this machine)", file=out, flush=True)
    outcomes = plan.execute(tasks, index, force=ctx.force, dry_run=dry_run,
                            log=lambda m: print(m, file=out, flush=True),
                            estimate=lambda t: t.data["estimate_s"])
    return _summary(ctx, jobs, outcomes, dry_run, out)


def _summary(ctx: Ctx, jobs: list[Job], outcomes: list, dry_run: bool, out) -> dict:
    done = [o.record for o in outcomes if o.action == "reused"]
    ran = [o.record for o in outcomes if o.action == "ran"]
    failed = [(o.task.data["job"], o.message) for o in outcomes
              if o.action in ("failed", "refused", "unavailable")]
    planned = [o.task.data["job"] for o in outcomes if o.action != "reused"]
    secs = sum(o.seconds for o in outcomes if o.action == "ran")
    print(f"emps bench {ctx.name}: {len(ran)} run, {len(done)} up to date, {len(failed)} failed"
          + (f", {len(planned)} would run" if dry_run else "")
          + (f" ({secs / 60:.1f} min of runs)" if ran else ""), file=out, flush=True)
    paths = list(dict.fromkeys(o.path for o in outcomes if o.action == "ran" and o.path))
    return {"jobs": jobs, "ran": ran, "done": done, "failed": failed, "planned": planned,
            "paths": paths}


def _shown(path: str) -> str:
    """A path relative to the working folder when under it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def cmd_bench(args) -> int:
    ncores = machine.machine_info().get("logical_cores") or 1
    thr = [check_option("--threads", x) for x in args.threads.split(",") if x.strip()] \
        if args.threads else None
    names = [n.strip() for n in args.impls.split(",") if n.strip()] if args.impls else None
    for n in names or []:
        impls.get(n)
    args.profile = args.profile or default_profile(args.name)
    prof = dict(PROFILES[args.profile])
    if args.budget is not None:
        if not (math.isfinite(args.budget) and 0 < args.budget <= 86400):
            raise BadInput(f"--budget: must be in (0, 86400] seconds, got {args.budget}")
        prof["budget_s"] = args.budget
    if args.assume_available and not (args.dry_run and names):
        raise ValueError("--assume-available: only with --dry-run and --impls (it plans runs "
                         "this machine cannot make)")
    ctx = Ctx(name=args.name, profile=args.profile, p=prof, impls=names,
              threads=thr, force=args.force, case=args.case, steps=args.steps, repeat=args.repeat,
              ncores=ncores, assume_available=args.assume_available,
              wait_s=args.wait_timeout, no_wait=args.no_wait)
    res = run_bench(ctx, dry_run=args.dry_run)
    if not args.dry_run and ctx.name in ("default", "classic", "table1", "all"):
        print_comparison(ctx, [r for r in res["ran"] + res["done"]
                               if r.get("tags", {}).get("group", "").startswith(
                                   TABLE1_GROUPS)])
    elif not args.dry_run and ctx.name == "size":
        print_size(res["ran"] + res["done"])
        for line in core_lines(res["ran"] + res["done"]):
            print(line)
    elif not args.dry_run:
        print_comparison(ctx, res["ran"] + res["done"])
    if not args.dry_run:
        print_beside(res["ran"] + res["done"], load_records(warn=False), sys.stdout)
    reused = list(dict.fromkeys(str(results_dir() / "records" / str(r["_source"]).rsplit(":", 1)[0])
                                for r in res["done"] if r.get("_source")))
    if res["paths"] or (reused and not args.dry_run):
        print("\n" + ("records written to:\n" if res["paths"] else "records (all up to date) in:\n")
              + "\n".join(f"  {_shown(p)}" for p in (res["paths"] or reused))
              + "\n`emps report` turns them into reports/README.md and its figures.")
    return 1 if res["failed"] else 0


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="make-style benchmark plans (only missing runs are run)",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("name", choices=NAMES)
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="run lengths and repeats (default: 'default' for `emps bench default`, "
                        "'full' for every other plan)")
    p.add_argument("--impls", default=None,
                   help="comma-separated implementations (default: the plan's); one of: "
                        + ", ".join(impls.names()))
    p.add_argument("--threads", default=None, help="comma-separated thread counts (default: 1 and all cores)")
    p.add_argument("--force", action="store_true", help="run even when an up-to-date record exists")
    p.add_argument("--case", default=None, help="replace the plan's case (default, classic, table1, scaling, resolution)")
    p.add_argument("--steps", type=option_type("--steps"), default=None, help="measure exactly N steps (extrapolated when short)")
    p.add_argument("--repeat", type=option_type("--repeat"), default=None, help="timed repeats (default: the profile's)")
    p.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="time budget of one run (all repeats) before it is measured over the "
                        "profile's measure_steps and extrapolated (full profile: 600)")
    p.add_argument("--dry-run", action="store_true", help="list what would run")
    p.add_argument("--assume-available", action="store_true",
                   help="with --dry-run and --impls: plan those implementations as if they ran "
                        "here (list the runs a GPU host would make, from any machine)")
    p.add_argument("--wait-timeout", type=option_type("--wait-timeout"), default=None,
                   metavar="SECONDS",
                   help="a results folder in use by another plan: wait at most this long for it "
                        f"(default {plan.DEFAULT_WAIT_S:g} s), then give up (exit 1)")
    p.add_argument("--no-wait", action="store_true",
                   help="a results folder in use by another plan: skip at once, say so (exit 1)")
    add_cluster_args(p)
    p.set_defaults(func=cmd_bench)
