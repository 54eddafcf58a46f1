"""Shared helpers for `emps bench` and `emps report`: record -> flat row,
stale-record filtering, best-record selection, the side-by-side comparison
table of one case on one machine, Amdahl/Gustafson fits, Markdown tables.

A record is *current* when its case hash equals the hash of the current case
file with the same overrides; everything else is stale and is never mixed in.
"""

from __future__ import annotations

import functools
import json
from typing import Iterable, Optional

import numpy as np

import impls
from harness.core.present import fnum
from harness.store.machine import where
from harness.store.noise import unstable_reason

# The paper's figures (EMPS-SPEC section 7).
PAPER_TABLE1 = {  # label -> solver time for dam_break_3d, 1 s
    "C++": 200.54, "Python": 47540.92, "Taichi 1 core": 200.51, "Taichi 6 cores": 38.87,
    "OpenMP 6 cores": 38.60, "Taichi GPU": 23.58, "CUDA": 9.64,
}
PAPER_MACHINE = "Intel i5-9400F; GeForce RTX 3060 Ti"
PAPER_TABLE2 = {  # spacing -> particles, serial, parallel (6 cores), parallel speed-up, GPU speed-up
    0.04: {"particles": 36014, "serial_s": 1214.80, "parallel_s": 216.21, "parallel_x": 5.85,
           "gpu_x": 9.61},
    0.03: {"particles": 68505, "serial_s": 2921.88, "parallel_s": 552.34, "parallel_x": 5.82,
           "gpu_x": 11.60},
    0.02: {"particles": 181298, "serial_s": 11640.41, "parallel_s": 2200.46, "parallel_x": 5.82,
           "gpu_x": 17.20},
}
PAPER_AMDAHL_P = 0.998


def paper_label(impl: str, threads: int) -> Optional[str]:
    """The paper's Table 1 row an implementation/variant stands beside (registry)."""
    return impls.get(impl).paper_label(threads) if impl in impls.REGISTRY else None


@functools.lru_cache(maxsize=256)
def _current_hash(name: str, overrides_json: str) -> Optional[str]:
    from harness.case.case import CaseError, load_case
    try:
        return load_case(name, json.loads(overrides_json)).hash
    except (CaseError, OSError, ValueError):
        return None


def current_hash(name: str, overrides: dict | None) -> Optional[str]:
    return _current_hash(name, json.dumps(overrides or {}, sort_keys=True))


def is_current(rec: dict) -> bool:
    c = rec.get("case", {})
    h = current_hash(c.get("name", ""), c.get("overrides") or {})
    return h is not None and h == c.get("hash")


def split_current(records: Iterable[dict]) -> tuple[list[dict], list[dict]]:
    cur, stale = [], []
    for r in records:
        (cur if is_current(r) else stale).append(r)
    return cur, stale


def memory_per_particle(info: dict, n: int) -> Optional[float]:
    """Bytes per particle from an implementation's info(), if it reports one."""
    if not isinstance(info, dict) or not n:
        return None
    for k, v in info.items():
        if "bytes_per_particle" in k and isinstance(v, (int, float)):
            return float(v)
    for k, v in info.items():
        kl = k.lower()
        if isinstance(v, (int, float)) and "bytes" in kl and ("mem" in kl or "alloc" in kl
                                                               or "device" in kl or "state" in kl):
            return float(v) / n
    return None


def machine_label(rec: dict) -> str:
    m = rec.get("machine", {})
    if rec.get("impl", {}).get("device") == "gpu" and m.get("gpus"):
        return f"{m['gpus'][0]['name']} (host {m.get('cpu_model', '?')})"
    return m.get("cpu_model", "?")


def with_cores(label: str, m: dict) -> str:
    """A CPU label plus the machine's core count: two hosts with one model string stay apart."""
    n = m.get("logical_cores")
    return label + (f", {n} cores" if n else "")


def machine_title(rec: dict) -> str:
    """machine_label, with the core count for CPU runs (a GPU label names its card)."""
    m = rec.get("machine", {})
    if rec.get("impl", {}).get("device") == "gpu" and m.get("gpus"):
        return machine_label(rec)
    return with_cores(machine_label(rec), m)


