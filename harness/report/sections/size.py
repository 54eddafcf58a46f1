"""Cost against size (`emps bench size`): ns per particle-step and per fluid particle-step
of `cpp` and `openmp` from dam_break_3d to MARIN at 0.01 m, against the particle count, per
machine (harness.plan.size_table derives the rows from the records); size.csv and a log-log
figure, so the report shows whether the cost stays linear."""

from __future__ import annotations

from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import no_data, pyplot, save_figure, short_machine
from emps_bench.harness.plan.size_table import HEADERS, linearity, size_rows, table_rows
from emps_bench.harness.report.common import DPI
from emps_bench.harness.report.context import Context, Part

FIGURE = "size_cost.png"


class Size:
    order = 85
    writes = ("size.csv", FIGURE)

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        timed = set(ctx.timed["record_id"]) if not ctx.timed.empty else set()
        rows = size_rows([r for r in ctx.records if r.get("id") in timed])
        files = [ctx.csv(pd.DataFrame(rows, columns=list(rows[0]) if rows else ["impl"]),
                         "size.csv")]
        plt = pyplot()
        fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.2))
        drawn = 0
        groups: dict = {}
        for r in rows:
            groups.setdefault((r["host_id"], r["machine"], r["impl"], r["threads"]), []).append(r)
        for (_, cpu, name, thr), g in groups.items():
            g = sorted(g, key=lambda r: r["particles"])
            lab = f"{name} {thr}T ({short_machine(str(cpu))})"
            for ax, col in zip(axes, ("ns_per_particle_step", "ns_per_fluid_particle_step")):
                ok = [r for r in g if r[col]]
                if ok:
                    ax.plot([r["particles"] for r in ok], [r[col] for r in ok], "o-", label=lab)
            drawn += 1
        for ax, what in zip(axes, ("ns per particle-step (all particles)",
                                   "ns per fluid particle-step")):
            if not drawn:
                no_data(ax, "no records of `emps bench size`")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("particles")
            ax.set_ylabel(what)
            ax.grid(alpha=0.3, which="both")
            if drawn:
                ax.legend(fontsize=7)
        fig.suptitle("Cost against size: flat lines are linear cost")
        files.append(save_figure(fig, ctx.out / FIGURE, dpi=DPI))
        lines = ["## Cost against size (emps bench size)", "",
                 "The cost per step over one short horizon at each size, from dam_break_3d to "
                 "marin_obstacle_3d at 0.01 m (sizes the memory cannot hold are skipped by the "
                 "plan); ns per particle-step counts every particle (walls too), per fluid "
                 "particle-step the fluid only. Load: the 1-minute load average before the run.",
                 ""]
        if rows:
            lines += [fmt.md_table(table_rows(rows), HEADERS), ""]
            lin = linearity(rows)
            if lin:
                lines += ["; ".join(f"{n} {t}T largest / smallest size: {v:.2f}"
                                    for (_, n, t), v in lin.items()), ""]
        else:
            lines += ["_no current records_", ""]
        lines += [f"![]({FIGURE})", ""]
        return Part(lines, files)
