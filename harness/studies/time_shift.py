"""The best time shift of a simulated curve against data: a diagnostic of the scores,
never applied to them."""

from __future__ import annotations

import numpy as np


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