def row(rec: dict) -> dict:
    """One flat row per record, every figure the reports use."""
    t = rec.get("timings", {}) or {}
    ps = t.get("per_step_s", {}) or {}
    so = t.get("solver_s", {}) or {}
    tags = rec.get("tags", {}) or {}
    imp = rec.get("impl", {})
    m = rec.get("machine", {})
    n = rec.get("particles", {}).get("total")
    phases = t.get("phases_s") or {}
    steps = rec.get("steps") or 0
    full = rec.get("case", {}).get("steps_full")
    extrap = bool(t.get("full_run_extrapolated", steps < (full or 0)))
    med = ps.get("median")
    if not extrap and so.get("median") is not None:
        run_s, run_lo, run_hi = so.get("median"), so.get("min"), so.get("max")
    elif med is not None and full:
        run_s = med * full
        run_lo, run_hi = ps.get("p25", med) * full, ps.get("p75", med) * full
    else:
        run_s = run_lo = run_hi = None
    # an implementation may report its own "total" beside the parts: never count it twice
    ptot = phases.get("total") if isinstance(phases.get("total"), (int, float)) else \
        sum(v for k, v in phases.items() if isinstance(v, (int, float)) and k != "total")
    nb = phases.get("neighbour_build")
    return {
        # solver options other than phase_timing (a speed device switched off, e.g.
        # "skin=0"): such a run is a row of its own, never the implementation's best
        "options": options_label(imp.get("extra")),
        "record_id": rec.get("id"),
        "source": rec.get("_source"),
        "date": rec.get("date"),
        "status": rec.get("status"),
        # where it was measured: the machine type, and the host where the record names one
        # (harness.store.machine.where); every per-machine table groups by it
        "machine_id": where(m),
        "machine_type": m.get("machine_id"),
        "host_id": m.get("host_id"),
        "host_name": m.get("host_name"),
        "machine": machine_label(rec),
        "machine_title": machine_title(rec),
        "cpu_model": m.get("cpu_model"),
        "gpu": (m.get("gpus") or [{}])[0].get("name") if imp.get("device") == "gpu" else None,
        "cores": m.get("logical_cores"),
        "impl": imp.get("name"),
        "device": imp.get("device"),
        "threads": imp.get("threads"),
        "precision": imp.get("precision"),
        "phase_timing": bool((imp.get("extra") or {}).get("phase_timing")),
        "case": rec.get("case", {}).get("name"),
        "case_hash": rec.get("case", {}).get("hash"),
        "dim": rec.get("case", {}).get("dim"),
        "spacing": rec.get("case", {}).get("spacing"),
        "particles": n,
        "steps": steps,
        "steps_full": full,
        "repeat": rec.get("repeat"),
        "extrapolated": extrap,
        "ms_per_step": med * 1e3 if med is not None else None,
        "ms_p25": ps.get("p25") * 1e3 if ps.get("p25") is not None else None,
        "ms_p75": ps.get("p75") * 1e3 if ps.get("p75") is not None else None,
        "ms_min": ps.get("min") * 1e3 if ps.get("min") is not None else None,
        "ms_max": ps.get("max") * 1e3 if ps.get("max") is not None else None,
        "ns_per_particle_step": t.get("ns_per_particle_step"),
        "run_s": run_s, "run_s_lo": run_lo, "run_s_hi": run_hi,
        "solver_s_median": so.get("median"), "solver_s_min": so.get("min"),
        "solver_s_max": so.get("max"), "solver_repeats": so.get("n"),
        "neighbour_share": (nb / ptot) if (nb is not None and ptot > 0) else None,
        "bytes_per_particle": memory_per_particle(imp.get("info") or {}, n or 0),
        "profile": tags.get("profile"),
        "bench": tags.get("bench"),
        "group": tags.get("group"),
        "impl_version": tags.get("impl_version"),
        "unstable": unstable_reason(rec),
    }


def options_label(extra: dict | None) -> str:
    """'key=value,...' of a run's solver options, phase_timing left out ('' for none)."""
    return ",".join(f"{k}={v}" for k, v in sorted((extra or {}).items()) if k != "phase_timing")


