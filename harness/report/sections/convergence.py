"""The convergence studies of `emps report` (records of `emps validate CASE --convergence
...`): per case, implementation and machine, the runs at each spacing with the domain fixed in
metres, each observable's error against the experiment and the finest run, the observed
order, the Richardson-extrapolated curve and what the numbers say; convergence.csv and
reports/validation_<case>_convergence.png."""

from __future__ import annotations

import math

from emps_bench.harness.case.case import CaseError, load_case
from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import short_machine, write_csv
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.report.validation_runs import same_domain_in_metres
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store.machine import where


class Convergence:
    order = 122
    writes = ("convergence.csv",)

    def build(self, ctx: Context) -> Part:
        import pandas as pd

        from emps_bench.harness.studies.validate_run import convergence_from_records, plot_convergence
        groups: dict = {}
        studied = {(r["case"]["name"], where(r["machine"]), r["impl"]["name"], r["impl"]["threads"])
                   for r in ctx.records if (r.get("tags") or {}).get("bench") == "convergence"}
        for r in ctx.records:
            c = r["case"]
            k = (c["name"], where(r["machine"]), r["impl"]["name"], r["impl"]["threads"])
            if k not in studied or r.get("status") != "ok" or r.get("steps") != c.get("steps_full"):
                continue
            if not same_domain_in_metres(c):
                continue
            if tables.current_hash(c["name"], c.get("overrides") or {}) != c.get("hash"):
                continue
            groups.setdefault(k, {})
            sp = c["spacing"]
            old = groups[k].get(sp)
            if old is None or r.get("date", "") > old.get("date", ""):
                groups[k][sp] = r
        rows, files = [], []
        md = ["## Convergence studies (`emps validate CASE --convergence ...`)", "",
                    "Each case at several spacings with the domain fixed in metres (the pads converted to "
                    "spacings at each spacing). e = RMS over the common time grid of the difference to "
                    "the finest run; observed order p from e_i = C (h_i^p − h_f^p); Richardson "
                    "extrapolation from the two finest runs; the gap between the extrapolated curve and "
                    "the experiment is the model's part of the error, the finest run's distance to it the "
                    "part that resolution still removes.", ""]
        if not groups:
            md += ["_no convergence records_", ""]
        for (name, mid, impl, thr), by_sp in sorted(groups.items()):
            if len(by_sp) < 3:
                continue
            recs = []
            for sp, r in sorted(by_sp.items(), reverse=True):
                try:
                    recs.append((load_case(name, r["case"].get("overrides") or {}), r))
                except CaseError:
                    continue
            res = convergence_from_records(recs)
            png = plot_convergence(res, ctx.out / f"validation_{name}_convergence.png")
            files.append(png)
            machine = short_machine(recs[0][1]["machine"].get("cpu_model"))
            md += [f"### `{name}`, {impl} {thr}T ({machine})", "", f"![]({png.name})", ""]
            run_rows = [[f"{x['h']:g}", f"{x['particles']:,}", f"{x['fluid']:,}", x["ghosts_end"],
                         fmt.fsec(x["solver_s"]) if x["solver_s"] else "-", f"`{x['record']}`"]
                        for x in res["runs"]]
            md += [fmt.md_table(run_rows, ["l0 [m]", "particles", "fluid", "ghosts at the end",
                                                   "solver [s]", "record"]), ""]
            for obs, st in res["studies"].items():
                o = st["order"]
                tr = []
                for rr in st["rows"]:
                    tr.append([f"{rr['h']:g}", f"{rr['rms_vs_exp']:.4f}", f"{rr['max_vs_exp']:.4f}",
                               f"{rr['rms_vs_finest']:.4f}", f"{rr['time_shift']:+.3f}",
                               f"{rr['rms_shifted']:.4f}"])
                    rows.append({"case": name, "machine_id": mid, "impl": impl, "threads": thr,
                                 "observable": obs, "dataset": st["dataset"], "spacing": rr["h"],
                                 "rms_vs_exp": rr["rms_vs_exp"], "max_vs_exp": rr["max_vs_exp"],
                                 "rms_vs_finest": rr["rms_vs_finest"], "time_shift": rr["time_shift"],
                                 "order_p": o["p"]})
                ex = st.get("extrapolated")
                if ex:
                    tr.append([f"Richardson (p = {ex['p_used']:.2f}{', assumed' if ex['p_assumed'] else ''})", f"{ex['rms_vs_exp']:.4f}",
                               f"{ex['max_vs_exp']:.4f}", f"finest: {ex['finest_resolution_error']:.4f}",
                               f"{ex['time_shift']:+.3f}", f"{ex['rms_shifted']:.4f}"])
                    rows.append({"case": name, "machine_id": mid, "impl": impl, "threads": thr,
                                 "observable": obs, "dataset": st["dataset"], "spacing": 0.0,
                                 "rms_vs_exp": ex["rms_vs_exp"], "max_vs_exp": ex["max_vs_exp"],
                                 "rms_vs_finest": ex["finest_resolution_error"],
                                 "time_shift": ex["time_shift"], "order_p": o["p"]})
                md += [f"{obs} against `{st['dataset']}` ({st['scaling']}), on {st['xlabel']} in "
                            f"[{st['grid'][0]:.2f}, {st['grid'][1]:.2f}], {st['n_exp_points']} experimental "
                            "points:", "",
                            fmt.md_table(tr, ["l0 [m]", "RMS vs experiment", "max vs experiment",
                                                 "RMS vs finest", "best time shift", "RMS shifted"]), "",
                            f"Observed order p = {o['p']:.2f} (log-residual of the fit {o['fit_rms_log']:.3f}; "
                            "three-grid orders " + ", ".join("none" if not math.isfinite(t["p"]) else f"{t['p']:.2f}"
                                                for t in st["triples"]) + "); "
                            "successive differences (RMS / mean): " + "; ".join(
                                f"{d['h'][0]:g}→{d['h'][1]:g}: {d['rms_diff']:.3f} / {d['mean_diff']:+.3f}"
                                for d in st["successive"])
                            + ("" if st["asymptotic"] else ". Not in the asymptotic range (no order "
                               "in [0.25, 4] fits every run to 10 %, or a three-grid order does not "
                               "exist): the extrapolation assumes p = 1 and is indicative only")
                            + ".", ""]
                if ex:
                    md += [interpret(st, ex, obs), ""]
            note = threshold_note(res["studies"])
            if note:
                md += [note, ""]
            ghosts = [x for x in res["runs"] if x["ghosts_end"]]
            if ghosts:
                md += ["Ghosts (particles that left the fixed domain) at the end: "
                            + ", ".join(f"{x['ghosts_end']} at l0 = {x['h']:g} m" for x in ghosts)
                            + " (water overtopping the far wall in the run-up, after the scored window; "
                            "with the old pads in spacings the finer domains were smaller and lost more).", ""]
        df = pd.DataFrame(rows, columns=["case", "machine_id", "impl", "threads", "observable", "dataset",
                                         "spacing", "rms_vs_exp", "max_vs_exp", "rms_vs_finest",
                                         "time_shift", "order_p"])
        p = ctx.out / "convergence.csv"
        write_csv(df, p, root=ctx.out, index=False, float_format="%.6g")
        files.append(p)
        return Part(md, files)


