"""Figure 7: the MARIN speed-up of the parallel CPU and GPU runs over the serial CPU run
against the particle count (Table 2's rows), beside the paper's."""

from __future__ import annotations

import numpy as np

from emps_bench.harness.core.present import no_data, pyplot, save_figure, short_machine
from emps_bench.harness.report.common import DPI
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.report.sections.table2 import table2_frame
from emps_bench.harness.store import rows as tables


def speedup_err(ctx: Context, g, what: str) -> tuple:
    """The speed-up's p25/p75 band from both runs' per-step samples."""
    lo, hi = [], []
    for _, x in g.iterrows():
        S = ctx.df[ctx.df["record_id"] == x["serial_record"]].iloc[0]
        R = ctx.df[ctx.df["record_id"] == x[f"{what}_record"]].iloc[0]
        lo.append(S["ms_p25"] / R["ms_p75"] if R["ms_p75"] else np.nan)
        hi.append(S["ms_p75"] / R["ms_p25"] if R["ms_p25"] else np.nan)
    return np.array(lo, float), np.array(hi, float)


class Figure7:
    order = 80
    writes = ("figure7_speedup.png",)

    def build(self, ctx: Context) -> Part:
        t2 = table2_frame(ctx)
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
                lo, hi = speedup_err(ctx, g[ok], what)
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
        png = save_figure(fig, ctx.out / "figure7_speedup.png", dpi=DPI)
        return Part(["## Figure 7: speed-up against particle count", "", "![](figure7_speedup.png)", "",
                     "Error bars from the p25/p75 per-step samples of both runs.", ""], [png])
