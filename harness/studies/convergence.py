"""Convergence study: one case at several spacings with the domain fixed in
metres, the observed order of convergence of each observable against the
finest run, Richardson extrapolation, and the gap between the extrapolated
method and the experiment.

    emps validate dam_break_2d --impl cpp --convergence 0.02,0.01,0.0075,0.005

Domain: the case's pads are given in spacings; the study converts them to
metres at the case's own spacing and back to spacings at each spacing of the
study, so every run has the same domain in metres (a pad in spacings would
shrink the domain as the spacing shrinks and lose splash to ghosts).

Arithmetic (on a common grid of the observable's dimensionless time, where
every run is defined, before the front reaches the far wall and no later than
the experiment's last point):
- e_i = RMS over the grid of (f_i - f_finest) for every coarser run i;
- the observed order p fits e_i = C (h_i^p - h_f^p) (f_h = f* + C h^p), by
  least squares in log e over p in (0, 8]; with three runs this is the classic
  three-grid order;
- Richardson extrapolation from the two finest runs:
  f* = f_f + (f_f - f_2) / ((h_2 / h_f)^p - 1), pointwise on the grid;
- resolution error of the finest run = RMS(f_f - f*); model error = RMS of f*
  against the experiment at the data points; and each run's RMS against the
  experiment, and its best time shift (a diagnostic, never applied).
An order outside [0.25, 4], a fit that misses a run by more than about 10 %
(log-residual > 0.1) or a three-grid order that does not exist means the runs
are not in the asymptotic range; the extrapolation is then made with an
assumed first order (p = 1) and flagged as such.
"""

from __future__ import annotations

import math

import numpy as np

P_RANGE = (0.25, 4.0)
FIT_TOL = 0.1        # log-residual of the order fit (about 10 % in e) for the asymptotic range


def observed_order(h: list, e: list, h_f: float) -> dict:
    """Fit e_i = C (h_i^p - h_f^p); h, e of the coarser runs."""
    h = np.asarray(h, float)
    e = np.asarray(e, float)
    ok = (e > 0) & np.isfinite(e) & (h > h_f)
    h, e = h[ok], e[ok]
    if len(h) < 2:
        return {"p": float("nan"), "C": float("nan"), "fit_rms_log": float("nan"), "n": int(len(h))}
    best = (float("inf"), float("nan"), float("nan"))
    for p in np.concatenate([np.linspace(0.02, 8.0, 800)]):
        base = h ** p - h_f ** p
        if np.any(base <= 0):
            continue
        lc = float(np.mean(np.log(e) - np.log(base)))
        r = float(np.sqrt(np.mean((np.log(e) - lc - np.log(base)) ** 2)))
        if r < best[0]:
            best = (r, float(p), math.exp(lc))
    # refine around the best p
    p0 = best[1]
    for p in np.linspace(max(0.005, p0 - 0.02), p0 + 0.02, 401):
        base = h ** p - h_f ** p
        if np.any(base <= 0):
            continue
        lc = float(np.mean(np.log(e) - np.log(base)))
        r = float(np.sqrt(np.mean((np.log(e) - lc - np.log(base)) ** 2)))
        if r < best[0]:
            best = (r, float(p), math.exp(lc))
    return {"p": best[1], "C": best[2], "fit_rms_log": best[0], "n": int(len(h))}


def richardson(f_f: np.ndarray, f_2: np.ndarray, h_f: float, h_2: float, p: float) -> np.ndarray:
    r = (h_2 / h_f) ** p
    return f_f + (f_f - f_2) / (r - 1.0)


