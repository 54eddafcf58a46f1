"""Impact metrics of a wall pressure sensor, defined as experiments report them: the
impact time as a threshold crossing, the impact peak within a window around the measured
impact (not the largest value of the whole record), and the plateau as the mean over a
stated window after the impact. Both sides are compared after the same filter (the
case's centred moving average, `observables.measurement.filter_window`) and after removing
the experiment's pre-impact baseline (harness/studies/validate.py does both).

- impact time: the first time the filtered pressure reaches IMPACT_FRACTION of the
  measured impact peak (the same threshold in Pa on both sides); NaN when the simulated
  pressure never reaches it inside the peak window.
- impact peak: the largest filtered pressure within PEAK_WINDOW of the measured impact
  time (PEAK_WINDOW[0] s before it to PEAK_WINDOW[1] s after it), with its time; the
  measured impact peak is first sought over the whole scored record, the measured
  impact time is the threshold crossing before that peak.
- plateau: the mean of the filtered pressure over PLATEAU_WINDOW (absolute times, s).

GOALS are the benchmark's targets for MARIN (peak within 30 %, its time within 0.05 s,
plateau within 20 %); they are reported, never asserted.
"""

from __future__ import annotations

import math

import numpy as np

IMPACT_FRACTION = 0.2               # the impact threshold, as a fraction of the measured peak
PEAK_WINDOW = (0.1, 0.25)           # s before / after the measured impact time
PLATEAU_WINDOW = (0.6, 1.2)         # s (absolute), the plateau's mean
GOALS = {"peak_ratio": 0.30, "peak_dt_s": 0.05, "plateau_ratio": 0.20}


def _first_crossing(t: np.ndarray, v: np.ndarray, level: float, t_from: float, t_to: float) -> float:
    """First time in [t_from, t_to] where v reaches `level` (linear interpolation between
    samples); NaN if it never does."""
    m = (t >= t_from) & (t <= t_to) & np.isfinite(v)
    idx = np.nonzero(m & (v >= level))[0]
    if not len(idx):
        return float("nan")
    k = int(idx[0])
    if k == 0 or not m[k - 1] or v[k - 1] >= level:
        return float(t[k])
    return float(t[k - 1] + (level - v[k - 1]) / (v[k] - v[k - 1]) * (t[k] - t[k - 1]))


def _max_in(t: np.ndarray, v: np.ndarray, lo: float, hi: float) -> tuple:
    m = (t >= lo) & (t <= hi) & np.isfinite(v)
    if not m.any():
        return float("nan"), float("nan")
    i = int(np.argmax(np.where(m, v, -np.inf)))
    return float(v[i]), float(t[i])


def _mean_in(t: np.ndarray, v: np.ndarray, lo: float, hi: float) -> float:
    m = (t >= lo) & (t <= hi) & np.isfinite(v)
    return float(np.mean(v[m])) if m.any() else float("nan")


def impact_metrics(t, v, t_exp, v_exp, t_range: tuple) -> dict:
    """The impact metrics of one filtered simulated series (t, v) against the filtered,
    baseline-removed experiment (t_exp, v_exp); t_range: the scored window of the record."""
    t, v = np.asarray(t, float), np.asarray(v, float)
    t_exp, v_exp = np.asarray(t_exp, float), np.asarray(v_exp, float)
    p_all, tp_all = _max_in(t_exp, v_exp, t_range[0], t_range[1])
    level = IMPACT_FRACTION * p_all
    ti_exp = _first_crossing(t_exp, v_exp, level, t_range[0], tp_all)
    lo, hi = ti_exp - PEAK_WINDOW[0], ti_exp + PEAK_WINDOW[1]
    p_exp, tp_exp = _max_in(t_exp, v_exp, lo, hi)
    p_sim, tp_sim = _max_in(t, v, lo, hi)
    ti_sim = _first_crossing(t, v, level, t_range[0], hi)
    pl_exp = _mean_in(t_exp, v_exp, *PLATEAU_WINDOW)
    pl_sim = _mean_in(t, v, *PLATEAU_WINDOW) if t.max(initial=-1.0) >= PLATEAU_WINDOW[1] else float("nan")

    def ratio(a, b):
        return a / b if b and math.isfinite(b) else float("nan")

    out = {"impact_threshold_Pa": level, "impact_fraction": IMPACT_FRACTION,
           "t_impact_exp": ti_exp, "t_impact_sim": ti_sim, "impact_dt": ti_sim - ti_exp,
           "peak_window_s": [lo, hi], "peak_sim": p_sim, "t_peak_sim": tp_sim,
           "peak_exp": p_exp, "t_peak_exp": tp_exp, "peak_ratio": ratio(p_sim, p_exp),
           "peak_dt": tp_sim - tp_exp,
           "plateau_window_s": list(PLATEAU_WINDOW), "plateau_sim": pl_sim, "plateau_exp": pl_exp,
           "plateau_ratio": ratio(pl_sim, pl_exp),
           "global_peak_sim": _max_in(t, v, t_range[0], t_range[1])[0], "global_peak_exp": p_all}
    out["goals"] = goal_check(out)
    return out


def goal_check(e: dict) -> dict:
    """Each goal: met (True / False), or None where the metric is undefined."""
    def within(x, tol):
        return None if not (isinstance(x, float) and math.isfinite(x)) else bool(abs(x) <= tol)
    return {"peak": within(e["peak_ratio"] - 1.0, GOALS["peak_ratio"]),
            "impact_time": within(e["impact_dt"], GOALS["peak_dt_s"]),
            "plateau": within(e["plateau_ratio"] - 1.0, GOALS["plateau_ratio"])}


def describe() -> str:
    """The definitions in one line (for the printed scores and the reports)."""
    return (f"impact time = first crossing of {IMPACT_FRACTION:.0%} of the measured peak; peak = "
            f"largest value from {PEAK_WINDOW[0]:g} s before to {PEAK_WINDOW[1]:g} s after the measured "
            f"impact; plateau = mean over {PLATEAU_WINDOW[0]:g}-{PLATEAU_WINDOW[1]:g} s")
