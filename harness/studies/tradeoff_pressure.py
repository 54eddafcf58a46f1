"""The pressure part of the trade-off report: what the output-pressure option
(`output_pressure = shepard` of python / cpp / openmp) and the wall-face sensor read cost and
buy on MARIN (P1-P4 impact peak, impact time and plateau, H2 / H4, the flow), from the
records of `emps validate marin_obstacle_3d --impl IMPL [--option output_pressure=shepard]`
(the latest full run of each spacing x implementation x threads x option). The option
changes the output pressure only (tests/test_pressure_remedy.py: the flow is the same bit
for bit), so its cost is one pass over the neighbour lists per advance() call; the
wall-face read is the harness's (every record carries it), at no solver cost.
`python -m tools.cpp_bench --case marin_obstacle_3d --config openmp:1 --config
openmp:1:output_pressure=shepard` measures the option's cost side by side."""

from __future__ import annotations

from emps_bench.harness.core.present import fmt_value, md_table

CASE = "marin_obstacle_3d"
SENSORS = ("P1", "P2", "P3", "P4")
GAUGES = ("H2", "H4")


def _mode(rec: dict) -> str:
    return str(((rec.get("impl") or {}).get("extra") or {}).get("output_pressure", "paper"))


def _latest_full_runs(records: list) -> dict:
    """(spacing, impl, threads, mode) -> the latest full, ok MARIN record with sensors."""
    best: dict = {}
    for r in records:
        c = r.get("case") or {}
        if (c.get("name") != CASE or r.get("status") != "ok" or not r.get("steps")
                or r.get("steps") != c.get("steps_full") or "sensor_P1" not in (r.get("series") or {})):
            continue
        k = (c.get("spacing"), r["impl"]["name"], r["impl"].get("threads"), _mode(r))
        if k not in best or r.get("date", "") > best[k].get("date", ""):
            best[k] = r
    return best


def _cells(sc: dict, wall: bool = False) -> list:
    out = []
    for p in SENSORS:
        e = (sc.get("sensors") or {}).get(p) or {}
        if wall:
            e = e.get("wall_face") or {}
        out.append(f"{fmt_value(e.get('peak_ratio'), '.2f')} / {fmt_value(e.get('impact_dt'), '+.3f')} / "
                   f"{fmt_value(e.get('plateau_ratio'), '.2f')}" if e else "-")
    return out


def pressure_section(records: list) -> list:
    """Markdown lines of the section (empty when no MARIN record with sensors exists)."""
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.studies.impact_metrics import describe
    from emps_bench.harness.studies.validate import score
    from emps_bench.harness.studies.validate_run import convergence_cases
    runs = _latest_full_runs(records)
    factors = factor_section(records)
    if not runs:
        return factors
    base = load_case(CASE)
    cases = {}
    rows = []
    for (h, impl, threads, mode), rec in sorted(runs.items(), key=lambda kv: (-kv[0][0], kv[0][1:])):
        if h not in cases:
            cases[h] = convergence_cases(base, [h])[0] if h != base.spacing else base
        ch = cases[h]
        if rec.get("case", {}).get("hash") != ch.hash:
            ch = load_case(CASE, [f"geometry.spacing={h}"])
            if rec.get("case", {}).get("hash") != ch.hash:
                continue
        sc = score(rec, ch)
        if not sc.get("sensors"):
            continue
        ps = ((rec.get("timings") or {}).get("per_step_s") or {}).get("median")
        g = sc.get("gauges") or {}
        row = [fmt_value(h, "g"), impl, str(threads), mode, fmt_value(ps and ps * 1e3, ".3g")]
        row += _cells(sc) + [fmt_value((g.get(k) or {}).get("rms"), ".4f") for k in GAUGES]
        rows.append(row + [rec.get("id", "-")])
        if mode == "paper" and any((sc["sensors"].get(p) or {}).get("wall_face") for p in SENSORS):
            rows.append([fmt_value(h, "g"), impl, str(threads), "paper, wall-face read", "same run"]
                        + _cells(sc, wall=True) + ["same", "same", rec.get("id", "-")])
    if not rows:
        return factors
    return ["## Pressure: what the output-pressure option and the wall-face read buy (MARIN)", "",
            "MARIN (`emps validate marin_obstacle_3d`, 8 s, sensors sampled every step) against the "
            "SPHERIC Test 2 record. Each sensor cell: impact-peak ratio / impact-time difference [s] / "
            f"plateau ratio (sim / exp; {describe()}; both sides filtered by the case's 0.01 s centred "
            "moving average). Goals: peak within 30 %, impact time within 0.05 s, plateau within 20 %. "
            "`output_pressure = shepard` replaces each fluid particle's output pressure by the "
            "Shepard (Wendland C2) average over its re-neighbourhood, walls included, and changes "
            "nothing else: the flow, the gauges and the front are those of the paper's scheme bit for "
            "bit. The wall-face read is the same sensor averaged over the wall particles of the face "
            "layer, whose pressure is the one the scheme's gradient applies between wall and fluid; "
            "it is recorded beside every sensor at no solver cost. ms/step: the record's median per "
            "step (advance(1) per step, as sensor sampling runs; noisy on a shared machine: the "
            "option's cost measured side by side: `python -m tools.cpp_bench --case marin_obstacle_3d "
            "--config openmp:1 --config openmp:1:output_pressure=shepard --steps 1`).", "",
            md_table(headers=["l0 [m]", "impl", "threads", "output pressure", "ms/step"]
                     + [f"{p} peak / dt / plateau" for p in SENSORS]
                     + [f"{k} RMS [m]" for k in GAUGES] + ["record"], rows=rows), ""] + factors


def factor_section(records: list) -> list:
    """The pressure-factor study's tables (`emps validate marin_obstacle_3d --factors`), one per
    implementation x threads, rebuilt from its records."""
    from emps_bench.harness.studies.impact_metrics import describe
    from emps_bench.harness.studies.pressure_factors import rows_from_records, table_lines
    groups = rows_from_records(records, CASE)
    if not groups:
        return []
    out = ["## Pressure: what each factor does to the impact metrics (MARIN)", "",
           "`emps validate marin_obstacle_3d --impl IMPL --factors` runs the case (the baseline) and "
           "one controlled change of it per level (harness/studies/pressure_factors.py); each sensor "
           "cell is impact-peak ratio / impact-time difference [s] / plateau ratio against the SPHERIC "
           f"Test 2 record ({describe()}), and under Δ its change against the baseline. The horizon "
           "is the baseline's (t_end below): the RMS columns cover it, not the 8 s record.", ""]
    for (impl, threads), rows in sorted(groups.items()):
        t_end = rows[0].get("t_end")
        out += [f"{impl}, {threads} thread(s), 0-{fmt_value(t_end, 'g')} s:", ""] + table_lines(rows) + [""]
    return out

