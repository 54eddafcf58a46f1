"""`emps report`: regenerate everything in reports/ from the records alone.

    emps report [--results results] [--out reports]

Reads results/records/*.jsonl (and results/availability/*.json, written by
`emps bench`, for the "not run here: reason" rows), drops stale records (case
hash differing from the current case file's hash with the same overrides) and
writes README.md (Markdown tables and figure captions), CSV tables and PNG
figures:

  table1.csv        dam_break_3d, 1 s: one row per machine x implementation/variant,
                    with the paper's column beside it
  table2.csv        marin_obstacle_3d per spacing: serial CPU, parallel CPU, GPU
  table2_gpu.csv    marin_obstacle_3d, every GPU implementation per card and spacing, with
                    each tuned variant's speed-up over its paper-style twin on that card
  comparison.csv    the side-by-side benchmark table (ratios, efficiency, Amdahl P)
  scaling.csv       strong and weak scaling points
  front_rms.csv     front error against Martin & Moyce per run
  records.csv       every current record used (id, machine, file:line)
  figure4_front.png, figure6_probes.png, figure7_speedup.png,
  figure8_scaling.png, figureA1_resolution.png

Every row names its machine (CPU model, or GPU name for GPU runs) and its
record id; extrapolated figures are marked with a dagger.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

import impls

from . import tables
from .results import load_records, results_dir

DPI = 90
DAGGER = "†"


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _short(machine: str) -> str:
    s = machine.replace("(R)", "").replace("(TM)", "").replace("CPU ", "").replace("Processor", "")
    s = s.replace("NVIDIA ", "").replace("  ", " ").replace(" ,", ",").replace(" )", ")").strip()
    return s if len(s) <= 40 else s[:39] + "…"


def _rel(p: Path) -> str:
    """A path relative to the working directory when under it (reports name no home folder)."""
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def load_availability(root: Path) -> dict:
    """machine_id -> {impl: {'ok', 'reason'}} from results/availability/*.json."""
    out = {}
    for p in sorted((root / "availability").glob("*.json")):
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        mid = d.get("machine", {}).get("machine_id")
        if mid:
            out.setdefault(mid, {}).update(d.get("impls", {}))
    return out


def _no_data(ax, text):
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9,
            color="0.4", wrap=True)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    return path


class Report:
    def __init__(self, results: Path, out: Path, include_quick: bool = False):
        self.results, self.out = Path(results), Path(out)
        self.include_quick = include_quick
        recs = load_records(self.results)
        cur, stale = tables.split_current(recs)
        self.stale = stale
        self.records = [r for r in cur if r.get("status") in ("ok", "unstable")]
        self.failed = [r for r in cur if r.get("status") not in ("ok", "unstable")]
        self.by_id = {r["id"]: r for r in self.records}
        self.df = tables.frame(self.records)
        # timing tables and figures use no quick-profile runs unless asked: those are smoke
        # runs (a few steps, one repeat, CI) whose per-step figures are not benchmarks
        self.quick = int((self.df["profile"] == "quick").sum()) if not self.df.empty else 0
        self.timed = self.df if (include_quick or self.df.empty) \
            else self.df[self.df["profile"] != "quick"]
        # validation runs (emps validate, or any run that sampled pressure sensors between
        # outputs, stopping every few steps for the harness) are not benchmarks: no timing
        def _between(r):
            m = (r.get("observables") or {}).get("measurements") or {}
            every = m.get("sampled_every_steps", m.get("sample_every"))
            st = (r.get("series") or {}).get("step") or []
            out_every = (st[1] - st[0]) if len(st) > 1 else 10 ** 9
            return bool(every) and every < out_every
        sampled = {r["id"] for r in self.records
                   if _between(r) or (r.get("tags") or {}).get("bench") in ("validation", "convergence")}
        self.sampled = len(sampled)
        if sampled and not self.timed.empty:
            self.timed = self.timed[~self.timed["record_id"].isin(sampled)]
        self.avail = load_availability(self.results)
        self.md: list[str] = []
        self.files: list[Path] = []
        self.machines = {}
        for r in self.records:
            m = r.get("machine", {})
            self.machines.setdefault(m.get("machine_id"), m)

    # --- helpers --------------------------------------------------------------
    def _csv(self, df, name: str) -> Path:
        p = self.out / name
        df.to_csv(p, index=False, float_format="%.8g")
        self.files.append(p)
        return p

    def _not_run(self, mid: str, present: set) -> list[tuple[str, str]]:
        av = self.avail.get(mid, {})
        out = []
        for name in impls.names():
            if name in present:
                continue
            a = av.get(name)
            if a is None:
                out.append((name, "not run here: no run recorded on this machine"))
            elif not a.get("ok"):
                out.append((name, f"not run here: {a.get('reason')}"))
            else:
                out.append((name, "not run here: available, no current record"))
        return out

    def _dam3d(self):
        d = self.timed
        if d.empty:
            return d
        return d[(d["case"] == "dam_break_3d") & d["case_hash"].eq(
            tables.current_hash("dam_break_3d", {}))]

    # --- Table 1 --------------------------------------------------------------
    def table1(self):
        import pandas as pd
        d = self._dam3d()
        rows, md_rows = [], []
        for mid in sorted(self.machines):
            sub = d[d["machine_id"] == mid] if not d.empty else d
            cmp = tables.comparison(sub) if not sub.empty else pd.DataFrame()
            present = set(cmp["impl"]) if not cmp.empty else set()
            for _, r in (cmp.iterrows() if not cmp.empty else []):
                lab = tables.paper_label(r["impl"], int(r["threads"]))
                ps = tables.PAPER_TABLE1.get(lab) if lab else None
                x = {"machine": r["machine"], "machine_id": mid, "implementation": r["impl"],
                     "threads": r["threads"], "precision": r["precision"],
                     "solver_s": r["run_s"], "solver_s_lo": r["run_s_lo"],
                     "solver_s_hi": r["run_s_hi"], "ms_per_step": r["ms_per_step"],
                     "ms_p25": r["ms_p25"], "ms_p75": r["ms_p75"],
                     "ns_per_particle_step": r["ns_per_particle_step"],
                     "speedup_vs_cpp": r["speedup_vs_cpp"],
                     "speedup_vs_python": r["speedup_vs_python"],
                     "cpp_horizon_differs": r["cpp_horizon_differs"],
                     "python_horizon_differs": r["python_horizon_differs"],
                     "extrapolated": r["extrapolated"], "steps_measured": r["steps"],
                     "version_superseded": r["version_superseded"],
                     "steps_full": r["steps_full"], "repeats": r["repeat"],
                     "paper_row": lab, "paper_solver_s": ps,
                     "paper_speedup_vs_cpp": (tables.PAPER_TABLE1["C++"] / ps) if ps else None,
                     "record_id": r["record_id"], "status": "run", "reason": None}
                rows.append(x)
                ext = DAGGER if r["extrapolated"] else ""
                md_rows.append([
                    _short(r["machine_title"]), r["impl"], int(r["threads"]), r["precision"],
                    f"{tables.fsec(r['run_s'])}{ext} ({tables.fsec(r['run_s_lo'])}–"
                    f"{tables.fsec(r['run_s_hi'])})",
                    f"{tables.fnum(r['ms_per_step'], '{:.2f}')}{tables.fversion(r)} "
                    f"({tables.fnum(r['ms_p25'], '{:.2f}')}–"
                    f"{tables.fnum(r['ms_p75'], '{:.2f}')})",
                    tables.fnum(r["ns_per_particle_step"], "{:,.0f}"),
                    tables.fratio(r, "speedup_vs_cpp", "cpp_horizon_differs", "{:.2f}"),
                    tables.fratio(r, "speedup_vs_python", "python_horizon_differs", "{:,.0f}"),
                    f"{r['steps']}/{r['steps_full']}",
                    f"{lab}: {ps:,.2f} s" if ps else "-",
                    tables.fnum(x["paper_speedup_vs_cpp"], "{:.3g}"),
                    f"`{r['record_id']}`"])
            mname = _short(tables.with_cores(self.machines[mid].get("cpu_model", "?"), self.machines[mid]))
            g = self.machines[mid].get("gpus") or []
            if g:
                mname = f"{_short(g[0].get('name', 'GPU'))} (host {mname})"
            by_reason: dict[str, list[str]] = {}
            for name, reason in self._not_run(mid, present):
                rows.append({"machine": self.machines[mid].get("cpu_model"), "machine_id": mid,
                             "implementation": name, "status": "not run", "reason": reason})
                by_reason.setdefault(reason, []).append(name)
            for reason, names in by_reason.items():   # one markdown row per reason
                md_rows.append([mname, ", ".join(names), "", "", reason, "", "", "", "", "", "", "", ""])
        cols = ["machine", "machine_id", "implementation", "threads", "precision", "solver_s",
                "solver_s_lo", "solver_s_hi", "ms_per_step", "ms_p25", "ms_p75",
                "ns_per_particle_step", "speedup_vs_cpp", "speedup_vs_python",
                "cpp_horizon_differs", "python_horizon_differs", "extrapolated",
                "version_superseded", "steps_measured", "steps_full", "repeats", "paper_row",
                "paper_solver_s", "paper_speedup_vs_cpp", "record_id", "status", "reason"]
        df = pd.DataFrame(rows, columns=cols)
        self._csv(df, "table1.csv")
        headers = ["machine", "implementation", "threads", "prec", "solver time 1 s [s] (spread)",
                   "ms/step median (p25–p75)", "ns/particle-step", "x cpp", "x python",
                   "steps measured", "paper (i5-9400F / RTX 3060 Ti)", "paper x C++", "record"]
        self.md += ["## Table 1: dam_break_3d, 1 s (10,000 steps of 1e-4 s), 19,136 particles", "",
                    tables.md_table(md_rows, headers) if md_rows else "_no current records_", "",
                    f"{DAGGER} extrapolated: the per-step median of the measured steps times the "
                    "full 10,000 steps. Solver time spread: min–max over repeats (measured runs) or "
                    "p25–p75 of the per-step samples × steps (extrapolated). Speed-ups are against "
                    "`cpp` (1 thread) and `python` on the same machine; '-' where that one was "
                    "not run there. Paper: Zhao, Jiang & Mochizuki 2024, Table 1.", "",
                    tables.HORIZON_NOTE, "", tables.VERSION_NOTE, ""]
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
            lines += [f"### {_short(self.machines[mid].get('cpu_model', '?'))} "
                      f"({self.machines[mid].get('logical_cores')} cores, machine `{mid}`)", "",
                      tables.md_table(rows, headers), ""]
            rt = tables.ratios(cmp)
            if rt:
                lines += ["; ".join(f"{k}: {v:.0%}" if "efficiency" in k else f"{k}: {v:.2f}"
                                    for k, v in rt.items()), ""]
        df = pd.concat(parts) if parts else pd.DataFrame(columns=["machine"])
        self._csv(df, "comparison.csv")
        self.md += ["## Side by side (emps bench default): dam_break_3d", "",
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
                    lambda n: ["cpp", "cpp-classic", "openmp", "numba", "taichi-cpu-tuned",
                               "taichi-cpu"].index(n) if n in ("cpp", "cpp-classic", "openmp", "numba",
                                                               "taichi-cpu-tuned", "taichi-cpu") else 9))
                ser = ser.sort_values("_r")
                par = s[(s["device"] == "cpu") & (s["threads"] > 1)].sort_values("run_s")
                gpu = s[s["device"] == "gpu"].sort_values("run_s")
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
                    return (f"{tables.fsec(R['run_s'])}{ext}{tables.fversion(R)} "
                            f"({R['impl']}{th}, `{R['record_id']}`)")
                md_rows.append([
                    _short(tables.with_cores(self.machines[mid].get("cpu_model", "?"), self.machines[mid])), sp,
                    f"{x['particles']:,}", f"{paper['particles']:,}" if paper else "-",
                    cell(S, "ser"), cell(P, "par"), tables.fnum(x["parallel_x"], "{:.2f}"),
                    cell(G, "gpu") + (f" on {G['gpu']}" if G is not None else ""),
                    tables.fnum(x["gpu_x"], "{:.2f}"),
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
                    tables.md_table(md_rows, headers) if md_rows else "_no current records_", "",
                    f"{DAGGER} extrapolated from the measured steps. Speed-ups are against the serial "
                    "CPU figure of the same machine (for the GPU: its host CPU, when one was run "
                    "there). The paper's GPU times are garbled in its table; its speed-ups are "
                    "given.", "", tables.VERSION_NOTE, ""]
        return df

    # tuned GPU variant -> the paper-style one it is measured against
    PAPER_STYLE = {"taichi-gpu-tuned": "taichi-gpu", "cuda": "cuda-classic"}

    def table2_gpu(self):
        """Every GPU implementation of the MARIN case, per card and spacing, with each tuned
        variant's speed-up over its paper-style twin measured on the same card (issue 4's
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
                s = b[b["spacing"] == sp].sort_values("ms_per_step")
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
                        f"{tables.fnum(r['ms_per_step'], '{:.2f}')}{tables.fversion(r)} "
                        f"({tables.fnum(r['ms_p25'], '{:.2f}')}–{tables.fnum(r['ms_p75'], '{:.2f}')})",
                        tables.fnum(r["ns_per_particle_step"], "{:.1f}"),
                        tables.fsec(r["run_s"]) + (DAGGER if r["extrapolated"] else ""),
                        (f"x{x['x_paper_style']:.1f} vs {ref['impl']} (`{ref['record_id']}`)"
                         if ref is not None else "-"),
                        f"`{r['record_id']}`"])
        self._csv(pd.DataFrame(rows, columns=cols), "table2_gpu.csv")
        headers = ["card", "spacing [m]", "particles", "implementation", "steps",
                   "ms/step (p25–p75)", "ns/particle-step", "8 s run [s]", "tuned / paper-style",
                   "record"]
        self.md += ["### Table 2, every GPU implementation", "",
                    tables.md_table(md_rows, headers) if md_rows else "_no current GPU records_", "",
                    "float64. tuned / paper-style = ms/step of the paper-style twin "
                    f"({', '.join(f'{v} for {k}' for k, v in self.PAPER_STYLE.items())}) over this "
                    f"one's, both measured on the same card. {DAGGER} extrapolated from the "
                    f"measured steps. {tables.VERSION_NOTE}", ""]

    # --- figures -------------------------------------------------------------
    def figure4(self):
        from . import expdata
        plt = _plt()
        d = self._dam3d()
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        mm = expdata.load("martin_moyce_1952_n2eq2")
        ax.plot(mm.columns["T"], mm.columns["Z"], "ko", mfc="none", label="Martin & Moyce 1952, n²=2")
        rms_rows = []
        drawn = 0
        if not d.empty:
            d = d[~d["phase_timing"]]
            d = d.sort_values(["steps", "date"], ascending=False).drop_duplicates(
                ["machine_id", "impl", "precision"])
            for _, r in d.sort_values("impl", key=lambda s: s.map(tables.impl_rank)).iterrows():
                rec = self.by_id[r["record_id"]]
                s = rec.get("series", {})
                if not s.get("front_T") or r["steps"] < 100:
                    continue
                ax.plot(s["front_T"], s["front_Z"], "-", lw=1.2,
                        label=f"{r['impl']} {int(r['threads'])}T, {r['steps'] * rec['case']['dt']:.2g} s "
                              f"({_short(r['machine'])})")
                drawn += 1
                rms_rows.append(self._front_rms(rec, r))
        if not drawn:
            _no_data(ax, "no dam_break_3d record with >= 100 steps")
        ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
        ax.set_ylabel("Z = (x_front − x_wall) / L")
        ax.set_title("Figure 4: dam_break_3d water front")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        self.files.append(_save(fig, self.out / "figure4_front.png"))
        return rms_rows

    def _front_rms(self, rec, r) -> dict:
        from .validate import front_error
        zmax = rec.get("observables", {}).get("front_Zmax", float("inf"))
        e = front_error(rec["series"], zmax)
        return {"record_id": rec["id"], "machine": r["machine"], "machine_title": r["machine_title"],
                "case": rec["case"]["name"],
                "spacing": rec["case"]["spacing"], "impl": r["impl"], "threads": r["threads"],
                "t_end_s": rec["steps"] * rec["case"]["dt"], "n_points": e["n_points"],
                "rms_Z": e["rms"], "max_Z": e["max"], "mean_Z": e.get("mean")}

    def figure6(self):
        from . import expdata
        plt = _plt()
        d = self.df
        d = d[(d["case"] == "marin_obstacle_3d") & (~d["phase_timing"])] if not d.empty else d
        ds = expdata.load("marin_kleefsman_2005")
        fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=True)
        drawn = 0
        sel = d.sort_values(["steps", "date"], ascending=False).drop_duplicates(
            ["machine_id", "spacing"]) if not d.empty else d
        for k, (probe, col) in enumerate((("H2", "H2_m"), ("H4", "H4_m"))):
            ax = axes[k]
            ax.plot(ds.columns["t_s"], ds.columns[col], "k-", lw=0.6, alpha=0.6,
                    label="MARIN (Kleefsman et al. 2005)")
            for _, r in sel.iterrows():
                rec = self.by_id[r["record_id"]]
                s = rec.get("series", {})
                key = f"probe_{probe}"
                if key not in s or r["steps"] < 20:
                    continue
                ax.plot(s["t"], s[key], "-", lw=1.1,
                        label=f"{r['impl']} l0={r['spacing']} ({_short(r['machine'])})")
                drawn += k == 0
            ax.set_ylabel(f"{probe} water height [m]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
        if not drawn:
            _no_data(axes[0], "no marin_obstacle_3d record with probe series")
        axes[1].set_xlabel("t [s]")
        axes[0].set_title("Figure 6: marin_obstacle_3d, water height at H2 and H4")
        self.files.append(_save(fig, self.out / "figure6_probes.png"))

    def figure7(self, t2):
        plt = _plt()
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        pp = tables.PAPER_TABLE2
        ax.plot([v["particles"] for v in pp.values()], [v["parallel_x"] for v in pp.values()],
                "s--", color="0.5", mfc="none", label="paper: CPU 6 cores")
        ax.plot([v["particles"] for v in pp.values()], [v["gpu_x"] for v in pp.values()],
                "^--", color="0.3", mfc="none", label="paper: GPU RTX 3060 Ti")
        drawn = 0
        for mid, g in (t2.groupby("machine_id") if not t2.empty else []):
            g = g.sort_values("particles")
            name = _short(str(g["cpu"].iloc[0]))
            for what, mk in (("parallel", "o-"), ("gpu", "v-")):
                ok = g[f"{what}_x"].notna()
                if not ok.any():
                    continue
                lo, hi = self._speedup_err(g[ok], what)
                lab = (f"ours: CPU {int(g[ok]['parallel_threads'].iloc[0])} threads ({name})"
                       if what == "parallel" else f"ours: GPU {g[ok]['gpu'].iloc[0]} ({g[ok]['gpu_impl'].iloc[0]})")
                y = g[ok][f"{what}_x"].astype(float).values
                ax.errorbar(g[ok]["particles"], y, yerr=[np.maximum(y - lo, 0), np.maximum(hi - y, 0)],
                            fmt=mk, capsize=3, label=lab)
                drawn += 1
        if not drawn:
            _no_data(ax, "no marin_obstacle_3d serial + parallel/GPU pair on one machine")
        ax.set_xscale("log")
        ax.set_xlabel("particles")
        ax.set_ylabel("speed-up over serial CPU")
        ax.set_title("Figure 7: speed-up against particle count (marin_obstacle_3d)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        self.files.append(_save(fig, self.out / "figure7_speedup.png"))

    def _speedup_err(self, g, what):
        lo, hi = [], []
        for _, x in g.iterrows():
            S = self.df[self.df["record_id"] == x["serial_record"]].iloc[0]
            R = self.df[self.df["record_id"] == x[f"{what}_record"]].iloc[0]
            lo.append(S["ms_p25"] / R["ms_p75"] if R["ms_p75"] else np.nan)
            hi.append(S["ms_p75"] / R["ms_p25"] if R["ms_p25"] else np.nan)
        return np.array(lo, float), np.array(hi, float)

    def scaling(self):
        import pandas as pd
        plt = _plt()
        d = self.timed
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
        rows = []
        md = []
        if not d.empty:
            strong_h, weak_pts = self._scaling_keys()
            st = d[(d["group"].eq("strong") | d["case_hash"].isin(strong_h)) & (~d["phase_timing"])]
            st = tables.best(st, ["machine_id", "impl", "case_hash", "threads", "precision"])
            for (mid, impl, h), g in st.groupby(["machine_id", "impl", "case_hash"]):
                g = g.sort_values("threads")
                one = g[g["threads"] == 1]
                if one.empty or g["threads"].nunique() < 2:
                    continue
                t1 = float(one["ms_per_step"].iloc[0])
                S = t1 / g["ms_per_step"].astype(float)
                lo = float(one["ms_p25"].iloc[0]) / g["ms_p75"].astype(float)
                hi = float(one["ms_p75"].iloc[0]) / g["ms_p25"].astype(float)
                P = tables.amdahl_fit(g["threads"], S)
                lab = f"{impl} ({_short(g['machine'].iloc[0])}, {int(g['particles'].iloc[0]):,} p.)"
                eb = a1.errorbar(g["threads"], S, yerr=[np.maximum(S - lo, 0), np.maximum(hi - S, 0)],
                                 fmt="o", capsize=3, label=lab + (f", P={P:.3f}" if P is not None else ""))
                if P is not None:
                    n = np.linspace(1, max(g["threads"].max(), 2), 50)
                    a1.plot(n, tables.amdahl(n, P), "-", color=eb[0].get_color(), lw=1)
                for (_, r), s in zip(g.iterrows(), S):
                    rows.append({"kind": "strong", "machine": r["machine"], "impl": impl,
                                 "case": r["case"], "spacing": r["spacing"], "particles": r["particles"],
                                 "threads": r["threads"], "ms_per_step": r["ms_per_step"],
                                 "ms_p25": r["ms_p25"], "ms_p75": r["ms_p75"], "speedup": s,
                                 "efficiency": s / r["threads"], "amdahl_P_fit": P,
                                 "record_id": r["record_id"]})
                md.append([f"strong: {impl}, {g['case'].iloc[0]} ({int(g['particles'].iloc[0]):,} p.)",
                           _short(g["machine_title"].iloc[0]),
                           ", ".join(f"{int(t)}T {s:.2f}x" for t, s in zip(g["threads"], S)),
                           tables.fnum(P, "{:.3f}")])
            wk = d[~d["phase_timing"]].copy()
            wk["_series"] = [weak_pts.get((r["machine_id"], r["case_hash"], r["threads"]))
                             or ("weak" if r["group"] == "weak" else None) for _, r in wk.iterrows()]
            wk = wk[wk["_series"].notna()]
            wk = tables.best(wk, ["machine_id", "impl", "case_hash", "threads", "precision"])
            for (mid, impl, _ser), g in wk.groupby(["machine_id", "impl", "_series"]):
                g = g.sort_values("threads")
                one = g[g["threads"] == 1]
                if one.empty or g["threads"].nunique() < 2:
                    continue
                ns1 = float(one["ns_per_particle_step"].iloc[0])
                S = ns1 / g["ns_per_particle_step"].astype(float)
                # scaled speed-up: throughput (particle-steps per second) over the 1-thread base
                P = tables.gustafson_fit(g["threads"], S)
                eb = a2.plot(g["threads"], S, "o", label=f"{impl} ({_short(g['machine'].iloc[0])})"
                             + (f", P={P:.3f}" if P is not None else ""))
                if P is not None:
                    n = np.linspace(1, max(g["threads"].max(), 2), 50)
                    a2.plot(n, tables.gustafson(n, P), "-", color=eb[0].get_color(), lw=1)
                for (_, r), s in zip(g.iterrows(), S):
                    rows.append({"kind": "weak", "machine": r["machine"], "impl": impl, "case": r["case"],
                                 "spacing": r["spacing"], "particles": r["particles"],
                                 "threads": r["threads"], "ms_per_step": r["ms_per_step"],
                                 "ms_p25": r["ms_p25"], "ms_p75": r["ms_p75"], "speedup": s,
                                 "efficiency": s / r["threads"], "gustafson_P_fit": P,
                                 "record_id": r["record_id"]})
                md.append([f"weak: {impl}", _short(g["machine_title"].iloc[0]),
                           ", ".join(f"{int(t)}T {int(p):,} p. {s:.2f}x" for t, p, s in
                                     zip(g["threads"], g["particles"], S)),
                           tables.fnum(P, "{:.3f}")])
        nmax = max([int(r["threads"]) for r in rows] or [16])
        n = np.linspace(1, max(nmax, 2), 50)
        a1.plot(n, tables.amdahl(n, tables.PAPER_AMDAHL_P), "--", color="0.5",
                label=f"paper: Amdahl P={tables.PAPER_AMDAHL_P} (Ryzen 9 7950X)")
        a1.plot(n, n, ":", color="0.7", label="ideal")
        a2.plot(n, tables.gustafson(n, tables.PAPER_AMDAHL_P), "--", color="0.5",
                label=f"Gustafson P={tables.PAPER_AMDAHL_P}")
        a2.plot(n, n, ":", color="0.7", label="ideal")
        for ax, t in ((a1, "strong scaling (fixed case)"), (a2, "weak scaling (particles ∝ threads)")):
            ax.set_xlabel("threads")
            ax.set_ylabel("speed-up" if ax is a1 else "scaled speed-up (throughput)")
            ax.set_title(f"Figure 8: {t}", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        if not any(r["kind"] == "strong" for r in rows):
            _no_data(a1, "no strong-scaling records (emps bench scaling)")
        if not any(r["kind"] == "weak" for r in rows):
            _no_data(a2, "no weak-scaling records (emps bench scaling)")
        self.files.append(_save(fig, self.out / "figure8_scaling.png"))
        self._csv(pd.DataFrame(rows, columns=["kind", "machine", "impl", "case", "spacing", "particles",
                                              "threads", "ms_per_step", "ms_p25", "ms_p75", "speedup",
                                              "efficiency", "amdahl_P_fit", "gustafson_P_fit",
                                              "record_id"]), "scaling.csv")
        self.md += ["## Figure 8: strong and weak scaling", "", "![](figure8_scaling.png)", "",
                    "Error bars: speed-up from the p25/p75 per-step samples. P fitted by least "
                    "squares on 1/S (Amdahl) and on S (Gustafson).", ""]
        if md:
            self.md += [tables.md_table(md, ["series", "machine", "points", "P fitted"]), ""]

    def _scaling_keys(self):
        """The strong-scaling case hashes and the weak-scaling (machine, case hash, threads)
        points of the bench plans (a plan's run may be satisfied by a record of another
        plan with the same key, e.g. default's 1T/NT runs, so the tags alone do not say)."""
        from . import bench
        from .case import load_case
        strong, weak = set(), {}
        for prof, p in bench.PROFILES.items():
            case, ov = p["strong"]
            strong.add(load_case(case, ov).hash)
            for mid, m in self.machines.items():
                ctx = bench.Ctx(name="scaling", profile=prof, p=p, impls=None, threads=None,
                                force=False, case=None, steps=None, repeat=None,
                                ncores=m.get("logical_cores") or 1)
                for sp, t in bench._weak_points(ctx, bench._scaling_threads(ctx)):
                    h = load_case(p["weak_case"], {"geometry.spacing": sp}).hash
                    weak.setdefault((mid, h, t), f"weak-{prof}")
        return strong, weak

    def figureA1(self):
        from . import expdata
        plt = _plt()
        d = self.df
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        mm = expdata.load("martin_moyce_1952_n2eq2")
        rms = []
        for ax, case in zip(axes, ("dam_break_2d", "dam_break_3d")):
            ax.plot(mm.columns["T"], mm.columns["Z"], "ko", mfc="none", label="Martin & Moyce")
            sub = d[(d["case"] == case) & (~d["phase_timing"])] if not d.empty else d
            if not sub.empty:
                sub = sub.sort_values(["steps", "date"], ascending=False).drop_duplicates(
                    ["machine_id", "spacing"])
                sub = sub.sort_values("spacing", ascending=False)
            drawn = 0
            for _, r in (sub.iterrows() if not sub.empty else []):
                rec = self.by_id[r["record_id"]]
                s = rec.get("series", {})
                if not s.get("front_T") or r["steps"] < 100:
                    continue
                ax.plot(s["front_T"], s["front_Z"], "-", lw=1,
                        label=f"l0={r['spacing']} m ({int(r['particles']):,} p., {r['impl']})")
                rms.append(self._front_rms(rec, r))
                drawn += 1
            if not drawn:
                _no_data(ax, f"no {case} records with >= 100 steps (emps bench resolution)")
            ax.set_title(f"Figure A1: front resolution study, {case}", fontsize=10)
            ax.set_xlabel(r"T = t $\sqrt{2g/L}$")
            ax.set_ylabel("Z")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6)
        self.files.append(_save(fig, self.out / "figureA1_resolution.png"))
        return rms

    # --- all -------------------------------------------------------------------
    def build(self) -> list[Path]:
        import pandas as pd
        self.out.mkdir(parents=True, exist_ok=True)
        self.md += ["# emps-bench report", "",
                    f"Generated by `emps report` from {len(self.records)} current records in "
                    f"`{_rel(self.results)}/records/` ({len(self.stale)} stale records ignored: case hash "
                    f"differs from the current case files; {len(self.failed)} failed runs left out; "
                    + (f"{self.quick} quick-profile smoke runs included in the timing tables "
                       "(--include-quick)). " if self.include_quick else
                       f"{self.quick} quick-profile smoke runs left out of the timing tables and "
                       "figures; `emps report --include-quick` shows them). ")
                    + (f"{self.sampled} validation runs (`emps validate`, or sensors sampled between "
                       "outputs) are left out of the timing tables. " if self.sampled else "")
                    + "Every number names its machine and record id (`records.csv` maps an id to its "
                    "file and line).", "", "Machines:", ""]
        for mid, m in sorted(self.machines.items()):
            g = ", ".join(x["name"] for x in m.get("gpus") or []) or "no GPU"
            self.md.append(f"- `{mid}`: {m.get('cpu_model')}, {m.get('logical_cores')} logical cores; {g}")
        if not self.machines:
            self.md.append("- (none: no current records)")
        self.md.append("")
        self.table1()
        self.comparison()
        t2 = self.table2()
        self.table2_gpu()
        rms4 = self.figure4()
        self.md += ["## Figure 4: water front, dam_break_3d", "", "![](figure4_front.png)", ""]
        self.figure6()
        self.md += ["## Figure 6: water height at H2 and H4 (MARIN)", "", "![](figure6_probes.png)", ""]
        self.figure7(t2)
        self.md += ["## Figure 7: speed-up against particle count", "", "![](figure7_speedup.png)", "",
                    "Error bars from the p25/p75 per-step samples of both runs.", ""]
        self.scaling()
        rmsA = self.figureA1()
        self.md += ["## Figure A1: front resolution study", "", "![](figureA1_resolution.png)", ""]
        rms = pd.DataFrame(rms4 + rmsA, columns=["record_id", "machine", "machine_title", "case",
                                                 "spacing", "impl",
                                                 "threads", "t_end_s", "n_points", "rms_Z", "max_Z",
                                                 "mean_Z"]).drop_duplicates("record_id")
        self._csv(rms, "front_rms.csv")
        if not rms.empty:
            self.md += ["### Front against Martin & Moyce (RMS in Z)", "",
                        tables.md_table([[r["case"], r["spacing"], r["impl"], _short(r["machine_title"]),
                                          f"{r['t_end_s']:.2f}", r["n_points"],
                                          tables.fnum(r["rms_Z"], "{:.3f}"),
                                          tables.fnum(r["max_Z"], "{:.3f}"), f"`{r['record_id']}`"]
                                         for _, r in rms.iterrows()],
                                        ["case", "l0 [m]", "impl", "machine", "t end [s]", "points",
                                         "RMS", "max", "record"]), ""]
        from .report_validation import section as validation_section
        vmd, vfiles = validation_section(self.records, self.out)
        self.md += vmd
        self.files += vfiles
        idx = self.df[["record_id", "source", "date", "machine_id", "machine", "impl", "threads",
                       "precision", "case", "spacing", "particles", "steps", "steps_full",
                       "extrapolated", "profile", "bench", "group", "impl_version"]] \
            if not self.df.empty else pd.DataFrame(columns=["record_id"])
        self._csv(idx, "records.csv")
        if self.stale:
            self.md += ["## Stale records (ignored)", "",
                        tables.md_table([[r.get("id"), r.get("case", {}).get("name"),
                                          r.get("impl", {}).get("name"), r.get("case", {}).get("hash"),
                                          r.get("_source")] for r in self.stale[:50]],
                                        ["record", "case", "impl", "case hash", "file:line"]), ""]
        p = self.out / "README.md"
        p.write_text("\n".join(self.md) + "\n")
        self.files.insert(0, p)
        return self.files


def cmd_report(args) -> int:
    rep = Report(Path(args.results) if args.results else results_dir(), Path(args.out),
                 include_quick=args.include_quick)
    files = rep.build()
    print(f"emps report: {len(rep.records)} current records ({len(rep.stale)} stale ignored) -> "
          f"{len(files)} files in {args.out}/")
    for f in files:
        print(f"  {f}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="regenerate reports/ (tables, figures) from the records")
    p.add_argument("--results", default=None, help="results folder (default: $EMPS_RESULTS_DIR or results)")
    p.add_argument("--out", default="reports", help="output folder")
    p.add_argument("--include-quick", action="store_true",
                   help="time quick-profile (smoke) runs in the tables too; by default they are "
                        "counted but left out")
    p.set_defaults(func=cmd_report)
