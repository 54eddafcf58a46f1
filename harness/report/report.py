"""`emps report`: regenerate everything in reports/ from the records alone.

    emps report [--results results] [--out reports]

Reads the record shards results/records/**/*.jsonl and their archives *.jsonl.gz (and
results/availability/*.json, written by `emps bench`, for the "not run here: reason" rows),
drops stale records (case hash differing from the current case file's hash with the same
overrides) and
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

Each part of README.md is a section, one module of harness/report/sections/ listed in its
SECTIONS: the report reads the records once (harness/report/context.py), builds every
section in its `order` and joins their Markdown.
"""

from __future__ import annotations

import sys
from pathlib import Path

from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core.paths import check_outputs, write_output
from emps_bench.harness.report.context import Context
from emps_bench.harness.report.sections import SECTIONS
from emps_bench.harness.store.results import records_folder_problem, results_dir


class Report:
    """The records read once (self.ctx), then every section of SECTIONS in its order."""

    def __init__(self, results: Path, out: Path, include_quick: bool = False):
        self.ctx = Context(results, out, include_quick=include_quick)
        self.out = self.ctx.out
        self.read, self.records, self.stale = self.ctx.read, self.ctx.records, self.ctx.stale

    def build(self) -> list[Path]:
        check_outputs((self.out / "README.md", self.out), what="report output")
        md: list[str] = []
        files: list[Path] = []
        for section in sorted(SECTIONS, key=lambda s: s.order):
            part = section().build(self.ctx)
            md += part.markdown
            files += part.files
        p = write_output(self.out / "README.md", "\n".join(md) + "\n", root=self.out)
        return [p] + files


def cmd_report(args) -> int:
    results = Path(args.results) if args.results else results_dir()
    args.out = args.out or str(results.parent / "reports")      # beside the results folder
    problem = records_folder_problem(results)
    if problem:
        raise BadInput(f"emps report: {problem}; allowed: a results folder with a records/ "
                         "folder (emps run / emps bench write one)")
    check_outputs((Path(args.out) / "README.md", Path(args.out)), what="report output")
    rep = Report(results, Path(args.out), include_quick=args.include_quick)
    files = rep.build()
    if not rep.read.records:
        print(f"emps report: no records in {results / 'records'}: the report is empty",
              file=sys.stderr)
    print(f"emps report: {len(rep.records)} current records ({len(rep.stale)} stale ignored, "
          f"{rep.read.n_skipped} bad lines skipped, {rep.read.duplicates} duplicates counted once) -> "
          f"{len(files)} files in {args.out}/")
    for f in files:
        print(f"  {f}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="regenerate reports/ (tables, figures) from the records")
    p.add_argument("--results", default=None, help="results folder (default: $EMPS_RESULTS_DIR or results)")
    p.add_argument("--out", default=None,
                   help="output folder (default: reports/ beside the results folder)")
    p.add_argument("--include-quick", action="store_true",
                   help="time quick-profile (smoke) runs in the tables too; by default they are "
                        "counted but left out")
    p.set_defaults(func=cmd_report)
