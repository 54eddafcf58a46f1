"""Parameter sweeps: speed against accuracy, the stability map, long still-tank runs.

`emps sweep CASE --impl NAME --vary FIELD=V1,V2,... [--vary ...]` runs the
product of the values, one `run_case` and one record per point, each tagged
{'sweep': <hash of the sweep definition>}. A FIELD is any case field (the
same dotted names as `--set`), or one of the run options:

    run.precision   -> RunConfig.precision (f64 / f32); not a case override, so a
                       point's case hash is the same as a plain `emps run --precision`
    threads         -> RunConfig.threads (also run.threads)
    impl            -> the implementation (several in one sweep)
    impl.KEY        -> RunConfig.extra[KEY], e.g. impl.fast_math=true,false (taichi)

Resumable: a point is skipped when a record with the same case hash,
implementation, precision, threads, extra options, steps and machine exists
(status ok or unstable; a crashed run is run again), whatever sweep wrote it.

Per point, from the record: solver time; the front error against Martin &
Moyce (harness.validate.front_error) when the case records a front; the H2/H4
error against the MARIN measurements when it records probes; the error against
the finest run of the same sweep (RMS of the front Z difference, or of the
probe heights, on the common time range); and a class:

    unstable    the run stopped on a blow-up detector (detector and step recorded)
    error       the implementation raised (should never happen)
    inaccurate  it finished, but its front RMS error against Martin & Moyce is above
                the threshold (default INACCURATE_FRONT_RMS = 0.3 in Z)
    stable      it finished within the threshold

Subcommands built on it (each resumable, each writes reports from records):
    emps sweep            a sweep, printed as a table (and --json / --plot)
    emps tradeoff         the tradeoff sweeps + reports/tradeoff.md, reports/tradeoff*.png
    emps stability-map    dt x c x nu map + reports/stability_<case>.md/.png
    emps still-tank       still_tank_3d long run + reports/stability_still_tank_3d.md
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

import impls
from impls.base import FLUID, GHOST, State, Unavailable

from . import machine
from .case import (Case, CaseError, check_number, check_option, load_case, option_type,
                   parse_override)
from .drive import Driver
from .paths import confined, safe_name
from .results import load_records, results_dir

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


def _norm(x: Any) -> str:
    return json.dumps(x, sort_keys=True, separators=(",", ":"), default=str)


def run_key(case_hash: str, impl: str, precision: str, threads: int, extra: dict, steps: int,
            machine_id: str) -> tuple:
    return (case_hash, impl, precision, int(threads), _norm(extra or {}), int(steps), machine_id)


def record_key(rec: dict) -> tuple:
    im = rec.get("impl", {})
    return run_key(rec.get("case", {}).get("hash"), im.get("name"), im.get("precision"),
                   im.get("threads", 1), im.get("extra") or {}, rec.get("steps_requested", -1),
                   rec.get("machine", {}).get("machine_id"))


def index_records(records: list[dict], samples: Optional[dict] = None) -> dict:
    """key -> latest record with status ok or unstable (and, into `samples`, key -> all of them:
    repeated runs of one point, e.g. `emps sweep --force`, are timing samples)."""
    idx: dict = {}
    for r in records:
        if r.get("status") not in ("ok", "unstable"):
            continue
        k = record_key(r)
        if samples is not None:
            samples.setdefault(k, []).append(r)
        if k not in idx or r.get("date", "") >= idx[k].get("date", ""):
            idx[k] = r
    return idx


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
    from .runner import RunConfig, RunError, run_case, validate_config
    log = log or (lambda s: None)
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
    samples: dict = {}
    idx = index_records(load_records(), samples)
    entries = []
    sid = sw.id
    for n, (p, case) in enumerate(zip(pts, cases), 1):
        impls.get(p.impl)
        precision = p.precision or case.data["run"]["precision"]
        steps = case.n_steps if sw.steps is None else sw.steps
        key = run_key(case.hash, p.impl, precision, p.threads, p.extra, steps, minfo["machine_id"])
        tag = f"[{n}/{len(pts)}] {_fmt_labels(p.labels)}"
        if key in idx and not (force and not dry_run and key not in (forced or set())):
            entries.append(Entry(p, case, "resumed", idx[key], samples=samples.get(key, [])))
            log(f"{tag}: resumed (record {idx[key]['id']})")
            continue
        if dry_run:
            entries.append(Entry(p, case, "dry-run"))
            log(f"{tag}: would run ({case.n_steps if sw.steps is None else sw.steps} steps)")
            continue
        cfg = RunConfig(impl=p.impl, steps=sw.steps, threads=p.threads, precision=p.precision,
                        repeat=repeat, extra=dict(p.extra),
                        tags={"sweep": sid, "sweep_name": sw.name or sw.case,
                              "sweep_point": p.labels})
        try:
            validate_config(case, cfg)
            ok, reason, _ = impls.availability(p.impl)
            if not ok:
                raise Unavailable(f"{p.impl} is not available here: {reason}")
            t0 = time.perf_counter()
            res = run_case(case, cfg)
        except Unavailable as exc:
            entries.append(Entry(p, case, "unavailable", message=str(exc)))
            log(f"{tag}: unavailable: {exc}")
            continue
        except (CaseError, RunError) as exc:   # memory refusal, --strict, f32 on an f64-only impl...
            entries.append(Entry(p, case, "refused", message=str(exc)))
            log(f"{tag}: refused: {exc}")
            continue
        rec = res.record
        if forced is not None:
            forced.add(key)        # a point shared by several sweeps is forced once per invocation
        samples.setdefault(key, []).append(rec)
        entries.append(Entry(p, case, "ran", rec, samples=samples[key]))
        idx[key] = rec
        fail = rec.get("failure")
        log(f"{tag}: {rec['status']}"
            + (f" ({fail['detector']} at step {fail['step']})" if fail else "")
            + f", solver {rec['timings']['solver_s'].get('median', 0):.2f} s"
            + f" [{time.perf_counter() - t0:.1f} s wall]")
    result = SweepResult(sw, entries)
    compute_metrics(result, threshold=threshold)
    if write_summary and not dry_run:
        result.summary_path = str(write_sweep_summary(result))
    return result


def _fmt_labels(labels: dict) -> str:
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
    from .validate import front_error
    s = rec.get("series") or {}
    if "front_Z" not in s or not s["front_Z"]:
        return None
    zmax = rec.get("observables", {}).get("front_Zmax", float("inf"))
    err = front_error(s, zmax)
    if not err.get("n_points"):
        return {"rms": None, "max": None, "n_points": 0}
    return {k: v for k, v in err.items() if k not in ("points", "reference")}


def probes_vs_experiment(rec: dict, case: Case) -> Optional[dict]:
    from .validate import probe_error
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


def _finest_key(e: Entry, sw: Sweep) -> tuple:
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
    ref = min(ok, key=lambda e: _finest_key(e, res.sweep)) if ok else None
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
                m["finest"] = _fmt_labels(ref.point.labels)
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
            e.record["status"] if e.record else e.action, cls, _f(m.get("steps"), "d"),
            _f(m.get("solver_s"), ".3g"), _f(m.get("front_rms", m.get("probe_rms_m")), ".3f"),
            _f(m.get("vs_finest"), ".3f"), _f(m.get("Cc"), ".3g"), _f(m.get("max_Cu"), ".3g")])
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows)


def _f(x, fmt: str) -> str:
    if x is None:
        return "-"
    try:
        if isinstance(x, float) and not math.isfinite(x):
            return "nan"
        return format(x, fmt)
    except (TypeError, ValueError):
        return str(x)


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _machine_line() -> str:
    m = machine.machine_info()
    return (f"{m['cpu_model']}, {m['logical_cores']} logical cores, "
            f"{m['ram_bytes'] / 2**30:.0f} GiB (machine_id {m['machine_id']})")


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
TRADEOFF_BASE = {"run.end_time": 0.4}


def tradeoff_sweeps(case: str, impl: str, threads: int, fast_math_impl: Optional[str]) -> list[Sweep]:
    P = lambda s: parse_vary(s)  # noqa: E731
    sws = [
        Sweep(case, impl, [P("geometry.spacing=0.04,0.02,0.01,0.005")], dict(TRADEOFF_BASE), threads,
              name="spacing"),
        Sweep(case, impl, [P("run.dt=5e-5,1e-4,2e-4,4e-4,8e-4")], dict(TRADEOFF_BASE), threads,
              name="dt"),
        Sweep(case, impl, [P("geometry.spacing=0.04,0.02,0.01"), P("run.dt=1e-4,2e-4,4e-4")],
              dict(TRADEOFF_BASE), threads, name="spacing_x_dt"),
        Sweep(case, impl, [P("physics.sound_speed=11,15,22,33,44")], dict(TRADEOFF_BASE), threads,
              name="sound_speed"),
        Sweep(case, impl, [P("run.precision=f64,f32")], dict(TRADEOFF_BASE), threads, name="precision"),
        Sweep(case, impl, [P("physics.terms.collision=true,false")], dict(TRADEOFF_BASE), threads,
              name="collision"),
    ]
    if fast_math_impl:
        sws.append(Sweep(case, fast_math_impl, [P("impl.fast_math=false,true"), P("run.precision=f64,f32")],
                         dict(TRADEOFF_BASE), threads, name="fast_math"))
    return sws


def switch_sweeps(impl: str, threads: int, steps: int, repeat: int) -> list[Sweep]:
    """dam_break_3d with each physics term off (and all off), timed over `steps` steps."""
    sws = [Sweep("dam_break_3d", impl, [Axis(f"physics.terms.{t}", [True, False])], {}, threads,
                 steps=steps, repeat=repeat, name=f"switch_{t}")
           for t in ("viscosity", "collision", "gravity")]
    sws.append(Sweep("dam_break_3d", impl, [Axis(f"physics.terms.{t}", [False])
                                            for t in ("viscosity", "collision", "gravity")],
                     {}, threads, steps=steps, repeat=repeat, name="switch_all_off"))
    # where the time goes, all terms on (implementations with options.extra['phase_timing'])
    if impls.get(impl).phases:
        sws.append(Sweep("dam_break_3d", impl, [Axis("impl.phase_timing", [True])], {}, threads,
                         steps=steps, repeat=1, name="phases"))
    return sws


def slice_sweeps(impl: str, threads: int, end_time: float) -> list[Sweep]:
    """dam_break_2d and dam_break_3d (same scene, y dropped) to end_time."""
    return [Sweep(c, impl, [Axis("run.end_time", [end_time])], {}, threads, name=f"slice_{c[-2:]}")
            for c in ("dam_break_2d", "dam_break_3d")]


def _per_step(rec: dict) -> dict:
    return rec.get("timings", {}).get("per_step_s", {}) if rec else {}


def scene_needs_section(sw_res: dict, sl_res: dict, out: Path, tag: str = "",
                        header: bool = True) -> list[str]:
    out.mkdir(parents=True, exist_ok=True)
    lines = ["## Computing only what the scene needs", ""] if header else []
    if sw_res:
        base = None
        rows = []
        entries = []
        phases = None
        for name, res in sw_res.items():
            for e in res.entries:
                if e.record is None:
                    continue
                if "impl.phase_timing" in e.point.labels:
                    phases = e
                    continue
                off = [k.split(".")[-1] for k, v in e.point.labels.items() if v is False]
                label = "all terms on" if not off else ", ".join(off) + " off"
                if any(label == x[0] for x in entries):
                    continue
                entries.append((label, e))
                if not off:
                    base = e
        b = base.metrics.get("per_step_s") if base else None
        for label, e in entries:
            ps = e.metrics.get("per_step_s")
            allps = sorted(x.get("timings", {}).get("per_step_s", {}).get("median", 0) * 1e3
                           for x in e.samples or [e.record])
            save = (1 - ps / b) if b and ps else None
            rows.append([label, _f(ps and ps * 1e3, ".2f"), ", ".join(f"{x:.2f}" for x in allps),
                         _f(save and save * 100, "+.1f") if label != "all terms on" else "-",
                         str(e.record["repeat"]), str(e.record["steps"])])
        e0 = entries[0][1] if entries else None
        if e0 is None:
            lines += ["### Physics switches on dam_break_3d", "", "Not run yet (no records).", ""]
        else:
            lines += [f"### Physics switches on dam_break_3d ({e0.record['particles']['total']:,} particles), "
                    f"{e0.point.impl}, threads {e0.point.threads}", "",
                    "Each term off (`--set physics.terms.X=false`) against all on, from t = 0 (the "
                    "saving is the work of the term's kernel, which does not depend on the flow). Per run: "
                    "the median per-step time over the timed chunks; the runs of a configuration "
                    "(`emps tradeoff --force` adds one round of all of them) are timing samples, and the "
                    "best (least disturbed) one is used.", "",
                    _md_table(["configuration", "ms/step (best)", "every sample, ms/step", "saving %",
                               "repeat", "steps"], rows), "",
                    ]
            ph = (phases.record.get("timings", {}).get("phases_s") or {}) if phases else {}
            tot = sum(v for v in ph.values() if isinstance(v, (int, float)))
            if tot > 0:
                lines += [f"Where the time goes with every term on ({phases.point.impl}, "
                          f"`options.extra['phase_timing']`: one kernel launch per phase, so the total is a "
                          f"little above the fused run's): "
                          + ", ".join(f"{k} {v / tot * 100:.0f}%" for k, v in ph.items()
                                      if isinstance(v, (int, float))) + ".", ""]
            lines += [
                    "Gravity is one addition in the viscosity kernel: switching it off saves no work "
                    "(it changes the flow, not the cost). Viscosity off skips the viscosity neighbour loop "
                    "(a = g); collision off skips the collision neighbour loop.", ""]
    if sl_res:
        recs = {}
        for name, res in sl_res.items():
            for e in res.entries:
                if e.record and e.record.get("status") == "ok":
                    recs[e.case.dim] = e
        if 2 in recs and 3 in recs:
            r2, r3 = recs[2].record, recs[3].record
            s2, s3 = r2["series"], r3["series"]
            T2, Z2 = np.asarray(s2["front_T"]), np.asarray(s2["front_Z"])
            T3, Z3 = np.asarray(s3["front_T"]), np.asarray(s3["front_Z"])
            L, l0 = r3["observables"]["front_L"], recs[3].case.spacing
            n = min(len(T2), len(T3))
            d = Z3[:n] - Z2[:n]
            zmax = r3["observables"]["front_Zmax"]
            before = (Z2[:n] < zmax - 1e-9) & (Z3[:n] < zmax - 1e-9)
            dx = np.abs(d) * L / l0
            f2, f3 = front_vs_experiment(r2), front_vs_experiment(r3)
            ps2 = {"median": recs[2].metrics.get("per_step_s") or 0}
            ps3 = {"median": recs[3].metrics.get("per_step_s") or 0}
            plt = _plt()
            fig, ax = plt.subplots(figsize=(6, 4))
            from . import expdata
            ds = expdata.load("martin_moyce_1952_n2eq2")
            ax.plot(ds.columns["T"], ds.columns["Z"], "ko", mfc="none", label="Martin & Moyce (1952)")
            ax.plot(T2, Z2, "-", label="dam_break_2d")
            ax.plot(T3, Z3, "--", label="dam_break_3d")
            ax.set_xlabel("T = t sqrt(2g/L)"); ax.set_ylabel("Z = front / L"); ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            ax.set_title(f"2D slice against 3D, {recs[3].point.impl}", fontsize=9)
            fig.tight_layout()
            fig.savefig(out / f"tradeoff_slice_2d_3d{tag}.png", dpi=110)
            plt.close(fig)
            lines += [f"### A 2D slice of a 3D case: dam_break_2d against dam_break_3d ({recs[3].point.impl})", "",
                      f"Both to t = {r3['case']['steps_full'] * r3['case']['dt']:g} s, dt = {r3['case']['dt']} s, "
                      f"{recs[3].point.impl}, f64; fronts compared at the same output steps "
                      f"({n} outputs). L = {L} m, l0 = {l0} m.", "",
                      f"![2D vs 3D](tradeoff_slice_2d_3d{tag}.png)", "",
                      _md_table(["quantity", "value"], [
                          ["max abs Z3D - Z2D before the far wall",
                           f"{np.abs(d[before]).max():.3f} (= {dx[before].max():.2f} l0)" if before.any() else "-"],
                          ["RMS Z3D - Z2D before the far wall",
                           f"{math.sqrt(float(np.mean(d[before] ** 2))):.3f}" if before.any() else "-"],
                          ["mean Z3D - Z2D before the far wall", f"{float(np.mean(d[before])):+.3f}"
                           if before.any() else "-"],
                          ["max abs Z3D - Z2D, whole run", f"{np.abs(d).max():.3f} (= {dx.max():.2f} l0)"],
                          ["front RMS vs Martin & Moyce, 2D / 3D",
                           f"{_f(f2 and f2['rms'], '.3f')} / {_f(f3 and f3['rms'], '.3f')}"],
                          ["particles 2D / 3D", f"{r2['particles']['total']:,} / {r3['particles']['total']:,}"],
                          ["ms/step 2D / 3D", f"{ps2.get('median', 0) * 1e3:.2f} / {ps3.get('median', 0) * 1e3:.2f}"],
                          ["ns/particle-step 2D / 3D",
                           f"{ps2['median'] / r2['particles']['total'] * 1e9:.0f} / "
                           f"{ps3['median'] / r3['particles']['total'] * 1e9:.0f}"],
                      ]), "",
                      "2D cases cost 2D work: a 2D particle has 12 lattice neighbours within re against 32 "
                      "in 3D, and the cell stencil is 3 x 3 (not 3 x 3 x 3); the cost per particle-step "
                      "above shows it.", ""]
    return lines


def plot_tradeoff(results: dict, path: Path, title: str = "", key: str = "front_rms",
                  ylabel: str = "front RMS error vs Martin & Moyce (Z)") -> Path:
    plt = _plt()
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
                labs.append(f"{name}: {_fmt_labels(e.point.labels)}")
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
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_tradeoff(args) -> int:
    """Run (or, for the parts not in --run, only collect) the tradeoff sweeps, the physics-switch
    timings and the 2D/3D slice comparison, then write reports/tradeoff.md."""
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    fm, fm_reason = None, "not requested"
    if args.fast_math_impl:
        ok, reason, _ = impls.availability(args.fast_math_impl)
        fm = args.fast_math_impl if ok else None
        fm_reason = None if ok else reason
    run_parts = set(args.run.split(",")) if args.run else set()
    impls3d = [x for x in args.impl3d.split(",") if x]
    groups = {"tradeoff": tradeoff_sweeps(args.case, args.impl, args.threads, fm)}
    if args.compare_impls:
        groups["tradeoff"].append(Sweep(args.case, args.impl,
                                        [Axis("impl", [x for x in args.compare_impls.split(",") if x]),
                                         Axis("run.precision", ["f64", "f32"])],
                                        dict(TRADEOFF_BASE), args.threads, name="impl"))
    for i3 in impls3d:
        groups[f"switches:{i3}"] = switch_sweeps(i3, args.threads3d, args.switch_steps, args.switch_repeat)
        groups[f"slice:{i3}"] = slice_sweeps(i3, args.threads3d, args.slice_end)
    results: dict = {}
    forced: set = set()
    for part, sws in groups.items():
        results[part] = {}
        for sw in sws:
            kind = part.split(":")[0]
            if args.only and sw.name not in args.only.split(",") and kind in run_parts:
                dry = True
            else:
                dry = kind not in run_parts
            log(f"== {part}/{sw.name} ({sw.id}) on {sw.impl}" + (" [collect only]" if dry else ""))
            results[part][sw.name] = run_sweep(sw, log=log, threshold=args.threshold, dry_run=dry,
                                               force=args.force and not dry, forced=forced)
    out = Path(args.reports)
    extra: list = []
    for n, i3 in enumerate(impls3d):
        extra += scene_needs_section(results[f"switches:{i3}"], results[f"slice:{i3}"], out,
                                     tag="" if n == 0 else f"_{i3}", header=n == 0)
    write_tradeoff_report(results["tradeoff"], out, args, fm, fm_reason, extra)
    print(f"wrote {out / 'tradeoff.md'}")
    return 0


def write_tradeoff_report(results: dict, out: Path, args, fm: Optional[str], fm_reason,
                          extra_lines: Optional[list] = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    # the finest run over all sweeps: the reference for the convergence error of every point
    ok = [(res.sweep, e) for res in results.values() for e in res.entries
          if e.record and e.record.get("status") == "ok"]
    gref = min(ok, key=lambda se: _finest_key(se[1], se[0]))[1] if ok else None
    for res in results.values():
        for e in res.entries:
            if gref is not None and e.record and e.record.get("status") == "ok":
                e.metrics["vs_global_finest"] = (0.0 if e.record is gref.record
                                                 else series_difference(e.record, gref.record))
    gname = (f"{gref.case.name} {_fmt_labels(gref.point.labels)} (l0 = {gref.case.spacing} m, "
             f"dt = {gref.case.dt} s)") if gref else "-"
    plot_tradeoff(results, out / "tradeoff.png",
                  title=f"{args.case} to t = {TRADEOFF_BASE['run.end_time']} s, {args.impl}: "
                        "solver time against front error vs Martin & Moyce")
    plot_tradeoff(results, out / "tradeoff_vs_finest.png", key="vs_global_finest",
                  ylabel="RMS front Z difference to the finest run",
                  title=f"{args.case}: solver time against the distance to the finest run ({gname})")
    lines = [f"# Speed against accuracy: {args.case}", "",
             f"Generated by `emps tradeoff --impl {args.impl} --threads {args.threads}` from real runs "
             f"(one record per point in `results/records/`, tagged with the sweep id; "
             f"`emps tradeoff --run ''` regenerates this file from the records).", "",
             f"- Machine: {_machine_line()}. Shared with other engineers' builds and tests while "
             "these ran (load average 5-7 on 2 cores): timings are noisy; each point was run more than "
             "once where noted, and the best sample is used. Read the time axis as a ranking at about "
             "factor-of-1.5 resolution.",
             f"- Case: `{args.case}` with `run.end_time = {TRADEOFF_BASE['run.end_time']}` s "
             "(the Martin & Moyce table ends at T = 3.33, t = 0.38 s); base point: l0 = 0.02 m, "
             "dt = 1e-4 s, c = 22 m/s, f64, collision on, fast_math off.",
             "- Solver time: the timed solver loop only (harness timing rules), as the best per-step "
             "median over the runs of a point x its steps; threads = " + str(args.threads) + ".",
             "- Error against the experiment: RMS of Z(sim) - Z(exp) at the Martin & Moyce (1952, "
             "n^2 = 2) points (`harness.validate.front_error`).",
             f"- Error against the finest run: RMS difference of the front Z curve, on the reference's "
             f"output times: 'vs finest' to the finest run of the same sweep (smallest spacing, then "
             f"smallest dt, f64, largest c); 'vs finest overall' to the finest run of all: {gname}.",
             f"- Classes: unstable = a blow-up detector fired; inaccurate = front RMS error "
             f"> {args.threshold:g}; stable otherwise.", "",
             "![tradeoff](tradeoff.png)", "", "![tradeoff vs finest](tradeoff_vs_finest.png)", ""]
    allrows = []
    for name, res in results.items():
        for e in res.entries:
            allrows.append((name, e, e.metrics))
    seen: set = set()

    def ptable(key: str, title: str, text: str) -> list:
        pts, where = [], []
        for n, (name, e, m) in enumerate(allrows):
            if m.get("class") in ("stable", "inaccurate") and m.get(key) is not None and m.get("solver_s"):
                k = (record_key(e.record), key)
                if k in seen:       # one point shared by several sweeps counts once
                    continue
                seen.add(k)
                pts.append((m["solver_s"], m[key]))
                where.append(n)
        rows = []
        for i in pareto(pts):
            name, e, m = allrows[where[i]]
            rows.append([name, _fmt_labels(e.point.labels), e.point.impl, _f(m.get("particles"), "d"),
                         _f(m.get("steps"), "d"), _f(m["solver_s"], ".3g"), _f(m.get("front_rms"), ".3f"),
                         _f(m.get("vs_global_finest"), ".3f"), _f(m.get("Cc"), ".3g")])
        return [f"## Pareto-optimal settings: {title}", "", text, "",
                _md_table(["sweep", "setting", "impl", "particles", "steps", "solver s",
                           "front RMS vs exp.", "vs finest overall", "Cc"], rows), ""]
    lines += ptable("front_rms", "solver time against the error vs Martin & Moyce",
                    "Non-dominated over every finished point of every sweep below: no other setting is "
                    "both faster and closer to the experiment.")
    seen.clear()
    lines += ptable("vs_global_finest", "solver time against the distance to the finest run",
                    f"The same, with the error measured against the finest run ({gname}): how fast a "
                    "setting gets close to the converged answer of the method, whatever the experiment says.")
    for name, res in results.items():
        sw = res.sweep
        lines += [f"## Sweep `{name}` (id {sw.id}, impl {sw.impl})", "",
                  "```", f"emps sweep {sw.case} --impl {sw.impl} --threads {sw.threads} "
                  + " ".join(f"--set {k}={v}" for k, v in sw.base_overrides.items()) + " "
                  + " ".join(f"--vary {a.key}=" + ",".join(str(v).lower() if isinstance(v, bool)
                                                           else str(v) for v in a.values)
                             for a in sw.axes) + f" --name {name}", "```", ""]
        rows = []
        for e in res.entries:
            m = e.metrics
            cls = m.get("class", "")
            if cls == "unstable":
                cls += f" ({m.get('detector')} @ step {m.get('step')})"
            rows.append([_fmt_labels(e.point.labels), cls, _f(m.get("particles"), "d"),
                         _f(m.get("steps"), "d"), _f(m.get("solver_s"), ".3g"),
                         _f(m.get("per_step_s") and m["per_step_s"] * 1e3, ".3g"),
                         _f(m.get("timing_samples"), "d"),
                         _f(m.get("front_rms"), ".3f"), _f(m.get("front_max"), ".3f"),
                         _f(m.get("vs_finest"), ".3f"), _f(m.get("Cc"), ".3g"),
                         _f(m.get("max_Cu"), ".3g")])
        lines += [_md_table(["setting", "class", "particles", "steps", "solver s", "ms/step", "runs",
                             "front RMS", "front max", "vs finest", "Cc", "max Cu"], rows), ""]
    if not fm:
        lines += ["## Taichi fast_math", "",
                  f"Not run: {args.fast_math_impl or 'no implementation'} is not available here "
                  f"({fm_reason}).", ""]
    lines += extra_lines or []
    (out / "tradeoff.md").write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- stability map
def stability_sweep(case: str, impl: str, threads: int, dts: list, cs: list, nus: list,
                    end_time: float, check_every: int) -> Sweep:
    return Sweep(case, impl, [Axis("physics.kinematic_viscosity", nus), Axis("physics.sound_speed", cs),
                              Axis("run.dt", dts)],
                 {"run.end_time": end_time, "run.stability.check_every": check_every}, threads,
                 name=f"stability_{case}")


def measured_boundary(res: SweepResult) -> list[dict]:
    """Per (nu, c): largest dt that finished, smallest dt that went unstable."""
    groups: dict = {}
    for e in res.entries:
        nu = e.point.labels.get("physics.kinematic_viscosity")
        c = e.point.labels.get("physics.sound_speed")
        groups.setdefault((nu, c), []).append(e)
    out = []
    for (nu, c), es in sorted(groups.items()):
        es = sorted(es, key=lambda e: e.case.dt)
        l0 = es[0].case.spacing
        fin = [e for e in es if e.metrics.get("class") in ("stable", "inaccurate")]
        st = [e for e in es if e.metrics.get("class") == "stable"]
        un = [e for e in es if e.metrics.get("class") == "unstable"]
        out.append({
            "nu": nu, "c": c,
            "max_dt_finished": fin[-1].case.dt if fin else None,
            "max_Cc_finished": fin[-1].case.dt * c / l0 if fin else None,
            "max_dt_stable": st[-1].case.dt if st else None,
            "max_Cc_stable": st[-1].case.dt * c / l0 if st else None,
            "min_dt_unstable": un[0].case.dt if un else None,
            "min_Cc_unstable": un[0].case.dt * c / l0 if un else None,
            "first_unstable": (f"{un[0].metrics.get('detector')} @ step {un[0].metrics.get('step')}"
                               if un else None),
            "Cu_est_at_min_unstable": un[0].metrics.get("Cu_est") if un else None,
        })
    return out


DETECTOR_CODE = {"early_leak": "L", "mass_leak": "M", "speed_above_sound": "S", "nonfinite": "N",
                 "energy_blowup": "E", "exception": "X"}
CLASS_STYLE = {"stable": ("o", "tab:green"), "inaccurate": ("s", "tab:orange"),
               "unstable": ("x", "tab:red"), "error": ("*", "k")}


def plot_stability(res: SweepResult, path: Path, title: str) -> Path:
    plt = _plt()
    nus = sorted({e.point.labels["physics.kinematic_viscosity"] for e in res.entries})
    fig, axes = plt.subplots(1, len(nus), figsize=(max(4.2 * len(nus), 8), 5.0), squeeze=False,
                             sharey=True)
    e0 = res.entries[0]
    l0 = e0.case.spacing
    u_est = None
    for e in res.entries:
        if e.record:
            u_est = e.record["case"]["Cu_est"] * l0 / e.record["case"]["dt"]
            break
    dts = sorted({e.case.dt for e in res.entries})
    cs = sorted({e.case.data["physics"]["sound_speed"] for e in res.entries})
    for ax, nu in zip(axes[0], nus):
        for e in res.entries:
            if e.point.labels["physics.kinematic_viscosity"] != nu:
                continue
            cls = e.metrics.get("class", "not run")
            mk, col = CLASS_STYLE.get(cls, ("+", "grey"))
            ax.scatter([e.case.dt], [e.case.data["physics"]["sound_speed"]], marker=mk, c=col, s=50)
            if cls == "unstable":
                ax.annotate(DETECTOR_CODE.get(e.metrics.get("detector"), "?"),
                            (e.case.dt, e.case.data["physics"]["sound_speed"]), fontsize=6,
                            xytext=(2, 3), textcoords="offset points", color="tab:red")
        x = np.geomspace(min(dts) / 1.5, max(dts) * 1.5, 50)
        ax.plot(x, l0 / x, "b-", lw=1, label="Cc = c dt / l0 = 1 (Eq. 15)")
        ax.plot(x, 0.05 * l0 / x, "b:", lw=0.8, label="Cc = 0.05")
        ax.plot(x, 3 * l0 / x, "b--", lw=0.8, label="Cc = 3")
        if u_est:
            ax.axvline(0.2 * l0 / u_est, color="m", lw=1,
                       label=f"Cu = 0.2 with u = sqrt(2gH) = {u_est:.2f} m/s (Eq. 14)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(min(dts) / 1.5, max(dts) * 1.5)
        ax.set_ylim(min(cs) / 1.3, max(cs) * 1.3)
        ax.set_yticks(cs)
        ax.set_yticklabels([f"{c:g}" for c in cs])
        ax.minorticks_off()
        ax.set_xlabel("dt, s")
        ax.set_title(f"nu = {nu:g} m^2/s", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("sound speed c, m/s")
    for cls, (mk, col) in CLASS_STYLE.items():
        axes[0][-1].scatter([], [], marker=mk, c=col, label=cls)
    h, lab = axes[0][-1].get_legend_handles_labels()
    lab = lab + ["detector: " + ", ".join(f"{v} {k}" for k, v in DETECTOR_CODE.items())]
    h = h + [plt.Line2D([], [], ls="none")]
    fig.legend(h, lab, fontsize=7, loc="lower center", ncol=5, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_stability_report(res: SweepResult, out: Path, args) -> Path:
    case = safe_name("case.name", res.entries[0].case.name if res.entries and res.entries[0].case
                     else Path(res.sweep.case).stem)
    png = plot_stability(res, out / f"stability_{case}.png",
                         f"{case} to t = {args.end_time} s on {res.sweep.impl}: stable / inaccurate "
                         f"(front RMS > {args.threshold:g}) / unstable")
    bnd = measured_boundary(res)
    l0 = res.entries[0].case.spacing
    lines = [f"# Stability map: {case}", "",
             f"Generated by `emps stability-map {case} --impl {res.sweep.impl}` (sweep {res.sweep.id}) "
             f"from real runs on {_machine_line()}.", "",
             f"- Axes: dt = {', '.join(f'{d:g}' for d in sorted({e.case.dt for e in res.entries}))} s; "
             f"c = {', '.join(f'{c:g}' for c in sorted({e.case.data['physics']['sound_speed'] for e in res.entries}))} m/s; "
             f"nu = {', '.join(f'{n:g}' for n in sorted({e.point.labels['physics.kinematic_viscosity'] for e in res.entries}))} m^2/s; "
             f"l0 = {l0} m; end time {args.end_time} s; stability check every {args.check_every} steps.",
             "- Classes: **unstable** = a detector of `harness.stability` fired (detector @ step); "
             f"**inaccurate** = finished but front RMS error against Martin & Moyce > {args.threshold:g}; "
             "**stable** otherwise.",
             "- Stated limits (paper Eqs. 14-15): Cc = c dt / l0 <= 1.0; Cu = u_max dt / l0 <= 0.2; "
             "the Cu line uses u = sqrt(2 g H) of the water column.", "",
             f"![stability map](stability_{case}.png)", "",
             "## Measured boundary per (nu, c)", ""]
    rows = [[f"{b['nu']:g}", f"{b['c']:g}", _f(b["max_dt_stable"], "g"), _f(b["max_Cc_stable"], ".3g"),
             _f(b["max_dt_finished"], "g"), _f(b["max_Cc_finished"], ".3g"),
             _f(b["min_dt_unstable"], "g"), _f(b["min_Cc_unstable"], ".3g"),
             _f(b["Cu_est_at_min_unstable"], ".3g"), b["first_unstable"] or "-"] for b in bnd]
    lines += [_md_table(["nu", "c", "max stable dt", "Cc", "max finished dt", "Cc",
                         "min unstable dt", "Cc", "Cu est", "detector"], rows), ""]
    lines += stability_findings(res, bnd) + [""]
    if getattr(args, "discussion", None):
        lines += [args.discussion, ""]
    lines += ["## Every run", ""]
    rows = []
    for e in sorted(res.entries, key=lambda e: (e.point.labels["physics.kinematic_viscosity"],
                                               e.point.labels["physics.sound_speed"], e.case.dt)):
        m = e.metrics
        rows.append([f"{e.point.labels['physics.kinematic_viscosity']:g}",
                     f"{e.point.labels['physics.sound_speed']:g}", f"{e.case.dt:g}",
                     _f(m.get("Cc"), ".3g"), _f(m.get("Cu_est"), ".3g"), _f(m.get("max_Cu"), ".3g"),
                     m.get("class", ""), m.get("detector") or "-", _f(m.get("step"), "d"),
                     _f(m.get("front_rms"), ".3f"), _f(m.get("solver_s"), ".3g")])
    lines += [_md_table(["nu", "c", "dt", "Cc", "Cu est", "max Cu", "class", "detector", "step",
                         "front RMS", "solver s"], rows), ""]
    path = confined(out, f"stability_{case}.md")
    path.write_text("\n".join(lines) + "\n")
    jd = results_dir() / "sweeps"
    jd.mkdir(parents=True, exist_ok=True)
    confined(jd, f"stability_{case}.json").write_text(json.dumps(
        {"sweep": res.sweep.id, "boundary": bnd,
         "points": [{"labels": e.point.labels, "metrics": e.metrics} for e in res.entries]},
        indent=1, default=str) + "\n")
    return path


def stability_findings(res: SweepResult, bnd: list) -> list[str]:
    """Where the measured boundary differs from Cc <= 1 and Cu <= 0.2, counted over the runs."""
    fin = [e for e in res.entries if e.metrics.get("class") in ("stable", "inaccurate")]
    un = [e for e in res.entries if e.metrics.get("class") == "unstable"]
    out = ["## Measured boundary against the stated limits", ""]
    if not fin and not un:
        return out + ["No runs yet."]
    cc_fin_over = [e for e in fin if e.metrics["Cc"] > 1.0 + 1e-9]
    cc_un_under = [e for e in un if e.metrics["Cc"] <= 1.0 + 1e-9]
    cu_fin_over = [e for e in fin if e.metrics["Cu_est"] > 0.2 + 1e-9]
    cu_un_under = [e for e in un if e.metrics["Cu_est"] <= 0.2 + 1e-9]
    both_ok_un = [e for e in un if e.metrics["Cc"] <= 1.0 + 1e-9 and e.metrics["Cu_est"] <= 0.2 + 1e-9]
    both_over_fin = [e for e in fin if e.metrics["Cc"] > 1.0 + 1e-9 or e.metrics["Cu_est"] > 0.2 + 1e-9]
    lo = [b["max_Cc_finished"] for b in bnd if b["max_Cc_finished"] and b["min_Cc_unstable"]
          and b["Cu_est_at_min_unstable"] is not None and b["Cu_est_at_min_unstable"] <= 0.2]
    hi = [b["min_Cc_unstable"] for b in bnd if b["max_Cc_finished"] and b["min_Cc_unstable"]
          and b["Cu_est_at_min_unstable"] is not None and b["Cu_est_at_min_unstable"] <= 0.2]

    def pts(es):
        return "; ".join(f"nu {e.point.labels['physics.kinematic_viscosity']:g}, c {e.case.data['physics']['sound_speed']:g}, "
                         f"dt {e.case.dt:g} (Cc {e.metrics['Cc']:.3g}, Cu est {e.metrics['Cu_est']:.3g}"
                         + (f", {e.metrics.get('detector')} @ {e.metrics.get('step')}" if e.metrics.get("class") == "unstable" else "")
                         + ")" for e in es[:8]) + ("; ..." if len(es) > 8 else "")
    out += [f"- {len(fin)} runs finished, {len(un)} went unstable.",
            f"- Finished although Cc > 1 (the Cc limit is conservative there): {len(cc_fin_over)}"
            + (f": {pts(cc_fin_over)}" if cc_fin_over else "") + ".",
            f"- Unstable although Cc <= 1: {len(cc_un_under)}" + (f": {pts(cc_un_under)}" if cc_un_under else "") + ".",
            f"- Finished although the estimated Cu > 0.2: {len(cu_fin_over)}" + (f": {pts(cu_fin_over)}" if cu_fin_over else "") + ".",
            f"- Unstable although the estimated Cu <= 0.2: {len(cu_un_under)}" + (f": {pts(cu_un_under)}" if cu_un_under else "") + ".",
            f"- Unstable inside both stated limits: {len(both_ok_un)}" + (f": {pts(both_ok_un)}" if both_ok_un else "") + "."]
    if lo and hi:
        br = [f"c {b['c']:g}, nu {b['nu']:g}: ({b['max_Cc_finished']:.3g}, {b['min_Cc_unstable']:.3g}]"
              for b in bnd if b["max_Cc_finished"] and b["min_Cc_unstable"]
              and b["Cu_est_at_min_unstable"] is not None and b["Cu_est_at_min_unstable"] <= 0.2]
        common = (f"a common critical Cc in ({max(lo):.3g}, {min(hi):.3g}]" if max(lo) < min(hi) else
                  f"no single critical Cc fits every group (largest finished {max(lo):.3g} > smallest "
                  f"unstable {min(hi):.3g}): the boundary is not a pure Cc line")
        out += [f"- Where Cc decides (estimated Cu <= 0.2 at the first unstable dt), the critical Cc per "
                f"(c, nu) lies in (last finished, first unstable]: {'; '.join(br)}. Over all of them: {common}; "
                f"median bracket ({float(np.median(lo)):.3g}, {float(np.median(hi)):.3g}]."]
    mcu = [e.metrics.get("max_Cu") for e in fin if e.metrics.get("max_Cu") is not None]
    if mcu:
        out += [f"- Largest measured Cu = u_max dt / l0 in a finished run: {max(mcu):.3g} "
                f"(the stated limit is 0.2; runs with measured Cu > 0.2 that finished: "
                f"{sum(x > 0.2 for x in mcu)})."]
    _ = both_over_fin
    return out


def _floats(s: str, field: str = "value") -> list:
    return [check_number(field, x, -math.inf, math.inf) for x in s.split(",") if x.strip()]


def cmd_stability_map(args) -> int:
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    base = dict(parse_override(s) for s in args.overrides)
    sw = stability_sweep(args.case, args.impl, args.threads, _floats(args.dt, "--dt"),
                         _floats(args.c, "--c"), _floats(args.nu, "--nu"), args.end_time,
                         args.check_every)
    sw.base_overrides.update(base)
    log(f"== stability map {sw.id}: {len(sw.points())} points on {sw.impl}")
    res = run_sweep(sw, log=log, threshold=args.threshold)
    if args.discussion_file and Path(args.discussion_file).exists():
        args.discussion = Path(args.discussion_file).read_text()
    path = write_stability_report(res, Path(args.reports), args)
    print(result_table(res))
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------- still tank
def leak_report(state: State, inner_hi: list, l0: float) -> dict:
    """Fluid beyond the inner faces of the walls: penetration depth and count
    (a particle more than one spacing past the face has gone through the first layer)."""
    fl = state.types == FLUID
    pos = state.pos[fl]
    lo_face = -0.5 * l0
    depth = np.zeros(len(pos))
    for a, hi in enumerate(inner_hi):
        hi_face = (hi - 1) * l0 + 0.5 * l0 if a < len(inner_hi) - 1 else hi * l0 + 0.5 * l0
        depth = np.maximum(depth, lo_face - pos[:, a])
        depth = np.maximum(depth, pos[:, a] - hi_face)
    return {"max_penetration_l0": float(depth.max() / l0) if len(depth) else 0.0,
            "through_first_layer": int((depth > l0).sum()),
            "n_ghost": int((state.types == GHOST).sum())}


def still_tank_long(case_name: str, impl: str, end_time: float, threads: int = 1,
                    precision: Optional[str] = None, window: float = 1.0,
                    log: Optional[Callable[[str], None]] = None) -> dict:
    """Run a closed still tank for end_time seconds and measure, per window of
    `window` seconds, the layer-averaged pressure against rho g (z_s - z), the
    surface and centre-of-mass heights, the kinetic energy and leaks."""
    from .params import derive_params
    from .scene import build_scene
    from .runner import check_memory
    log = log or (lambda s: None)
    case = load_case(case_name, {"run.end_time": end_time})
    spec = impls.get(impl)
    ok, reason, cls = impls.availability(impl)
    if not ok:
        raise Unavailable(f"{impl} is not available here: {reason}")
    prec = precision or case.data["run"]["precision"]
    check_memory(case, spec, prec)
    scene = build_scene(case)
    params = derive_params(case)
    l0, dt = case.spacing, case.dt
    g = abs(case.data["physics"]["gravity"][-1])
    rho = case.data["physics"]["fluid_density"]
    fluid0 = scene.types == FLUID
    z_top0 = float(scene.pos[fluid0, -1].max())
    surface0 = z_top0 + 0.5 * l0
    com0 = float(scene.pos[fluid0, -1].mean())
    H = surface0 + 0.5 * l0          # depth from the floor's inner face
    inner = [int(round(x / l0)) for x in case.data["geometry"]["tank_inner"]]
    inner.append(int(round(case.data["geometry"]["wall_top"] / l0)))
    solver = Driver(impl, params, prec, threads)
    solver.load(scene.initial_state())
    compile_s = solver.prepare()
    n_steps = case.n_steps
    out_every = case.output_every
    wsteps = int(round(window / dt))
    windows = []
    acc: dict = {}
    samples = 0
    solver_s = 0.0
    series = {"t": [], "ke": [], "u_max": [], "com_z": [], "n_fluid": [], "max_pen_l0": []}
    status, failure = "ok", None
    step = 0
    mass = rho * l0 ** case.dim
    while step < n_steps:
        k = min(out_every, n_steps - step)
        solver_s += solver.advance(k)
        step += k
        st = solver.state()
        fl = st.types == FLUID
        if not np.all(np.isfinite(st.pos[st.types != GHOST])):
            status, failure = "unstable", {"detector": "nonfinite", "step": step}
            break
        v2 = (st.vel[fl] ** 2).sum(axis=1)
        lk = leak_report(st, inner, l0)
        series["t"].append(step * dt)
        series["ke"].append(float(0.5 * mass * v2.sum()))
        series["u_max"].append(float(np.sqrt(v2.max())) if v2.size else 0.0)
        series["com_z"].append(float(st.pos[fl, -1].mean()))
        series["n_fluid"].append(int(fl.sum()))
        series["max_pen_l0"].append(lk["max_penetration_l0"])
        if step * dt > window + 0.5 * dt:    # skip the first window (initial pressure waves)
            layer = np.rint(st.pos[fl, -1] / l0).astype(int)
            for kk in np.unique(layer):
                sel = layer == kk
                a = acc.setdefault(int(kk), [0.0, 0.0, 0])
                a[0] += float(st.prs[fl][sel].sum())
                a[1] += float(st.pos[fl, -1][sel].sum())
                a[2] += int(sel.sum())
            samples += 1
        if step % wsteps == 0 or step == n_steps:
            t_end = step * dt
            w = {"t0": t_end - window, "t1": t_end, "leaks": lk,
                 "com_z_drift_l0": (series["com_z"][-1] - com0) / l0,
                 "ke": series["ke"][-1], "u_max": series["u_max"][-1],
                 "surface_z": float(st.pos[fl, -1].max() + 0.5 * l0)}
            if acc:
                layers = sorted(acc)
                z = np.array([acc[q][1] / acc[q][2] for q in layers])
                p = np.array([acc[q][0] / acc[q][2] for q in layers])
                depth = surface0 - z
                deep = depth > H / 3
                rel = np.abs(p[deep] - rho * g * depth[deep]) / (rho * g * depth[deep])
                slope, icpt = np.polyfit(z[deep], p[deep], 1)
                w.update({"p_rel_err_max": float(rel.max()), "p_rel_err_mean": float(rel.mean()),
                          "slope_over_rho_g": float(-slope / (rho * g)),
                          "p_bottom_over_rho_g_H": float(p[0] / (rho * g * (surface0 - z[0]))),
                          "layers": {"z": z.tolist(), "p": p.tolist()}, "samples": samples})
            windows.append(w)
            log(f"t = {t_end:5.2f} s: " + ", ".join(
                f"{k} {v:.4g}" for k, v in w.items() if isinstance(v, float)) + f", leaks {lk}")
            acc, samples = {}, 0
    solver.close()
    return {"case": case.name, "hash": case.hash, "impl": impl, "precision": prec, "threads": threads,
            "particles": scene.counts, "dt": dt, "steps": step, "end_time": end_time,
            "status": status, "failure": failure, "solver_s": solver_s, "compile_s": compile_s,
            "H": H, "surface0": surface0, "com0": com0, "l0": l0, "windows": windows, "series": series,
            "machine": machine.machine_info()["machine_id"]}


def write_still_tank_report(r: dict, out: Path) -> Path:
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    fig, axs = plt.subplots(1, 3, figsize=(13, 4))
    s = r["series"]
    axs[0].semilogy(s["t"], np.maximum(s["ke"], 1e-30))
    axs[0].set_xlabel("t, s"); axs[0].set_ylabel("kinetic energy, J"); axs[0].grid(alpha=0.3)
    axs[1].plot(s["t"], (np.array(s["com_z"]) - r["com0"]) / r["l0"])
    axs[1].set_xlabel("t, s"); axs[1].set_ylabel("centre-of-mass z drift, l0")
    axs[1].grid(alpha=0.3)
    rho_g = 1000 * 9.8
    for w in r["windows"]:
        if "layers" in w:
            z, p = np.array(w["layers"]["z"]), np.array(w["layers"]["p"])
            axs[2].plot(p / 1e3, z, ".-", ms=3, lw=0.8, label=f"{w['t0']:.0f}-{w['t1']:.0f} s")
    zz = np.linspace(0, r["surface0"], 20)
    axs[2].plot(rho_g * (r["surface0"] - zz) / 1e3, zz, "k--", label="rho g (z_s - z)")
    axs[2].set_xlabel("layer-averaged pressure, kPa"); axs[2].set_ylabel("z, m")
    axs[2].legend(fontsize=6); axs[2].grid(alpha=0.3)
    fig.suptitle(f"{r['case']} on {r['impl']} ({r['precision']}), {r['end_time']} s", fontsize=9)
    fig.tight_layout()
    png = confined(out, f"stability_{safe_name('case.name', r['case'])}.png")
    fig.savefig(png, dpi=110)
    plt.close(fig)
    ws = [w for w in r["windows"] if "layers" in w]
    first, last = (ws[0], ws[-1]) if ws else ({}, {})
    lines = [f"# {r['case']}: long run at rest", "",
             f"Generated by `emps still-tank --impl {r['impl']} --end-time {r['end_time']}` on "
             f"{_machine_line()}; {r['particles']['fluid']:,} fluid + {r['particles']['wall']:,} wall "
             f"particles, dt = {r['dt']} s, {r['steps']} steps, solver {r['solver_s']:.1f} s, "
             f"status {r['status']}.", "",
             "Per window of 1 s (the first second, with the initial pressure waves, is left out of the "
             "pressure averages, so the 0-1 s row has none): layer- and time-averaged fluid pressure against rho g (z_s - z) with "
             "z_s = top fluid site + l0/2; relative error over the lower two thirds of the column; "
             "slope of p(z) over rho g (1 = hydrostatic); centre-of-mass drift (in l0); fluid beyond the "
             "inner wall faces (max penetration in l0; count more than one spacing through) and ghosts.",
             "", f"![still tank](stability_{r['case']}.png)", ""]
    rows = []
    for w in r["windows"]:
        lk = w["leaks"]
        rows.append([f"{w['t0']:.0f}-{w['t1']:.0f}", _f(w.get("p_rel_err_max"), ".3f"),
                     _f(w.get("p_rel_err_mean"), ".3f"), _f(w.get("slope_over_rho_g"), ".4f"),
                     _f(w.get("p_bottom_over_rho_g_H"), ".4f"), _f(w["com_z_drift_l0"], "+.4f"),
                     _f(w["surface_z"], ".4f"), _f(w["ke"], ".3g"), _f(w["u_max"], ".3g"),
                     _f(lk["max_penetration_l0"], ".3f"), str(lk["through_first_layer"]),
                     str(lk["n_ghost"])])
    lines += [_md_table(["window s", "p rel err max", "mean", "slope / rho g", "p bottom / rho g h",
                         "COM drift l0", "surface z m", "KE J", "u max m/s", "max pen. l0",
                         "through wall", "ghosts"], rows), ""]
    if ws:
        lines += ["## Drift (first pressure window against the last)", "",
                  f"- slope / rho g: {first['slope_over_rho_g']:.4f} -> {last['slope_over_rho_g']:.4f} "
                  f"({last['slope_over_rho_g'] - first['slope_over_rho_g']:+.4f})",
                  f"- max relative pressure error (deep two thirds): {first['p_rel_err_max']:.3f} -> "
                  f"{last['p_rel_err_max']:.3f}",
                  f"- centre of mass: {first['com_z_drift_l0']:+.4f} l0 -> {last['com_z_drift_l0']:+.4f} l0 "
                  "(from the initial lattice)",
                  f"- kinetic energy: {first['ke']:.3g} J -> {last['ke']:.3g} J; max |u| {first['u_max']:.3g} -> "
                  f"{last['u_max']:.3g} m/s (sqrt(2 g H) = {math.sqrt(2 * 9.8 * r['H']):.3g} m/s)",
                  f"- surface height (top fluid particle + l0/2): {first['surface_z']:.4f} -> "
                  f"{last['surface_z']:.4f} m (initial {r['surface0']:.4f} m)",
                  f"- fluid through a wall layer at the end: {last['leaks']['through_first_layer']}; "
                  f"ghosts {last['leaks']['n_ghost']}; max penetration {last['leaks']['max_penetration_l0']:.3f} l0",
                  ""]
    path = confined(out, f"stability_{safe_name('case.name', r['case'])}.md")
    path.write_text("\n".join(lines) + "\n")
    jd = results_dir() / "sweeps"
    jd.mkdir(parents=True, exist_ok=True)
    confined(jd, f"stability_{r['case']}.json").write_text(json.dumps(r, indent=1, default=str) + "\n")
    return path


def cmd_still_tank(args) -> int:
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    r = still_tank_long(args.case, args.impl, args.end_time, args.threads, args.precision, log=log)
    path = write_still_tank_report(r, Path(args.reports))
    print(f"wrote {path}")
    return 0 if r["status"] == "ok" else 1


# --------------------------------------------------------------------------- CLI
def _study_default(study: str) -> str:
    """The implementation a study runs by default (the registry's `studies`)."""
    found = impls.for_study(study)
    return found[0] if found else impls.role_of("baseline")


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run the product of parameter values (resumable), with metrics")
    p.add_argument("case", help="case name in cases/ or a path to a .toml file")
    p.add_argument("--impl", required=True)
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
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("tradeoff", help="tradeoff sweeps and reports/tradeoff.md (resumable)")
    p.add_argument("--case", default="dam_break_2d")
    p.add_argument("--impl", default=_study_default("tradeoff"))
    p.add_argument("--fast-math-impl", default=_study_default("fast_math"))
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--run", default="tradeoff,switches,slice",
                   help="parts to run (the others are only collected from existing records): "
                        "tradeoff, switches, slice; '' = regenerate the report only")
    p.add_argument("--only", default=None, help="comma-separated sweep names to run within --run")
    p.add_argument("--force", action="store_true",
                   help="run the points of the parts in --run again (another timing sample each)")
    p.add_argument("--impl3d", default=",".join(impls.for_study("switch3d")),
                   help="implementations (comma-separated) for the dam_break_3d switch timings and "
                        "the 2D/3D slice")
    p.add_argument("--compare-impls", default=",".join(impls.for_study("compare")),
                   help="an extra tradeoff sweep over implementations x precision at the base point "
                        "('' for none)")
    p.add_argument("--threads3d", type=option_type("--threads3d"), default=1)
    p.add_argument("--switch-steps", type=option_type("--switch-steps"), default=300)
    p.add_argument("--switch-repeat", type=option_type("--switch-repeat"), default=3)
    p.add_argument("--slice-end", type=option_type("--slice-end"), default=1.0)
    p.add_argument("--threshold", type=option_type("--threshold"), default=INACCURATE_FRONT_RMS)
    p.add_argument("--reports", default="reports")
    p.set_defaults(func=cmd_tradeoff)

    p = sub.add_parser("stability-map", help="dt x c x nu stability map (resumable) and its report")
    p.add_argument("case", nargs="?", default="dam_break_2d")
    p.add_argument("--impl", default=_study_default("stability"))
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--dt", default="1e-4,2e-4,4e-4,6e-4,7.5e-4,9e-4,1.05e-3,1.2e-3,1.5e-3,1.8e-3")
    p.add_argument("--c", default="11,22,33,44,66")
    p.add_argument("--nu", default="1e-6,1e-4,1e-3,1e-2")
    p.add_argument("--end-time", type=option_type("--end-time"), default=0.4)
    p.add_argument("--check-every", type=option_type("--check-every"), default=10)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--threshold", type=option_type("--threshold"), default=INACCURATE_FRONT_RMS)
    p.add_argument("--discussion-file", default=None, help="markdown to insert after the boundary table")
    p.add_argument("--reports", default="reports")
    p.set_defaults(func=cmd_stability_map)

    p = sub.add_parser("still-tank", help="long run of a closed tank at rest: hydrostatic drift, leaks")
    p.add_argument("case", nargs="?", default="still_tank_3d")
    p.add_argument("--impl", default=_study_default("still_tank"))
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--precision", choices=["f64", "f32"], default=None)
    p.add_argument("--end-time", type=option_type("--end-time"), default=10.0)
    p.add_argument("--reports", default="reports")
    p.set_defaults(func=cmd_still_tank)
