"""`emps bench NAME`: make-style benchmark plans.

    emps bench default|issue3|table1|table2|scaling|resolution|marin|all
               [--profile quick|full] [--impls a,b] [--threads 1,2] [--force]
               [--case CASE] [--steps N] [--repeat N] [--dry-run]

A plan is a list of runs (case + overrides, implementation, threads, precision,
steps). A run is done when a record with the same key exists in results/:
case hash, implementation, precision, threads, steps, machine_id, the
implementation's version (a fingerprint of its source folder, plus a BUILD_ID /
VERSION attribute of its Solver class if it has one), the profile and the
solver options (e.g. phase_timing). Only missing runs are run, one record per
run, written atomically: an interrupted bench resumes where it stopped.
Records whose case hash is not the current one never match (stale).

Profiles: `quick` (few steps, smaller cases; CI) and `full` (the paper's
lengths). In `full`, a run whose estimated time (from an earlier record on this
machine, or a short unrecorded pilot) exceeds the time budget measures a fixed
number of steps instead and is extrapolated to the full length; the record says
so (timings.full_run_extrapolated, tags.extrapolated) and so do the reports.
The choice is made once per implementation and case, by its fewest-thread run
(the slowest), and holds for every thread count, so 1T and NT runs cover the
same steps and their speedup compares like with like.
Slow implementations (python) always measure a few steps and are extrapolated.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import impls

from . import machine, tables
from .case import load_case
from .results import load_records, results_dir

PROFILES = {
    "quick": {"steps": 20, "slow_steps": 2, "repeat": 1, "warmup": 2, "budget_s": None,
              "measure_steps": 20, "phase_steps": 10, "scaling_steps": 20,
              "table2_spacings": (0.06, 0.05, 0.04), "strong": ("dam_break_3d", {}),
              "weak_case": "marin_obstacle_3d", "weak_spacings": (0.08, 0.07, 0.06, 0.05, 0.04),
              "resolution": {"dam_break_2d": (0.1, 0.08, 0.06, 0.05),
                             "dam_break_3d": (0.1, 0.08)},
              "resolution_steps": 1000, "marin_steps": 200},
    "full": {"steps": None, "slow_steps": 5, "repeat": 3, "warmup": 10, "budget_s": 600.0,
             "measure_steps": 500, "phase_steps": 200, "scaling_steps": 500,
             "table2_spacings": (0.04, 0.03, 0.02),
             "strong": ("marin_obstacle_3d", {"geometry.spacing": 0.03}),
             "weak_case": "marin_obstacle_3d",
             "weak_spacings": (0.04, 0.035, 0.03, 0.025, 0.02, 0.0175, 0.015),
             "resolution": {"dam_break_2d": (0.1, 0.08, 0.06, 0.05, 0.04, 0.03, 0.02, 0.015, 0.01),
                            "dam_break_3d": (0.1, 0.08, 0.06, 0.05, 0.04, 0.03)},
             "resolution_steps": None, "marin_steps": None},
}
NAMES = ("default", "issue3", "table1", "table2", "scaling", "resolution", "marin", "all")
PILOT_STEPS = 20
# fastest first: the one implementation used for the long validation runs
FAST_PREF = ["cuda", "taichi-gpu-tuned", "cuda-classic", "openmp", "cpp", "numba",
             "taichi-cpu-tuned", "taichi-cpu", "cpp-classic", "python"]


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


def write_availability(checked: dict, root: Path | None = None) -> Path:
    """results/availability/<machine>.json: which implementations can run here and why not."""
    m = machine.machine_info()
    path = (root or results_dir()) / "availability" / f"{m['machine_slug']}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {}
    if path.exists():
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            data = {}
    data.setdefault("impls", {}).update(checked)
    data["machine"] = {k: m.get(k) for k in ("machine_id", "machine_slug", "cpu_model",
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
    if ctx.threads:
        return sorted(set(ctx.threads))
    n = ctx.ncores
    t, out = 1, []
    while t < n:
        out.append(t)
        t *= 2
    return sorted(set(out + [n])) if n <= 8 else sorted(set(out + [n]))


def _fastest(ctx: Ctx) -> Optional[tuple[str, int]]:
    for n in (ctx.impls or FAST_PREF):
        if _avail(ctx, n):
            return n, (ctx.ncores if impls.get(n).threads else 1)
    return None


# the speed devices of an implementation, each switched off in a run of its own (Table 1's
# "a line per device"): solver options -> (implementation, threads: 1 or all cores)
DEVICES_OFF = {"cpp": [({"skin": 0}, 1), ({"reorder": 0}, 1), ({"eager_final_pressure": 1}, 1)],
               "openmp": [({"parallel_sort": 0}, 0)]}


def plan_case_all_impls(ctx: Ctx, group: str, default_impls: list[str], phases: bool) -> list[Job]:
    case = ctx.case or "dam_break_3d"
    jobs = []
    for name in _selected(ctx, default_impls):
        for thr in _thread_list(ctx, name):
            jobs.append(Job(group, case, {}, name, thr, steps=ctx.steps))
        if group == "default":
            for extra, thr in DEVICES_OFF.get(name, []):
                t = thr or max(_thread_list(ctx, name))
                if t > 1 or thr == 1:
                    jobs.append(Job(group + "-devices", case, {}, name, t, steps=ctx.steps,
                                    extra=dict(extra)))
        if phases and impls.get(name).threads:
            jobs.append(Job(group + "-phases", case, {}, name, 1,
                            steps=ctx.steps or ctx.p["phase_steps"], extra={"phase_timing": True}))
    return jobs


def plan_table2(ctx: Ctx) -> list[Job]:
    if ctx.impls is not None:
        chosen = [(n, thr) for n in _selected(ctx, []) for thr in
                  ([1] if not impls.get(n).threads else [ctx.ncores])]
    else:
        chosen = []
        serial = [n for n in ("cpp", "cpp-classic", "numba", "taichi-cpu-tuned", "taichi-cpu")
                  if _avail(ctx, n)]
        if serial:
            chosen.append((serial[0], 1))
        par = [n for n in ("openmp", "numba", "taichi-cpu-tuned", "taichi-cpu") if _avail(ctx, n)]
        if par and ctx.ncores > 1:
            chosen.append((par[0], ctx.ncores))
        for n in ("cuda", "taichi-gpu", "taichi-gpu-tuned", "cuda-classic", "numba-cuda"):
            if _avail(ctx, n):
                chosen.append((n, 1))
    jobs = []
    for sp in ctx.p["table2_spacings"]:
        for n, thr in chosen:
            jobs.append(Job("table2", "marin_obstacle_3d", {"geometry.spacing": sp}, n, thr,
                            steps=ctx.steps))
    return jobs


def _weak_points(ctx: Ctx, threads: list[int]) -> list[tuple[float, int]]:
    from .scene import estimate_particles
    cands = []
    for sp in ctx.p["weak_spacings"]:
        c = load_case(ctx.p["weak_case"], {"geometry.spacing": sp})
        cands.append((sp, estimate_particles(c)))
    base = cands[0][1]
    out, used = [], set()
    for t in threads:
        sp, n = min(cands, key=lambda c: abs(__import__("math").log(c[1] / (t * base))))
        if sp in used:
            continue
        used.add(sp)
        out.append((sp, t))
    return out


def plan_scaling(ctx: Ctx) -> list[Job]:
    case, ov = ctx.p["strong"]
    if ctx.case:
        case, ov = ctx.case, {}
    steps = ctx.steps or ctx.p["scaling_steps"]
    names = _selected(ctx, ["openmp", "numba", "taichi-cpu-tuned", "taichi-cpu"])
    names = [n for n in names if impls.get(n).threads]
    thr = _scaling_threads(ctx)
    jobs = [Job("strong", case, dict(ov), n, t, steps=steps) for n in names for t in thr]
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


ALL_IMPLS = list(tables.IMPL_ORDER)


def make_plan(ctx: Ctx) -> list[Job]:
    n = ctx.name
    if n == "default":
        return plan_case_all_impls(ctx, "default", ALL_IMPLS, phases=True)
    if n == "issue3":
        return plan_case_all_impls(ctx, "issue3", ["python", "cpp-classic", "cpp", "openmp"],
                                   phases=False)
    if n == "table1":
        return plan_case_all_impls(ctx, "table1", ALL_IMPLS, phases=False)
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
    return json.dumps(extra or {}, sort_keys=True)


def record_key(rec: dict) -> tuple:
    tags = rec.get("tags") or {}
    imp = rec.get("impl", {})
    return (rec.get("case", {}).get("hash"), imp.get("name"), imp.get("precision"),
            imp.get("threads"), rec.get("steps_requested"),
            rec.get("machine", {}).get("machine_id"), tags.get("impl_version"),
            tags.get("profile"), _extra_key(imp.get("extra")))


def job_keys(job: Job, case, precision: str, steps_options: list[int], version: str,
             machine_id: str, profile: str) -> list[tuple]:
    return [(case.hash, job.impl, precision, job.threads, s, machine_id, version, profile,
             _extra_key(job.extra)) for s in steps_options]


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


def _estimate_step_s(job: Job, case, precision: str, records: list[dict], mid: str) -> tuple:
    """Seconds per step for the budget rule: an earlier record here, else a pilot run."""
    for r in reversed(records):
        if (r.get("case", {}).get("hash") == case.hash and r["impl"]["name"] == job.impl
                and r["impl"]["threads"] == job.threads and r["impl"]["precision"] == precision
                and r.get("machine", {}).get("machine_id") == mid and r.get("status") == "ok"
                and r.get("timings", {}).get("per_step_s")):
            return r["timings"]["per_step_s"]["median"], f"record {r['id']}"
    from .runner import RunConfig, run_case
    res = run_case(case, RunConfig(impl=job.impl, steps=min(PILOT_STEPS, case.n_steps),
                                   threads=job.threads, precision=precision, record=False,
                                   extra=dict(job.extra)))
    ps = res.record["timings"].get("per_step_s") or {}
    return ps.get("median", 0.0), f"pilot of {PILOT_STEPS} steps"


def run_bench(ctx: Ctx, dry_run: bool = False, out=None) -> dict:
    out = out or sys.stdout    # looked up per call: a default bound at import outlives its stream
    from .runner import RunConfig, run_case
    jobs = make_plan(ctx)
    mid = machine.machine_info()["machine_id"]
    records = load_records()
    have = {}
    for r in records:
        if r.get("status") in ("ok", "unstable"):
            have.setdefault(record_key(r), r)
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
        versions[name] = impl_version(name)
    if checked and not dry_run:
        write_availability(checked)
    print(f"emps bench {ctx.name} --profile {ctx.profile}: {len(jobs)} runs planned on "
          f"{machine.machine_info()['cpu_model']} ({ctx.ncores} cores"
          + (f", {', '.join(g['name'] for g in machine.gpus())}" if machine.gpus() else "") + ")",
          file=out, flush=True)
    for name, reason in sorted(ctx.notrun.items()):
        print(f"  not run here: {name}: {reason}", file=out)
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
        keys = job_keys(job, case, precision, opts, versions[job.impl], mid, ctx.profile)
        hit = next((have[kk] for kk in keys if kk in have), None)
        prep.append((job, spec, case, precision, opts, hit))
    family_steps: dict = {}

    def horizon(job: Job, case, precision: str) -> tuple[int, str]:
        fam = _family(job)
        if fam not in family_steps:
            lead = min((q for q in prep if _family(q[0]) == fam), key=lambda q: q[0].threads)
            ljob, _, _, _, lopts, lhit = lead
            if lhit is not None and not ctx.force:
                family_steps[fam] = (lhit["steps"], f" (the horizon of the {ljob.threads}T record "
                                     f"{lhit['id']})" if lhit["steps"] < case.n_steps else "")
            else:
                est, src = _estimate_step_s(ljob, case, precision, records, mid)
                total = est * case.n_steps * (ctx.repeat or p["repeat"])
                if total > p["budget_s"]:
                    family_steps[fam] = (lopts[1], (
                        f" (estimated {total:.0f} s for {ljob.threads}T > budget "
                        f"{p['budget_s']:.0f} s from {src}: {lopts[1]} steps measured at every "
                        f"thread count, extrapolated to {case.n_steps})"))
                else:
                    family_steps[fam] = (lopts[0], "")
        return family_steps[fam]

    for k, (job, spec, case, precision, opts, hit) in enumerate(prep, 1):
        ver = versions[job.impl]
        full = case.n_steps
        tag = f"[{k}/{len(jobs)}] {job.label()}"
        if hit is not None and not ctx.force:
            done.append(hit)
            print(f"{tag}: up to date (record {hit['id']}, {hit['steps']} steps)", file=out, flush=True)
            continue
        steps = opts[0]
        why = ""
        if len(opts) > 1 and not dry_run:
            steps, why = horizon(job, case, precision)
        planned.append(job)
        if dry_run:
            print(f"{tag}: would run ({'/'.join(map(str, opts))} steps)", file=out)
            continue
        print(f"{tag}: running {steps} steps{why}", file=out, flush=True)
        repeat = ctx.repeat or p["repeat"]
        warm = 1 if spec.slow else p["warmup"]
        tags = {"profile": ctx.profile, "bench": ctx.name, "group": job.group,
                "impl_version": ver, "extrapolated": steps < full}
        cfg = RunConfig(impl=job.impl, steps=steps, threads=job.threads, precision=precision,
                        repeat=repeat, warmup_steps=warm, extra=dict(job.extra), tags=tags)
        t0 = time.perf_counter()
        try:
            res = run_case(case, cfg)
        except Exception as exc:  # a bad configuration: report and go on with the plan
            failed.append((job, f"{type(exc).__name__}: {exc}"))
            print(f"{tag}: FAILED before a record: {exc}", file=out, flush=True)
            continue
        rec = res.record
        ran.append(rec)
        records.append(rec)
        have.setdefault(record_key(rec), rec)
        ps = rec["timings"].get("per_step_s") or {}
        print(f"{tag}: {rec['status']} in {time.perf_counter() - t0:.1f} s, "
              f"{ps.get('median', float('nan')) * 1e3:.2f} ms/step, record {rec['id']}",
              file=out, flush=True)
    print(f"emps bench {ctx.name}: {len(ran)} run, {len(done)} up to date, {len(failed)} failed"
          + (f", {len(planned)} would run" if dry_run else ""), file=out, flush=True)
    return {"jobs": jobs, "ran": ran, "done": done, "failed": failed, "planned": planned}


def print_comparison(ctx: Ctx, recs: list[dict], out=None) -> None:
    """The side-by-side table of the bench's case on this machine."""
    out = out or sys.stdout
    if not recs:
        return
    df = tables.frame(recs)
    mid = machine.machine_info()["machine_id"]
    df = df[df["machine_id"] == mid]
    for case in sorted(set(df["case"])):
        sub = df[(df["case"] == case) & (df["spacing"].notna())]
        for h in sorted(set(sub["case_hash"])):
            d = sub[sub["case_hash"] == h]
            cmp = tables.comparison(d)
            if cmp.empty:
                continue
            rows, headers = tables.comparison_rows(cmp)
            sp = d["spacing"].iloc[0]
            print(f"\n{case} (spacing {sp} m, {int(d['particles'].iloc[0]):,} particles) on "
                  f"{d['machine'].iloc[0]}:", file=out)
            print(tables.text_table(rows, headers), file=out)
            for k, v in tables.ratios(cmp).items():
                print(f"  {k}: {v:.2f}" if "efficiency" not in k else f"  {k}: {v:.0%}", file=out)
            for _, r in tables.devices(d, cmp).iterrows():
                print(f"  {r['impl']} {r['threads']}T with {r['options']}: "
                      f"{tables.fnum(r['ms_per_step'], '{:.2f}')} ms/step, "
                      f"{tables.fnum(r['slowdown'], '{:.2f}')}x the plain run's time", file=out)
    for name, reason in sorted(ctx.notrun.items()):
        print(f"  {name}: not run here: {reason}", file=out)


