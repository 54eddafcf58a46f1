"""Parameter sweeps: the sweep engine and `emps sweep`.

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

Per point, from the record: solver time; the front error against Martin &
Moyce (harness.studies.validate.front_error) when the case records a front; the H2/H4
error against the MARIN measurements when it records probes; the error against
the finest run of the same sweep (RMS of the front Z difference, or of the
probe heights, on the common time range); and a class:

    unstable    the run stopped on a blow-up detector (detector and step recorded)
    error       the implementation raised (should never happen)
    inaccurate  it finished, but its front RMS error against Martin & Moyce is above
                the threshold (default INACCURATE_FRONT_RMS = 0.3 in Z)
    stable      it finished within the threshold

Studies built on it, each in its own module registering its own subcommand (each
resumable, each writing its reports from records):
    emps sweep            a sweep, printed as a table (and --json / --plot)      this module
    emps tradeoff         trade-off sweeps + reports/tradeoff.md    harness/studies/tradeoff.py
    emps stability-map    dt x c x nu map + reports/stability_<case>.md   study_stability.py
    emps still-tank       long still-tank run + its report               study_still_tank.py
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

import impls
from harness.case.case import Case, CaseError, check_option, load_case, option_type, parse_override
from harness.core.paths import confined, safe_name
from harness.core.present import fmt_value, pyplot, save_figure
from harness.plan import plan
from harness.plan.distributed import add_cluster_args
from harness.store import keys, machine
from harness.store.results import load_records, results_dir

# A finished run whose front RMS error against Martin & Moyce exceeds this is
# "inaccurate". The classic explicit-MPS code stands at about 0.1 on dam_break_3d
# (spec section 4) and our reference dam_break_2d at dt 1e-4 to t = 0.4 s at about
# 0.15 - 0.2; 0.3 is twice the 2D baseline: the front is clearly wrong, not noisy.
INACCURATE_FRONT_RMS = 0.3
# Same idea for probes (MARIN), in metres.
INACCURATE_PROBE_RMS_M = 0.1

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
    summary_path: Optional[str] = None

    @property
    def ran(self) -> int:
        return sum(e.action == "ran" for e in self.entries)

    @property
    def resumed(self) -> int:
        return sum(e.action == "resumed" for e in self.entries)


def run_sweep(sw: Sweep, *, dry_run: bool = False, repeat: Optional[int] = None,
              log: Optional[Callable[[str], None]] = None, threshold: float = INACCURATE_FRONT_RMS,
              write_summary: bool = True, force: bool = False,
              forced: Optional[set] = None) -> SweepResult:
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
    if write_summary and not dry_run:
        result.summary_path = str(write_sweep_summary(result))
    return result


def sweep_tasks(sw: Sweep, repeat: Optional[int] = None) -> list:
    """The plan of a sweep: one task per point (harness.plan.plan)."""
    from harness.run.runner import RunConfig
    repeat = sw.repeat if repeat is None else repeat
    if sw.name is not None:
        safe_name("--name", sw.name)      # the summary's file name: checked before any run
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


def fmt_labels(labels: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in labels.items()) or "(base)"


def write_sweep_summary(res: SweepResult) -> Path:
    d = results_dir() / "sweeps"
    d.mkdir(parents=True, exist_ok=True)
    label = res.sweep.name or (res.entries[0].case.name if res.entries and res.entries[0].case
                               else Path(res.sweep.case).stem)
    path = confined(d, f"{safe_name('--name', label)}-{res.sweep.id}.json")
    out = {"sweep": res.sweep.id, "name": res.sweep.name, "definition": res.sweep.definition(),
           "machine": machine.machine_info()["machine_id"], "points": []}
    for e in res.entries:
        out["points"].append({"labels": e.point.labels, "action": e.action,
                              "record": e.record["id"] if e.record else None,
                              "message": e.message, "metrics": e.metrics})
    path.write_text(json.dumps(out, indent=1, default=str, allow_nan=True) + "\n")
    return path


# --------------------------------------------------------------------------- metrics
def front_vs_experiment(rec: dict) -> Optional[dict]:
    from harness.studies.validate import front_error
    s = rec.get("series") or {}
    if "front_Z" not in s or not s["front_Z"]:
        return None
    zmax = rec.get("observables", {}).get("front_Zmax", float("inf"))
    err = front_error(s, zmax)
    if not err.get("n_points"):
        return {"rms": None, "max": None, "n_points": 0}
    return {k: v for k, v in err.items() if k not in ("points", "reference")}


def probes_vs_experiment(rec: dict, case: Case) -> Optional[dict]:
    from harness.studies.validate import probe_error
    s = rec.get("series") or {}
    if "probes" not in case.observables:
        return None
    return probe_error(s, case.data["observables"]["probes"])


def series_difference(rec: dict, ref: dict) -> Optional[float]:
    """RMS difference between two runs' observables on their common time range:
    front Z (on the reference's T points) or probe heights (on the reference's t)."""
    s, r = rec.get("series") or {}, ref.get("series") or {}
    if s.get("front_Z") and r.get("front_Z"):
        xs, ys = np.asarray(s["front_T"], float), np.asarray(s["front_Z"], float)
        xr, yr = np.asarray(r["front_T"], float), np.asarray(r["front_Z"], float)
    else:
        keys = [k for k in s if k.startswith("probe_") and k in r]
        if not keys:
            return None
        xs = np.asarray(s["t"], float)
        xr = np.asarray(r["t"], float)
        ys = np.concatenate([np.asarray(s[k], float) for k in keys])
        yr = None
        d2, n = 0.0, 0
        for k in keys:
            a, b = np.asarray(s[k], float), np.asarray(r[k], float)
            lo, hi = max(xs.min(), xr.min()), min(xs.max(), xr.max())
            m = (xr >= lo) & (xr <= hi)
            if not m.any():
                continue
            d = np.interp(xr[m], xs, a) - b[m]
            d2 += float((d * d).sum())
            n += int(m.sum())
        return math.sqrt(d2 / n) if n else None
    ok_s, ok_r = np.isfinite(ys), np.isfinite(yr)
    xs, ys, xr, yr = xs[ok_s], ys[ok_s], xr[ok_r], yr[ok_r]
    if len(xs) < 2 or len(xr) < 1:
        return None
    lo, hi = max(xs.min(), xr.min()), min(xs.max(), xr.max())
    m = (xr >= lo - 1e-12) & (xr <= hi + 1e-12)
    if not m.any():
        return None
    d = np.interp(xr[m], xs, ys) - yr[m]
    return float(math.sqrt(float(np.mean(d * d))))


def classify(rec: Optional[dict], front_rms: Optional[float], probe_rms: Optional[float] = None,
             threshold: float = INACCURATE_FRONT_RMS,
             probe_threshold: float = INACCURATE_PROBE_RMS_M) -> dict:
    """{'class': stable|inaccurate|unstable|error|not run, 'detector', 'step', 'why'}."""
    if rec is None:
        return {"class": "not run"}
    st = rec.get("status")
    f = rec.get("failure") or {}
    if st == "unstable":
        return {"class": "unstable", "detector": f.get("detector"), "step": f.get("step"),
                "t": f.get("t"), "why": f.get("detail")}
    if st != "ok":
        return {"class": "error", "detector": f.get("detector"), "step": f.get("step"),
                "why": f.get("detail")}
    if front_rms is not None and (not math.isfinite(front_rms) or front_rms > threshold):
        return {"class": "inaccurate",
                "why": f"front RMS error {front_rms:.3g} > {threshold:g} (Martin & Moyce)"}
    if probe_rms is not None and (not math.isfinite(probe_rms) or probe_rms > probe_threshold):
        return {"class": "inaccurate",
                "why": f"probe RMS error {probe_rms:.3g} m > {probe_threshold:g} m (MARIN)"}
    return {"class": "stable"}


def finest_key(e: Entry, sw: Sweep) -> tuple:
    c = e.case
    prec = e.record["impl"]["precision"] if e.record else (e.point.precision or "f64")
    nonbase = 0
    for ax in sw.axes:
        if ax.kind in ("case",) and ax.key in ("geometry.spacing", "run.dt", "physics.sound_speed"):
            continue
        if ax.kind == "precision":
            continue
        if e.point.labels.get(ax.key) != ax.values[0]:
            nonbase += 1
    return (c.spacing, c.dt, 0 if prec == "f64" else 1, -c.data["physics"]["sound_speed"], nonbase)


def compute_metrics(res: SweepResult, threshold: float = INACCURATE_FRONT_RMS) -> None:
    ok = [e for e in res.entries if e.record and e.record.get("status") == "ok"]
    ref = min(ok, key=lambda e: finest_key(e, res.sweep)) if ok else None
    for e in res.entries:
        m: dict = {}
        if e.record:
            r = e.record
            t = r.get("timings", {})
            m["solver_s_measured"] = t.get("solver_s", {}).get("median")
            ps = [x.get("timings", {}).get("per_step_s", {}).get("median") for x in (e.samples or [r])]
            ps = [x for x in ps if x]
            m["per_step_s"] = min(ps) if ps else None
            m["timing_samples"] = len(ps)
            m["per_step_spread"] = (max(ps) / min(ps) - 1) if len(ps) > 1 else None
            # solver time: best per-step median over the samples x the steps run (robust to the
            # load of a shared machine); the measured total of the latest run is solver_s_measured
            m["solver_s"] = m["per_step_s"] * r.get("steps", 0) if m["per_step_s"] else m["solver_s_measured"]
            m["steps"] = r.get("steps")
            m["particles"] = r.get("particles", {}).get("total")
            m["Cc"] = r["case"].get("Cc")
            m["Cu_est"] = r["case"].get("Cu_est")
            m["max_Cu"] = r.get("observables", {}).get("max_Cu")
            fr = front_vs_experiment(r)
            if fr is not None:
                m["front_rms"] = fr.get("rms")
                m["front_max"] = fr.get("max")
                m["front_n"] = fr.get("n_points")
            pr = probes_vs_experiment(r, e.case) if e.case is not None else None
            if pr:
                m["probes"] = pr
                m["probe_rms_m"] = float(np.sqrt(np.mean([v["rms_m"] ** 2 for v in pr.values()])))
            if ref is not None and r.get("status") == "ok":
                m["vs_finest"] = 0.0 if e is ref else series_difference(r, ref.record)
                m["finest"] = fmt_labels(ref.point.labels)
            front_rms = m.get("front_rms") if r.get("status") == "ok" else None
            m.update(classify(r, front_rms, m.get("probe_rms_m"), threshold))
            m["record"] = r.get("id")
        else:
            m["class"] = e.action
            m["why"] = e.message
        e.metrics = m


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated points, minimising both coordinates."""
    out = []
    for i, (a, b) in enumerate(points):
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        dom = False
        for j, (c, d) in enumerate(points):
            if j != i and math.isfinite(c) and math.isfinite(d) and c <= a and d <= b and (c < a or d < b):
                dom = True
                break
        if not dom:
            out.append(i)
    return sorted(out, key=lambda i: points[i][0])