def frame(records: Iterable[dict]):
    """One row per record; `version_superseded` is True for a record made with another
    implementation version (source fingerprint) than the newest record of the same
    implementation on the same machine (tables keep such a record when it is still the
    best one, e.g. a whole run, and mark it)."""
    import pandas as pd
    rows = [row(r) for r in records]
    cols = list(row({}).keys())
    df = pd.DataFrame(rows, columns=cols)
    newest: dict = {}
    for r in rows:
        k = (r["machine_id"], r["impl"])
        if r["impl_version"] and (k not in newest or (r["date"] or "") > newest[k][0]):
            newest[k] = (r["date"] or "", r["impl_version"])
    df["version_superseded"] = [bool(r["impl_version"]) and
                                newest.get((r["machine_id"], r["impl"]), ("", r["impl_version"]))[1]
                                != r["impl_version"] for r in rows]
    return df


def _pref(r, timing_group: str | None = None) -> tuple:
    """Best record of a group: from the timing plan `timing_group` when given (a long
    validation run of another plan may have shared the machine), then full profile, not
    extrapolated, most steps, latest."""
    return ((timing_group is None or r.get("group") == timing_group), r.get("profile") == "full",
            not r.get("extrapolated"), r.get("steps") or 0, r.get("repeat") or 0,
            r.get("date") or "")


def best(df, keys: list[str], timing_group: str | None = None):
    """One row per group of `keys`: the preferred record (see _pref)."""
    if df.empty:
        return df
    order = sorted(range(len(df)), key=lambda i: _pref(df.iloc[i].to_dict(), timing_group),
                   reverse=True)
    d = df.iloc[order]
    return d.drop_duplicates(subset=keys, keep="first").sort_index()


def impl_rank(name: str) -> int:
    return impls.rank(name)


def comparison(df):
    """Side-by-side table of one case on one machine (rows: impl x threads x precision):
    ratios against cpp and python, cpp-classic/cpp, openmp 1T/NT, parallel efficiency,
    Amdahl P from the 1-thread neighbour-build share."""
    import pandas as pd
    if df.empty:
        return df
    plain = df["options"].fillna("") == "" if "options" in df.columns else True
    timed = df[~df["phase_timing"] & plain]
    phased = df[df["phase_timing"] & plain]
    d = best(timed, ["machine_id", "impl", "threads", "precision"]).copy()
    d["_r"] = d["impl"].map(impl_rank)
    d = d.sort_values(["_r", "threads", "precision", "record_id"], kind="stable").drop(columns="_r")

    def ref(name, thr=1, prec="f64"):
        s = d[(d["impl"] == name) & (d["threads"] == thr) & (d["precision"] == prec)]
        return s.iloc[0] if len(s) else None

    cpp, py = ref(impls.role_of("baseline")), ref(impls.role_of("reference"))
    out = []
    for _, r in d.iterrows():
        x = r.to_dict()
        ms = x["ms_per_step"]
        x["speedup_vs_cpp"] = cpp["ms_per_step"] / ms if cpp is not None and ms else None
        x["speedup_vs_python"] = py["ms_per_step"] / ms if py is not None and ms else None
        # a ratio between runs over different steps (python: a few steps; a 500-step run
        # against a whole-run one) mixes the flow's cost per step with the code's speed:
        # kept, but flagged so the tables mark it
        x["cpp_horizon_differs"] = bool(cpp is not None and cpp["steps"] != x["steps"])
        x["python_horizon_differs"] = bool(py is not None and py["steps"] != x["steps"])
        one = ref(x["impl"], 1, x["precision"])
        # thread speedup only between runs of the same horizon: the flow's cost per step
        # grows as the column collapses (dam_break_3d: ~2x from the first 500 steps to the
        # whole run), so a 500-step 2T run over a whole-run 1T one would claim >100 %
        if (x["threads"] and x["threads"] > 1 and one is not None and ms
                and one["steps"] == x["steps"]):
            s = one["ms_per_step"] / ms
            x["speedup_vs_1T"] = s
            x["parallel_efficiency"] = s / x["threads"]
            x["amdahl_P_from_speedup"] = amdahl_fit([1, x["threads"]], [1.0, s])
        else:
            x["speedup_vs_1T"] = x["parallel_efficiency"] = x["amdahl_P_from_speedup"] = None
        ph = phased[(phased["impl"] == x["impl"]) & (phased["threads"] == 1)
                    & (phased["precision"] == x["precision"])]
        if "date" in ph.columns:        # the newest phase record (the current code's)
            ph = ph.sort_values(["date", "record_id"], ascending=False, na_position="last",
                                kind="stable")
        share = ph["neighbour_share"].dropna()
        if share.empty and x["threads"] == 1 and x["neighbour_share"] is not None:
            share = pd.Series([x["neighbour_share"]])
        x["amdahl_P_from_phases"] = (1.0 - float(share.iloc[0])) if not share.empty else None
        out.append(x)
    res = pd.DataFrame(out)
    return res


