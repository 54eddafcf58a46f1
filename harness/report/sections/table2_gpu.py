"""Table 2's GPU sub-table: every GPU implementation of the MARIN case per card and spacing,
each tuned variant's speed-up over its paper-style twin on the same card; table2_gpu.csv."""

from __future__ import annotations

from emps_bench import impls
from emps_bench.harness.core import present as fmt
from emps_bench.harness.report.common import DAGGER
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables

# tuned GPU variant -> the paper-style one it is measured against (registry twins)
PAPER_STYLE = {n: s.twin for n, s in impls.REGISTRY.items() if s.device == "gpu" and s.twin}


class Table2GPU:
    order = 50
    writes = ("table2_gpu.csv",)

    def build(self, ctx: Context) -> Part:
        """Every GPU implementation of the MARIN case, per card and spacing, with each tuned
        variant's speed-up over its paper-style twin measured on the same card (the
        tuned/paper ratio; Table 2 itself shows only the fastest GPU figure)."""
        import pandas as pd
        d = ctx.marin_timed()
        d = d[d["device"] == "gpu"] if not d.empty else d
        cols = ["machine_id", "gpu", "spacing", "particles", "impl", "precision", "steps",
                "steps_full", "extrapolated", "ms_per_step", "ms_p25", "ms_p75",
                "ns_per_particle_step", "run_s", "record_id", "paper_style_impl",
                "x_paper_style", "paper_style_record"]
        rows, md_rows = [], []
        for mid in sorted(ctx.machines):
            sub = d[d["machine_id"] == mid] if not d.empty else d
            if sub.empty:
                continue
            b = tables.best(sub, ["impl", "precision", "spacing"], timing_group="table2")
            b = b[b["precision"] == "f64"]
            for sp in sorted(set(b["spacing"]), reverse=True):
                s = b[b["spacing"] == sp].sort_values(["ms_per_step", "record_id"], kind="stable")
                by = {r["impl"]: r for _, r in s.iterrows()}
                for _, r in s.iterrows():
                    x = {c: r[c] for c in cols if c in r.index}
                    ref = by.get(PAPER_STYLE.get(r["impl"]))
                    x["paper_style_impl"] = ref["impl"] if ref is not None else None
                    x["x_paper_style"] = (ref["ms_per_step"] / r["ms_per_step"]
                                          if ref is not None and r["ms_per_step"] else None)
                    x["paper_style_record"] = ref["record_id"] if ref is not None else None
                    rows.append(x)
                    md_rows.append([
                        r["gpu"], sp, f"{int(r['particles']):,}", r["impl"],
                        f"{int(r['steps'])}/{int(r['steps_full'])}",
                        f"{fmt.fnum(r['ms_per_step'], '{:.2f}')}{tables.fversion(r)} "
                        f"({fmt.fnum(r['ms_p25'], '{:.2f}')}–{fmt.fnum(r['ms_p75'], '{:.2f}')})",
                        fmt.fnum(r["ns_per_particle_step"], "{:.1f}"),
                        fmt.fsec(r["run_s"]) + (DAGGER if r["extrapolated"] else ""),
                        (f"x{x['x_paper_style']:.1f} vs {ref['impl']} (`{ref['record_id']}`)"
                         if ref is not None else "-"),
                        f"`{r['record_id']}`"])
        files = [ctx.csv(pd.DataFrame(rows, columns=cols), "table2_gpu.csv")]
        headers = ["card", "spacing [m]", "particles", "implementation", "steps",
                   "ms/step (p25–p75)", "ns/particle-step", "8 s run [s]", "tuned / paper-style",
                   "record"]
        return Part(["### Table 2, every GPU implementation", "",
                    fmt.md_table(md_rows, headers) if md_rows else "_no current GPU records_", "",
                    "float64. tuned / paper-style = ms/step of the paper-style twin "
                    f"({', '.join(f'{v} for {k}' for k, v in PAPER_STYLE.items())}) over this "
                    f"one's, both measured on the same card. {DAGGER} extrapolated from the "
                    f"measured steps. {tables.VERSION_NOTE}", ""], files)
