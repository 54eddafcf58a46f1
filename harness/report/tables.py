"""Report sections: Table 1, the side-by-side comparison, Table 2 and its GPU table (a mixin
of harness.report.report.Report: each method reads the Report's records and appends Markdown)."""

from __future__ import annotations

import impls
from harness.core import present as fmt
from harness.core import reasons
from harness.core.present import short_machine
from harness.report.common import BASE, DAGGER, REF, SERIAL_PREF
from harness.store import rows as tables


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


class TablesSection:
    def _dam3d(self):
        d = self.timed
        if d.empty:
            return d
        return d[(d["case"] == "dam_break_3d") & d["case_hash"].eq(
            tables.current_hash("dam_break_3d", {}))]

    # --- Table 1 --------------------------------------------------------------
    def table1(self):
        import pandas as pd
        headers = ["machine", "implementation", "threads", "prec", "solver time 1 s [s] (spread)",
                   "ms/step median (p25–p75)", "ns/particle-step", f"x {BASE}", f"x {REF}",
                   "steps measured", "paper (i5-9400F / RTX 3060 Ti)", "paper x C++", "record"]
        d = self._dam3d()
        rows, md = [], []
        self.t1 = {}           # machine -> (comparison, its records, not run): the headline's
        for mid in sorted(self.machines):
            md_rows = []
            sub = d[d["machine_id"] == mid] if not d.empty else d
            cmp = tables.comparison(sub) if not sub.empty else pd.DataFrame()
            present = set(cmp["impl"]) if not cmp.empty else set()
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
            mname = short_machine(tables.with_cores(self.machines[mid].get("cpu_model", "?"), self.machines[mid]))
            g = self.machines[mid].get("gpus") or []
            if g:
                mname = f"{short_machine(g[0].get('name', 'GPU'))} (host {mname})"
            notrun = self._not_run(mid, present)
            for name, reason in notrun:
                rows.append({"machine": self.machines[mid].get("cpu_model"), "machine_id": mid,
                             "implementation": name, "status": "not run", "reason": reason})
            self.t1[mid] = (cmp, sub, notrun)
            if not md_rows and not notrun:
                continue
            md += [f"### {mname} (machine `{mid}`)", ""]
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
        self._csv(df, "table1.csv")
        self.md += ["## Table 1: dam_break_3d, 1 s (10,000 steps of 1e-4 s), 19,136 particles", "",
                    "One table per machine; why an implementation did not run is said once per "
                    "reason under its machine's table (`table1.csv` and "
                    "`results/availability/` have the full text).", ""]
        self.md += md or ["_no current records_", ""]
        self.md += [
                    f"{DAGGER} extrapolated: the per-step median of the measured steps times the "
                    "full 10,000 steps. Solver time spread: min–max over repeats (measured runs) or "
                    "p25–p75 of the per-step samples × steps (extrapolated). Speed-ups are against "
                    f"`{BASE}` (1 thread) and `{REF}` on the same machine; '-' where that one was "
                    "not run there. Paper: Zhao, Jiang & Mochizuki 2024, Table 1. "
                    f"`{BASE} (skin=0: 1.9x its time)` and the like: the same implementation with one "
                    "speed device switched off (solver options; `emps bench default --profile full` runs them), "
                    "and its time over the plain run's, over the same steps.", "",
                    tables.HORIZON_NOTE, "", tables.VERSION_NOTE, "", tables.UNSTABLE_NOTE, ""]
        return df

    def comparison(self):
        import pandas as pd
        d = self._dam3d()
        parts = []
        lines = []
        for mid in sorted(self.machines):
            sub = d[d["machine_id"] == mid] if not d.empty else d
            if sub.empty:
                continue
            cmp = tables.comparison(sub)
            if cmp.empty:
                continue
            cmp.insert(0, "machine", cmp.pop("machine"))
            parts.append(cmp)
            rows, headers = tables.comparison_rows(cmp)
            lines += [f"### {short_machine(self.machines[mid].get('cpu_model', '?'))} "
                      f"({self.machines[mid].get('logical_cores')} cores, machine `{mid}`)", "",
                      fmt.md_table(rows, headers), ""]
            rt = tables.ratios(cmp)
            if rt:
                lines += ["; ".join(f"{k}: {v:.0%}" if "efficiency" in k else f"{k}: {v:.2f}"
                                    for k, v in rt.items()), ""]
        df = pd.concat(parts) if parts else pd.DataFrame(columns=["machine"])
        self._csv(df, "comparison.csv")
        self.md += ["## Side by side (emps bench default / classic): dam_break_3d", "",
                    "Amdahl P (phases) = 1 − the neighbour-build share of the 1-thread phase times "
                    "(the serial part in the paper-style codes). " + tables.HORIZON_NOTE + " "
                    + tables.VERSION_NOTE, ""]
        self.md += lines or ["_no current records_", ""]

    # --- Table 2 --------------------------------------------------------------
    def _marin_timed(self):
        """The MARIN records Table 2 and its GPU sub-table time: no phase-timed runs, no
        weak-scaling points."""
        d = self.timed
        if d.empty:
            return d
        return d[(d["case"] == "marin_obstacle_3d") & (~d["phase_timing"]) & (d["group"] != "weak")]

    def table2(self):
        import pandas as pd
        d = self._marin_timed()
        rows, md_rows = [], []
        for mid in sorted(self.machines):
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
                x = {"machine_id": mid, "cpu": self.machines[mid].get("cpu_model"),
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
                    short_machine(tables.with_cores(self.machines[mid].get("cpu_model", "?"), self.machines[mid])), sp,
                    f"{x['particles']:,}", f"{paper['particles']:,}" if paper else "-",
                    cell(S, "ser"), cell(P, "par"), fmt.fnum(x["parallel_x"], "{:.2f}"),
                    cell(G, "gpu") + (f" on {G['gpu']}" if G is not None else ""),
                    fmt.fnum(x["gpu_x"], "{:.2f}"),
                    (f"{paper['serial_s']:,.2f} / {paper['parallel_s']:,.2f} / x{paper['parallel_x']}"
                     f" / GPU x{paper['gpu_x']}") if paper else "-"])
        cols = ["machine_id", "cpu", "spacing", "particles", "paper_particles", "serial_impl",
                "serial_s", "serial_extrapolated", "serial_record", "parallel_impl",
                "parallel_threads", "parallel_s", "parallel_extrapolated", "parallel_record",
                "parallel_x", "gpu", "gpu_impl", "gpu_s", "gpu_extrapolated", "gpu_record", "gpu_x",
                "paper_serial_s", "paper_parallel_s", "paper_parallel_x", "paper_gpu_x"]
        df = pd.DataFrame(rows, columns=cols)
        self._csv(df, "table2.csv")
        headers = ["machine", "spacing [m]", "particles", "paper particles", "serial CPU [s]",
                   "parallel CPU [s]", "speed-up", "GPU [s]", "speed-up",
                   "paper: serial / parallel (6 cores) / speed-up / GPU"]
        self.md += ["## Table 2: marin_obstacle_3d, 8 s (16,000 steps of 5e-4 s)", "",
                    fmt.md_table(md_rows, headers) if md_rows else "_no current records_", "",
                    f"{DAGGER} extrapolated from the measured steps. Speed-ups are against the serial "
                    "CPU figure of the same machine (for the GPU: its host CPU, when one was run "
                    "there). The paper's GPU times are garbled in its table; its speed-ups are "
                    "given.", "", tables.VERSION_NOTE, ""]
        return df

    # tuned GPU variant -> the paper-style one it is measured against (registry twins)
    PAPER_STYLE = {n: s.twin for n, s in impls.REGISTRY.items() if s.device == "gpu" and s.twin}

    def table2_gpu(self):
        """Every GPU implementation of the MARIN case, per card and spacing, with each tuned
        variant's speed-up over its paper-style twin measured on the same card (the
        tuned/paper ratio; Table 2 itself shows only the fastest GPU figure)."""
        import pandas as pd
        d = self._marin_timed()
        d = d[d["device"] == "gpu"] if not d.empty else d
        cols = ["machine_id", "gpu", "spacing", "particles", "impl", "precision", "steps",
                "steps_full", "extrapolated", "ms_per_step", "ms_p25", "ms_p75",
                "ns_per_particle_step", "run_s", "record_id", "paper_style_impl",
                "x_paper_style", "paper_style_record"]
        rows, md_rows = [], []
        for mid in sorted(self.machines):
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
                    ref = by.get(self.PAPER_STYLE.get(r["impl"]))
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
        self._csv(pd.DataFrame(rows, columns=cols), "table2_gpu.csv")
        headers = ["card", "spacing [m]", "particles", "implementation", "steps",
                   "ms/step (p25–p75)", "ns/particle-step", "8 s run [s]", "tuned / paper-style",
                   "record"]
        self.md += ["### Table 2, every GPU implementation", "",
                    fmt.md_table(md_rows, headers) if md_rows else "_no current GPU records_", "",
                    "float64. tuned / paper-style = ms/step of the paper-style twin "
                    f"({', '.join(f'{v} for {k}' for k, v in self.PAPER_STYLE.items())}) over this "
                    f"one's, both measured on the same card. {DAGGER} extrapolated from the "
                    f"measured steps. {tables.VERSION_NOTE}", ""]

    # --- figures -------------------------------------------------------------
