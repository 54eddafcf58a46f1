"""The side-by-side table of one case on one machine, written once over rows (the dicts of
harness.store.rows.row): the best record per implementation x threads x precision, its
ratios against the baseline and the reference, the thread speed-up and efficiency, Amdahl P
from the speed-up and from the 1-thread neighbour-build share; the runs with a speed device
switched off beside their plain run; the headline ratios. `emps bench` prints it from rows
(no pandas needed); the reports call the DataFrame forms (comparison, devices, ratios,
best), which convert and call the same functions.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from emps_bench import impls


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


def impl_rank(name: str) -> int:
    return impls.rank(name)


def _missing(v) -> bool:
    """None, NaN (or pandas' NA): a missing cell."""
    if v is None:
        return True
    try:
        return bool(v != v)
    except (TypeError, ValueError):
        return False


def _cell(v):
    """A cell as a key (missing cells equal one another, as pandas' drop_duplicates has it)."""
    return None if _missing(v) else v


def _last_if_missing(v) -> tuple:
    return (1, 0) if _missing(v) else (0, v)


def _rows(table) -> list[dict]:
    """The rows of a DataFrame (as its iterrows gives them) or of a list of rows."""
    if hasattr(table, "iterrows"):
        return [r.to_dict() for _, r in table.iterrows()]
    return list(table or [])


def _pref(r, timing_group: str | None = None) -> tuple:
    """Best record of a group: from the timing plan `timing_group` when given (a long
    validation run of another plan may have shared the machine), then a plain run (no
    solver option, no condition such as a core kept busy: where a group's keys leave the
    options out, a busy-core or speed-device run never stands for the plain one), then
    full profile, not extrapolated, most steps, latest."""
    return ((timing_group is None or r.get("group") == timing_group), _plain(r),
            r.get("profile") == "full",
            not r.get("extrapolated"), r.get("steps") or 0, r.get("repeat") or 0,
            r.get("date") or "")


def _best_positions(rows: list[dict], keys: list[str], timing_group: str | None) -> list[int]:
    """The positions of the preferred row (see _pref) of each group of `keys`."""
    order = sorted(range(len(rows)), key=lambda i: _pref(rows[i], timing_group), reverse=True)
    seen, keep = set(), []
    for i in order:
        k = tuple(_cell(rows[i].get(c)) for c in keys)
        if k not in seen:
            seen.add(k)
            keep.append(i)
    return sorted(keep)


def best_rows(rows: list[dict], keys: list[str], timing_group: str | None = None) -> list[dict]:
    """One row per group of `keys`, in their first order: the preferred record (see _pref)."""
    return [rows[i] for i in _best_positions(rows, keys, timing_group)]


def best(df, keys: list[str], timing_group: str | None = None):
    """best_rows of a DataFrame (its index kept, in index order)."""
    if df.empty:
        return df
    return df.iloc[_best_positions(_rows(df), keys, timing_group)].sort_index()


def _plain(r: dict) -> bool:
    """A run with no solver option and no condition (no busy core, no speed device off)."""
    return (r.get("options") if not _missing(r.get("options")) else "") == ""


def plain_mask(df):
    """The rows of a records frame that are plain runs (`_plain`), as a boolean Series."""
    return df["options"].map(lambda v: _plain({"options": v})).astype(bool)


def _sorted(rows: list[dict], cols: tuple) -> list[dict]:
    """Rows by the implementations' report order, then `cols` (missing last; stable)."""
    return sorted(rows, key=lambda r: (impl_rank(r["impl"]),)
                  + tuple(_last_if_missing(r.get(c)) for c in cols))


def _find(rows: list[dict], impl: str, threads, precision: str) -> Optional[dict]:
    return next((r for r in rows if r["impl"] == impl and r["threads"] == threads
                 and r["precision"] == precision), None)


def comparison_of(rows: list[dict]) -> list[dict]:
    """Side-by-side rows of one case on one machine (impl x threads x precision): ratios
    against the baseline and the reference, the baseline's twin over it, 1T/NT of one
    implementation, parallel efficiency, Amdahl P from the 1-thread neighbour-build share."""
    rows = list(rows)
    timed = [r for r in rows if not r["phase_timing"] and _plain(r)]
    phased = [r for r in rows if r["phase_timing"] and _plain(r)]
    d = _sorted(best_rows(timed, ["machine_id", "impl", "threads", "precision"]),
                ("threads", "precision", "record_id"))
    cpp = _find(d, impls.role_of("baseline"), 1, "f64")
    py = _find(d, impls.role_of("reference"), 1, "f64")
    out = []
    for r in d:
        x = dict(r)
        ms = x["ms_per_step"]
        x["speedup_vs_cpp"] = cpp["ms_per_step"] / ms if cpp is not None and ms else None
        x["speedup_vs_python"] = py["ms_per_step"] / ms if py is not None and ms else None
        # a ratio between runs over different steps (python: a few steps; a 500-step run
        # against a whole-run one) mixes the flow's cost per step with the code's speed:
        # kept, but flagged so the tables mark it
        x["cpp_horizon_differs"] = bool(cpp is not None and cpp["steps"] != x["steps"])
        x["python_horizon_differs"] = bool(py is not None and py["steps"] != x["steps"])
        _thread_speedup(x, _find(d, x["impl"], 1, x["precision"]))
        x["amdahl_P_from_phases"] = _amdahl_from_phases(x, phased)
        out.append(x)
    return out


def _thread_speedup(x: dict, one: Optional[dict]) -> None:
    """Speed-up over the 1-thread run, only between runs of the same horizon: the flow's
    cost per step grows as the column collapses (dam_break_3d: ~2x from the first 500 steps
    to the whole run), so a 500-step 2T run over a whole-run 1T one would claim >100 %."""
    ms = x["ms_per_step"]
    if (x["threads"] and x["threads"] > 1 and one is not None and ms
            and one["steps"] == x["steps"]):
        s = one["ms_per_step"] / ms
        x["speedup_vs_1T"] = s
        x["parallel_efficiency"] = s / x["threads"]
        x["amdahl_P_from_speedup"] = amdahl_fit([1, x["threads"]], [1.0, s])
    else:
        x["speedup_vs_1T"] = x["parallel_efficiency"] = x["amdahl_P_from_speedup"] = None


def _amdahl_from_phases(x: dict, phased: list[dict]) -> Optional[float]:
    """1 - the neighbour-build share of the newest 1-thread phase record (the current code's),
    else of the row itself when it is a 1-thread run."""
    ph = [r for r in phased if r["impl"] == x["impl"] and r["threads"] == 1
          and r["precision"] == x["precision"]]
    # newest first (stable), the rows without a date last
    ph = sorted([r for r in ph if not _missing(r.get("date"))],
                key=lambda r: (r["date"], str(_cell(r.get("record_id")) or "")), reverse=True) \
        + [r for r in ph if _missing(r.get("date"))]
    share = [r["neighbour_share"] for r in ph if not _missing(r.get("neighbour_share"))]
    if not share and x["threads"] == 1 and x["neighbour_share"] is not None:
        share = [x["neighbour_share"]]
    return (1.0 - float(share[0])) if share else None


def comparison(df):
    """comparison_of a DataFrame of rows, as a DataFrame."""
    import pandas as pd
    if df.empty:
        return df
    return pd.DataFrame(comparison_of(_rows(df)))


def devices_of(rows: list[dict], cmp: list[dict]) -> list[dict]:
    """The runs of one machine with a speed device switched off (solver options, e.g.
    `cpp` with skin=0), one row per implementation x threads x precision x options, beside
    the plain run of the same implementation in `cmp` (comparison_of rows):
    `slowdown` = its ms/step over the plain run's, when both cover the same steps."""
    dev = [r for r in rows if "options" in r and not r["phase_timing"] and not _plain(r)]
    d = _sorted(best_rows(dev, ["machine_id", "impl", "threads", "precision", "options"]),
                ("threads", "precision", "options", "record_id"))
    out = []
    for r in d:
        x = dict(r)
        b = _find(cmp, x["impl"], x["threads"], x["precision"])
        same = b is not None and b["steps"] == x["steps"]
        x["plain_ms_per_step"] = b["ms_per_step"] if b is not None else None
        x["slowdown"] = (x["ms_per_step"] / b["ms_per_step"]
                         if same and x["ms_per_step"] and b["ms_per_step"] else None)
        c = _find(cmp, impls.role_of("baseline"), 1, x["precision"])
        x["speedup_vs_cpp"] = (c["ms_per_step"] / x["ms_per_step"]
                               if c is not None and x["ms_per_step"] else None)
        x["cpp_horizon_differs"] = bool(c is not None and c["steps"] != x["steps"])
        out.append(x)
    return out


def devices(df, cmp):
    """devices_of a DataFrame of rows beside a comparison() table, as a DataFrame."""
    import pandas as pd
    if df.empty or "options" not in df.columns:
        return pd.DataFrame()
    return pd.DataFrame(devices_of(_rows(df), _rows(cmp)))


def ratios(cmp) -> dict:
    """The baseline's twin over the baseline, and the fastest parallel implementation's
    1T / NT, from a comparison table (rows or a DataFrame)."""
    out = {}
    rows = _rows(cmp) if cmp is not None else []
    if not rows:
        return out

    def sel(name, thr, col):
        r = _find(rows, name, thr, "f64")
        return r[col] if r is not None else None

    def ms(name, thr=1):
        v = sel(name, thr, "ms_per_step")
        return float(v) if v is not None else None

    base = impls.role_of("baseline")
    twin = impls.get(base).twin
    a, b = ms(twin), ms(base)
    if a and b and sel(twin, 1, "steps") == sel(base, 1, "steps"):
        out[f"{twin} / {base}"] = a / b
    par = impls.by_speed(impls.with_role("parallel"))[0]
    om = [r for r in rows if r["impl"] == par and r["precision"] == "f64"]
    if len(om) > 1:
        nt = int(max(r["threads"] for r in om))
        one, many = ms(par, 1), ms(par, nt)
        if one and many and sel(par, 1, "steps") == sel(par, nt, "steps"):
            out[f"{par} 1T / {nt}T"] = one / many
            out[f"{par} {nt}T efficiency"] = one / many / nt
    return out


__all__ = ["amdahl", "amdahl_fit", "best", "best_rows", "comparison", "comparison_of",
           "devices", "devices_of", "gustafson", "gustafson_fit", "impl_rank", "ratios"]
