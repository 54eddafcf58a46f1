"""Table 2: marin_obstacle_3d per spacing and machine, the serial CPU, parallel CPU and GPU
figures with their speed-ups, the paper's beside them; table2.csv (Figure 7 draws it)."""

from __future__ import annotations

from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import short_machine
from emps_bench.harness.report.common import DAGGER, SERIAL_PREF
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables

COLUMNS = ["machine_id", "cpu", "spacing", "particles", "paper_particles", "serial_impl",
           "serial_s", "serial_extrapolated", "serial_record", "parallel_impl",
           "parallel_threads", "parallel_s", "parallel_extrapolated", "parallel_record",
           "parallel_x", "gpu", "gpu_impl", "gpu_s", "gpu_extrapolated", "gpu_record", "gpu_x",
           "paper_serial_s", "paper_parallel_s", "paper_parallel_x", "paper_gpu_x"]

HEADERS = ["machine", "spacing [m]", "particles", "paper particles", "serial CPU [s]",
           "parallel CPU [s]", "speed-up", "GPU [s]", "speed-up",
           "paper: serial / parallel (6 cores) / speed-up / GPU"]


def table2_rows(ctx: Context) -> tuple:
    """(table2.csv rows, Markdown rows), once per report."""
    return ctx.memo("table2", lambda: _table2_rows(ctx))


def table2_frame(ctx: Context):
    import pandas as pd
    return pd.DataFrame(table2_rows(ctx)[0], columns=COLUMNS)


def _table2_rows(ctx: Context) -> tuple:
    d = ctx.marin_timed()
    rows, md_rows = [], []
    for mid in sorted(ctx.machines):
        sub = d[d["machine_id"] == mid] if not d.empty else d
        if sub.empty:
            continue
        b = tables.best(sub, ["impl", "threads", "precision", "spacing"], timing_group="table2")
        b = b[b["precision"] == "f64"]
        for sp in sorted(set(b["spacing"]), reverse=True):
            s = b[b["spacing"] == sp]
            ser = s[(s["device"] == "cpu") & (s["threads"] == 1)]
            ser = ser.assign(_r=ser["impl"].map(
                lambda n: SERIAL_PREF.index(n) if n in SERIAL_PREF else len(SERIAL_PREF)))
            ser = ser.sort_values(["_r", "record_id"], kind="stable")
            par = s[(s["device"] == "cpu") & (s["threads"] > 1)].sort_values(
                ["run_s", "record_id"], kind="stable")
            gpu = s[s["device"] == "gpu"].sort_values(["run_s", "record_id"], kind="stable")
            S = ser.iloc[0] if len(ser) else None
            P = par.iloc[0] if len(par) else None
            G = gpu.iloc[0] if len(gpu) else None
            paper = tables.PAPER_TABLE2.get(round(float(sp), 4), {})
            x = {"machine_id": mid, "cpu": ctx.machines[mid].get("cpu_model"),
                 "spacing": sp, "particles": int(s["particles"].iloc[0]),
                 "paper_particles": paper.get("particles"),
                 "serial_impl": S["impl"] if S is not None else None,
                 "serial_s": S["run_s"] if S is not None else None,
                 "serial_extrapolated": S["extrapolated"] if S is not None else None,
                 "serial_record": S["record_id"] if S is not None else None,
                 "parallel_impl": P["impl"] if P is not None else None,
                 "parallel_threads": P["threads"] if P is not None else None,
                 "parallel_s": P["run_s"] if P is not None else None,
                 "parallel_extrapolated": P["extrapolated"] if P is not None else None,
                 "parallel_record": P["record_id"] if P is not None else None,
                 "gpu": G["gpu"] if G is not None else None,
                 "gpu_impl": G["impl"] if G is not None else None,
                 "gpu_s": G["run_s"] if G is not None else None,
                 "gpu_extrapolated": G["extrapolated"] if G is not None else None,
                 "gpu_record": G["record_id"] if G is not None else None,
                 "paper_serial_s": paper.get("serial_s"), "paper_parallel_s": paper.get("parallel_s"),
                 "paper_parallel_x": paper.get("parallel_x"), "paper_gpu_x": paper.get("gpu_x")}
            x["parallel_x"] = x["serial_s"] / x["parallel_s"] if S is not None and P is not None else None
            x["gpu_x"] = x["serial_s"] / x["gpu_s"] if S is not None and G is not None else None
            rows.append(x)

            def cell(R, what):
                if R is None:
                    return "not run here"
                ext = DAGGER if R["extrapolated"] else ""
                th = f" {int(R['threads'])}T" if what == "par" else ""
                return (f"{fmt.fsec(R['run_s'])}{ext}{tables.fversion(R)} "
                        f"({R['impl']}{th}, `{R['record_id']}`)")
            md_rows.append([
                short_machine(tables.with_cores(ctx.machines[mid].get("cpu_model", "?"), ctx.machines[mid])), sp,
                f"{x['particles']:,}", f"{paper['particles']:,}" if paper else "-",
                cell(S, "ser"), cell(P, "par"), fmt.fnum(x["parallel_x"], "{:.2f}"),
                cell(G, "gpu") + (f" on {G['gpu']}" if G is not None else ""),
                fmt.fnum(x["gpu_x"], "{:.2f}"),
                (f"{paper['serial_s']:,.2f} / {paper['parallel_s']:,.2f} / x{paper['parallel_x']}"
                 f" / GPU x{paper['gpu_x']}") if paper else "-"])
    return rows, md_rows


class Table2:
    order = 40
    writes = ("table2.csv",)

    def build(self, ctx: Context) -> Part:
        md_rows = table2_rows(ctx)[1]
        files = [ctx.csv(table2_frame(ctx), "table2.csv")]
        return Part(["## Table 2: marin_obstacle_3d, 8 s (16,000 steps of 5e-4 s)", "",
                    fmt.md_table(md_rows, HEADERS) if md_rows else "_no current records_", "",
                    f"{DAGGER} extrapolated from the measured steps. Speed-ups are against the serial "
                    "CPU figure of the same machine (for the GPU: its host CPU, when one was run "
                    "there). The paper's GPU times are garbled in its table; its speed-ups are "
                    "given.", "", tables.VERSION_NOTE, ""], files)