def plot_tradeoff(results: dict, path: Path, title: str = "", key: str = "front_rms",
                  ylabel: str = "front RMS error vs Martin & Moyce (Z)") -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5.5))
    allpts, alllab = [], []
    markers = "osD^v<>ph*"
    for n, (name, res) in enumerate(results.items()):
        xs, ys, labs = [], [], []
        for e in res.entries:
            m = e.metrics
            if m.get("class") in ("stable", "inaccurate") and m.get(key) is not None and m.get("solver_s"):
                xs.append(m["solver_s"])
                ys.append(m[key])
                labs.append(f"{name}: {fmt_labels(e.point.labels)}")
        ax.scatter(xs, ys, marker=markers[n % len(markers)], s=40, label=name, alpha=0.8)
        allpts += list(zip(xs, ys))
        alllab += labs
    idx = pareto(allpts)
    for i in idx:      # only the Pareto-optimal points are labelled (the report's tables list all)
        ax.annotate(alllab[i], allpts[i], fontsize=6, alpha=0.8, xytext=(4, -8),
                    textcoords="offset points")
    if idx:
        ax.plot([allpts[i][0] for i in idx], [allpts[i][1] for i in idx], "k--", lw=1,
                label="Pareto front")
    if allpts:
        ax.set_xscale("log")
        if key == "vs_finest":
            ax.set_yscale("symlog", linthresh=0.01)
    else:
        ax.text(0.5, 0.5, "no finished runs yet", ha="center", transform=ax.transAxes)
    ax.set_xlabel("solver time, s (this machine)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return save_figure(fig, path, dpi=110)


def result_table(res: SweepResult) -> str:
    keys = [a.key for a in res.sweep.axes]
    head = keys + ["status", "class", "steps", "solver s", "front RMS", "vs finest", "Cc", "max Cu"]
    rows = [head]
    for e in res.entries:
        m = e.metrics
        cls = m.get("class", "")
        if cls == "unstable":
            cls += f" ({m.get('detector')} @ {m.get('step')})"
        rows.append([str(e.point.labels.get(k)) for k in keys] + [
            e.record["status"] if e.record else e.action, cls, fmt_value(m.get("steps"), "d"),
            fmt_value(m.get("solver_s"), ".3g"), fmt_value(m.get("front_rms", m.get("probe_rms_m")), ".3f"),
            fmt_value(m.get("vs_finest"), ".3f"), fmt_value(m.get("Cc"), ".3g"), fmt_value(m.get("max_Cu"), ".3g")])
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows)


