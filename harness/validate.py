"""Validation against experiments, in dimensionless form.

Water front (dam break): Z = (x_front - x_wall) / L against T = t sqrt(2 g / L),
compared with Martin & Moyce (1952), n^2 = 2, at the table's T points, leaving
out points beyond the simulated time and those whose Z lies beyond the tank's
far wall (spec section 4). Water heights (MARIN): H2 and H4 against the
measurements, interpolated onto the simulated output times.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import expdata


def front_error(series: dict, Zmax: float) -> dict:
    ds = expdata.load("martin_moyce_1952_n2eq2")
    T_exp, Z_exp = ds.columns["T"], ds.columns["Z"]
    T_sim = np.asarray(series["front_T"], float)
    Z_sim = np.asarray(series["front_Z"], float)
    ok = np.isfinite(Z_sim)
    T_sim, Z_sim = T_sim[ok], Z_sim[ok]
    use = (T_exp <= T_sim.max() + 1e-12) & (Z_exp <= Zmax) & (T_exp > 0)
    if not use.any():
        return {"n_points": 0, "rms": float("nan"), "max": float("nan"), "points": []}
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
        "reference": ds.path.name,
    }


def probe_error(series: dict, probes: list) -> dict:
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


def plot_front(series_by_label: dict, path: Path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ds = expdata.load("martin_moyce_1952_n2eq2")
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ds.columns["T"], ds.columns["Z"], "ko", mfc="none", label="Martin & Moyce (1952), n$^2$=2")
    for label, s in series_by_label.items():
        ax.plot(s["front_T"], s["front_Z"], "-", label=label)
    ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
    ax.set_ylabel("Z = z / L")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
