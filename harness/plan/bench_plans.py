"""The plans of `emps bench`: what each named benchmark runs (case and overrides,
implementation, threads, steps, solver options), as a list of jobs. Which of them run, for
how many steps, is decided by harness.plan.bench."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from emps_bench.harness.core.errors import BadInput
from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.plan.profiles import scaling_threads, weak_points

NAMES = ("default", "classic", "table1", "table2", "scaling", "resolution", "marin", "size", "all")
BUSY = {"busy_cores": 1}        # the busy-core variant's conditions (harness.plan.busy)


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
    # what the harness makes around the run (BUSY: a core kept busy by a spinner while it
    # runs); recorded in tags.conditions and part of the run key
    conditions: dict = field(default_factory=dict)

    def point(self) -> dict:
        """What distinguishes this run within its plan (the record's point tag)."""
        return {"overrides": dict(self.overrides), "threads": self.threads,
                **({"extra": dict(self.extra)} if self.extra else {}),
                **({"conditions": dict(self.conditions)} if self.conditions else {})}

    def label(self) -> str:
        ov = ",".join(f"{k.split('.')[-1]}={v}" for k, v in self.overrides.items())
        ex = " phases" if self.extra.get("phase_timing") else ""
        ex += "".join(f" {k}={v}" for k, v in sorted(self.extra.items()) if k != "phase_timing")
        ex += "".join(f" {k}={v}" for k, v in sorted(self.conditions.items()))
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
    # a dry run that plans the named implementations as if they ran here (the plan of a
    # machine this one is not, e.g. a GPU host's, listed before the card is had)
    assume_available: bool = False
    # a results folder in use by another plan: wait at most wait_s (None: the default), or
    # with no_wait skip at once
    wait_s: Optional[float] = None
    no_wait: bool = False
    # planned runs left out, each with its reason (e.g. a size the memory cannot hold)
    skipped: list = field(default_factory=list)


# --- plans ---------------------------------------------------------------------

def _avail(ctx: Ctx, name: str) -> bool:
    if ctx.assume_available and ctx.impls is not None and name in ctx.impls:
        return True
    ok, reason, _ = impls.availability(name)
    if not ok:
        ctx.notrun[name] = reason
    return ok


def _selected(ctx: Ctx, default: list[str]) -> list[str]:
    names = ctx.impls if ctx.impls is not None else default
    return [n for n in names if _avail(ctx, n)]


def _thread_list(ctx: Ctx, name: str) -> list[int]:
    spec = impls.get(name)
    return sorted({spec.clamp_threads(t) for t in (ctx.threads or (1, ctx.ncores))})


def _scaling_threads(ctx: Ctx) -> list[int]:
    return scaling_threads(ctx.ncores, ctx.threads)


def _fastest(ctx: Ctx) -> Optional[tuple[str, int]]:
    for n in (ctx.impls or impls.by_speed()):
        if _avail(ctx, n):
            return n, impls.get(n).clamp_threads(ctx.ncores)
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
        if ctx.p.get("busy", True) and name in _busy_impls(ctx, group, default_impls):
            # the busy-core variant: the most threads with one core kept busy meanwhile
            t = max(_thread_list(ctx, name))
            if t > 1 and ctx.ncores > 1:
                jobs.append(Job(group + "-busy", case, {}, name, t, steps=ctx.steps,
                                conditions=dict(BUSY)))
        if phases and ctx.p.get("phases", True) and impls.get(name).threads:
            jobs.append(Job(group + "-phases", case, {}, name, 1,
                            steps=ctx.steps or ctx.p["phase_steps"], extra={"phase_timing": True}))
    return jobs


def _busy_impls(ctx: Ctx, group: str, default_impls: list[str]) -> list[str]:
    """The threaded implementations of a plan that get a busy-core run: those asked for
    (--impls), else the fastest parallel one in `emps bench default` (its short first
    result) and every threaded one of the plan elsewhere."""
    names = [n for n in (ctx.impls if ctx.impls is not None else default_impls)
             if impls.get(n).threads]
    if ctx.impls is None and group == "default":
        par = [n for n in impls.by_speed(impls.with_role("parallel")) if n in names]
        names = par[:1]
    return names


def plan_table2(ctx: Ctx) -> list[Job]:
    if ctx.impls is not None:
        chosen = [(n, impls.get(n).clamp_threads(ctx.ncores)) for n in _selected(ctx, [])]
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


def _memory_skip(ctx: Ctx, job: Job) -> Optional[str]:
    """Why a run of the size plan is left out: its memory estimate (the implementation's
    bytes_per_particle and lists, the harness's copies; harness.run.memory) over 80 % of the
    memory available here; None when it fits."""
    from emps_bench.harness.run import memory
    case = load_case(job.case, job.overrides)
    est = memory.estimate(case, impls.get(job.impl), job.precision or case.data["run"]["precision"],
                          job.steps, job.extra)
    avail, where = memory.host_budget()
    if avail is None or est["host_bytes"] <= memory.FRACTION * avail:
        return None
    return (f"{job.impl} {job.threads}T {job.case} at spacing {case.spacing} m: about "
            f"{est['host_bytes'] / 2**30:.1f} GiB for up to {est['particles_max']:,} particles "
            f"({impls.get(job.impl).bytes_per_particle} B/particle and the lists), more than "
            f"{memory.FRACTION:.0%} of the {avail / 2**30:.1f} GiB {where}: skipped")


def plan_size(ctx: Ctx) -> list[Job]:
    """Cost against size: the size implementations (profile size_impls: the baseline and
    the fastest parallel implementation, by role; threads 0: all cores) over the profile's size_points (cases and spacings, coarsest first), each over
    the same short horizon (size_steps): ns per particle-step against particle count. A
    point the memory cannot hold is skipped with its reason (ctx.skipped)."""
    steps = ctx.steps or ctx.p["size_steps"]
    if ctx.impls is not None:
        chosen = [(n, impls.get(n).clamp_threads(ctx.ncores)) for n in _selected(ctx, [])]
    else:
        chosen = []
        for role, t in ctx.p["size_impls"]:
            names = impls.by_speed(impls.with_role(role))
            if names and _avail(ctx, names[0]):
                chosen.append((names[0], impls.get(names[0]).clamp_threads(t or ctx.ncores)))
    jobs = []
    for case, ov in ctx.p["size_points"]:
        for n, thr in chosen:
            job = Job("size", case, dict(ov), n, thr, steps=steps)
            why = _memory_skip(ctx, job)
            if why:
                ctx.skipped.append(why)
            else:
                jobs.append(job)
    return jobs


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
    if n == "size":
        return plan_size(ctx)
    if n == "all":
        jobs = []
        for sub in ("default", "table2", "scaling", "resolution", "marin"):
            jobs += make_plan(Ctx(**{**ctx.__dict__, "name": sub, "notrun": ctx.notrun}))
        return jobs
    raise BadInput(f"emps bench: unknown benchmark '{n}'; allowed: {', '.join(NAMES)}")
