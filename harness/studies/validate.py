"""Validation against experiments: the scores of one record against the reference data sets
its case names (harness/studies/references.py checks that the case matches them); each data
set carries its scaling (harness/case/expdata.py). Figures: harness/studies/validate_plots.py.

Scores:
- front (Martin & Moyce): Z = (x_front - x_wall) / a against the data set's T
  (t sqrt(2 g / a) for n^2 = 2, t sqrt(g / a) for n^2 = 1), at the table's T
  points, leaving out points beyond the simulated time and those whose Z lies
  beyond the tank's far wall (spec section 4); RMS, max, mean; the best time
  shift is reported as a diagnostic, never applied.
- residual column height at the back wall: H = eta / (n^2 a) against
  tau = t sqrt(g / a), at the data points.
- MARIN gauges H1-H4 [m] and sensors P1-P8 [Pa] against the SPHERIC Test 2
  record, over 0-6 s (RMS, max) at the simulated output times; sensors
  compared after the same centred moving average (window of the case,
  default 0.01 s) on both sides and after removing the experiment's
  pre-impact baseline (mean over t < 0.3 s); then the impact metrics of
  harness/studies/impact_metrics.py: impact time (threshold crossing), impact
  peak within a window around the measured impact, plateau (mean over a stated
  window), each against the experiment's, with the goals they meet.

The convergence study (`emps validate CASE --convergence 0.02,0.01,...`) runs
the case at several spacings with the domain fixed in metres (pads converted
from the case's spacing), then gives for each observable the observed order
of convergence against the finest run, the Richardson-extrapolated curve and
the gap between that extrapolated method and the experiment: the part of the
error that resolution removes and the part that stays (the model).
"""

from __future__ import annotations

import math

import numpy as np

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import Case
from emps_bench.harness.studies.impact_metrics import describe as impact_describe
from emps_bench.harness.studies.impact_metrics import impact_metrics
from emps_bench.harness.studies.references import named_references
from emps_bench.harness.studies.time_shift import best_time_shift  # noqa: F401 (the scores' diagnostic)

T_RANGE_MARIN = (0.0, 6.0)          # s, the scored window of the MARIN record
BASELINE_BEFORE = 0.3               # s, the experiment's pre-impact baseline window


# --------------------------------------------------------------------------- front
def front_error(series: dict, Zmax: float, reference: str = "martin_moyce_1952_n2eq2") -> dict:
    """Front against a Martin & Moyce front table, in that table's T."""
    ds = expdata.load(reference)
    T_exp, Z_exp = ds.columns["T"], ds.columns["Z"]
    # the record's front_T is t sqrt(2 g / a); the data set's is t sqrt(k g / a)
    T_sim = np.asarray(series["front_T"], float) * math.sqrt(ds.time_factor / 2.0)
    Z_sim = np.asarray(series["front_Z"], float)
    ok = np.isfinite(Z_sim)
    T_sim, Z_sim = T_sim[ok], Z_sim[ok]
    if not len(T_sim):
        return {"n_points": 0, "rms": float("nan"), "max": float("nan"), "points": [],
                "reference": ds.path.name, "dataset": reference}
    use = (T_exp <= T_sim.max() + 1e-12) & (Z_exp <= Zmax) & (T_exp > 0)
    if not use.any():
        return {"n_points": 0, "rms": float("nan"), "max": float("nan"), "points": [],
                "reference": ds.path.name, "dataset": reference}
    Zi = np.interp(T_exp[use], T_sim, Z_sim)
    d = Zi - Z_exp[use]
    return {
        "n_points": int(use.sum()),
        "rms": float(math.sqrt(float(np.mean(d * d)))),
        "max": float(np.max(np.abs(d))),
        "mean": float(np.mean(d)),
        "points": [{"T": float(t), "Z_exp": float(z), "Z_sim": float(s)}
                   for t, z, s in zip(T_exp[use], Z_exp[use], Zi)],
        "excluded_beyond_wall": int(((Z_exp > Zmax) & (T_exp <= T_sim.max())).sum()),
        "reference": ds.path.name, "dataset": reference, "scaling": ds.scaling,
        "time_shift": best_time_shift(T_sim, Z_sim, T_exp[use], Z_exp[use]),
    }


