"""Scores against data-set files (a case's own experiment: harness/case/datafile.py), the
same kind of numbers as for the built-in sets (harness/studies/validate.py).

Each scored column is compared in the data set's own units or scaling (the simulated curve
is converted with the scales of the header: metres, or the lattice's extent of a named
block). The simulated series is interpolated at the data points inside the overlap of the
two time ranges (and, for a front, short of the tank's far wall); the window is stated with
the scores. RMS, max and mean of sim - data; the best time shift is a diagnostic, never
applied. Pressure: the same centred moving average (the case's filter_window) on both
sides, then the impact peak (largest filtered value in the overlap) and its time, simulated
against measured.
"""

from __future__ import annotations

import math

import numpy as np

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import Case
from emps_bench.harness.studies.references import resolve
from emps_bench.harness.studies.time_shift import best_time_shift

SERIES_KEY = {"front": None, "column_height": "colh_m", "gauges": "gauge_{}", "sensors": "sensor_{}"}


def file_items(case: Case) -> list:
    """(label, observable, item name or None, data-set path, column) for every reference of
    the case that is a data-set file."""
    obs = case.data.get("observables", {})
    out = []
    for kind in ("front", "column_height"):
        ref = (obs.get(kind) or {}).get("reference", "none")
        if (kind != "front" or "front" in case.observables) and expdata.is_file_reference(ref):
            ds = expdata.load(resolve(case, ref))
            out.append((kind.replace("_", " "), kind, None, resolve(case, ref), ds.value_columns[0]))
    for kind in ("gauges", "sensors"):
        for g in obs.get(kind) or []:
            ref = g.get("reference", "none")
            if expdata.is_file_reference(ref):
                out.append((f"{kind[:-1]} {g['name']}", kind, g["name"], resolve(case, ref),
                            g.get("column") or g["name"]))
    return out


def block_extents(case: Case) -> dict:
    from emps_bench.harness.run.runner import build_scene_cached
    return {n: {"width": b["width"], "height": b["height"]}
            for n, b in build_scene_cached(case).blocks.items()}


def sim_series(rec: dict, kind: str, name) -> tuple:
    """(t [s], value in SI) of the record for one observable, or (None, None)."""
    s = rec.get("series") or {}
    obs = rec.get("observables") or {}
    if kind == "front":
        if not s.get("front_Z"):
            return None, None
        z = np.asarray(s["front_Z"], float) * float(obs.get("front_L", 1.0))
        return np.asarray(s["t"], float), z
    key = SERIES_KEY[kind].format(name) if name else SERIES_KEY[kind]
    if kind == "sensors":
        key = key + "_ma" if key + "_ma" in s else key
    if key not in s:
        return None, None
    return np.asarray(s["t"], float), np.asarray(s[key], float)


def _shift(ts, vs, te, ve, span: float, step: float) -> dict:
    return best_time_shift(ts, vs, te, ve, span=span, step=step)


