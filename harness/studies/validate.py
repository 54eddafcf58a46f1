"""Validation against experiments: each case names its reference data sets
(observables.front.reference, observables.column_height.reference, and a
reference per gauge / sensor / the legacy probes); each data set carries its
scaling (harness/case/expdata.py). A case whose geometry does not match the data
set it names (column aspect ratio, column against the back wall, a tank too
short for the data's time range, another tank / column / box than MARIN's,
gauge or sensor positions away from the experiment's) is refused with a
ReferenceMismatch (a CaseError: exit status 2) before anything is scored.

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
  pre-impact baseline (mean over t < 0.3 s); impact peak = the maximum of the
  filtered pressure over 0-6 s, with its time, simulated against measured.

The convergence study (`emps validate CASE --convergence 0.02,0.01,...`) runs
the case at several spacings with the domain fixed in metres (pads converted
from the case's spacing), then gives for each observable the observed order
of convergence against the finest run, the Richardson-extrapolated curve and
the gap between that extrapolated method and the experiment: the part of the
error that resolution removes and the part that stays (the model).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.case import expdata
from harness.case.case import Case, CaseError
from harness.core.present import pyplot, save_figure, save_png

T_RANGE_MARIN = (0.0, 6.0)          # s, the scored window of the MARIN record
PEAK_WINDOW = T_RANGE_MARIN        # s, where the impact peak (the largest filtered pressure) is sought
BASELINE_BEFORE = 0.3               # s, the experiment's pre-impact baseline window
ASPECT_TOL = 0.05                   # relative tolerance on the column aspect ratio
MARIN_TOL = 0.02                    # m, tolerance on MARIN tank / column / box / gauge positions
SENSOR_Y_TOL = 0.035                # m, sensor y is uncertain by about +-0.03 m


class ReferenceMismatch(CaseError):
    """The case's geometry does not match the reference data set it names."""


# --------------------------------------------------------------------------- which references
def named_references(case: Case) -> dict:
    """observable kind -> data set name, for every reference the case names."""
    obs = case.data.get("observables", {})
    out = {}
    if "front" in case.observables and obs.get("front", {}).get("reference", "none") != "none":
        out["front"] = obs["front"]["reference"]
    ch = obs.get("column_height")
    if ch and ch.get("reference", "none") != "none":
        out["column_height"] = ch["reference"]
    for kind in ("gauges", "sensors"):
        refs = sorted({g["reference"] for g in obs.get(kind) or []
                       if g.get("reference", "none") != "none"})
        if refs:
            out[kind] = refs[0] if len(refs) == 1 else refs
    if "probes" in case.observables and obs.get("probe_reference", "none") != "none":
        out["probes"] = obs["probe_reference"]
    return out


def _block_geometry(case: Case, scene, block: str) -> dict:
    b = scene.blocks[block]
    l0 = case.spacing
    return {"a": b["width"], "height": b["height"], "x_index0": b["x_index"][0],
            "n2": b["height"] / b["width"], "x_wall": b["x_index"][0] * l0 - l0 / 2}


