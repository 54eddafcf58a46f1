"""The front error against Martin & Moyce of every run Figures 4 and A1 draw; front_rms.csv."""

from __future__ import annotations

from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import short_machine
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.report.sections.figure4 import front_runs
from emps_bench.harness.report.sections.figureA1 import CASES, resolution_runs

COLUMNS = ["record_id", "machine", "machine_title", "case", "spacing", "impl", "threads",
           "t_end_s", "n_points", "rms_Z", "max_Z", "mean_Z"]


class FrontRMS:
    order = 110
    writes = ("front_rms.csv",)

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        runs = front_runs(ctx) + [x for case in CASES for x in resolution_runs(ctx, case)]
        rms = pd.DataFrame([ctx.front_rms(rec, r) for r, rec in runs],
                           columns=COLUMNS).drop_duplicates("record_id")
        files = [ctx.csv(rms, "front_rms.csv")]
        if rms.empty:
            return Part([], files)
        return Part(["### Front against Martin & Moyce (RMS in Z)", "",
                     fmt.md_table([[r["case"], r["spacing"], r["impl"], short_machine(r["machine_title"]),
                                    f"{r['t_end_s']:.2f}", r["n_points"],
                                    fmt.fnum(r["rms_Z"], "{:.3f}"),
                                    fmt.fnum(r["max_Z"], "{:.3f}"), f"`{r['record_id']}`"]
                                   for _, r in rms.iterrows()],
                                  ["case", "l0 [m]", "impl", "machine", "t end [s]", "points",
                                   "RMS", "max", "record"]), ""], files)
