"""The side-by-side benchmark table of dam_break_3d per machine (ratios, parallel efficiency,
Amdahl P), and the same table for every other case run by a side-by-side plan (`emps bench
table1 --case FILE`: a user's case, e.g. examples/user_case/); comparison.csv."""

from __future__ import annotations

from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import short_machine
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables


# the plans whose records make a side-by-side table (harness/plan: their run groups)
SIDE_BY_SIDE = ("default", "classic", "table1", "table1-busy")


class Comparison:
    order = 30
    writes = ("comparison.csv",)

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        parts: list = []
        lines = self._tables(ctx, ctx.dam3d(), parts)
        t = ctx.timed
        others = sorted(set(t.loc[t["group"].isin(SIDE_BY_SIDE) & (t["case"] != "dam_break_3d"),
                                  "case"])) if not t.empty else []
        for name in others:
            sub = t[(t["case"] == name) & t["group"].isin(SIDE_BY_SIDE)]
            got = self._tables(ctx, sub, parts, level="####")
            if got:
                lines += [f"### {name} (side by side)", ""] + got
        df = pd.concat(parts) if parts else pd.DataFrame(columns=["machine"])
        files = [ctx.csv(df, "comparison.csv")]
        out = ["## Side by side (emps bench default / classic / table1): dam_break_3d and other cases", "",
                    "Amdahl P (phases) = 1 − the neighbour-build share of the 1-thread phase times "
                    "(the serial part in the paper-style codes). " + tables.HORIZON_NOTE + " "
                    + tables.VERSION_NOTE, ""]
        out += lines or ["_no current records_", ""]
        return Part(out, files)

    @staticmethod
    def _tables(ctx: Context, d, parts: list, level: str = "###") -> list:
        """One side-by-side table per machine of the records `d` (one case)."""
        lines: list = []
        for mid in sorted(ctx.machines):
            sub = d[d["machine_id"] == mid] if not d.empty else d
            if sub.empty:
                continue
            cmp = tables.comparison(sub)
            if cmp.empty:
                continue
            cmp.insert(0, "machine", cmp.pop("machine"))
            if "case" not in cmp.columns:
                cmp.insert(1, "case", sub["case"].iloc[0])
            parts.append(cmp)
            rows, headers = tables.comparison_rows(cmp)
            m = ctx.machines[mid]
            host = ((f", {m['host_name']}" if m.get("host_name") else "") + f", host `{m['host_id']}`"
                    if m.get("host_id") else "")
            lines += [f"{level} {short_machine(m.get('cpu_model', '?'))} "
                      f"({m.get('logical_cores')} cores, machine `{m.get('machine_id')}`{host})", "",
                      fmt.md_table(rows, headers), ""]
            rt = tables.ratios(cmp)
            if rt:
                lines += ["; ".join(f"{k}: {v:.0%}" if "efficiency" in k else f"{k}: {v:.2f}"
                                    for k, v in rt.items()), ""]
        return lines
