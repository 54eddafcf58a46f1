"""The stale records the report ignored (case hash differing from the current case file's)."""

from __future__ import annotations

from emps_bench.harness.core import present as fmt
from emps_bench.harness.report.context import Context, Part


class Stale:
    order = 140
    writes = ()

    def build(self, ctx: Context) -> Part:
        if not ctx.stale:
            return Part()
        return Part(["## Stale records (ignored)", "",
                     fmt.md_table([[r.get("id"), r.get("case", {}).get("name"),
                                    r.get("impl", {}).get("name"), r.get("case", {}).get("hash"),
                                    r.get("_source")] for r in ctx.stale[:50]],
                                  ["record", "case", "impl", "case hash", "file:line"]), ""])
