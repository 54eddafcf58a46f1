"""`emps bench NAME`: make-style benchmark plans.

    emps bench default|classic|table1|table2|scaling|resolution|marin|all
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
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import impls
from harness.case.case import check_option, load_case, option_type
from harness.core import reasons
from harness.plan import plan
from harness.plan.bench_table import print_comparison
from harness.plan.published import print_beside
from harness.plan.distributed import add_cluster_args
from harness.plan.profiles import PROFILES, default_profile, scaling_threads, weak_points
from harness.store import keys, machine
from harness.store.results import load_records, results_dir

NAMES = ("default", "classic", "table1", "table2", "scaling", "resolution", "marin", "all")
# the plans whose runs make Table 1 and the side-by-side table
TABLE1_GROUPS = ("default", "classic", "table1")
PILOT_STEPS = 20


@dataclass
class Job:
    group: str
    case: str
    overrides: dict
    impl: str
    threads: int = 1
    steps: Optional[int] = None     # exact steps; None: full length under the budget rule
    precision: Optional[str] = None
    extra: dict = field(default_factory=dict)
    extrapolate_ok: bool = True     # False: a run that must cover the whole time (figures)

    def point(self) -> dict:
        """What distinguishes this run within its plan (the record's point tag)."""
        return {"overrides": dict(self.overrides), "threads": self.threads,
                **({"extra": dict(self.extra)} if self.extra else {})}

    def label(self) -> str:
        ov = ",".join(f"{k.split('.')[-1]}={v}" for k, v in self.overrides.items())
        ex = " phases" if self.extra.get("phase_timing") else ""
        ex += "".join(f" {k}={v}" for k, v in sorted(self.extra.items()) if k != "phase_timing")
        return (f"{self.group}: {self.case}{'[' + ov + ']' if ov else ''} {self.impl} "
                f"{self.threads}T{ex}")


@dataclass
class Ctx:
    name: str
    profile: str
    p: dict
    impls: Optional[list]
    threads: Optional[list]
    force: bool
    case: Optional[str]
    steps: Optional[int]
    repeat: Optional[int]
    ncores: int
    notrun: dict = field(default_factory=dict)


# --- implementation versions and availability ----------------------------------



def write_availability(checked: dict, root: Path | None = None) -> Path:
    """results/availability/<machine_slug>/<host_id>.json: which implementations can run on
    this host and why not (the published files of other hosts are never rewritten)."""
    m = machine.machine_info()
    path = (root or results_dir()) / "availability" / m["machine_slug"] / f"{m['host_id']}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {}
    if path.exists():
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            data = {}
    data.setdefault("impls", {}).update(checked)
    data["machine"] = {k: m.get(k) for k in ("machine_id", "machine_slug", "host_id", "host_name", "cpu_model",
                                             "logical_cores", "gpus")}
    data["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


# --- plans ---------------------------------------------------------------------

def _avail(ctx: Ctx, name: str) -> bool:
    ok, reason, _ = impls.availability(name)
    if not ok:
        ctx.notrun[name] = reason
    return ok


def _selected(ctx: Ctx, default: list[str]) -> list[str]:
    names = ctx.impls if ctx.impls is not None else default
    return [n for n in names if _avail(ctx, n)]


def _thread_list(ctx: Ctx, name: str) -> list[int]:
    spec = impls.get(name)
    if not spec.threads:
        return [1]
    if ctx.threads:
        return sorted(set(ctx.threads))
    return sorted({1, ctx.ncores})


def _scaling_threads(ctx: Ctx) -> list[int]:
    return scaling_threads(ctx.ncores, ctx.threads)


def _fastest(ctx: Ctx) -> Optional[tuple[str, int]]:
    for n in (ctx.impls or impls.by_speed()):
        if _avail(ctx, n):
            return n, (ctx.ncores if impls.get(n).threads else 1)
    return None


def plan_case_all_impls(ctx: Ctx, group: str, default_impls: list[str], phases: bool) -> list[Job]:
    case = ctx.case or "dam_break_3d"
    jobs = []
    for name in _selected(ctx, default_impls):
        for thr in _thread_list(ctx, name):
            jobs.append(Job(group, case, {}, name, thr, steps=ctx.steps))
        if group == "default" and ctx.p.get("devices", True):
            # the speed devices, each switched off in a run of its own (registry devices_off)
            for extra, thr in impls.get(name).devices_off:
                t = thr or max(_thread_list(ctx, name))
                if t > 1 or thr == 1:
                    jobs.append(Job(group + "-devices", case, {}, name, t, steps=ctx.steps,
                                    extra=dict(extra)))
        if phases and ctx.p.get("phases", True) and impls.get(name).threads:
            jobs.append(Job(group + "-phases", case, {}, name, 1,
                            steps=ctx.steps or ctx.p["phase_steps"], extra={"phase_timing": True}))
    return jobs


def plan_table2(ctx: Ctx) -> list[Job]:
    if ctx.impls is not None:
        chosen = [(n, thr) for n in _selected(ctx, []) for thr in
                  ([1] if not impls.get(n).threads else [ctx.ncores])]
    else:
        chosen = []
        serial = [n for n in impls.by_speed(impls.with_role("serial")) if _avail(ctx, n)]
        if serial:
            chosen.append((serial[0], 1))
        par = [n for n in impls.by_speed(impls.with_role("parallel")) if _avail(ctx, n)]
        if par and ctx.ncores > 1:
            chosen.append((par[0], ctx.ncores))
        for n in impls.with_role("gpu"):
            if _avail(ctx, n):
                chosen.append((n, 1))
    jobs = []
    for sp in ctx.p["table2_spacings"]:
        for n, thr in chosen:
            jobs.append(Job("table2", "marin_obstacle_3d", {"geometry.spacing": sp}, n, thr,
                            steps=ctx.steps))
    return jobs


def _weak_points(ctx: Ctx, threads: list[int]) -> list[tuple[float, int]]:
    return weak_points(ctx.p, threads)


def plan_scaling(ctx: Ctx) -> list[Job]:
    strong = ((ctx.case, {}),) if ctx.case else ctx.p["strong"]
    steps = ctx.steps or ctx.p["scaling_steps"]
    names = _selected(ctx, impls.by_speed(impls.with_role("parallel")))
    names = [n for n in names if impls.get(n).threads]
    thr = _scaling_threads(ctx)
    jobs = [Job("strong", case, dict(ov), n, t, steps=steps)
            for case, ov in strong for n in names for t in thr]
    for sp, t in _weak_points(ctx, thr):
        for n in names:
            jobs.append(Job("weak", ctx.p["weak_case"], {"geometry.spacing": sp}, n, t, steps=steps))
    return jobs


def plan_resolution(ctx: Ctx) -> list[Job]:
    f = _fastest(ctx)
    if f is None:
        return []
    name, thr = f
    jobs = []
    for case, spacings in ctx.p["resolution"].items():
        if ctx.case and case != ctx.case:
            continue
        for sp in spacings:
            jobs.append(Job("resolution", case, {"geometry.spacing": sp}, name, thr,
                            steps=ctx.steps or ctx.p["resolution_steps"], extrapolate_ok=False))
    return jobs


def plan_marin(ctx: Ctx) -> list[Job]:
    f = _fastest(ctx)
    if f is None:
        return []
    name, thr = f
    return [Job("marin", "marin_obstacle_3d", {"geometry.spacing": 0.04}, name, thr,
                steps=ctx.steps or ctx.p["marin_steps"], extrapolate_ok=False)]


def classic_impls() -> list[str]:
    """The reference, the baseline's paper-style twin, the baseline and the fastest parallel
    implementation: the classic code against the tuned one, side by side."""
    base = impls.role_of("baseline")
    out = [impls.role_of("reference"), impls.get(base).twin, base,
           impls.by_speed(impls.with_role("parallel"))[0]]
    return [n for n in dict.fromkeys(out) if n]


def make_plan(ctx: Ctx) -> list[Job]:
    n = ctx.name
    if n == "default":
        return plan_case_all_impls(ctx, "default", impls.names(), phases=True)
    if n == "classic":
        return plan_case_all_impls(ctx, "classic", classic_impls(), phases=False)
    if n == "table1":
        return plan_case_all_impls(ctx, "table1", impls.names(), phases=False)
    if n == "table2":
        return plan_table2(ctx)
    if n == "scaling":
        return plan_scaling(ctx)
    if n == "resolution":
        return plan_resolution(ctx)
    if n == "marin":
        return plan_marin(ctx)
    if n == "all":
        jobs = []
        for sub in ("default", "table2", "scaling", "resolution", "marin"):
            jobs += make_plan(Ctx(**{**ctx.__dict__, "name": sub, "notrun": ctx.notrun}))
        return jobs
    raise ValueError(f"emps bench: unknown benchmark '{n}'; allowed: {', '.join(NAMES)}")


# --- keys, matching, running ----------------------------------------------------

def _extra_key(extra: dict | None) -> str:
    return keys.extra_key(extra)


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
    """Runs that differ only in their thread count (they share one horizon)."""
    return (job.group, job.case, json.dumps(job.overrides, sort_keys=True), job.impl,
            job.precision, _extra_key(job.extra))


def _same_kind(r: dict, job: Job, case, precision: str, mid: str, profile: Optional[str]) -> bool:
    """An earlier record that may set this job's run length: same case, implementation,
    threads, precision and machine, a whole (ok) run of the same profile and the same solver
    options (a phase-timing or device-off run costs more per step than the plain one)."""
    imp = r.get("impl", {})
    return (r.get("case", {}).get("hash") == case.hash and imp.get("name") == job.impl
            and imp.get("threads") == job.threads and imp.get("precision") == precision
            and r.get("machine", {}).get("machine_id") == mid and r.get("status") == "ok"
            and bool(r.get("timings", {}).get("per_step_s"))
            and (r.get("tags") or {}).get("profile") == profile
            and _extra_key(imp.get("extra")) == _extra_key(job.extra))


def _estimate_step_s(job: Job, case, precision: str, records: list[dict], mid: str,
                     profile: Optional[str] = None) -> tuple:
    """Seconds per step for the budget rule: an earlier record of the same kind here
    (_same_kind), else a pilot run."""
    for r in reversed(records):
        if _same_kind(r, job, case, precision, mid, profile):
            return r["timings"]["per_step_s"]["median"], f"record {r['id']}"
    from harness.run.runner import RunConfig, run_case
    res = run_case(case, RunConfig(impl=job.impl, steps=min(PILOT_STEPS, case.n_steps),
                                   threads=job.threads, precision=precision, record=False,
                                   extra=dict(job.extra)))
    ps = res.record["timings"].get("per_step_s") or {}
    return ps.get("median", 0.0), f"pilot of {PILOT_STEPS} steps"


def _estimate_run_s(job: Job, case, precision: str, opts: list, records: list[dict], mid: str,
                    p: dict, repeat: int) -> Optional[float]:
    """Seconds one planned run will take, for the plan's ETA: the latest record of this machine
    of the same implementation, threads, precision, options and case (its cost per step and
    its overhead beyond the timed steps), over the steps the run will measure; None without
    such a record."""
    for r in reversed(records):
        t = r.get("timings") or {}
        ps = (t.get("per_step_s") or {}).get("median")
        if not (ps and r.get("case", {}).get("hash") == case.hash
                and r["impl"]["name"] == job.impl and r["impl"]["threads"] == job.threads
                and r["impl"]["precision"] == precision
                and keys.extra_key(r["impl"].get("extra")) == keys.extra_key(job.extra)
                and r.get("machine", {}).get("machine_id") == mid):
            continue
        steps = opts[0]
        if len(opts) > 1 and p.get("budget_s") and ps * case.n_steps * repeat > p["budget_s"]:
            steps = opts[1]
        solver = (t.get("solver_s") or {}).get("median") or ps * (r.get("steps") or 0)
        overhead = max(0.0, (t.get("wall_s") or 0.0) - solver * (r.get("repeat") or 1)
                       - (t.get("warmup_s") or 0.0))
        warm = 1 if impls.get(job.impl).slow else p["warmup"]
        return ps * (steps * repeat + warm) + overhead
    return None


def run_bench(ctx: Ctx, dry_run: bool = False, out=None) -> dict:
    out = out or sys.stdout    # looked up per call: a default bound at import outlives its stream
    from harness.run.runner import RunConfig
    jobs = make_plan(ctx)
    mid = machine.machine_info()["machine_id"]
    hid = machine.machine_info()["host_id"]
    records = load_records()
    index = keys.RecordIndex(records)
    versions: dict = {}
    done, ran, failed, planned = [], [], [], []
    p = ctx.p
    checked = {}
    for name in set(j.impl for j in jobs) | set(ctx.notrun):
        ok, reason, _ = impls.availability(name)
        checked[name] = {"ok": ok, "reason": reason}
    # the source fingerprints now, when availability() has imported the code that will run:
    # a file edited while the bench runs must not lend its version to records of the old code
    for name in sorted(set(j.impl for j in jobs)):
        versions[name] = keys.impl_version(name)
    if checked and not dry_run:
        write_availability(checked)
    print(f"emps bench {ctx.name} --profile {ctx.profile}: {len(jobs)} runs planned on "
          f"{machine.machine_info()['cpu_model']} ({ctx.ncores} cores"
          + (f", {', '.join(g['name'] for g in machine.gpus())}" if machine.gpus() else "") + ")",
          file=out, flush=True)
    for line in reasons.lines(ctx.notrun):
        print(f"  {line}", file=out)
    # every job's step options and existing record first: the horizon of a family (one
    # implementation's runs of one case at its thread counts) is chosen once, by the run with
    # the fewest threads (the slowest), so 1T and NT cover the same steps and their speedup
    # compares like with like (the cost per step grows as the flow develops)
    prep = []
    for job in jobs:
        spec = impls.get(job.impl)
        case = load_case(job.case, job.overrides)
        precision = job.precision or case.data["run"]["precision"]
        opts = _step_options(job, spec, case.n_steps, p)
        run_keys = [keys.run_key(case.hash, job.impl, precision, job.threads, st, hid,
                                 versions[job.impl], ctx.profile, job.extra) for st in opts]
        prep.append((job, spec, case, precision, opts, index.get(run_keys), run_keys))
    family_steps: dict = {}

    def horizon(job: Job, case, precision: str) -> tuple[int, str]:
        fam = _family(job)
        if fam not in family_steps:
            lead = min((q for q in prep if _family(q[0]) == fam), key=lambda q: q[0].threads)
            ljob, _, _, _, lopts, lhit, _ = lead
            if lhit is not None and not ctx.force:
                family_steps[fam] = (lhit["steps"], f" (the horizon of the {ljob.threads}T record "
                                     f"{lhit['id']})" if lhit["steps"] < case.n_steps else "")
            else:
                est, src = _estimate_step_s(ljob, case, precision, records, mid,
                                            profile=ctx.profile)
                pilot_step_s[fam] = est
                total = est * case.n_steps * (ctx.repeat or p["repeat"])
                if total > p["budget_s"]:
                    family_steps[fam] = (lopts[1], (
                        f" (estimated {total:.0f} s for {ljob.threads}T > budget "
                        f"{p['budget_s']:.0f} s from {src}: {lopts[1]} steps measured at every "
                        f"thread count, extrapolated to {case.n_steps})"))
                else:
                    family_steps[fam] = (lopts[0], "")
        return family_steps[fam]

    pilot_step_s: dict = {}      # family -> seconds per step of its pilot (or earlier record)

    def make_config(job, spec, case, precision, opts, data):
        def config():
            steps, why = (horizon(job, case, precision) if len(opts) > 1 else (opts[0], ""))
            est = pilot_step_s.get(_family(job))
            if est and data.get("estimate_s") is None:      # the plan's ETA learns from the pilot
                warm = 1 if spec.slow else p["warmup"]
                data["estimate_s"] = est * (steps * (ctx.repeat or p["repeat"]) + warm)
            tags = {"profile": ctx.profile, "bench": ctx.name, "study": ctx.name,
                    "group": job.group, "point": job.point(), "impl_version": versions[job.impl],
                    "extrapolated": steps < case.n_steps}
            return RunConfig(impl=job.impl, steps=steps, threads=job.threads, precision=precision,
                             repeat=ctx.repeat or p["repeat"], warmup_steps=1 if spec.slow else p["warmup"],
                             extra=dict(job.extra), tags=tags, sample_sensors=False), why
        return config

    rep = ctx.repeat or p["repeat"]
    tasks = []
    for job, spec, case, precision, opts, _, run_keys in prep:
        data = {"job": job, "estimate_s": _estimate_run_s(job, case, precision, opts, records,
                                                          mid, p, rep)}
        tasks.append(plan.Task(job.label(), case, run_keys,
                               make_config(job, spec, case, precision, opts, data), data))
    todo = [t for t in tasks if ctx.force or index.get(t.keys) is None]
    known = [t.data["estimate_s"] for t in todo if t.data["estimate_s"] is not None]
    if todo and known:
        from harness.core.progress import fmt_s
        print(f"  estimated {fmt_s(sum(known))} for {len(known)} of the {len(todo)} runs to do "
              f"(from earlier records of this machine)", file=out, flush=True)
    outcomes = plan.execute(tasks, index, force=ctx.force, dry_run=dry_run,
                            log=lambda m: print(m, file=out, flush=True),
                            estimate=lambda t: t.data["estimate_s"])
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
            raise ValueError(f"--budget: must be in (0, 86400] seconds, got {args.budget}")
        prof["budget_s"] = args.budget
    ctx = Ctx(name=args.name, profile=args.profile, p=prof, impls=names,
              threads=thr, force=args.force, case=args.case, steps=args.steps, repeat=args.repeat,
              ncores=ncores)
    res = run_bench(ctx, dry_run=args.dry_run)
    if not args.dry_run and ctx.name in ("default", "classic", "table1", "all"):
        print_comparison(ctx, [r for r in res["ran"] + res["done"]
                               if r.get("tags", {}).get("group", "").startswith(
                                   TABLE1_GROUPS)])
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
    add_cluster_args(p)
    p.set_defaults(func=cmd_bench)