# --------------------------------------------------------------------------- emps sweep
def cmd_sweep(args) -> int:
    if args.name is not None:
        safe_name("--name", args.name)
    axes = [parse_vary(v) for v in args.vary]
    if not axes:
        raise CaseError("--vary: give at least one axis, e.g. --vary run.dt=1e-4,2e-4")
    base = dict(parse_override(s) for s in args.overrides)
    sw = Sweep(case=args.case, impl=args.impl, axes=axes, base_overrides=base,
               threads=args.threads, precision=args.precision, steps=args.steps, name=args.name,
               repeat=args.repeat)
    impls.get(sw.impl)
    n = len(sw.points())
    print(f"sweep {sw.id} ({sw.name or sw.case}): {n} points on {sw.impl}", file=sys.stderr)
    res = run_sweep(sw, dry_run=args.dry_run, threshold=args.threshold, force=args.force,
                    log=lambda s: print(s, file=sys.stderr, flush=True))
    print(result_table(res))
    print(f"ran {res.ran}, resumed {res.resumed}, "
          f"refused {sum(e.action == 'refused' for e in res.entries)}, "
          f"unavailable {sum(e.action == 'unavailable' for e in res.entries)}"
          + (f"; summary {res.summary_path}" if res.summary_path else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"sweep": sw.id, "definition": sw.definition(),
             "points": [{"labels": e.point.labels, "action": e.action, "metrics": e.metrics}
                        for e in res.entries]}, indent=1, default=str) + "\n")
    if args.plot:
        plot_tradeoff({sw.name or sw.case: res}, Path(args.plot), title=f"sweep {sw.id}")
    return 0