def cmd_bench(args) -> int:
    ncores = machine.machine_info().get("logical_cores") or 1
    thr = [int(x) for x in args.threads.split(",")] if args.threads else None
    names = [n.strip() for n in args.impls.split(",") if n.strip()] if args.impls else None
    for n in names or []:
        impls.get(n)
    ctx = Ctx(name=args.name, profile=args.profile, p=PROFILES[args.profile], impls=names,
              threads=thr, force=args.force, case=args.case, steps=args.steps, repeat=args.repeat,
              ncores=ncores)
    res = run_bench(ctx, dry_run=args.dry_run)
    if not args.dry_run and ctx.name in ("default", "issue3", "table1", "all"):
        print_comparison(ctx, [r for r in res["ran"] + res["done"]
                               if r.get("tags", {}).get("group", "").startswith(
                                   ("default", "issue3", "table1"))])
    elif not args.dry_run:
        print_comparison(ctx, res["ran"] + res["done"])
    return 1 if res["failed"] else 0


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="make-style benchmark plans (only missing runs are run)",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("name", choices=NAMES)
    p.add_argument("--profile", choices=sorted(PROFILES), default="full")
    p.add_argument("--impls", default=None, help="comma-separated implementations (default: the plan's)")
    p.add_argument("--threads", default=None, help="comma-separated thread counts (default: 1 and all cores)")
    p.add_argument("--force", action="store_true", help="run even when an up-to-date record exists")
    p.add_argument("--case", default=None, help="replace the plan's case (default, issue3, table1, scaling, resolution)")
    p.add_argument("--steps", type=int, default=None, help="measure exactly N steps (extrapolated when short)")
    p.add_argument("--repeat", type=int, default=None, help="timed repeats (default: the profile's)")
    p.add_argument("--dry-run", action="store_true", help="list what would run")
    p.set_defaults(func=cmd_bench)
