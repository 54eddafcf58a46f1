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
  figure8_scaling.png, figureA1_resolution.png, and the validation section's
  validation*.png / validation.csv / convergence.csv

README.md opens with a headline per machine (fastest CPU and GPU implementation, its 1 s
time and speed-up over the paper's, agreement, front error). reports/tradeoff.md and
reports/stability_*.md are written by `emps tradeoff` and `emps stability-map`, not here.

Every row names its machine (CPU model, or GPU name for GPU runs) and its
record id; extrapolated figures are marked with a dagger.
"""

from __future__ import annotations

from pathlib import Path

import impls
from harness.core import present as fmt
from harness.core.present import rel_path, short_machine
from harness.report.common import load_availability
from harness.report.figures import FiguresSection
from harness.report.headline import HeadlineSection
from harness.report.tables import TablesSection
from harness.store import rows as tables
from harness.store.results import read_records, results_dir


class Report(HeadlineSection, TablesSection, FiguresSection):
    """The report: the records read once, then each section (harness/report/tables.py,
    harness/report/figures.py, harness/report/validation.py) appends its Markdown and files."""

    def __init__(self, results: Path, out: Path, include_quick: bool = False):
        self.results, self.out = Path(results), Path(out)
        self.include_quick = include_quick
        self.read = read_records(self.results)
        recs = self.read.records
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

    def build(self) -> list[Path]:
        import pandas as pd
        self.out.mkdir(parents=True, exist_ok=True)
        self.md += ["# emps-bench report", "",
                    f"Generated by `emps report` from {len(self.records)} current records in "
                    f"`{rel_path(self.results)}/records/` ({len(self.stale)} stale records ignored: case hash "
                    f"differs from the current case files; {len(self.failed)} failed runs left out; "
                    + (f"{self.quick} quick-profile smoke runs included in the timing tables "
                       "(--include-quick)). " if self.include_quick else
                       f"{self.quick} quick-profile smoke runs left out of the timing tables and "
                       "figures; `emps report --include-quick` shows them). ")
                    + (f"{self.sampled} validation runs (`emps validate`, or sensors sampled between "
                       "outputs) are left out of the timing tables. " if self.sampled else "")
                    + f"{self.read.n_skipped} unreadable or invalid lines skipped"
                    + (f" ({', '.join(w for w, _ in self.read.skipped[:5])}"
                       + (", ..." if self.read.n_skipped > 5 else "") + ")" if self.read.skipped else "")
                    + f", {self.read.duplicates} duplicate record ids counted once. "
                    + "Every number names its machine and record id (`records.csv` maps an id to its "
                    "file and line).", "", "Machines:", ""]
        for mid, m in sorted(self.machines.items()):
            g = ", ".join(x["name"] for x in m.get("gpus") or []) or "no GPU"
            self.md.append(f"- `{mid}`: {m.get('cpu_model')}, {m.get('logical_cores')} logical cores; {g}")
        if not self.machines:
            self.md.append("- (none: no current records)")
        self.md.append("")
        head_at = len(self.md)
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
                        fmt.md_table([[r["case"], r["spacing"], r["impl"], short_machine(r["machine_title"]),
                                          f"{r['t_end_s']:.2f}", r["n_points"],
                                          fmt.fnum(r["rms_Z"], "{:.3f}"),
                                          fmt.fnum(r["max_Z"], "{:.3f}"), f"`{r['record_id']}`"]
                                         for _, r in rms.iterrows()],
                                        ["case", "l0 [m]", "impl", "machine", "t end [s]", "points",
                                         "RMS", "max", "record"]), ""]
        from harness.report.validation import section as validation_section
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
                        fmt.md_table([[r.get("id"), r.get("case", {}).get("name"),
                                          r.get("impl", {}).get("name"), r.get("case", {}).get("hash"),
                                          r.get("_source")] for r in self.stale[:50]],
                                        ["record", "case", "impl", "case hash", "file:line"]), ""]
        self.md[head_at:head_at] = self.headline()
        self.md += ["## Not rebuilt by `emps report`", "",
                    "Also under `reports/`, each written by its own study from the records: "
                    "`tradeoff.md` and its figures (`emps tradeoff --run ''` rebuilds them from the "
                    "records without running), `stability_<case>.md` and its figure (`emps "
                    "stability-map CASE` with the implementation and axes its header names: up-to-date "
                    "points are read from the records, not run again).", ""]
        p = self.out / "README.md"
        p.write_text("\n".join(self.md) + "\n")
        self.files.insert(0, p)
        return self.files


def cmd_report(args) -> int:
    rep = Report(Path(args.results) if args.results else results_dir(), Path(args.out),
                 include_quick=args.include_quick)
    files = rep.build()
    print(f"emps report: {len(rep.records)} current records ({len(rep.stale)} stale ignored, "
          f"{rep.read.n_skipped} bad lines skipped, {rep.read.duplicates} duplicates counted once) -> "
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
