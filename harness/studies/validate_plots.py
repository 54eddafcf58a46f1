"""The validation figures of one run or several: front and residual column height against
Martin & Moyce, the MARIN gauges and sensors against the SPHERIC Test 2 record (experiment as
points or a thin line, runs as lines in STYLES x MARKERS)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import Case
from emps_bench.harness.core.present import pyplot, save_figure, save_png
from emps_bench.harness.studies.references import named_references
from emps_bench.harness.studies.validate import experiment_filtered, measurement_current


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
    from emps_bench.harness.run.measure import measurement_config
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
    try:
        save_png(fig, path, dpi=90)
    finally:
        plt.close(fig)
    return path


def plot_record(rec: dict, case: Case, folder: Path, label: str | None = None) -> list:
    """The figures of one validation run (one per data set)."""
    s = rec["series"]
    impl = rec["impl"]["name"]
    label = label or f"{impl} {rec['impl']['threads']}T, l0={case.spacing:g} m"
    refs = {k: v for k, v in named_references(case).items()
            if not any(expdata.is_file_reference(x) for x in (v if isinstance(v, list) else [v]))}
    out = plot_datasets({label: rec}, case, folder, impl)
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


def plot_datasets(recs_by_label: dict, case: Case, folder: Path, tag: str) -> list:
    """One figure per data-set file the case names: each scored column against the runs, in
    the data set's own units or scaling (harness/studies/dataset_scores.py)."""
    from emps_bench.harness.studies.dataset_scores import block_extents, file_items, sim_series
    items = file_items(case)
    if not items:
        return []
    plt = pyplot()
    blocks = block_extents(case)
    g = math.sqrt(sum(x * x for x in case.data["physics"]["gravity"]))
    rho = float(case.data["physics"]["fluid_density"])
    by_file: dict = {}
    for label, kind, name, path, col in items:
        by_file.setdefault(path, []).append((label, kind, name, col))
    out = []
    for path, its in by_file.items():
        ds = expdata.load(path)
        scales = ds.scale_lengths(blocks)
        n = len(its)
        ncol = 1 if n == 1 else 2
        nrow = -(-n // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(6.4 * ncol, 4.2 * nrow + 0.6), squeeze=False)
        for i, (label, kind, name, col) in enumerate(its):
            ax = axes[i // ncol][i % ncol]
            te, ve = ds.columns[ds.time_column], ds.columns[col]
            ax.plot(te, ve, "ko", mfc="none", ms=5, label=f"{ds.label} ({ds.path.name})")
            for k, (lab, rec) in enumerate(recs_by_label.items()):
                t, v = sim_series(rec, kind, name)
                if t is None:
                    continue
                _line(ax, k, ds.to_data_time(t, g, scales), ds.to_data_value(col, v, rho, g, scales), lab)
            ax.set_xlim(0, float(np.nanmax(te)) * 1.1 if len(te) else None)
            ax.set_xlabel(f"{ds.time_column} ({ds.unit_text(ds.time_column)})")
            ax.set_ylabel(f"{col} ({ds.unit_text(col)})")
            ax.set_title(f"{case.name}: {label}", fontsize=10)
            ax.grid(alpha=0.3)
            _legend(ax, len(recs_by_label) + 1)
        for j in range(n, nrow * ncol):
            axes[j // ncol][j % ncol].axis("off")
        stem = ds.path.name.replace(".csv.gz", "").replace(".csv", "")
        out.append(save_figure(fig, folder / f"{case.name}__{tag}__{stem}.png", dpi=100,
                               bbox_inches="tight"))
    return out
