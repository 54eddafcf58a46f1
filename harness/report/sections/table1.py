"""Table 1: dam_break_3d over the paper's 1 s, one table per machine (every implementation
and solver-option variant, with the paper's figure beside it), and why the others did not run;
table1.csv."""

from __future__ import annotations

from emps_bench.harness.core import present as fmt
from emps_bench.harness.core import reasons
from emps_bench.harness.core.present import short_machine
from emps_bench.harness.report.common import BASE, DAGGER, REF
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables


def _table1_row(r, mid: str, implementation: str, **more) -> dict:
    """The table1.csv fields every row has, from a comparison()/devices() row."""
    return {"machine": r["machine"], "machine_id": mid, "implementation": implementation,
            "threads": r["threads"], "precision": r["precision"],
            "solver_s": r["run_s"], "solver_s_lo": r["run_s_lo"], "solver_s_hi": r["run_s_hi"],
            "ms_per_step": r["ms_per_step"], "ms_p25": r["ms_p25"], "ms_p75": r["ms_p75"],
            "ns_per_particle_step": r["ns_per_particle_step"],
            "speedup_vs_cpp": r["speedup_vs_cpp"], "cpp_horizon_differs": r["cpp_horizon_differs"],
            "extrapolated": r["extrapolated"], "steps_measured": r["steps"],
            "version_superseded": r["version_superseded"], "unstable": r.get("unstable"),
            "steps_full": r["steps_full"], "repeats": r["repeat"],
            "record_id": r["record_id"], "status": "run", "reason": None, **more}