# --------------------------------------------------------------------------- tradeoff

def study_default(study: str) -> str:
    """The implementation a study runs by default (the registry's `studies`)."""
    found = impls.for_study(study)
    return found[0] if found else impls.role_of("baseline")

def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run the product of parameter values (resumable), with metrics")
    p.add_argument("case", help="case name in cases/ or a path to a .toml file")
    p.add_argument("--impl", required=True, help=impls.help_text())
    p.add_argument("--vary", action="append", default=[], metavar="FIELD=V1,V2,...",
                   help="an axis: any case field, or run.precision, threads, impl, impl.KEY "
                        "(RunConfig.extra, e.g. impl.fast_math=true,false); repeatable, product")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="fixed override for every point")
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--precision", choices=["f64", "f32"], default=None)
    p.add_argument("--steps", type=option_type("--steps"), default=None, help="steps per run (default: the case's)")
    p.add_argument("--repeat", type=option_type("--repeat"), default=1)
    p.add_argument("--name", default=None, help="a name for the sweep (summary file, tags)")
    p.add_argument("--threshold", type=option_type("--threshold"), default=INACCURATE_FRONT_RMS,
                   help=f"front RMS error above which a finished run is 'inaccurate' "
                        f"(default {INACCURATE_FRONT_RMS})")
    p.add_argument("--dry-run", action="store_true", help="list what would run, run nothing")
    p.add_argument("--force", action="store_true",
                   help="run every point even if a record exists (another timing sample)")
    p.add_argument("--json", default=None, help="write the points and metrics to this file")
    p.add_argument("--plot", default=None, help="write a solver time / error plot (png)")
    add_cluster_args(p)
    p.set_defaults(func=cmd_sweep)
