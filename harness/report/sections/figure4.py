"""Figure 4: the dam_break_3d water front against Martin & Moyce, one line per
implementation family (their fronts agree; front_rms.csv has every run)."""

from __future__ import annotations

from emps_bench import impls
from emps_bench.harness.core.present import no_data, pyplot, save_figure
from emps_bench.harness.report.common import DPI
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables


def front_runs(ctx: Context) -> list:
    """[(row, record)] of the dam_break_3d runs with a front curve (>= 100 steps), the longest
    per machine x implementation x precision, in the implementations' order."""
    d = ctx.dam3d()
    if d.empty:
        return []
    d = d[~d["phase_timing"]]
    d = d.sort_values(["steps", "date", "record_id"], ascending=False).drop_duplicates(
        ["machine_id", "impl", "precision"])
    d = d.assign(_r=d["impl"].map(tables.impl_rank)).sort_values(
        ["_r", "machine_id", "record_id"], kind="stable")
    out = []
    for _, r in d.iterrows():
        rec = ctx.by_id[r["record_id"]]
        if not rec.get("series", {}).get("front_T") or r["steps"] < 100:
            continue
        out.append((r, rec))
    return out


class Figure4:
    order = 60
    writes = ("figure4_front.png",)

    def build(self, ctx: Context) -> Part:
        from emps_bench.harness.case import expdata
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        mm = expdata.load("martin_moyce_1952_n2eq2")
        ax.plot(mm.columns["T"], mm.columns["Z"], "ko", mfc="none", label="Martin & Moyce 1952, n²=2")
        # one line per implementation family: the family's longest run, its members named
        families: dict = {}
        for r, rec in front_runs(ctx):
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
        if not families:
            no_data(ax, "no dam_break_3d record with >= 100 steps")
        ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
        ax.set_ylabel("Z = (x_front − x_wall) / L")
        ax.set_title("Figure 4: dam_break_3d water front")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        png = save_figure(fig, ctx.out / "figure4_front.png", dpi=DPI)
        return Part(["## Figure 4: water front, dam_break_3d", "", "![](figure4_front.png)", ""], [png])