def devices(df, cmp):
    """The runs of one machine with a speed device switched off (solver options, e.g.
    `cpp` with skin=0), one row per implementation x threads x precision x options, beside
    the plain run of the same implementation in `cmp` (a comparison() table):
    `slowdown` = its ms/step over the plain run's, when both cover the same steps."""
    import pandas as pd
    if df.empty or "options" not in df.columns:
        return pd.DataFrame()
    dev = df[~df["phase_timing"] & (df["options"].fillna("") != "")]
    if dev.empty:
        return pd.DataFrame()
    d = best(dev, ["machine_id", "impl", "threads", "precision", "options"]).copy()
    d["_r"] = d["impl"].map(impl_rank)
    d = d.sort_values(["_r", "threads", "precision", "options", "record_id"],
                      kind="stable").drop(columns="_r")
    out = []
    for _, r in d.iterrows():
        x = r.to_dict()
        base = cmp[(cmp["impl"] == x["impl"]) & (cmp["threads"] == x["threads"])
                   & (cmp["precision"] == x["precision"])] if not cmp.empty else cmp
        b = base.iloc[0] if len(base) else None
        same = b is not None and b["steps"] == x["steps"]
        x["plain_ms_per_step"] = b["ms_per_step"] if b is not None else None
        x["slowdown"] = (x["ms_per_step"] / b["ms_per_step"]
                         if same and x["ms_per_step"] and b["ms_per_step"] else None)
        cpp = cmp[(cmp["impl"] == impls.role_of("baseline")) & (cmp["threads"] == 1)
                  & (cmp["precision"] == x["precision"])] if not cmp.empty else cmp
        c = cpp.iloc[0] if len(cpp) else None
        x["speedup_vs_cpp"] = (c["ms_per_step"] / x["ms_per_step"]
                               if c is not None and x["ms_per_step"] else None)
        x["cpp_horizon_differs"] = bool(c is not None and c["steps"] != x["steps"])
        out.append(x)
    return pd.DataFrame(out)


def ratios(cmp) -> dict:
    """cpp-classic / cpp and openmp 1T / NT from a comparison() table."""
    out = {}
    if cmp is None or cmp.empty:
        return out

    def sel(name, thr, col):
        s = cmp[(cmp["impl"] == name) & (cmp["threads"] == thr) & (cmp["precision"] == "f64")]
        return s.iloc[0][col] if len(s) else None

    def ms(name, thr=1):
        v = sel(name, thr, "ms_per_step")
        return float(v) if v is not None else None

    def steps(name, thr=1):
        return sel(name, thr, "steps")

    base = impls.role_of("baseline")
    twin = impls.get(base).twin
    a, b = ms(twin), ms(base)
    if a and b and steps(twin) == steps(base):
        out[f"{twin} / {base}"] = a / b
    par = impls.by_speed(impls.with_role("parallel"))[0]
    om = cmp[(cmp["impl"] == par) & (cmp["precision"] == "f64")]
    if len(om) > 1:
        nt = int(om["threads"].max())
        one, many = ms(par, 1), ms(par, nt)
        if one and many and steps(par, 1) == steps(par, nt):
            out[f"{par} 1T / {nt}T"] = one / many
            out[f"{par} {nt}T efficiency"] = one / many / nt
    return out


def amdahl(n, P):
    n = np.asarray(n, float)
    return 1.0 / ((1.0 - P) + P / n)


def gustafson(n, P):
    n = np.asarray(n, float)
    return (1.0 - P) + P * n


