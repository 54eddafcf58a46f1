"""Figure 6: the water height at the MARIN gauges H2 and H4, one line per spacing (the longest,
newest run at it), against Kleefsman et al. 2005."""

from __future__ import annotations

from emps_bench.harness.core.present import no_data, pyplot, save_png, short_machine
from emps_bench.harness.report.common import DPI
from emps_bench.harness.report.context import Context, Part


class Figure6:
    order = 70
    writes = ("figure6_probes.png",)

    def build(self, ctx: Context) -> Part:
        from emps_bench.harness.case import expdata
        plt = pyplot()
        d = ctx.df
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
                rec = ctx.by_id[r["record_id"]]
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
        save_png(fig, ctx.out / "figure6_probes.png", dpi=DPI, bbox_inches="tight")
        pyplot().close(fig)
        return Part(["## Figure 6: water height at H2 and H4 (MARIN)", "", "![](figure6_probes.png)", ""],
                    [ctx.out / "figure6_probes.png"])
