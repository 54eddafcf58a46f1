"""Figure A1: the front resolution study, dam_break_2d and dam_break_3d at every spacing
recorded, against Martin & Moyce."""

from __future__ import annotations

from emps_bench.harness.core.present import no_data, pyplot, save_figure
from emps_bench.harness.report.common import DPI
from emps_bench.harness.report.context import Context, Part

CASES = ("dam_break_2d", "dam_break_3d")


def resolution_runs(ctx: Context, case: str) -> list:
    """[(row, record)] of the case's runs with a front curve (>= 100 steps), the longest per
    machine x spacing, coarsest first."""
    d = ctx.df
    sub = d[(d["case"] == case) & (~d["phase_timing"])] if not d.empty else d
    if sub.empty:
        return []
    sub = sub.sort_values(["steps", "date", "record_id"], ascending=False).drop_duplicates(
        ["machine_id", "spacing"])
    sub = sub.sort_values(["spacing", "machine_id"], ascending=[False, True], kind="stable")
    out = []
    for _, r in sub.iterrows():
        rec = ctx.by_id[r["record_id"]]
        if not rec.get("series", {}).get("front_T") or r["steps"] < 100:
            continue
        out.append((r, rec))
    return out


class FigureA1:
    order = 100
    writes = ("figureA1_resolution.png",)

    def build(self, ctx: Context) -> Part:
        from emps_bench.harness.case import expdata
        plt = pyplot()
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        mm = expdata.load("martin_moyce_1952_n2eq2")
        for ax, case in zip(axes, CASES):
            ax.plot(mm.columns["T"], mm.columns["Z"], "ko", mfc="none", label="Martin & Moyce")
            runs = resolution_runs(ctx, case)
            for r, rec in runs:
                s = rec["series"]
                ax.plot(s["front_T"], s["front_Z"], "-", lw=1,
                        label=f"l0={r['spacing']} m ({int(r['particles']):,} p., {r['impl']})")
            if not runs:
                no_data(ax, f"no {case} records with >= 100 steps (emps bench resolution)")
            ax.set_title(f"Figure A1: front resolution study, {case}", fontsize=10)
            ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
            ax.set_ylabel("Z")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6)
        png = save_figure(fig, ctx.out / "figureA1_resolution.png", dpi=DPI)
        return Part(["## Figure A1: front resolution study", "", "![](figureA1_resolution.png)", ""],
                    [png])