def amdahl_fit(threads, speedups) -> Optional[float]:
    """Least-squares P in [0, 1] for S(n) = 1 / ((1 - P) + P / n), fitted on 1/S
    (linear in P: 1/S = 1 - P (1 - 1/n))."""
    n = np.asarray(threads, float)
    s = np.asarray(speedups, float)
    ok = (n > 1) & np.isfinite(s) & (s > 0)
    if not ok.any():
        return None
    x = 1.0 - 1.0 / n[ok]
    y = 1.0 - 1.0 / s[ok]
    P = float(np.dot(x, y) / np.dot(x, x))
    return min(1.0, max(0.0, P))


def gustafson_fit(threads, scaled) -> Optional[float]:
    n = np.asarray(threads, float)
    s = np.asarray(scaled, float)
    ok = (n > 1) & np.isfinite(s)
    if not ok.any():
        return None
    x = n[ok] - 1.0
    P = float(np.dot(x, s[ok] - 1.0) / np.dot(x, x))
    return min(1.0, max(0.0, P))


# --- formatting ---------------------------------------------------------------

HORIZON_MARK = "‡"
HORIZON_NOTE = (f"{HORIZON_MARK} the two runs of this ratio cover different steps (e.g. `python` "
                "only its first few, a 500-step run against a whole run); the cost per step of "
                "the dam break grows as the column collapses (about 2x from the first 500 steps "
                "to the whole run), so such a ratio is indicative, not a like-for-like speed-up.")


VERSION_MARK = "§"
VERSION_NOTE = (f"{VERSION_MARK} recorded with an earlier version of the implementation's source "
                "than its newest records on that machine (the row is kept because it is still the "
                "best record, e.g. the only whole run); `impl_version` in records.csv names each "
                "record's version.")


def fversion(r) -> str:
    """The version mark of a row (empty for a record of the newest version)."""
    return VERSION_MARK if bool(r.get("version_superseded")) else ""


UNSTABLE_MARK = "¶"
UNSTABLE_NOTE = (f"{UNSTABLE_MARK} unstable timing: the machine was busy while the run was timed "
                 "(load average of other work plus the run's threads above its cores), or its "
                 "repeats or per-step samples spread widely; `unstable` in table1.csv and "
                 "timings.noise in the record say why.")


def funstable(r) -> str:
    """The unstable-timing mark of a row (empty for a quiet run or an older record)."""
    u = r.get("unstable")
    return UNSTABLE_MARK if isinstance(u, str) and u else ""


def fratio(r, col: str, flag: str, fmt: str) -> str:
    """A speed-up cell, marked when its two runs cover different steps."""
    v = fnum(r.get(col), fmt)
    return v + HORIZON_MARK if v != "-" and bool(r.get(flag)) else v


def comparison_rows(cmp) -> tuple[list[list], list[str]]:
    headers = ["implementation", "threads", "prec", "steps", "ms/step (median)", "p25-p75 ms",
               "ns/particle-step", f"x {impls.role_of('baseline')}", f"x {impls.role_of('reference')}",
               "x 1T", "par. eff.", "Amdahl P (phases)",
               "B/particle", "record"]
    rows = []
    for _, r in cmp.iterrows():
        ext = " (extrapolated)" if r["extrapolated"] else ""
        rows.append([
            r["impl"], r["threads"], r["precision"], f"{r['steps']}/{r['steps_full']}{ext}",
            fnum(r["ms_per_step"], "{:.2f}") + fversion(r) + funstable(r),
            f"{fnum(r['ms_p25'], '{:.2f}')}-{fnum(r['ms_p75'], '{:.2f}')}",
            fnum(r["ns_per_particle_step"], "{:.0f}"),
            fratio(r, "speedup_vs_cpp", "cpp_horizon_differs", "{:.2f}"),
            fratio(r, "speedup_vs_python", "python_horizon_differs", "{:.0f}"),
            fnum(r.get("speedup_vs_1T"), "{:.2f}"), fnum(r.get("parallel_efficiency"), "{:.0%}"),
            fnum(r.get("amdahl_P_from_phases"), "{:.3f}"),
            fnum(r.get("bytes_per_particle"), "{:.0f}"), r["record_id"]])
    return rows, headers