class Table1:
    order = 20
    writes = ("table1.csv",)

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        headers = ["machine", "implementation", "threads", "prec", "solver time 1 s [s] (spread)",
                   "ms/step median (p25–p75)", "ns/particle-step", f"x {BASE}", f"x {REF}",
                   "steps measured", "paper (i5-9400F / RTX 3060 Ti)", "paper x C++", "record"]
        rows, md = [], []
        for mid, (cmp, sub, notrun) in ctx.dam3d_by_machine().items():
            md_rows = []
            for _, r in (cmp.iterrows() if not cmp.empty else []):
                lab = tables.paper_label(r["impl"], int(r["threads"]))
                ps = tables.PAPER_TABLE1.get(lab) if lab else None
                x = _table1_row(r, mid, r["impl"],
                                speedup_vs_python=r["speedup_vs_python"],
                                python_horizon_differs=r["python_horizon_differs"],
                                paper_row=lab, paper_solver_s=ps,
                                paper_speedup_vs_cpp=(tables.PAPER_TABLE1["C++"] / ps) if ps else None)
                rows.append(x)
                ext = DAGGER if r["extrapolated"] else ""
                md_rows.append([
                    short_machine(r["machine_title"]), r["impl"], int(r["threads"]), r["precision"],
                    f"{fmt.fsec(r['run_s'])}{ext} ({fmt.fsec(r['run_s_lo'])}–"
                    f"{fmt.fsec(r['run_s_hi'])})",
                    f"{fmt.fnum(r['ms_per_step'], '{:.2f}')}{tables.fversion(r)}{tables.funstable(r)} "
                    f"({fmt.fnum(r['ms_p25'], '{:.2f}')}–"
                    f"{fmt.fnum(r['ms_p75'], '{:.2f}')})",
                    fmt.fnum(r["ns_per_particle_step"], "{:,.0f}"),
                    tables.fratio(r, "speedup_vs_cpp", "cpp_horizon_differs", "{:.2f}"),
                    tables.fratio(r, "speedup_vs_python", "python_horizon_differs", "{:,.0f}"),
                    f"{r['steps']}/{r['steps_full']}",
                    f"{lab}: {ps:,.2f} s" if ps else "-",
                    fmt.fnum(x["paper_speedup_vs_cpp"], "{:.3g}"),
                    f"`{r['record_id']}`"])
            # a line per speed device: the same implementation with that device switched off
            for _, r in tables.devices(sub, cmp).iterrows() if not sub.empty else []:
                rows.append(_table1_row(r, mid, f"{r['impl']} ({r['options']})",
                                        device_off_slowdown=r["slowdown"]))
                ext = DAGGER if r["extrapolated"] else ""
                md_rows.append([
                    short_machine(r["machine_title"]), f"{r['impl']} ({r['options']}: "
                    f"{fmt.fnum(r['slowdown'], '{:.2f}')}x its time)", int(r["threads"]),
                    r["precision"], f"{fmt.fsec(r['run_s'])}{ext}",
                    f"{fmt.fnum(r['ms_per_step'], '{:.2f}')}{tables.fversion(r)}{tables.funstable(r)} "
                    f"({fmt.fnum(r['ms_p25'], '{:.2f}')}–"
                    f"{fmt.fnum(r['ms_p75'], '{:.2f}')})",
                    fmt.fnum(r["ns_per_particle_step"], "{:,.0f}"),
                    tables.fratio(r, "speedup_vs_cpp", "cpp_horizon_differs", "{:.2f}"),
                    "-", f"{r['steps']}/{r['steps_full']}", "-", "-", f"`{r['record_id']}`"])
            mname = short_machine(tables.with_cores(ctx.machines[mid].get("cpu_model", "?"), ctx.machines[mid]))
            g = ctx.machines[mid].get("gpus") or []
            if g:
                mname = f"{short_machine(g[0].get('name', 'GPU'))} (host {mname})"
            for name, reason in notrun:
                rows.append({"machine": ctx.machines[mid].get("cpu_model"), "machine_id": mid,
                             "implementation": name, "status": "not run", "reason": reason})
            if not md_rows and not notrun:
                continue
            m = ctx.machines[mid]
            host = ((f", {m['host_name']}" if m.get("host_name") else "", f", host `{m['host_id']}`")
                    if m.get("host_id") else ("", ""))
            md += [f"### {mname}{host[0]} (machine `{m.get('machine_id')}`{host[1]})", ""]
            if md_rows:
                md += [fmt.md_table(md_rows, headers), ""]
            # why the others did not run: once per reason, short (table1.csv has the full text)
            md += [f"- {line}" for line in reasons.lines(dict(notrun))] + ([""] if notrun else [])
        cols = ["machine", "machine_id", "implementation", "threads", "precision", "solver_s",
                "solver_s_lo", "solver_s_hi", "ms_per_step", "ms_p25", "ms_p75",
                "ns_per_particle_step", "speedup_vs_cpp", "speedup_vs_python",
                "cpp_horizon_differs", "python_horizon_differs", "extrapolated",
                "version_superseded", "unstable", "steps_measured", "steps_full", "repeats", "paper_row",
                "paper_solver_s", "paper_speedup_vs_cpp", "device_off_slowdown", "record_id",
                "status", "reason"]
        df = pd.DataFrame(rows, columns=cols)
        files = [ctx.csv(df, "table1.csv")]
        out = ["## Table 1: dam_break_3d, 1 s (10,000 steps of 1e-4 s), 19,136 particles", "",
               "One table per machine; why an implementation did not run is said once per "
               "reason under its machine's table (`table1.csv` and "
               "`results/availability/` have the full text).", ""]
        out += md or ["_no current records_", ""]
        out += [
                    f"{DAGGER} extrapolated: the per-step median of the measured steps times the "
                    "full 10,000 steps. Solver time spread: min–max over repeats (measured runs) or "
                    "p25–p75 of the per-step samples × steps (extrapolated). Speed-ups are against "
                    f"`{BASE}` (1 thread) and `{REF}` on the same machine; '-' where that one was "
                    "not run there. Paper: Zhao, Jiang & Mochizuki 2024, Table 1. "
                    f"`{BASE} (skin=0: 1.9x its time)` and the like: the same implementation with one "
                    "speed device switched off (solver options; `emps bench default --profile full` runs them), "
                    "and its time over the plain run's, over the same steps.", "",
                    tables.HORIZON_NOTE, "", tables.VERSION_NOTE, "", tables.UNSTABLE_NOTE, ""]
        return Part(out, files)
