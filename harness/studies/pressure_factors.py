"""The causes of a wall-pressure error, separated by controlled runs (`emps validate CASE
--impl NAME --factors`): the case as given is the baseline, and each level changes one
thing of it, so the level's change of the impact metrics (harness/studies/impact_metrics.py)
against the baseline's is that factor's effect.

Factors and their levels (l0 the case's spacing, dt its step, c its sound speed):
- resolution: l0 x 3/4 and l0 x 1/2, the domain fixed in metres (the convergence study's
  overrides); the trend with spacing says whether the error is the discretisation's;
- sensor kernel: the sensor's kernel support 1.5 and 4.0 spacings (default 2.6): the
  averaging of the EMPS pressure noise in space;
- time filter: the centred moving average 0.2x and 5x the case's window (both sides);
- sensor source: the same run read on the wall-face particles (recorded beside every
  sensor), the pressure the scheme's gradient applies between wall and fluid;
- sound speed and step: dt / 2 alone, and c x 2 with dt / 2 (the same acoustic Courant
  number): the weak compressibility;
- output pressure: `output_pressure = shepard` (the remedy option; the flow unchanged),
  at l0 and at the finest spacing;
- run-up: not a run of its own: the gauges of the resolution runs (the water height in front
  of the face, against the experiment and against the finer runs).

Each run is recorded with tags {"bench": "pressure-factors", "factor", "level"} and reused
while a current record exists (same case hash, implementation, threads, options and
measurement definitions); --force runs them again. The table is rebuilt from the records by
`factor_table` (the report's section and the command print the same rows)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from emps_bench.harness.case.case import load_case

BENCH = "pressure-factors"
SENSORS = ("P1", "P2", "P3", "P4")
GAUGES = ("H2", "H4")


@dataclass
class Level:
    factor: str
    level: str
    overrides: dict = field(default_factory=dict)   # case fields on top of the case's own
    options: dict = field(default_factory=dict)     # implementation options
    read: str = "fluid"                             # "wall_face": the baseline run, read there
    spacing: float | None = None                    # a resolution level's spacing


def levels(case) -> list:
    """The levels of the study for `case` (its sensors' case), the baseline first."""
    from emps_bench.harness.run.measure import measurement_config
    h, dt = case.spacing, case.dt
    c = float(case.data["physics"]["sound_speed"])
    mc = measurement_config(case)
    win, sup = float(mc["filter_window"]), float(mc["kernel_support"])
    out = [Level("baseline", f"the case (l0 {h:g} m, dt {dt:g} s, c {c:g} m/s, kernel {sup:g} l0, "
                             f"filter {win:g} s)")]
    for k in (0.75, 0.5):
        hk = round(h * k, 9)
        out.append(Level("resolution", f"l0 {hk:g} m", spacing=hk))
    for s in (1.5, 4.0):
        if s != sup:
            out.append(Level("sensor kernel", f"support {s:g} l0",
                             {"observables.measurement.kernel_support": s}))
    for f in (0.2, 5.0):
        out.append(Level("time filter", f"window {win * f:g} s",
                         {"observables.measurement.filter_window": round(win * f, 9)}))
    out.append(Level("sensor source", "wall-face particles (same run)", read="wall_face"))
    out.append(Level("sound speed and step", f"dt {dt / 2:g} s", {"run.dt": dt / 2}))
    out.append(Level("sound speed and step", f"c {2 * c:g} m/s, dt {dt / 2:g} s",
                     {"run.dt": dt / 2, "physics.sound_speed": 2 * c}))
    out.append(Level("output pressure", f"shepard, l0 {h:g} m", options={"output_pressure": "shepard"}))
    out.append(Level("output pressure", f"shepard, l0 {round(h * 0.5, 9):g} m",
                     options={"output_pressure": "shepard"}, spacing=round(h * 0.5, 9)))
    return out


def level_case(case, lv: Level):
    """The case of one level: the case's overrides, the level's, and a resolution level's
    fixed-domain spacing."""
    from emps_bench.harness.studies.convergence import fixed_pad_overrides
    ov = dict(case.overrides)
    if lv.spacing is not None:
        ov.update(fixed_pad_overrides(case, lv.spacing))
    ov.update(lv.overrides)
    return load_case(case.path, ov)


def run_levels(case, impl: str, threads: int, precision, force: bool, record: bool,
               progress: bool, extra: dict | None = None) -> list:
    """Runs (or reuses) every level; returns [(level, its case, its record)]. A failed run
    stops the study (its record is kept, classified)."""
    from emps_bench.harness.core.errors import RunFailed
    from emps_bench.harness.run.runner import RunConfig, run_case
    from emps_bench.harness.studies.references import check_references
    from emps_bench.harness.studies.current import current_record
    out, done = [], {}
    for lv in levels(case):
        ch = level_case(case, lv)
        opts = {**(extra or {}), **lv.options}
        key = run_key(ch, opts)
        if key in done:                         # the wall-face read: the baseline's run
            out.append((lv, ch, done[key]))
            continue
        check_references(ch)
        rec = None if force else current_record(ch, impl, threads, opts,
                                                precision or ch.data["run"]["precision"])
        if rec is not None:
            print(f"{lv.factor}: {lv.level}: current record {rec['id']} (not repeated; --force runs again)")
        else:
            print(f"{lv.factor}: {lv.level}: running {impl} ({threads} threads), {ch.n_steps} steps",
                  flush=True)
            res = run_case(ch, RunConfig(impl=impl, threads=threads, precision=precision,
                                         progress=progress, record=record, sample_sensors=True,
                                         tags={"bench": BENCH, "factor": lv.factor, "level": lv.level},
                                         extra=opts))
            rec = res.record if res.path else {**res.record, "id": None}
            if rec["status"] != "ok":
                raise RunFailed(f"{lv.factor}: {lv.level}: run {rec['id'] or '(not recorded)'} "
                                f"{rec['status']}: {rec.get('failure')}")
        done[key] = rec
        out.append((lv, ch, rec))
    return out


def run_key(ch, opts: dict) -> tuple:
    """What makes two levels one run: the case hash, the measurement definitions (outside the
    case hash) and the implementation options."""
    from emps_bench.harness.run.measure import measurement_hash
    return ch.hash, measurement_hash(ch.data), tuple(sorted(opts.items()))


def _metrics(sc: dict, read: str) -> dict:
    out = {}
    for p in SENSORS:
        e = (sc.get("sensors") or {}).get(p) or {}
        if read == "wall_face":
            e = e.get("wall_face") or {}
        if e:
            out[p] = {k: e.get(k) for k in ("peak_ratio", "impact_dt", "plateau_ratio", "goals")}
    return out


def factor_rows(runs: list) -> list:
    """[(level, case, record)] -> one row per level: the P1-P4 metrics, their change against
    the baseline, the gauges' RMS and the per-step cost."""
    from emps_bench.harness.studies.validate import score
    rows, base = [], None
    for lv, ch, rec in runs:
        sc = score(rec, ch)
        m = _metrics(sc, lv.read)
        g = sc.get("gauges") or {}
        ps = ((rec.get("timings") or {}).get("per_step_s") or {}).get("median")
        row = {"factor": lv.factor, "level": lv.level, "record": rec.get("id"),
               "spacing": ch.spacing, "t_end": sc.get("t_end"), "sensors": m,
               "gauges": {k: (g.get(k) or {}).get("rms") for k in GAUGES if k in g},
               "ms_per_step": ps * 1e3 if ps else None}
        if base is None:
            base = row
        row["effect"] = {p: {k: _diff(m.get(p, {}).get(k), base["sensors"].get(p, {}).get(k))
                             for k in ("peak_ratio", "impact_dt", "plateau_ratio")} for p in SENSORS}
        rows.append(row)
    return rows


def _diff(a, b):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isfinite(a) and math.isfinite(b):
        return a - b
    return None


def _f(x, spec: str) -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def table_lines(rows: list) -> list:
    """Markdown table of the rows: each sensor cell peak ratio / impact-time difference [s] /
    plateau ratio, and under it the change against the baseline."""
    head = ["factor", "level"] + [f"{p} peak / dt / plateau" for p in SENSORS] \
        + [f"{g} RMS [m]" for g in GAUGES] + ["ms/step", "record"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = []
        for p in SENSORS:
            m, e = r["sensors"].get(p) or {}, r["effect"].get(p) or {}
            if not m:
                cells.append("-")
                continue
            txt = (f"{_f(m.get('peak_ratio'), '.2f')} / {_f(m.get('impact_dt'), '+.3f')} / "
                   f"{_f(m.get('plateau_ratio'), '.2f')}")
            if r["factor"] != "baseline":
                txt += (f" (Δ {_f(e.get('peak_ratio'), '+.2f')} / {_f(e.get('impact_dt'), '+.3f')} / "
                        f"{_f(e.get('plateau_ratio'), '+.2f')})")
            cells.append(txt)
        cells += [_f(r["gauges"].get(g), ".4f") for g in GAUGES]
        cells += [_f(r["ms_per_step"], ".3g"), str(r["record"] or "-")]
        out.append("| " + " | ".join([r["factor"], r["level"]] + cells) + " |")
    return out


def rows_from_records(records: list, case_name: str) -> dict:
    """(impl, threads, base overrides) -> rows rebuilt from this study's records: the levels
    of the case as each group's baseline record gives it, each level's latest current record."""
    from emps_bench.harness.case.case import CaseError
    from emps_bench.harness.studies.validate import measurement_current
    groups: dict = {}
    for r in records:
        t = r.get("tags") or {}
        c = r.get("case") or {}
        if t.get("bench") != BENCH or c.get("name") != case_name or r.get("status") != "ok":
            continue
        k = (r["impl"]["name"], r["impl"].get("threads"))
        groups.setdefault(k, []).append(r)
    out = {}
    for (impl, threads), recs in groups.items():
        bases = [r for r in recs if (r.get("tags") or {}).get("factor") == "baseline"]
        if not bases:
            continue
        b = max(bases, key=lambda r: r.get("date", ""))
        try:
            case = load_case(case_name, b["case"].get("overrides") or {})
        except CaseError:
            continue
        runs = []
        for lv in levels(case):
            ch = level_case(case, lv)
            opts = dict(lv.options)
            cand = [r for r in recs if (r.get("case") or {}).get("hash") == ch.hash
                    and measurement_current(r, ch)
                    and (r["impl"].get("extra") or {}).get("output_pressure", "paper")
                    == opts.get("output_pressure", "paper")]
            if cand:
                runs.append((lv, ch, max(cand, key=lambda r: r.get("date", ""))))
        if runs and runs[0][0].factor == "baseline":
            out[(impl, threads)] = factor_rows(runs)
    return out