# --------------------------------------------------------------------------- column height
def column_height_error(series: dict, meas: dict, reference: str, g: float) -> dict:
    ds = expdata.load(reference)
    col = meas.get("column") or {}
    a, h0 = col.get("a"), col.get("height")
    if not a or "colh_m" not in series:
        return {"n_points": 0, "rms": float("nan"), "max": float("nan"), "dataset": reference}
    t = np.asarray(series["t"], float)
    tau = t * ds.time_scale(g, a)
    H = np.asarray(series["colh_m"], float) / h0
    tau_e, H_e = ds.columns["tau"], ds.columns["H"]
    use = (tau_e <= tau.max() + 1e-12) & (tau_e > 0)
    if not use.any():
        return {"n_points": 0, "rms": float("nan"), "max": float("nan"), "dataset": reference}
    Hi = np.interp(tau_e[use], tau, H)
    d = Hi - H_e[use]
    return {"n_points": int(use.sum()), "rms": float(np.sqrt(np.mean(d * d))),
            "max": float(np.max(np.abs(d))), "mean": float(np.mean(d)),
            "points": [{"tau": float(x), "H_exp": float(y), "H_sim": float(z)}
                       for x, y, z in zip(tau_e[use], H_e[use], Hi)],
            "dataset": reference, "scaling": ds.scaling, "a_m": a, "height_m": h0,
            "time_shift": best_time_shift(tau, H, tau_e[use], H_e[use])}


# --------------------------------------------------------------------------- MARIN
def _moving_average_uniform(t: np.ndarray, v: np.ndarray, window: float) -> np.ndarray:
    from emps_bench.harness.run.measure import centred_moving_average
    return np.asarray(centred_moving_average(t, v, t, window), float)


_MA_CACHE: dict = {}


def experiment_filtered(ds, col: str, window: float, pressure: bool) -> tuple:
    key = (ds.name, col, window, pressure)
    if key not in _MA_CACHE:
        t = ds.columns["t_s"]
        v = ds.columns[col].astype(float)
        if pressure:
            base = v[t < BASELINE_BEFORE]
            v = v - (float(np.mean(base)) if len(base) else 0.0)
            v = _moving_average_uniform(t, v, window)
        _MA_CACHE[key] = (t, v)
    return _MA_CACHE[key]


def series_error(t, v, t_exp, v_exp, t_range=T_RANGE_MARIN) -> dict:
    t, v = np.asarray(t, float), np.asarray(v, float)
    use = (t >= max(t_range[0], t_exp.min())) & (t <= min(t_range[1], t_exp.max())) & np.isfinite(v)
    if not use.any():
        return {"n_points": 0, "rms": float("nan"), "max": float("nan")}
    ve = np.interp(t[use], t_exp, v_exp)
    d = v[use] - ve
    return {"n_points": int(use.sum()), "rms": float(np.sqrt(np.mean(d * d))),
            "max": float(np.max(np.abs(d))), "mean": float(np.mean(d)),
            "t_from": float(t[use].min()), "t_to": float(t[use].max())}


def peak(t, v, window=T_RANGE_MARIN) -> tuple:
    t, v = np.asarray(t, float), np.asarray(v, float)
    m = (t >= window[0]) & (t <= window[1]) & np.isfinite(v)
    if not m.any():
        return float("nan"), float("nan")
    i = int(np.argmax(np.where(m, v, -np.inf)))
    return float(v[i]), float(t[i])


def gauge_errors(series: dict, case: Case) -> dict:
    out = {}
    for g in case.data["observables"].get("gauges") or []:
        nm = g.get("reference", "none")
        key = f"gauge_{g['name']}"
        if nm == "none" or key not in series or expdata.is_file_reference(nm):
            continue
        ds = expdata.load(nm)
        col = expdata.series_column(ds, g.get("column") or g["name"])
        t_e, v_e = experiment_filtered(ds, col, 0.0, False)
        e = series_error(series["t"], series[key], t_e, v_e)
        e.update({"dataset": nm, "column": col, "unit": "m",
                  "max_exp_m": float(np.max(v_e[t_e <= T_RANGE_MARIN[1]])),
                  "max_sim_m": float(np.nanmax(np.asarray(series[key], float)))})
        out[g["name"]] = e
    return out


