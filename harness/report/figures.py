"""Report sections: Figures 4, 6, 7, 8 (scaling) and A1 (a mixin of harness.report.report.Report:
each method reads the Report's records, saves its figure and appends Markdown)."""

from __future__ import annotations

import numpy as np

import impls
from harness.core import present as fmt
from harness.core.present import no_data, pyplot, save_figure, save_png, short_machine
from harness.report.common import DPI
from harness.store import rows as tables


class FiguresSection:
    def figure4(self):
        from harness.case import expdata
        plt = pyplot()
        d = self._dam3d()
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        mm = expdata.load("martin_moyce_1952_n2eq2")
        ax.plot(mm.columns["T"], mm.columns["Z"], "ko", mfc="none", label="Martin & Moyce 1952, n²=2")
        rms_rows = []
        drawn = 0
        if not d.empty:
            d = d[~d["phase_timing"]]
            d = d.sort_values(["steps", "date", "record_id"], ascending=False).drop_duplicates(
                ["machine_id", "impl", "precision"])
            d = d.assign(_r=d["impl"].map(tables.impl_rank)).sort_values(
                ["_r", "machine_id", "record_id"], kind="stable")
            # one line per implementation family (their fronts agree; front_rms.csv and the
            # table below have every run): the family's longest run, its members named
            families: dict = {}
            for _, r in d.iterrows():
                rec = self.by_id[r["record_id"]]
                s = rec.get("series", {})
                if not s.get("front_T") or r["steps"] < 100:
                    continue
                rms_rows.append(self._front_rms(rec, r))
                fam = impls.get(r["impl"]).family if r["impl"] in impls.REGISTRY else r["impl"]
                f = families.setdefault(fam, {"best": None, "impls": [], "machines": set()})
                f["impls"].append(r["impl"])
                f["machines"].add(r["machine_id"])
                if f["best"] is None or r["steps"] > f["best"][0]["steps"]:
                    f["best"] = (r, rec)
            for fam, f in families.items():
                r, rec = f["best"]
                s = rec["series"]
                names = ", ".join(dict.fromkeys(f["impls"]))
                nm = len(f["machines"])
                ax.plot(s["front_T"], s["front_Z"], "-", lw=1.2,
                        label=f"{fam}: {names} (longest {r['steps'] * rec['case']['dt']:.2g} s, "
                              f"{nm} machine{'s' if nm > 1 else ''})")
                drawn += 1
        if not drawn:
            no_data(ax, "no dam_break_3d record with >= 100 steps")
        ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
        ax.set_ylabel("Z = (x_front − x_wall) / L")
        ax.set_title("Figure 4: dam_break_3d water front")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        self.files.append(save_figure(fig, self.out / "figure4_front.png", dpi=DPI))
        return rms_rows

    def _front_rms(self, rec, r) -> dict:
        from harness.studies.validate import front_error
        zmax = rec.get("observables", {}).get("front_Zmax", float("inf"))
        e = front_error(rec["series"], zmax)
        return {"record_id": rec["id"], "machine": r["machine"], "machine_title": r["machine_title"],
                "case": rec["case"]["name"],
                "spacing": rec["case"]["spacing"], "impl": r["impl"], "threads": r["threads"],
                "t_end_s": rec["steps"] * rec["case"]["dt"], "n_points": e["n_points"],
                "rms_Z": e["rms"], "max_Z": e["max"], "mean_Z": e.get("mean")}

    def figure6(self):
        from harness.case import expdata
        plt = pyplot()
        d = self.df
        d = d[(d["case"] == "marin_obstacle_3d") & (~d["phase_timing"])] if not d.empty else d
        ds = expdata.load("marin_kleefsman_2005")
        fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=True)
        drawn = 0
        # one line per spacing (the longest, newest run at it, over all machines): the runs of
        # one spacing agree, and a line per machine would bury the data under its legend
        sel = d.sort_values(["steps", "date", "record_id"], ascending=False).drop_duplicates(
            ["spacing"]).sort_values("spacing", ascending=False, kind="stable") \
            if not d.empty else d
        for k, (probe, col) in enumerate((("H2", "H2_m"), ("H4", "H4_m"))):
            ax = axes[k]
            ax.plot(ds.columns["t_s"], ds.columns[col], "k-", lw=0.6, alpha=0.6,
                    label="MARIN (Kleefsman et al. 2005)")
            for _, r in sel.iterrows():
                rec = self.by_id[r["record_id"]]
                s = rec.get("series", {})
                key = f"probe_{probe}"
                if key not in s or r["steps"] < 20:
                    continue
                ax.plot(s["t"], s[key], "-", lw=1.1,
                        label=f"{r['impl']} l0={r['spacing']} ({short_machine(r['machine'])})")
                drawn += k == 0
            ax.set_ylabel(f"{probe} water height [m]")
            ax.grid(alpha=0.3)
        if not drawn:
            no_data(axes[0], "no marin_obstacle_3d record with probe series")
        axes[1].set_xlabel("t [s]")
        axes[0].set_title("Figure 6: marin_obstacle_3d, water height at H2 and H4")
        # one legend for both panels (the same runs), below them, off the data
        h, lab = axes[0].get_legend_handles_labels()
        fig.tight_layout()
        fig.legend(h, lab, loc="upper center", bbox_to_anchor=(0.5, 0.0), fontsize=7,
                   ncol=2 if len(lab) > 6 else 1, frameon=False)
        save_png(fig, self.out / "figure6_probes.png", dpi=DPI, bbox_inches="tight")
        pyplot().close(fig)
        self.files.append(self.out / "figure6_probes.png")

    def figure7(self, t2):
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        pp = tables.PAPER_TABLE2
        ax.plot([v["particles"] for v in pp.values()], [v["parallel_x"] for v in pp.values()],
                "s--", color="0.5", mfc="none", label="paper: CPU 6 cores")
        ax.plot([v["particles"] for v in pp.values()], [v["gpu_x"] for v in pp.values()],
                "^--", color="0.3", mfc="none", label="paper: GPU RTX 3060 Ti")
        drawn = 0
        for mid, g in (t2.groupby("machine_id") if not t2.empty else []):
            g = g.sort_values("particles")
            name = short_machine(str(g["cpu"].iloc[0]))
            for what, mk in (("parallel", "o-"), ("gpu", "v-")):
                ok = g[f"{what}_x"].notna()
                if not ok.any():
                    continue
                lo, hi = self._speedup_err(g[ok], what)
                lab = (f"ours: CPU {int(g[ok]['parallel_threads'].iloc[0])} threads ({name})"
                       if what == "parallel" else f"ours: GPU {g[ok]['gpu'].iloc[0]} ({g[ok]['gpu_impl'].iloc[0]})")
                y = g[ok][f"{what}_x"].astype(float).values
                ax.errorbar(g[ok]["particles"], y, yerr=[np.maximum(y - lo, 0), np.maximum(hi - y, 0)],
                            fmt=mk, capsize=3, label=lab)
                drawn += 1
        if not drawn:
            no_data(ax, "no marin_obstacle_3d serial + parallel/GPU pair on one machine")
        ax.set_xscale("log")
        ax.set_xlabel("particles")
        ax.set_ylabel("speed-up over serial CPU")
        ax.set_title("Figure 7: speed-up against particle count (marin_obstacle_3d)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        self.files.append(save_figure(fig, self.out / "figure7_speedup.png", dpi=DPI))

    def _speedup_err(self, g, what):
        lo, hi = [], []
        for _, x in g.iterrows():
            S = self.df[self.df["record_id"] == x["serial_record"]].iloc[0]
            R = self.df[self.df["record_id"] == x[f"{what}_record"]].iloc[0]
            lo.append(S["ms_p25"] / R["ms_p75"] if R["ms_p75"] else np.nan)
            hi.append(S["ms_p75"] / R["ms_p25"] if R["ms_p25"] else np.nan)
        return np.array(lo, float), np.array(hi, float)

    def scaling(self):
        import pandas as pd
        plt = pyplot()
        d = self.timed
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
        rows = []
        md = []
        if not d.empty:
            strong_h, weak_pts = self._scaling_keys()
            st = d[(d["group"].eq("strong") | d["case_hash"].isin(strong_h)) & (~d["phase_timing"])]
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
            wk = d[~d["phase_timing"]].copy()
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
        self.files.append(save_figure(fig, self.out / "figure8_scaling.png", dpi=DPI))
        self._csv(pd.DataFrame(rows, columns=["kind", "machine", "impl", "case", "spacing", "particles",
                                              "threads", "ms_per_step", "ms_p25", "ms_p75", "speedup",
                                              "efficiency", "amdahl_P_fit", "gustafson_P_fit",
                                              "record_id"]), "scaling.csv")
        self.md += ["## Figure 8: strong and weak scaling", "", "![](figure8_scaling.png)", "",
                    "Error bars: speed-up from the p25/p75 per-step samples. P fitted by least "
                    "squares on 1/S (Amdahl) and on S (Gustafson).", ""]
        if md:
            self.md += [fmt.md_table(md, ["series", "machine", "points", "P fitted"]), ""]

    def _scaling_keys(self):
        """The strong-scaling case hashes and the weak-scaling (machine, case hash, threads)
        points of the bench plans (a plan's run may be satisfied by a record of another
        plan with the same key, e.g. default's 1T/NT runs, so the tags alone do not say)."""
        from harness.case.case import load_case
        from harness.plan.profiles import PROFILES, scaling_threads, weak_points
        strong, weak = set(), {}
        for prof, p in PROFILES.items():
            for case, ov in p["strong"]:
                strong.add(load_case(case, ov).hash)
            for mid, m in self.machines.items():
                for sp, t in weak_points(p, scaling_threads(m.get("logical_cores") or 1)):
                    h = load_case(p["weak_case"], {"geometry.spacing": sp}).hash
                    weak.setdefault((mid, h, t), f"weak-{prof}")
        return strong, weak

    def figureA1(self):
        from harness.case import expdata
        plt = pyplot()
        d = self.df
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        mm = expdata.load("martin_moyce_1952_n2eq2")
        rms = []
        for ax, case in zip(axes, ("dam_break_2d", "dam_break_3d")):
            ax.plot(mm.columns["T"], mm.columns["Z"], "ko", mfc="none", label="Martin & Moyce")
            sub = d[(d["case"] == case) & (~d["phase_timing"])] if not d.empty else d
            if not sub.empty:
                sub = sub.sort_values(["steps", "date", "record_id"], ascending=False).drop_duplicates(
                    ["machine_id", "spacing"])
                sub = sub.sort_values(["spacing", "machine_id"], ascending=[False, True], kind="stable")
            drawn = 0
            for _, r in (sub.iterrows() if not sub.empty else []):
                rec = self.by_id[r["record_id"]]
                s = rec.get("series", {})
                if not s.get("front_T") or r["steps"] < 100:
                    continue
                ax.plot(s["front_T"], s["front_Z"], "-", lw=1,
                        label=f"l0={r['spacing']} m ({int(r['particles']):,} p., {r['impl']})")
                rms.append(self._front_rms(rec, r))
                drawn += 1
            if not drawn:
                no_data(ax, f"no {case} records with >= 100 steps (emps bench resolution)")
            ax.set_title(f"Figure A1: front resolution study, {case}", fontsize=10)
            ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
            ax.set_ylabel("Z")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6)
        self.files.append(save_figure(fig, self.out / "figureA1_resolution.png", dpi=DPI))
        return rms

    # --- all -------------------------------------------------------------------
