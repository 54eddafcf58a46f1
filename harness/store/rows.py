"""Shared helpers for `emps bench` and `emps report`: record -> flat row,
stale-record filtering, the marks and cells of the printed tables (the side-by-side
comparison itself, best-record selection and the Amdahl/Gustafson fits are in
harness.store.side_by_side, re-exported here).

A record is *current* when its case hash equals the hash of the current case
file with the same overrides; everything else is stale and is never mixed in.
"""

from __future__ import annotations

import functools
import json
from typing import Iterable, Optional

from emps_bench import impls
from emps_bench.harness.core.present import fnum
from emps_bench.harness.store.machine import where
from emps_bench.harness.store.noise import unstable_reason
# the side-by-side table, written once over rows (re-exported: the reports' names)
from emps_bench.harness.store.side_by_side import (amdahl, amdahl_fit, best, comparison,  # noqa: F401
                                        devices, gustafson, gustafson_fit, impl_rank, ratios)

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
    from emps_bench.harness.case.case import CaseError, load_case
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
        "options": options_label(imp.get("extra"), tags.get("conditions")),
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


def options_label(extra: dict | None, conditions: dict | None = None) -> str:
    """'key=value,...' of a run's solver options, phase_timing left out, then the conditions
    the harness made for it (e.g. busy_cores=1: a core kept busy on purpose); '' for none."""
    cond = conditions if isinstance(conditions, dict) else {}
    return ",".join([f"{k}={v}" for k, v in sorted((extra or {}).items()) if k != "phase_timing"]
                    + [f"{k}={v}" for k, v in sorted(cond.items())])


def _superseded(rows: list[dict]) -> list[bool]:
    newest: dict = {}
    for r in rows:
        k = (r["machine_id"], r["impl"])
        if r["impl_version"] and (k not in newest or (r["date"] or "") > newest[k][0]):
            newest[k] = (r["date"] or "", r["impl_version"])
    return [bool(r["impl_version"]) and
            newest.get((r["machine_id"], r["impl"]), ("", r["impl_version"]))[1]
            != r["impl_version"] for r in rows]


def rows_of(records: Iterable[dict]) -> list[dict]:
    """One row per record, with `version_superseded` (see frame): the rows without pandas."""
    rows = [row(r) for r in records]
    for r, sup in zip(rows, _superseded(rows)):
        r["version_superseded"] = sup
    return rows


def frame(records: Iterable[dict]):
    """One row per record; `version_superseded` is True for a record made with another
    implementation version (source fingerprint) than the newest record of the same
    implementation on the same machine (tables keep such a record when it is still the
    best one, e.g. a whole run, and mark it)."""
    import pandas as pd
    rows = [row(r) for r in records]
    cols = list(row({}).keys())
    df = pd.DataFrame(rows, columns=cols)
    df["version_superseded"] = _superseded(rows)
    return df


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
    """The printed side-by-side table of a comparison (a DataFrame, or comparison_of rows)."""
    headers = ["implementation", "threads", "prec", "steps", "ms/step (median)", "p25-p75 ms",
               "ns/particle-step", f"x {impls.role_of('baseline')}", f"x {impls.role_of('reference')}",
               "x 1T", "par. eff.", "Amdahl P (phases)",
               "B/particle", "record"]
    rows = []
    for r in (r for _, r in cmp.iterrows()) if hasattr(cmp, "iterrows") else cmp:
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