def sensor_errors(series: dict, case: Case, window: float) -> dict:
    out = {}
    for s in case.data["observables"].get("sensors") or []:
        nm = s.get("reference", "none")
        key = f"sensor_{s['name']}"
        if nm == "none" or key not in series or expdata.is_file_reference(nm):
            continue
        ds = expdata.load(nm)
        col = expdata.series_column(ds, s.get("column") or s["name"])
        t_e, v_e = experiment_filtered(ds, col, window, True)
        filt = series.get(key + "_ma", series[key])
        e = series_error(series["t"], filt, t_e, v_e)
        raw = series_error(series["t"], series[key], t_e, v_e)
        e.update({"dataset": nm, "column": col, "unit": "Pa", "rms_raw": raw["rms"],
                  "filter": f"centred moving average, {window:g} s, both sides",
                  "metrics": impact_describe()})
        e.update(impact_metrics(series["t"], filt, t_e, v_e, T_RANGE_MARIN))
        wall = series.get(key + "_wall_ma")
        if wall is not None:        # the same sensor read on the wall-face particles (diagnostic)
            w = series_error(series["t"], wall, t_e, v_e)
            w.update(impact_metrics(series["t"], wall, t_e, v_e, T_RANGE_MARIN))
            e["wall_face"] = w
        out[s["name"]] = e
    return out


def probe_error(series: dict, probes: list) -> dict:
    """The legacy probes (highest particle) against the H2/H4 file."""
    ds = expdata.load("marin_kleefsman_2005")
    t_exp = ds.columns["t_s"]
    t = np.asarray(series["t"], float)
    out = {}
    for p in probes:
        col = p.get("reference_column")
        key = f"probe_{p['name']}"
        if not col or col not in ds.columns or key not in series:
            continue
        use = (t >= t_exp.min()) & (t <= t_exp.max())
        if not use.any():
            continue
        h_exp = np.interp(t[use], t_exp, ds.columns[col])
        d = np.asarray(series[key], float)[use] - h_exp
        out[p["name"]] = {"n_points": int(use.sum()), "rms_m": float(np.sqrt(np.mean(d * d))),
                          "max_m": float(np.max(np.abs(d)))}
    return out


# --------------------------------------------------------------------------- one record
def measurement_current(rec: dict, case: Case) -> bool:
    from emps_bench.harness.run.measure import measurement_hash
    m = (rec.get("observables") or {}).get("measurements") or {}
    return m.get("hash") == measurement_hash(case.data)


def score(rec: dict, case: Case) -> dict:
    """Every score of one record against the references its case names."""
    from emps_bench.harness.run.measure import measurement_config
    s = rec.get("series") or {}
    obs = rec.get("observables") or {}
    from emps_bench.harness.studies.dataset_scores import score_files
    refs = named_references(case)
    files = {k for k, v in refs.items() if any(expdata.is_file_reference(x)
                                                 for x in (v if isinstance(v, list) else [v]))}
    g = math.sqrt(sum(x * x for x in case.data["physics"]["gravity"]))
    out = {"record": rec.get("id"), "impl": rec.get("impl", {}).get("name"),
           "threads": rec.get("impl", {}).get("threads"), "spacing": case.spacing,
           "t_end": (rec.get("steps") or 0) * case.dt, "references": refs}
    if "front" in refs and "front" not in files and s.get("front_Z"):
        out["front"] = front_error(s, obs.get("front_Zmax", float("inf")), refs["front"])
    meas_ok = measurement_current(rec, case)
    out["measurements_current"] = meas_ok
    out["warnings"] = list((obs.get("measurements") or {}).get("warnings") or [])
    if meas_ok:
        if "column_height" in refs and "column_height" not in files:
            out["column_height"] = column_height_error(s, obs["measurements"], refs["column_height"], g)
        if "gauges" in refs:
            out["gauges"] = gauge_errors(s, case)
        if "sensors" in refs:
            mc = measurement_config(case)
            got = (obs.get("measurements") or {}).get("sampled_every_steps", mc["sample_every"])
            if got is not None and int(got) > int(mc["sample_every"]):
                out["warnings"].append(f"sensors sampled every {got} steps, not every "
                                       f"{mc['sample_every']} as the case asks (a run not made by "
                                       "`emps validate`): not scored")
            else:
                out["sensors"] = sensor_errors(s, case, float(mc["filter_window"]))
    if "probes" in refs and "probes" in case.observables:
        out["probes"] = probe_error(s, case.data["observables"]["probes"])
    if files:
        window = float(measurement_config(case)["filter_window"])
        out["datasets"] = score_files(rec, case, window, meas_ok)
        if "sensors" in files and "sensors" not in out and out["datasets"]:
            got = (obs.get("measurements") or {}).get("sampled_every_steps")
            want = int(measurement_config(case)["sample_every"])
            if got is not None and int(got) > want:
                out["warnings"].append(f"sensors sampled every {got} steps, not every {want} as "
                                       "the case asks: the peaks are of the coarser samples")
    return out