def study(curves: list, exp_x: np.ndarray, exp_y: np.ndarray, n_grid: int = 200) -> dict:
    """curves: [(h, x, y)] (x: dimensionless time, increasing; y: the observable), any
    order; exp_x/exp_y: the experiment's points. Returns the table and the curves."""
    from emps_bench.harness.studies.validate import best_time_shift
    curves = sorted(curves, key=lambda c: -c[0])          # coarse -> fine
    exp_x, exp_y = np.asarray(exp_x, float), np.asarray(exp_y, float)
    lo = max(float(np.min(c[1])) for c in curves)
    hi = min(float(np.max(c[1])) for c in curves)
    if len(exp_x):                         # the range the experiment covers, no further
        hi = min(hi, float(np.max(exp_x)))
    x = np.linspace(lo, hi, n_grid)
    Y = [np.interp(x, np.asarray(c[1], float), np.asarray(c[2], float)) for c in curves]
    hs = [float(c[0]) for c in curves]
    h_f, Y_f = hs[-1], Y[-1]
    e = [float(np.sqrt(np.mean((y - Y_f) ** 2))) for y in Y[:-1]]
    fit = observed_order(hs[:-1], e, h_f)
    # three-grid orders from consecutive triples (constant or varying ratios)
    triples = []
    for i in range(len(hs) - 2):
        e12 = float(np.sqrt(np.mean((Y[i] - Y[i + 1]) ** 2)))
        e23 = float(np.sqrt(np.mean((Y[i + 1] - Y[i + 2]) ** 2)))
        triples.append({"h": hs[i:i + 3], "p": _triple_order(hs[i], hs[i + 1], hs[i + 2], e12, e23)})
    p = fit["p"]
    # asymptotic: an order in range that fits every coarser run (log-residual <= FIT_TOL) and
    # consecutive three-grid orders that exist
    asym = bool(math.isfinite(p) and P_RANGE[0] <= p <= P_RANGE[1] and fit["fit_rms_log"] <= FIT_TOL
                and all(math.isfinite(t["p"]) for t in triples))
    p_used = p if asym else 1.0          # outside the asymptotic range: first order, assumed
    ext = richardson(Y_f, Y[-2], h_f, hs[-2], p_used) if len(Y) >= 2 else None
    # successive differences: a converging sequence has them shrink like h^p
    succ = [{"h": [hs[i], hs[i + 1]], "rms_diff": float(np.sqrt(np.mean((Y[i] - Y[i + 1]) ** 2))),
             "mean_diff": float(np.mean(Y[i + 1] - Y[i]))} for i in range(len(hs) - 1)]
    m = (exp_x >= lo) & (exp_x <= hi)

    def vs_exp(y):
        if not m.any():
            return float("nan"), float("nan")
        d = np.interp(exp_x[m], x, y) - exp_y[m]
        return float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))

    rows = []
    for k, (h, y) in enumerate(zip(hs, Y)):
        r, mx = vs_exp(y)
        ts = best_time_shift(x, y, exp_x[m], exp_y[m])
        rows.append({"h": h, "rms_vs_exp": r, "max_vs_exp": mx,
                     "rms_vs_finest": (e[k] if k < len(e) else 0.0),
                     "time_shift": ts["shift"], "rms_shifted": ts["rms_shifted"]})
    out = {"grid": [lo, hi], "n_exp_points": int(m.sum()), "order": fit, "triples": triples,
           "rows": rows, "x": x.tolist(), "curves": {str(h): y.tolist() for h, y in zip(hs, Y)},
           "asymptotic": asym, "successive": succ}
    if ext is not None:
        r, mx = vs_exp(ext)
        ts = best_time_shift(x, ext, exp_x[m], exp_y[m])
        out["extrapolated"] = {"rms_vs_exp": r, "max_vs_exp": mx, "curve": ext.tolist(),
                               "p_used": p_used, "p_assumed": not asym,
                               "finest_resolution_error": float(np.sqrt(np.mean((Y_f - ext) ** 2))),
                               "time_shift": ts["shift"], "rms_shifted": ts["rms_shifted"]}
    return out


def _triple_order(h1, h2, h3, e12, e23) -> float:
    """p with e12 / e23 = (h1^p - h2^p) / (h2^p - h3^p) (e_ij = ||f_i - f_j||)."""
    if not (e12 > 0 and e23 > 0):
        return float("nan")
    target = math.log(e12 / e23)
    best = (float("inf"), float("nan"))
    for p in np.linspace(0.01, 8.0, 3200):
        a, b = h1 ** p - h2 ** p, h2 ** p - h3 ** p
        if a <= 0 or b <= 0:
            continue
        d = abs(math.log(a / b) - target)
        if d < best[0]:
            best = (d, float(p))
    return best[1] if best[0] < 0.05 else float("nan")


def fixed_pad_overrides(case, spacing: float) -> dict:
    """Overrides that run `case` at `spacing` with its domain fixed in metres."""
    d = case.data["geometry"]["domain"]
    l0 = case.spacing
    dim = case.dim
    out = {"geometry.spacing": spacing}
    for key in ("pad_min", "pad_max"):
        pads = d.get(key, [0.0] * dim)
        out[f"geometry.domain.{key}"] = [round(p * l0 / spacing, 9) for p in pads]
    return out
