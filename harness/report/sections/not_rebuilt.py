"""Where the other study reports under reports/ come from (not rebuilt by `emps report`)."""

from __future__ import annotations

from emps_bench.harness.report.context import Context, Part


class NotRebuilt:
    order = 150
    writes = ()

    def build(self, ctx: Context) -> Part:
        return Part(["## Not rebuilt by `emps report`", "",
                     "Also under `reports/`, each written by its own study from the records: "
                     "`tradeoff.md` and its figures (`emps tradeoff --run ''` rebuilds them from the "
                     "records without running), `stability_<case>.md` and its figure (`emps "
                     "stability-map CASE` with the implementation and axes its header names: up-to-date "
                     "points are read from the records, not run again).", ""])