def check_references(case: Case, scene=None) -> list:
    """Raise ReferenceMismatch when the case's geometry does not match a data set it
    names; return notes (what was checked)."""
    from harness.run.runner import build_scene_cached
    scene = scene or build_scene_cached(case)
    refs = named_references(case)
    notes = []
    obs = case.data["observables"]
    l0 = case.spacing
    n_inner = scene.counts["lattice"]["inner"]
    for kind, name in refs.items():
        for nm in (name if isinstance(name, list) else [name]):
            ds = expdata.load(nm)
            if ds.kind in ("front", "column_height"):
                block = obs["front" if kind == "front" else "column_height"]["fluid_block"]
                geo = _block_geometry(case, scene, block)
                n2 = ds.aspect_ratio
                tol = ASPECT_TOL * n2 + n2 * (l0 / geo["a"] + l0 / geo["height"])
                if abs(geo["n2"] - n2) > tol:
                    raise ReferenceMismatch(
                        f"observables.{kind}.reference = '{nm}': that data set is for a column of "
                        f"aspect ratio n^2 = height / width = {n2:g}; the case's '{block}' block is "
                        f"{geo['height']:.4g} m x {geo['a']:.4g} m (n^2 = {geo['n2']:.3g}); allowed: a "
                        f"reference of the same aspect ratio (within {ASPECT_TOL:.0%} + one spacing), "
                        f"e.g. {', '.join(k for k, v in expdata.SPECS.items() if v.get('kind') == ds.kind and v.get('aspect_ratio') and abs(v['aspect_ratio'] - geo['n2']) <= tol) or 'none'}")
                if geo["x_index0"] != 0:
                    raise ReferenceMismatch(
                        f"observables.{kind}.reference = '{nm}': the column must stand against the "
                        f"back wall (x min = 0); '{block}' starts at x = {geo['x_index0'] * l0:.4g} m")
                if case.dim == 3 and scene.blocks[block]["sites"] != round(
                        geo["a"] / l0 * geo["height"] / l0 * n_inner[1]):
                    raise ReferenceMismatch(
                        f"observables.{kind}.reference = '{nm}': in 3D the column must span the "
                        "tank's full width (a plane collapse, as in the experiment)")
                Zfar = (n_inner[0] * l0) / geo["a"]
                if ds.kind == "column_height":
                    tau_end = float(np.max(ds.columns["tau"]))
                    Z_ritter = 1.0 + 2.0 * tau_end * math.sqrt(n2)
                    if Zfar < Z_ritter:
                        raise ReferenceMismatch(
                            f"observables.column_height.reference = '{nm}': the data run to tau = "
                            f"{tau_end:g}; an ideal (Ritter) front would be at Z = {Z_ritter:.1f} by then, "
                            f"beyond this tank's far wall (Z = {Zfar:.1f}, {n_inner[0] * l0:.3g} m), so the "
                            "reflection could reach the back wall before the data end; allowed: a tank "
                            f"at least {Z_ritter * geo['a']:.2f} m long (e.g. cases/dam_break_2d_long.toml)")
                notes.append(f"{kind}: {nm} (n^2 = {n2:g}; case n^2 = {geo['n2']:.3g}, a = "
                             f"{geo['a']:.4g} m, far wall at Z = {Zfar:.2f}); {ds.scaling}")
            elif ds.kind == "timeseries":
                _check_marin(case, scene, kind, nm)
                notes.append(f"{kind}: {nm} (MARIN geometry checked); {ds.scaling}")
    return notes


def _close(a, b, tol) -> bool:
    return all(abs(float(x) - float(y)) <= tol for x, y in zip(a, b))


def _check_marin(case: Case, scene, kind: str, nm: str) -> None:
    geo = case.data["geometry"]
    G = expdata.MARIN_GEOMETRY
    tol = max(MARIN_TOL, case.spacing)
    where = f"observables.{kind} reference '{nm}'"
    if case.dim != 3:
        raise ReferenceMismatch(f"{where}: the MARIN record is of a 3D tank; this case is {case.dim}D")
    if not _close(geo["tank_inner"], G["tank_inner"], tol):
        raise ReferenceMismatch(f"{where}: the MARIN tank is {G['tank_inner']} m; the case's is "
                                f"{geo['tank_inner']} m")
    cols = [b for b in geo["fluid"] if _close(b["min"], G["column_min"], tol)
            and _close(b["max"], G["column_max"], tol)]
    if len(geo["fluid"]) != 1 or not cols:
        raise ReferenceMismatch(f"{where}: the MARIN water column is {G['column_min']} - "
                                f"{G['column_max']} m; the case's fluid is "
                                f"{[(b['min'], b['max']) for b in geo['fluid']]}")
    box = [o for o in geo.get("obstacles", []) if _close(o["min"], G["box_min"], tol)
           and _close(o["max"], G["box_max"], tol)]
    if not box:
        raise ReferenceMismatch(f"{where}: the MARIN box is {G['box_min']} - {G['box_max']} m; "
                                "the case has no such obstacle")
    pos = expdata.positions()
    obs = case.data["observables"]
    ds = expdata.load(nm)
    items = []
    if kind == "gauges":
        items = [(g["name"], g.get("column") or g["name"], g["at"], None) for g in obs["gauges"]
                 if g.get("reference") == nm]
    elif kind == "sensors":
        items = [(s["name"], s.get("column") or s["name"], s["at"], s["normal"]) for s in obs["sensors"]
                 if s.get("reference") == nm]
    elif kind == "probes":
        items = [(p["name"], p.get("reference_column") or p["name"], p["at"], None)
                 for p in obs["probes"] if p.get("reference_column")]
    for name, col, at, _normal in items:
        base = col.split("_")[0]
        try:
            expdata.series_column(ds, col if col in ds.columns else base)
        except KeyError as exc:
            raise ReferenceMismatch(f"{where}: {exc}") from None
        ref = pos.get(base)
        if ref is None:
            raise ReferenceMismatch(f"{where}: '{name}' has no position in the positions file")
        want = [ref["x"], ref["y"]] + ([ref["z"]] if len(at) == 3 else [])
        tols = [tol, SENSOR_Y_TOL if len(at) == 3 else tol, tol]
        for a, (c, w) in enumerate(zip(at, want)):
            if abs(c - w) > tols[a]:
                raise ReferenceMismatch(
                    f"{where}: '{name}' at {at} m is not where the experiment's {base} is "
                    f"({want} m, tolerance {tols[a]} m on axis {a})")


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


