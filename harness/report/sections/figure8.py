"""Figure 8: strong and weak scaling (speed-up against threads, with the fitted Amdahl /
Gustafson P), the series table; scaling.csv."""

from __future__ import annotations

import numpy as np

from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import no_data, pyplot, save_figure, short_machine
from emps_bench.harness.report.common import DPI
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store.side_by_side import plain_mask


def scaling_keys(ctx: Context) -> tuple:
    """The strong-scaling case hashes and the weak-scaling (machine, case hash, threads)
    points of the bench plans (a plan's run may be satisfied by a record of another
    plan with the same key, e.g. default's 1T/NT runs, so the tags alone do not say)."""
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.plan.profiles import PROFILES, scaling_threads, weak_points
    strong, weak = set(), {}
    for prof, p in PROFILES.items():
        for case, ov in p["strong"]:
            strong.add(load_case(case, ov).hash)
        for mid, m in ctx.machines.items():
            for sp, t in weak_points(p, scaling_threads(m.get("logical_cores") or 1)):
                h = load_case(p["weak_case"], {"geometry.spacing": sp}).hash
                weak.setdefault((mid, h, t), f"weak-{prof}")
    return strong, weak


class Figure8:
    order = 90
    writes = ("figure8_scaling.png", "scaling.csv")

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        plt = pyplot()
        d = ctx.timed
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
        rows = []
        md = []
        if not d.empty:
            strong_h, weak_pts = scaling_keys(ctx)
            plain = plain_mask(d)
            st = d[(d["group"].eq("strong") | d["case_hash"].isin(strong_h)) & (~d["phase_timing"])
                   & plain]
            st = tables.best(st, ["machine_id", "impl", "case_hash", "threads", "precision"])
            for (mid, impl, h), g in st.groupby(["machine_id", "impl", "case_hash"]):
                g = g.sort_values("threads")
                one = g[g["threads"] == 1]
                if one.empty or g["threads"].nunique() < 2:
                    continue
                t1 = float(one["ms_per_step"].iloc[0])
                S = t1 / g["ms_per_step"].astype(float)
                lo = float(one["ms_p25"].iloc[0]) / g["ms_p75"].astype(float)
                hi = float(one["ms_p75"].iloc[0]) / g["ms_p25"].astype(float)
                P = tables.amdahl_fit(g["threads"], S)
                lab = f"{impl} ({short_machine(g['machine'].iloc[0])}, {int(g['particles'].iloc[0]):,} p.)"
                eb = a1.errorbar(g["threads"], S, yerr=[np.maximum(S - lo, 0), np.maximum(hi - S, 0)],
                                 fmt="o", capsize=3, label=lab + (f", P={P:.3f}" if P is not None else ""))
                if P is not None:
                    n = np.linspace(1, max(g["threads"].max(), 2), 50)
                    a1.plot(n, tables.amdahl(n, P), "-", color=eb[0].get_color(), lw=1)
                for (_, r), s in zip(g.iterrows(), S):
                    rows.append({"kind": "strong", "machine": r["machine"], "impl": impl,
                                 "case": r["case"], "spacing": r["spacing"], "particles": r["particles"],
                                 "threads": r["threads"], "ms_per_step": r["ms_per_step"],
                                 "ms_p25": r["ms_p25"], "ms_p75": r["ms_p75"], "speedup": s,
                                 "efficiency": s / r["threads"], "amdahl_P_fit": P,
                                 "record_id": r["record_id"]})
                md.append([f"strong: {impl}, {g['case'].iloc[0]} ({int(g['particles'].iloc[0]):,} p.)",
                           short_machine(g["machine_title"].iloc[0]),
                           ", ".join(f"{int(t)}T {s:.2f}x" for t, s in zip(g["threads"], S)),
                           fmt.fnum(P, "{:.3f}")])
            wk = d[~d["phase_timing"] & plain].copy()
            wk["_series"] = [weak_pts.get((r["machine_id"], r["case_hash"], r["threads"]))
                             or ("weak" if r["group"] == "weak" else None) for _, r in wk.iterrows()]
            wk = wk[wk["_series"].notna()]
            wk = tables.best(wk, ["machine_id", "impl", "case_hash", "threads", "precision"])
            for (mid, impl, _ser), g in wk.groupby(["machine_id", "impl", "_series"]):
                g = g.sort_values("threads")
                one = g[g["threads"] == 1]
                if one.empty or g["threads"].nunique() < 2:
                    continue
                ns1 = float(one["ns_per_particle_step"].iloc[0])
                S = ns1 / g["ns_per_particle_step"].astype(float)
                # scaled speed-up: throughput (particle-steps per second) over the 1-thread base
                P = tables.gustafson_fit(g["threads"], S)
                eb = a2.plot(g["threads"], S, "o", label=f"{impl} ({short_machine(g['machine'].iloc[0])})"
                             + (f", P={P:.3f}" if P is not None else ""))
                if P is not None:
                    n = np.linspace(1, max(g["threads"].max(), 2), 50)
                    a2.plot(n, tables.gustafson(n, P), "-", color=eb[0].get_color(), lw=1)
                for (_, r), s in zip(g.iterrows(), S):
                    rows.append({"kind": "weak", "machine": r["machine"], "impl": impl, "case": r["case"],
                                 "spacing": r["spacing"], "particles": r["particles"],
                                 "threads": r["threads"], "ms_per_step": r["ms_per_step"],
                                 "ms_p25": r["ms_p25"], "ms_p75": r["ms_p75"], "speedup": s,
                                 "efficiency": s / r["threads"], "gustafson_P_fit": P,
                                 "record_id": r["record_id"]})
                md.append([f"weak: {impl}", short_machine(g["machine_title"].iloc[0]),
                           ", ".join(f"{int(t)}T {int(p):,} p. {s:.2f}x" for t, p, s in
                                     zip(g["threads"], g["particles"], S)),
                           fmt.fnum(P, "{:.3f}")])
        nmax = max([int(r["threads"]) for r in rows] or [16])
        n = np.linspace(1, max(nmax, 2), 50)
        a1.plot(n, tables.amdahl(n, tables.PAPER_AMDAHL_P), "--", color="0.5",
                label=f"paper: Amdahl P={tables.PAPER_AMDAHL_P} (Ryzen 9 7950X)")
        a1.plot(n, n, ":", color="0.7", label="ideal")
        a2.plot(n, tables.gustafson(n, tables.PAPER_AMDAHL_P), "--", color="0.5",
                label=f"Gustafson P={tables.PAPER_AMDAHL_P}")
        a2.plot(n, n, ":", color="0.7", label="ideal")
        for ax, t in ((a1, "strong scaling (fixed case)"), (a2, "weak scaling (particles ∝ threads)")):
            ax.set_xlabel("threads")
            ax.set_ylabel("speed-up" if ax is a1 else "scaled speed-up (throughput)")
            ax.set_title(f"Figure 8: {t}", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        if not any(r["kind"] == "strong" for r in rows):
            no_data(a1, "no strong-scaling records (emps bench scaling)")
        if not any(r["kind"] == "weak" for r in rows):
            no_data(a2, "no weak-scaling records (emps bench scaling)")
        files = [save_figure(fig, ctx.out / "figure8_scaling.png", dpi=DPI)]
        files.append(ctx.csv(pd.DataFrame(rows, columns=["kind", "machine", "impl", "case", "spacing", "particles",
                                              "threads", "ms_per_step", "ms_p25", "ms_p75", "speedup",
                                              "efficiency", "amdahl_P_fit", "gustafson_P_fit",
                                              "record_id"]), "scaling.csv"))
        out = ["## Figure 8: strong and weak scaling", "", "![](figure8_scaling.png)", "",
               "Error bars: speed-up from the p25/p75 per-step samples. P fitted by least "
               "squares on 1/S (Amdahl) and on S (Gustafson).", ""]
        if md:
            out += [fmt.md_table(md, ["series", "machine", "points", "P fitted"]), ""]
        return Part(out, files)