def print_score(sc: dict, show_points: bool = True) -> None:
    from emps_bench.harness.studies.dataset_scores import print_scores
    print_scores(sc.get("datasets") or {})
    if "front" in sc:
        err = sc["front"]
        ts = err.get("time_shift", {})
        print(f"front vs {err.get('dataset')} ({err.get('scaling', '')}), {err['n_points']} points "
              f"({err.get('excluded_beyond_wall', 0)} beyond the far wall left out): "
              f"RMS {err['rms']:.4f}, max {err['max']:.4f}, mean {err.get('mean', float('nan')):+.4f} (in Z); "
              f"best time shift {ts.get('shift', float('nan')):+.3f} (sim ahead; diagnostic, not applied) "
              f"-> RMS {ts.get('rms_shifted', float('nan')):.4f}")
        if show_points:
            for pt in err["points"]:
                print(f"  T {pt['T']:5.2f}  Z_exp {pt['Z_exp']:5.2f}  Z_sim {pt['Z_sim']:5.2f}")
    if "column_height" in sc:
        e = sc["column_height"]
        print(f"column height at the back wall vs {e['dataset']} ({e.get('scaling', '')}), "
              f"{e['n_points']} points: RMS {e['rms']:.4f}, max {e['max']:.4f}, "
              f"mean {e.get('mean', float('nan')):+.4f} (in H)")
    for name, e in (sc.get("gauges") or {}).items():
        print(f"gauge {name} vs {e['dataset']}:{e['column']}: RMS {e['rms']:.4f} m, max {e['max']:.4f} m "
              f"over {e['n_points']} outputs in {e.get('t_from', 0):.2f}-{e.get('t_to', 0):.2f} s "
              f"(max height sim {e['max_sim_m']:.3f} / exp {e['max_exp_m']:.3f} m)")
    sens = sc.get("sensors") or {}
    if sens:
        e0 = next(iter(sens.values()))
        print(f"sensors ({e0['filter']}; {e0.get('metrics', '')}):")
    for name, e in sens.items():
        print(f"sensor {name} vs {e['dataset']}:{e['column']}: RMS {e['rms']:.0f} Pa "
              f"(raw {e['rms_raw']:.0f}), max {e['max']:.0f} Pa; impact at {e.get('t_impact_sim', float('nan')):.3f} s "
              f"vs {e.get('t_impact_exp', float('nan')):.3f} s ({e.get('impact_threshold_Pa', float('nan')):.0f} Pa); "
              f"peak {e['peak_sim']:.0f} Pa at {e['t_peak_sim']:.3f} s vs {e['peak_exp']:.0f} Pa at "
              f"{e['t_peak_exp']:.3f} s (x{e['peak_ratio']:.2f}); plateau {e.get('plateau_sim', float('nan')):.0f} "
              f"vs {e.get('plateau_exp', float('nan')):.0f} Pa (x{e.get('plateau_ratio', float('nan')):.2f})"
              + _goals_text(e.get("goals")))
        w = e.get("wall_face")
        if w:
            print(f"  {name} read on the wall-face particles: RMS {w['rms']:.0f} Pa; impact at "
                  f"{w['t_impact_sim']:.3f} s; peak {w['peak_sim']:.0f} Pa (x{w['peak_ratio']:.2f}); plateau "
                  f"{w['plateau_sim']:.0f} Pa (x{w['plateau_ratio']:.2f})" + _goals_text(w.get("goals")))
    for w in sc.get("warnings") or []:
        print(f"warning: {w}")
    for name, e in (sc.get("probes") or {}).items():
        print(f"probe {name} (highest particle, legacy): RMS {e['rms_m']:.4f} m, max {e['max_m']:.4f} m "
              f"over {e['n_points']} outputs")
    if sc.get("measurements_current") is False and any(
            k in sc["references"] for k in ("column_height", "gauges", "sensors")):
        print("gauges / sensors / column height: not scored (the record's measurement definitions "
              "differ from the case's)")


def _goals_text(goals) -> str:
    if not goals:
        return ""
    words = {True: "met", False: "missed", None: "n/a"}
    return "; goals: " + ", ".join(f"{k} {words[v]}" for k, v in goals.items())