def best_time_shift(T_sim, Z_sim, T_exp, Z_exp, span: float = 1.5, step: float = 0.005) -> dict:
    """The shift s minimising RMS(Z_sim(T - s) - Z_exp(T)): s > 0 = the simulation is
    ahead of the experiment by s (in the data set's time unit). A diagnostic only."""
    T_sim, Z_sim = np.asarray(T_sim, float), np.asarray(Z_sim, float)
    T_exp, Z_exp = np.asarray(T_exp, float), np.asarray(Z_exp, float)
    if len(T_exp) < 2 or len(T_sim) < 2:
        return {"shift": float("nan"), "rms_shifted": float("nan"), "n_points": 0}
    best = (float("inf"), 0.0, 0)
    for s in np.arange(-span, span + step / 2, step):
        tq = T_exp - s
        m = (tq >= T_sim.min()) & (tq <= T_sim.max())
        if m.sum() < max(2, int(0.6 * len(T_exp))):
            continue
        d = np.interp(tq[m], T_sim, Z_sim) - Z_exp[m]
        r = float(np.sqrt(np.mean(d * d)))
        if r < best[0] - 1e-12:
            best = (r, float(s), int(m.sum()))
    return {"shift": round(best[1], 4), "rms_shifted": best[0], "n_points": best[2]}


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
    from harness.run.measure import centred_moving_average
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


def peak(t, v, window=PEAK_WINDOW) -> tuple:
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
        if nm == "none" or key not in series:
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
        if nm == "none" or key not in series:
            continue
        ds = expdata.load(nm)
        col = expdata.series_column(ds, s.get("column") or s["name"])
        t_e, v_e = experiment_filtered(ds, col, window, True)
        filt = series.get(key + "_ma", series[key])
        e = series_error(series["t"], filt, t_e, v_e)
        raw = series_error(series["t"], series[key], t_e, v_e)
        p_sim, tp_sim = peak(series["t"], filt)
        p_exp, tp_exp = peak(t_e, v_e)
        e.update({"dataset": nm, "column": col, "unit": "Pa", "rms_raw": raw["rms"],
                  "filter": f"centred moving average, {window:g} s, both sides",
                  "peak_sim": p_sim, "t_peak_sim": tp_sim, "peak_exp": p_exp, "t_peak_exp": tp_exp,
                  "peak_ratio": p_sim / p_exp if p_exp else float("nan"),
                  "peak_dt": tp_sim - tp_exp})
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
    from harness.run.measure import measurement_hash
    m = (rec.get("observables") or {}).get("measurements") or {}
    return m.get("hash") == measurement_hash(case.data)