def interpret(st: dict, ex: dict, obs: str) -> str:
    """What the numbers of one convergence study say, in words."""
    rows = st["rows"]
    r = [x["rms_vs_exp"] for x in rows]
    hs = [x["h"] for x in rows]
    fin = rows[-1]
    succ = [d["rms_diff"] for d in st["successive"]]
    shrinking = all(b < a for a, b in zip(succ, succ[1:]))
    parts = []
    if all(b > a for a, b in zip(r, r[1:])):
        parts.append(f"Refinement moves this observable away from the experiment (RMS "
                     + " → ".join(f"{x:.3f}" for x in r) + f" as l0 goes {hs[0]:g} → {hs[-1]:g} m).")
    parts.append(("The runs converge: successive differences shrink (" if shrinking else
                  "Successive differences do not shrink steadily (")
                 + ", ".join(f"{d:.3f}" for d in succ) + ").")
    parts.append(f"The extrapolated (zero-spacing) curve is {ex['rms_vs_exp']:.3f} RMS from the experiment "
                 f"and the finest run {ex['finest_resolution_error']:.3f} from the extrapolated curve: of the "
                 f"finest run's {fin['rms_vs_exp']:.3f}, resolution accounts for at most "
                 f"{ex['finest_resolution_error']:.3f}; the rest is the model's.")
    if ex["rms_shifted"] < 0.5 * ex["rms_vs_exp"]:
        parts.append(f"A constant time shift of {ex['time_shift']:+.2f} brings the extrapolated curve to "
                     f"{ex['rms_shifted']:.3f} RMS: most of the model's gap is a lead in time, not a wrong "
                     "speed.")
    else:
        parts.append(f"No time shift removes the gap (best {ex['time_shift']:+.2f}, RMS "
                     f"{ex['rms_shifted']:.3f}): it is in the shape, not the timing.")
    if obs.startswith("front"):
        parts.append("Why: the scheme is inviscid at the front tip (nu = 1e-6, no turbulence or bed "
                     "friction, no air, no surface tension), so as the numerical dissipation of the coarse "
                     "runs (a thick, smeared tip) goes away it tends to the ideal dam-break front, which "
                     "runs ahead of the measured one; and the simulated column is released instantly "
                     "while the experiment's release takes a finite time (peer comparisons shift the "
                     "simulated time for this reason, e.g. lethe by 0.175). The coarse runs' better RMS "
                     "is compensation of errors, not accuracy.")
    return " ".join(parts)


def threshold_note(studies: dict) -> str:
    a, b = studies.get("front"), studies.get("front_fixed_height")
    if not a or not b:
        return ""
    d = max(abs(x["rms_vs_exp"] - y["rms_vs_exp"]) for x, y in zip(a["rows"], b["rows"]))
    if d < 0.02:
        return (f"The spec's front counts fluid within 2 l0 of the floor, a threshold that shrinks with "
                f"l0; the front within a fixed 0.04 m gives the same RMS to within {d:.3f} at every "
                "spacing, so the drift under refinement is the flow's, not the threshold's.")
    return (f"The spec's front counts fluid within 2 l0 of the floor, a threshold that shrinks with l0; "
            f"the front within a fixed 0.04 m differs by up to {d:.3f} in RMS: part of the drift under "
            "refinement is the threshold's.")