def score_item(rec: dict, case: Case, kind: str, name, path: str, col: str, blocks: dict,
               window: float) -> dict:
    ds = expdata.load(path)
    g = math.sqrt(sum(x * x for x in case.data["physics"]["gravity"]))
    rho = float(case.data["physics"]["fluid_density"])
    scales = ds.scale_lengths(blocks)
    base = {"dataset": ds.path.name, "file": str(ds.path), "kind": ds.kind, "column": col,
            "unit": ds.unit_text(col), "time_unit": ds.unit_text(ds.time_column),
            "scaling": ds.scaling, "label": ds.label, "n_points": 0, "rms": float("nan"),
            "max": float("nan")}
    t, v = sim_series(rec, kind, name)
    if t is None:
        return {**base, "missing": "the record has no such series"}
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    te_s = ds.to_seconds(ds.columns[ds.time_column], g, scales)
    ve = np.asarray(ds.columns[col], float)
    keep = np.isfinite(ve)
    te_s, ve = te_s[keep], ve[keep]
    if kind == "sensors":
        from emps_bench.harness.run.measure import centred_moving_average
        ve = np.asarray(centred_moving_average(te_s, ve, te_s, window), float)
        base["filter"] = f"centred moving average, {window * 1e3:g} ms, both sides"
    Tsim = ds.to_data_time(t, g, scales)
    Vsim = ds.to_data_value(col, v, rho, g, scales)
    Te = ds.to_data_time(te_s, g, scales)
    use = (te_s >= max(0.0, float(t.min()) if len(t) else 0.0)) & (te_s <= (t.max() if len(t) else -1))
    if kind == "front":
        zmax = float((rec.get("observables") or {}).get("front_Zmax", float("inf")))
        zmax_m = zmax * float((rec.get("observables") or {}).get("front_L", 1.0))
        far = ds.to_data_value(col, np.array([zmax_m]), rho, g, scales)[0]
        base["excluded_beyond_wall"] = int((use & (ve > far)).sum())
        use &= ve <= far
        use &= te_s > 0          # the initial position is given, not measured
    if len(t) < 2 or use.sum() < 1:
        return {**base, "missing": "no data point inside the simulated time range"}
    Vi = np.interp(Te[use], Tsim, Vsim)
    d = Vi - ve[use]
    span = 0.25 * float(Te[use].max() - Te[use].min() or 1.0)
    out = {**base, "n_points": int(use.sum()), "rms": float(np.sqrt(np.mean(d * d))),
           "max": float(np.max(np.abs(d))), "mean": float(np.mean(d)),
           "t_from": float(Te[use].min()), "t_to": float(Te[use].max()),
           "t_from_s": float(te_s[use].min()), "t_to_s": float(te_s[use].max()),
           "time_shift": _shift(Tsim, Vsim, Te[use], ve[use], span, span / 200.0),
           "points": [{"t": float(a), "exp": float(b), "sim": float(c)}
                      for a, b, c in zip(Te[use], ve[use], Vi)]}
    if kind == "sensors":
        lo, hi = out["t_from_s"], out["t_to_s"]
        ms = (t >= lo) & (t <= hi)
        me = (te_s >= lo) & (te_s <= hi)
        i, j = int(np.argmax(np.where(ms, Vsim, -np.inf))), int(np.argmax(np.where(me, ve, -np.inf)))
        out.update({"peak_sim": float(Vsim[i]), "t_peak_sim_s": float(t[i]), "peak_exp": float(ve[j]),
                    "t_peak_exp_s": float(te_s[j]),
                    "peak_ratio": float(Vsim[i] / ve[j]) if ve[j] else float("nan"),
                    "peak_dt_s": float(t[i] - te_s[j])})
    return out


def score_files(rec: dict, case: Case, window: float, measurements_ok: bool) -> dict:
    """label -> score, for every data-set file the case names."""
    items = file_items(case)
    if not items:
        return {}
    blocks = block_extents(case)
    out = {}
    for label, kind, name, path, col in items:
        if kind != "front" and not measurements_ok:
            out[label] = {"dataset": expdata.load(path).path.name, "file": path, "kind": kind,
                          "column": col, "n_points": 0, "rms": float("nan"), "max": float("nan"),
                          "missing": "the record's measurement definitions differ from the case's"}
            continue
        out[label] = score_item(rec, case, kind, name, path, col, blocks, window)
    return out


def print_scores(scores: dict) -> None:
    for label, e in scores.items():
        if e.get("missing"):
            print(f"{label} vs {e['dataset']}:{e['column']}: not scored ({e['missing']})")
            continue
        ts = e.get("time_shift") or {}
        print(f"{label} vs {e['dataset']}:{e['column']} ({e['unit']}; time {e['time_unit']}), "
              f"{e['n_points']} points in {e['t_from']:.4g}-{e['t_to']:.4g} "
              f"({e['t_from_s']:.4g}-{e['t_to_s']:.4g} s)"
              + (f", {e['excluded_beyond_wall']} beyond the far wall left out"
                 if e.get("excluded_beyond_wall") else "")
              + (f", {e['filter']}" if e.get("filter") else "")
              + f": RMS {e['rms']:.4g}, max {e['max']:.4g}, mean {e['mean']:+.4g}; best time shift "
              f"{ts.get('shift', float('nan')):+.3g} (sim ahead; diagnostic, not applied) -> RMS "
              f"{ts.get('rms_shifted', float('nan')):.4g}")
        if "peak_sim" in e:
            print(f"  peak {e['peak_sim']:.4g} at {e['t_peak_sim_s']:.4f} s vs {e['peak_exp']:.4g} at "
                  f"{e['t_peak_exp_s']:.4f} s (ratio {e['peak_ratio']:.2f}, dt {e['peak_dt_s']:+.4f} s)")