def score(rec: dict, case: Case) -> dict:
    """Every score of one record against the references its case names."""
    from harness.run.measure import measurement_config
    s = rec.get("series") or {}
    obs = rec.get("observables") or {}
    refs = named_references(case)
    g = math.sqrt(sum(x * x for x in case.data["physics"]["gravity"]))
    out = {"record": rec.get("id"), "impl": rec.get("impl", {}).get("name"),
           "threads": rec.get("impl", {}).get("threads"), "spacing": case.spacing,
           "t_end": (rec.get("steps") or 0) * case.dt, "references": refs}
    if "front" in refs and s.get("front_Z"):
        out["front"] = front_error(s, obs.get("front_Zmax", float("inf")), refs["front"])
    meas_ok = measurement_current(rec, case)
    out["measurements_current"] = meas_ok
    out["warnings"] = list((obs.get("measurements") or {}).get("warnings") or [])
    if meas_ok:
        if "column_height" in refs:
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
    return out


def print_score(sc: dict, show_points: bool = True) -> None:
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
    for name, e in (sc.get("sensors") or {}).items():
        print(f"sensor {name} vs {e['dataset']}:{e['column']} ({e['filter']}): RMS {e['rms']:.0f} Pa "
              f"(raw {e['rms_raw']:.0f}), max {e['max']:.0f} Pa; impact peak {e['peak_sim']:.0f} Pa at "
              f"{e['t_peak_sim']:.3f} s vs {e['peak_exp']:.0f} Pa at {e['t_peak_exp']:.3f} s "
              f"(ratio {e['peak_ratio']:.2f}, dt {e['peak_dt']:+.3f} s)")
    for w in sc.get("warnings") or []:
        print(f"warning: {w}")
    for name, e in (sc.get("probes") or {}).items():
        print(f"probe {name} (highest particle, legacy): RMS {e['rms_m']:.4f} m, max {e['max_m']:.4f} m "
              f"over {e['n_points']} outputs")
    if sc.get("measurements_current") is False and any(
            k in sc["references"] for k in ("column_height", "gauges", "sensors")):
        print("gauges / sensors / column height: not scored (the record's measurement definitions "
              "differ from the case's)")


# --------------------------------------------------------------------------- plots
STYLES = ["-", "--", "-.", ":"]
MARKERS = ["o", "s", "^", "v", "D", "x", "+", "*"]


def _line(ax, k: int, x, y, label: str, lw: float = 1.2):
    n = max(1, len(x) // 12)
    ax.plot(x, y, STYLES[k % len(STYLES)], marker=MARKERS[k % len(MARKERS)], markevery=(k % n, n),
            ms=3.5, lw=lw, label=label)


def _legend(ax, n: int) -> None:
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2 if n > 3 else 1,
              frameon=False)


def plot_front(series_by_label: dict, path: Path, title: str = "",
               reference: str = "martin_moyce_1952_n2eq2") -> Path:
    plt = pyplot()
    ds = expdata.load(reference)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    c = ds.all_columns
    srcs = list(dict.fromkeys(c["source"])) if "source" in c else [None]
    for i, src in enumerate(srcs):
        m = (c["source"] == src) if src is not None else slice(None)
        scored = src is None or src in (ds.spec.get("sources") or ())
        ax.plot(c["T"][m], c["Z"][m], ["o", "^", "s", "v"][i % 4], color="k" if scored else "0.45",
                mfc="none", ms=5 if scored else 4,
                label=f"{ds.label}" + (f": {src} ({'scored' if scored else 'not scored'})" if src else ""))
    for k, (label, s) in enumerate(series_by_label.items()):
        _line(ax, k, np.asarray(s["front_T"], float) * math.sqrt(ds.time_factor / 2.0), s["front_Z"], label)
    ax.set_xlabel("T = t √(g/a)" if ds.time_factor == 1.0 else "T = t √(2g/a)")
    ax.set_ylabel("Z = z / a")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    _legend(ax, len(series_by_label) + len(srcs))
    return save_figure(fig, path, dpi=100, bbox_inches="tight")


