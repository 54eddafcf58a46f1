"""What every report section reads: the records read once (current, stale, failed), their
table frame, the timed subset, the machines, the availability files; and the pieces several
sections share (the CSV writer, the "not run here" reasons, the dam-break and MARIN
selections, the front error of one run). A section is a class with an `order` and a
`build(ctx) -> Part` (harness/report/sections/)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from emps_bench import impls
from emps_bench.harness.core.present import write_csv
from emps_bench.harness.report.common import load_availability
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store.machine import where
from emps_bench.harness.store.results import read_records


@dataclass
class Part:
    """A section's output: its Markdown lines (joined by newlines into README.md, in the
    sections' order) and the files it wrote."""
    markdown: list = field(default_factory=list)
    files: list = field(default_factory=list)


def sampled_between_outputs(r: dict) -> bool:
    """A run that sampled pressure sensors between outputs inside its timed repeat (stopping
    every few steps for the harness): a validation run, not a benchmark. A run that sampled
    them in an untimed measurement pass (timings.measurement_pass_s) is timed as any other."""
    if (r.get("timings") or {}).get("measurement_pass_s") is not None:
        return False
    m = (r.get("observables") or {}).get("measurements") or {}
    every = m.get("sampled_every_steps", m.get("sample_every"))
    st = (r.get("series") or {}).get("step") or []
    out_every = (st[1] - st[0]) if len(st) > 1 else 10 ** 9
    return bool(every) and every < out_every


class Context:
    """The records of one `emps report`, read once."""

    def __init__(self, results: Path, out: Path, include_quick: bool = False):
        self.results, self.out = Path(results), Path(out)
        self.include_quick = include_quick
        self.read = read_records(self.results)
        cur, stale = tables.split_current(self.read.records)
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
        # outputs) are not benchmarks: no timing
        sampled = {r["id"] for r in self.records if sampled_between_outputs(r)
                   or (r.get("tags") or {}).get("bench") in ("validation", "convergence")}
        self.sampled = len(sampled)
        if sampled and not self.timed.empty:
            self.timed = self.timed[~self.timed["record_id"].isin(sampled)]
        self.avail = load_availability(self.results)
        self.machines: dict = {}
        for r in self.records:
            m = r.get("machine", {})
            self.machines.setdefault(where(m), m)
        self._memo: dict = {}

    def memo(self, key: str, make: Callable):
        """make() once per report: what two sections share (e.g. Table 2's frame, which
        Figure 7 draws) is computed by whichever asks first."""
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def csv(self, df, name: str, float_format: str = "%.8g") -> Path:
        return write_csv(df, self.out / name, root=self.out, index=False, float_format=float_format)

    def not_run(self, mid: str, present: set) -> list[tuple[str, str]]:
        """(implementation, reason) for every registered implementation without a row on
        machine `mid`."""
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

    def dam3d(self):
        """The timed dam_break_3d records of the case as in its file."""
        d = self.timed
        if d.empty:
            return d
        return d[(d["case"] == "dam_break_3d") & d["case_hash"].eq(
            tables.current_hash("dam_break_3d", {}))]

    def marin_timed(self):
        """The MARIN records Table 2 and its GPU sub-table time: no phase-timed runs, no
        weak-scaling points."""
        d = self.timed
        if d.empty:
            return d
        return d[(d["case"] == "marin_obstacle_3d") & (~d["phase_timing"]) & (d["group"] != "weak")]

    def dam3d_by_machine(self) -> dict:
        """machine -> (comparison, its dam_break_3d records, [(impl, not-run reason)]), for
        every machine: what Table 1 shows and the headline sums up."""
        def make():
            import pandas as pd
            d = self.dam3d()
            out = {}
            for mid in sorted(self.machines):
                sub = d[d["machine_id"] == mid] if not d.empty else d
                cmp = tables.comparison(sub) if not sub.empty else pd.DataFrame()
                present = set(cmp["impl"]) if not cmp.empty else set()
                out[mid] = (cmp, sub, self.not_run(mid, present))
            return out
        return self.memo("dam3d_by_machine", make)

    def front_rms(self, rec: dict, r) -> dict:
        """One run's front error against Martin & Moyce (a front_rms.csv row)."""
        from emps_bench.harness.studies.validate import front_error
        zmax = rec.get("observables", {}).get("front_Zmax", float("inf"))
        e = front_error(rec["series"], zmax)
        return {"record_id": rec["id"], "machine": r["machine"], "machine_title": r["machine_title"],
                "case": rec["case"]["name"],
                "spacing": rec["case"]["spacing"], "impl": r["impl"], "threads": r["threads"],
                "t_end_s": rec["steps"] * rec["case"]["dt"], "n_points": e["n_points"],
                "rms_Z": e["rms"], "max_Z": e["max"], "mean_Z": e.get("mean")}
