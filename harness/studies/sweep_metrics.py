"""What a sweep measures per point, from its record: the solver time, the front error against
Martin & Moyce (harness.studies.validate.front_error) when the case records a front, the H2/H4
error against the MARIN measurements when it records probes, the error against the finest
run of the same sweep (RMS of the front Z difference, or of the probe heights, on the common
time range), and a class:

    unstable    the run stopped on a blow-up detector (detector and step recorded)
    error       the implementation raised (should never happen)
    inaccurate  it finished, but its front RMS error against Martin & Moyce is above
                the threshold (default INACCURATE_FRONT_RMS = 0.3 in Z)
    stable      it finished within the threshold

and the Pareto front of (solver time, error) points."""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from emps_bench.harness.case.case import Case

# A finished run whose front RMS error against Martin & Moyce exceeds this is
# "inaccurate". The classic explicit-MPS code stands at about 0.1 on dam_break_3d
# (spec section 4) and our reference dam_break_2d at dt 1e-4 to t = 0.4 s at about
# 0.15 - 0.2; 0.3 is twice the 2D baseline: the front is clearly wrong, not noisy.
INACCURATE_FRONT_RMS = 0.3
# Same idea for probes (MARIN), in metres.
INACCURATE_PROBE_RMS_M = 0.1


def fmt_labels(labels: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in labels.items()) or "(base)"


def front_vs_experiment(rec: dict) -> Optional[dict]:
    from emps_bench.harness.studies.validate import front_error
    s = rec.get("series") or {}
    if "front_Z" not in s or not s["front_Z"]:
        return None
    zmax = rec.get("observables", {}).get("front_Zmax", float("inf"))
    err = front_error(s, zmax)
    if not err.get("n_points"):
        return {"rms": None, "max": None, "n_points": 0}
    return {k: v for k, v in err.items() if k not in ("points", "reference")}


def probes_vs_experiment(rec: dict, case: Case) -> Optional[dict]:
    from emps_bench.harness.studies.validate import probe_error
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


def finest_key(e, sw) -> tuple:
    """Sort key of a sweep entry (harness.studies.sweep.Entry): the finest run first."""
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


def compute_metrics(res, threshold: float = INACCURATE_FRONT_RMS) -> None:
    """Fill every entry's metrics of a harness.studies.sweep.SweepResult."""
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