def plot_column_height(series_by_label: dict, path: Path, reference: str, title: str = "") -> Path:
    plt = pyplot()
    ds = expdata.load(reference)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.plot(ds.columns["tau"], ds.columns["H"], "ko", mfc="none", ms=5, label=ds.label)
    for k, (label, (tau, H)) in enumerate(series_by_label.items()):
        _line(ax, k, tau, H, label)
    ax.set_xlabel("τ = t √(g/a)")
    ax.set_ylabel("H = η / (n² a)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    _legend(ax, len(series_by_label) + 1)
    return save_figure(fig, path, dpi=100, bbox_inches="tight")


def plot_marin(runs: dict, case: Case, path: Path, what: str) -> Path:
    """runs: label -> series. what: 'gauges' or 'sensors'."""
    plt = pyplot()
    from harness.run.measure import measurement_config
    window = float(measurement_config(case)["filter_window"])
    items = case.data["observables"].get(what) or []
    n = len(items)
    ncol = 2
    nrow = (n + 1) // 2
    fig, axes = plt.subplots(nrow, ncol, figsize=(10, 2.3 * nrow + 0.8), sharex=True, squeeze=False)
    for i, it in enumerate(items):
        ax = axes[i // ncol][i % ncol]
        nm = it.get("reference", "none")
        if nm != "none":
            ds = expdata.load(nm)
            col = expdata.series_column(ds, it.get("column") or it["name"])
            t_e, v_e = experiment_filtered(ds, col, window if what == "sensors" else 0.0, what == "sensors")
            m = t_e <= 8.0
            ax.plot(t_e[m][::10], v_e[m][::10], "k.", ms=1.5,
                    label="experiment" + (f" ({window:g} s mov. avg.)" if what == "sensors" else ""))
        for k, (label, s) in enumerate(runs.items()):
            key = f"gauge_{it['name']}" if what == "gauges" else f"sensor_{it['name']}"
            if key not in s:
                continue
            if what == "sensors":
                ax.plot(s["t"], s[key], "-", lw=0.5, alpha=0.35, color=f"C{k}",
                        label=f"{label} raw" if i == 0 else None)
                ax.plot(s["t"], s[key + "_ma"], STYLES[k % 4], lw=1.1, color=f"C{k}",
                        label=f"{label} {window:g} s mov. avg." if i == 0 else None)
            else:
                ax.plot(s["t"], s[key], STYLES[k % 4], lw=1.1, color=f"C{k}",
                        label=label if i == 0 else None)
        ax.set_title(it["name"], fontsize=9)
        ax.set_ylabel("height [m]" if what == "gauges" else "p [Pa]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.set_xlim(0, 6.5)
    for j in range(n, nrow * ncol):
        axes[j // ncol][j % ncol].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    h, lab = axes[0][0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=min(3, len(lab)), fontsize=7, frameon=False)
    fig.suptitle(f"{case.name}: {'water height at H1-H4' if what == 'gauges' else 'pressure at P1-P8'}"
                 " against MARIN / SPHERIC Test 2", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.96))
    path.parent.mkdir(parents=True, exist_ok=True)
    save_png(fig, path, dpi=90)
    plt.close(fig)
    return path


def plot_record(rec: dict, case: Case, folder: Path, label: str | None = None) -> list:
    """The figures of one validation run (one per data set)."""
    s = rec["series"]
    impl = rec["impl"]["name"]
    label = label or f"{impl} {rec['impl']['threads']}T, l0={case.spacing:g} m"
    refs = named_references(case)
    out = []
    if "front" in refs:
        out.append(plot_front({label: s}, folder / f"{case.name}__{impl}__front.png",
                              title=f"{case.name}: water front, {impl}", reference=refs["front"]))
    if "column_height" in refs and "colh_m" in s and measurement_current(rec, case):
        ds = expdata.load(refs["column_height"])
        col = rec["observables"]["measurements"]["column"]
        g = math.sqrt(sum(x * x for x in case.data["physics"]["gravity"]))
        tau = np.asarray(s["t"]) * ds.time_scale(g, col["a"])
        out.append(plot_column_height({label: (tau, np.asarray(s["colh_m"]) / col["height"])},
                                      folder / f"{case.name}__{impl}__column_height.png",
                                      refs["column_height"], f"{case.name}: residual height, {impl}"))
    for what in ("gauges", "sensors"):
        if what in refs and measurement_current(rec, case):
            out.append(plot_marin({label: s}, case, folder / f"{case.name}__{impl}__{what}.png", what))
    return out
