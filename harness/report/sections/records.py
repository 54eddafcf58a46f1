"""records.csv: every current record the report used (id, machine, file:line); no Markdown."""

from __future__ import annotations

from emps_bench.harness.report.context import Context, Part

COLUMNS = ["record_id", "source", "date", "machine_id", "machine", "impl", "threads",
           "precision", "case", "spacing", "particles", "steps", "steps_full",
           "extrapolated", "profile", "bench", "group", "impl_version"]


class Records:
    order = 130
    writes = ("records.csv",)

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        idx = ctx.df[COLUMNS] if not ctx.df.empty else pd.DataFrame(columns=["record_id"])
        return Part([], [ctx.csv(idx, "records.csv")])
