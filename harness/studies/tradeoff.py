"""The speed / accuracy trade-off study: `emps tradeoff` runs the trade-off sweeps (dt, sound
speed, spacing, precision, fast math, physics switches, the 2D/3D slice) on the one sweep
engine (harness.studies.sweep) and writes reports/tradeoff.md and its figures from the records."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import option_type
from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core.paths import check_outputs, ensure_dir, write_output
from emps_bench.harness.core.present import fmt_value, md_table, pyplot, save_png
from emps_bench.harness.plan import plan
from emps_bench.harness.plan.distributed import add_cluster_args
from emps_bench.harness.store import keys, machine
from emps_bench.harness.store.results import load_records
from emps_bench.harness.studies.sweep import Axis, Sweep, parse_vary, record_key, run_sweep, study_default, sweep_tasks
from emps_bench.harness.studies.sweep_command import plot_tradeoff
from emps_bench.harness.studies.sweep_metrics import (
    INACCURATE_FRONT_RMS,
    finest_key,
    fmt_labels,
    front_vs_experiment,
    pareto,
    series_difference,
)

TRADEOFF_BASE = {"run.end_time": 0.4}
# the parts of `emps tradeoff --run`
PARTS = ("tradeoff", "switches", "slice")


def tradeoff_sweeps(case: str, impl: str, threads: int, fast_math_impl: Optional[str]) -> list[Sweep]:
    P = lambda s: parse_vary(s)  # noqa: E731
    sws = [
        Sweep(case, impl, [P("geometry.spacing=0.04,0.02,0.01,0.005")], dict(TRADEOFF_BASE), threads,
              name="spacing"),
        Sweep(case, impl, [P("run.dt=5e-5,1e-4,2e-4,4e-4,8e-4")], dict(TRADEOFF_BASE), threads,
              name="dt"),
        Sweep(case, impl, [P("geometry.spacing=0.04,0.02,0.01"), P("run.dt=1e-4,2e-4,4e-4")],
              dict(TRADEOFF_BASE), threads, name="spacing_x_dt"),
        Sweep(case, impl, [P("physics.sound_speed=11,15,22,33,44")], dict(TRADEOFF_BASE), threads,
              name="sound_speed"),
        Sweep(case, impl, [P("run.precision=f64,f32")], dict(TRADEOFF_BASE), threads, name="precision"),
        Sweep(case, impl, [P("physics.terms.collision=true,false")], dict(TRADEOFF_BASE), threads,
              name="collision"),
    ]
    if fast_math_impl:
        sws.append(Sweep(case, fast_math_impl, [P("impl.fast_math=false,true"), P("run.precision=f64,f32")],
                         dict(TRADEOFF_BASE), threads, name="fast_math"))
    return sws


def switch_sweeps(impl: str, threads: int, steps: int, repeat: int) -> list[Sweep]:
    """dam_break_3d with each physics term off (and all off), timed over `steps` steps."""
    sws = [Sweep("dam_break_3d", impl, [Axis(f"physics.terms.{t}", [True, False])], {}, threads,
                 steps=steps, repeat=repeat, name=f"switch_{t}")
           for t in ("viscosity", "collision", "gravity")]
    sws.append(Sweep("dam_break_3d", impl, [Axis(f"physics.terms.{t}", [False])
                                            for t in ("viscosity", "collision", "gravity")],
                     {}, threads, steps=steps, repeat=repeat, name="switch_all_off"))
    # where the time goes, all terms on (implementations with options.extra['phase_timing'])
    if impls.get(impl).phases:
        sws.append(Sweep("dam_break_3d", impl, [Axis("impl.phase_timing", [True])], {}, threads,
                         steps=steps, repeat=1, name="phases"))
    return sws


def slice_sweeps(impl: str, threads: int, end_time: float) -> list[Sweep]:
    """dam_break_2d and dam_break_3d (same scene, y dropped) to end_time."""
    return [Sweep(c, impl, [Axis("run.end_time", [end_time])], {}, threads, name=f"slice_{c[-2:]}")
            for c in ("dam_break_2d", "dam_break_3d")]


def _per_step(rec: dict) -> dict:
    return rec.get("timings", {}).get("per_step_s", {}) if rec else {}


def scene_needs_section(sw_res: dict, sl_res: dict, out: Path, tag: str = "",
                        header: bool = True) -> list[str]:
    ensure_dir(out)
    lines = ["## Computing only what the scene needs", ""] if header else []
    if sw_res:
        base = None
        rows = []
        entries = []
        phases = None
        for name, res in sw_res.items():
            for e in res.entries:
                if e.record is None:
                    continue
                if "impl.phase_timing" in e.point.labels:
                    phases = e
                    continue
                off = [k.split(".")[-1] for k, v in e.point.labels.items() if v is False]
                label = "all terms on" if not off else ", ".join(off) + " off"
                if any(label == x[0] for x in entries):
                    continue
                entries.append((label, e))
                if not off:
                    base = e
        b = base.metrics.get("per_step_s") if base else None
        for label, e in entries:
            ps = e.metrics.get("per_step_s")
            allps = sorted(x.get("timings", {}).get("per_step_s", {}).get("median", 0) * 1e3
                           for x in e.samples or [e.record])
            save = (1 - ps / b) if b and ps else None
            rows.append([label, fmt_value(ps and ps * 1e3, ".2f"), ", ".join(f"{x:.2f}" for x in allps),
                         fmt_value(save and save * 100, "+.1f") if label != "all terms on" else "-",
                         str(e.record["repeat"]), str(e.record["steps"])])
        e0 = entries[0][1] if entries else None
        if e0 is None:
            lines += ["### Physics switches on dam_break_3d", "", "Not run yet (no records).", ""]
        else:
            lines += [f"### Physics switches on dam_break_3d ({e0.record['particles']['total']:,} particles), "
                    f"{e0.point.impl}, threads {e0.point.threads}", "",
                    "Each term off (`--set physics.terms.X=false`) against all on, from t = 0 (the "
                    "saving is the work of the term's kernel, which does not depend on the flow). Per run: "
                    "the median per-step time over the timed chunks; the runs of a configuration "
                    "(`emps tradeoff --force` adds one round of all of them) are timing samples, and the "
                    "best (least disturbed) one is used.", "",
                    md_table(headers=["configuration", "ms/step (best)", "every sample, ms/step", "saving %",
                               "repeat", "steps"], rows=rows), "",
                    ]
            ph = (phases.record.get("timings", {}).get("phases_s") or {}) if phases else {}
            tot = sum(v for v in ph.values() if isinstance(v, (int, float)))
            if tot > 0:
                lines += [f"Where the time goes with every term on ({phases.point.impl}, "
                          f"`options.extra['phase_timing']`: one kernel launch per phase, so the total is a "
                          f"little above the fused run's): "
                          + ", ".join(f"{k} {v / tot * 100:.0f}%" for k, v in ph.items()
                                      if isinstance(v, (int, float))) + ".", ""]
            lines += [
                    "Gravity is one addition in the viscosity kernel: switching it off saves no work "
                    "(it changes the flow, not the cost). Viscosity off skips the viscosity neighbour loop "
                    "(a = g); collision off skips the collision neighbour loop.", ""]
    if sl_res:
        recs = {}
        for name, res in sl_res.items():
            for e in res.entries:
                if e.record and e.record.get("status") == "ok":
                    recs[e.case.dim] = e
        if 2 in recs and 3 in recs:
            r2, r3 = recs[2].record, recs[3].record
            s2, s3 = r2["series"], r3["series"]
            T2, Z2 = np.asarray(s2["front_T"]), np.asarray(s2["front_Z"])
            T3, Z3 = np.asarray(s3["front_T"]), np.asarray(s3["front_Z"])
            L, l0 = r3["observables"]["front_L"], recs[3].case.spacing
            n = min(len(T2), len(T3))
            d = Z3[:n] - Z2[:n]
            zmax = r3["observables"]["front_Zmax"]
            before = (Z2[:n] < zmax - 1e-9) & (Z3[:n] < zmax - 1e-9)
            dx = np.abs(d) * L / l0
            f2, f3 = front_vs_experiment(r2), front_vs_experiment(r3)
            ps2 = {"median": recs[2].metrics.get("per_step_s") or 0}
            ps3 = {"median": recs[3].metrics.get("per_step_s") or 0}
            plt = pyplot()
            fig, ax = plt.subplots(figsize=(6, 4))
            from emps_bench.harness.case import expdata
            ds = expdata.load("martin_moyce_1952_n2eq2")
            ax.plot(ds.columns["T"], ds.columns["Z"], "ko", mfc="none", label="Martin & Moyce (1952)")
            ax.plot(T2, Z2, "-", label="dam_break_2d")
            ax.plot(T3, Z3, "--", label="dam_break_3d")
            ax.set_xlabel("T = t sqrt(2g/L)"); ax.set_ylabel("Z = front / L"); ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            ax.set_title(f"2D slice against 3D, {recs[3].point.impl}", fontsize=9)
            fig.tight_layout()
            save_png(fig, out / f"tradeoff_slice_2d_3d{tag}.png", dpi=110)
            plt.close(fig)
            lines += [f"### A 2D slice of a 3D case: dam_break_2d against dam_break_3d ({recs[3].point.impl})", "",
                      f"Both to t = {r3['case']['steps_full'] * r3['case']['dt']:g} s, dt = {r3['case']['dt']} s, "
                      f"{recs[3].point.impl}, f64; fronts compared at the same output steps "
                      f"({n} outputs). L = {L} m, l0 = {l0} m.", "",
                      f"![2D vs 3D](tradeoff_slice_2d_3d{tag}.png)", "",
                      md_table(headers=["quantity", "value"], rows=[
                          ["max abs Z3D - Z2D before the far wall",
                           f"{np.abs(d[before]).max():.3f} (= {dx[before].max():.2f} l0)" if before.any() else "-"],
                          ["RMS Z3D - Z2D before the far wall",
                           f"{math.sqrt(float(np.mean(d[before] ** 2))):.3f}" if before.any() else "-"],
                          ["mean Z3D - Z2D before the far wall", f"{float(np.mean(d[before])):+.3f}"
                           if before.any() else "-"],
                          ["max abs Z3D - Z2D, whole run", f"{np.abs(d).max():.3f} (= {dx.max():.2f} l0)"],
                          ["front RMS vs Martin & Moyce, 2D / 3D",
                           f"{fmt_value(f2 and f2['rms'], '.3f')} / {fmt_value(f3 and f3['rms'], '.3f')}"],
                          ["particles 2D / 3D", f"{r2['particles']['total']:,} / {r3['particles']['total']:,}"],
                          ["ms/step 2D / 3D", f"{ps2.get('median', 0) * 1e3:.2f} / {ps3.get('median', 0) * 1e3:.2f}"],
                          ["ns/particle-step 2D / 3D",
                           f"{ps2['median'] / r2['particles']['total'] * 1e9:.0f} / "
                           f"{ps3['median'] / r3['particles']['total'] * 1e9:.0f}"],
                      ]), "",
                      "2D cases cost 2D work: a 2D particle has 12 lattice neighbours within re against 32 "
                      "in 3D, and the cell stencil is 3 x 3 (not 3 x 3 x 3); the cost per particle-step "
                      "above shows it.", ""]
    return lines


def cmd_tradeoff(args) -> int:
    """Run (or, for the parts not in --run, only collect) the tradeoff sweeps, the physics-switch
    timings and the 2D/3D slice comparison, then write reports/tradeoff.md."""
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    fm, fm_reason = None, "not requested"
    if args.fast_math_impl:
        ok, reason, _ = impls.availability(args.fast_math_impl)
        fm = args.fast_math_impl if ok else None
        fm_reason = None if ok else reason
    run_parts = {x.strip() for x in args.run.split(",") if x.strip()} if args.run else set()
    bad = sorted(run_parts - set(PARTS))
    if bad:
        raise BadInput(f"--run: {', '.join(repr(b[:40]) for b in bad)}; allowed: a comma-separated "
                       f"list of {', '.join(PARTS)}, or '' (the report from the records only)")
    check_outputs((Path(args.reports) / "tradeoff.md", Path(args.reports)), what="--reports")
    impls3d = [x for x in args.impl3d.split(",") if x]
    groups = {"tradeoff": tradeoff_sweeps(args.case, args.impl, args.threads, fm)}
    if args.compare_impls:
        groups["tradeoff"].append(Sweep(args.case, args.impl,
                                        [Axis("impl", [x for x in args.compare_impls.split(",") if x]),
                                         Axis("run.precision", ["f64", "f32"])],
                                        dict(TRADEOFF_BASE), args.threads, name="impl"))
    for i3 in impls3d:
        groups[f"switches:{i3}"] = switch_sweeps(i3, args.threads3d, args.switch_steps, args.switch_repeat)
        groups[f"slice:{i3}"] = slice_sweeps(i3, args.threads3d, args.slice_end)
    results: dict = {}
    forced: set = set()

    def collect_only(part: str, sw: Sweep) -> bool:
        kind = part.split(":")[0]
        if args.only and sw.name not in args.only.split(",") and kind in run_parts:
            return True
        return kind not in run_parts

    if plan.active_executor().parallel:
        # on a cluster: every sweep's missing runs in one plan, so that all of them are
        # queued at once; the sweeps below then find their records
        todo = [t for part, sws in groups.items() for sw in sws if not collect_only(part, sw)
                for t in sweep_tasks(sw)]
        log(f"== every sweep to run, at once on the cluster: {len(todo)} points")
        plan.execute(todo, keys.RecordIndex(load_records()), force=args.force, log=log,
                     forced=forced)
    for part, sws in groups.items():
        results[part] = {}
        for sw in sws:
            dry = collect_only(part, sw)
            log(f"== {part}/{sw.name} ({sw.id}) on {sw.impl}" + (" [collect only]" if dry else ""))
            results[part][sw.name] = run_sweep(sw, log=log, threshold=args.threshold, dry_run=dry,
                                               force=args.force and not dry, forced=forced)
    out = Path(args.reports)
    extra: list = []
    for n, i3 in enumerate(impls3d):
        extra += scene_needs_section(results[f"switches:{i3}"], results[f"slice:{i3}"], out,
                                     tag="" if n == 0 else f"_{i3}", header=n == 0)
    write_tradeoff_report(results["tradeoff"], out, args, fm, fm_reason, extra)
    print(f"wrote {out / 'tradeoff.md'}")
    return 0


def write_tradeoff_report(results: dict, out: Path, args, fm: Optional[str], fm_reason,
                          extra_lines: Optional[list] = None) -> None:
    ensure_dir(out)
    # the finest run over all sweeps: the reference for the convergence error of every point
    ok = [(res.sweep, e) for res in results.values() for e in res.entries
          if e.record and e.record.get("status") == "ok"]
    gref = min(ok, key=lambda se: finest_key(se[1], se[0]))[1] if ok else None
    for res in results.values():
        for e in res.entries:
            if gref is not None and e.record and e.record.get("status") == "ok":
                e.metrics["vs_global_finest"] = (0.0 if e.record is gref.record
                                                 else series_difference(e.record, gref.record))
    gname = (f"{gref.case.name} {fmt_labels(gref.point.labels)} (l0 = {gref.case.spacing} m, "
             f"dt = {gref.case.dt} s)") if gref else "-"
    plot_tradeoff(results, out / "tradeoff.png",
                  title=f"{args.case} to t = {TRADEOFF_BASE['run.end_time']} s, {args.impl}: "
                        "solver time against front error vs Martin & Moyce")
    plot_tradeoff(results, out / "tradeoff_vs_finest.png", key="vs_global_finest",
                  ylabel="RMS front Z difference to the finest run",
                  title=f"{args.case}: solver time against the distance to the finest run ({gname})")
    lines = [f"# Speed against accuracy: {args.case}", "",
             f"Generated by `emps tradeoff --impl {args.impl} --threads {args.threads}` from real runs "
             f"(one record per point in `results/records/`, tagged with the sweep id; "
             f"`emps tradeoff --run ''` regenerates this file from the records).", "",
             f"- Machine: {machine.machine_line()}. Shared with other engineers' builds and tests while "
             "these ran (load average 5-7 on 2 cores): timings are noisy; each point was run more than "
             "once where noted, and the best sample is used. Read the time axis as a ranking at about "
             "factor-of-1.5 resolution.",
             f"- Case: `{args.case}` with `run.end_time = {TRADEOFF_BASE['run.end_time']}` s "
             "(the Martin & Moyce table ends at T = 3.33, t = 0.38 s); base point: l0 = 0.02 m, "
             "dt = 1e-4 s, c = 22 m/s, f64, collision on, fast_math off.",
             "- Solver time: the timed solver loop only (harness timing rules), as the best per-step "
             "median over the runs of a point x its steps; threads = " + str(args.threads) + ".",
             "- Error against the experiment: RMS of Z(sim) - Z(exp) at the Martin & Moyce (1952, "
             "n^2 = 2) points (`harness.studies.validate.front_error`).",
             f"- Error against the finest run: RMS difference of the front Z curve, on the reference's "
             f"output times: 'vs finest' to the finest run of the same sweep (smallest spacing, then "
             f"smallest dt, f64, largest c); 'vs finest overall' to the finest run of all: {gname}.",
             f"- Classes: unstable = a blow-up detector fired; inaccurate = front RMS error "
             f"> {args.threshold:g}; stable otherwise.", "",
             "![tradeoff](tradeoff.png)", "", "![tradeoff vs finest](tradeoff_vs_finest.png)", ""]
    allrows = []
    for name, res in results.items():
        for e in res.entries:
            allrows.append((name, e, e.metrics))
    seen: set = set()

    def ptable(key: str, title: str, text: str) -> list:
        pts, where = [], []
        for n, (name, e, m) in enumerate(allrows):
            if m.get("class") in ("stable", "inaccurate") and m.get(key) is not None and m.get("solver_s"):
                k = (record_key(e.record), key)
                if k in seen:       # one point shared by several sweeps counts once
                    continue
                seen.add(k)
                pts.append((m["solver_s"], m[key]))
                where.append(n)
        rows = []
        for i in pareto(pts):
            name, e, m = allrows[where[i]]
            rows.append([name, fmt_labels(e.point.labels), e.point.impl, fmt_value(m.get("particles"), "d"),
                         fmt_value(m.get("steps"), "d"), fmt_value(m["solver_s"], ".3g"), fmt_value(m.get("front_rms"), ".3f"),
                         fmt_value(m.get("vs_global_finest"), ".3f"), fmt_value(m.get("Cc"), ".3g")])
        return [f"## Pareto-optimal settings: {title}", "", text, "",
                md_table(headers=["sweep", "setting", "impl", "particles", "steps", "solver s",
                           "front RMS vs exp.", "vs finest overall", "Cc"], rows=rows), ""]
    lines += ptable("front_rms", "solver time against the error vs Martin & Moyce",
                    "Non-dominated over every finished point of every sweep below: no other setting is "
                    "both faster and closer to the experiment.")
    seen.clear()
    lines += ptable("vs_global_finest", "solver time against the distance to the finest run",
                    f"The same, with the error measured against the finest run ({gname}): how fast a "
                    "setting gets close to the converged answer of the method, whatever the experiment says.")
    for name, res in results.items():
        sw = res.sweep
        lines += [f"## Sweep `{name}` (id {sw.id}, impl {sw.impl})", "",
                  "```", f"emps sweep {sw.case} --impl {sw.impl} --threads {sw.threads} "
                  + " ".join(f"--set {k}={v}" for k, v in sw.base_overrides.items()) + " "
                  + " ".join(f"--vary {a.key}=" + ",".join(str(v).lower() if isinstance(v, bool)
                                                           else str(v) for v in a.values)
                             for a in sw.axes) + f" --name {name}", "```", ""]
        rows = []
        for e in res.entries:
            m = e.metrics
            cls = m.get("class", "")
            if cls == "unstable":
                cls += f" ({m.get('detector')} @ step {m.get('step')})"
            rows.append([fmt_labels(e.point.labels), cls, fmt_value(m.get("particles"), "d"),
                         fmt_value(m.get("steps"), "d"), fmt_value(m.get("solver_s"), ".3g"),
                         fmt_value(m.get("per_step_s") and m["per_step_s"] * 1e3, ".3g"),
                         fmt_value(m.get("timing_samples"), "d"),
                         fmt_value(m.get("front_rms"), ".3f"), fmt_value(m.get("front_max"), ".3f"),
                         fmt_value(m.get("vs_finest"), ".3f"), fmt_value(m.get("Cc"), ".3g"),
                         fmt_value(m.get("max_Cu"), ".3g")])
        lines += [md_table(headers=["setting", "class", "particles", "steps", "solver s", "ms/step", "runs",
                             "front RMS", "front max", "vs finest", "Cc", "max Cu"], rows=rows), ""]
    if not fm:
        lines += ["## Taichi fast_math", "",
                  f"Not run: {args.fast_math_impl or 'no implementation'} is not available here "
                  f"({fm_reason}).", ""]
    lines += extra_lines or []
    from emps_bench.harness.studies.tradeoff_pressure import pressure_section
    lines += pressure_section(load_records(warn=False))
    write_output(out / "tradeoff.md", "\n".join(lines) + "\n", root=out)


# --------------------------------------------------------------------------- emps tradeoff


def add_parser(sub) -> None:
    p = sub.add_parser("tradeoff", help="tradeoff sweeps and reports/tradeoff.md (resumable)")
    p.add_argument("--case", default="dam_break_2d")
    p.add_argument("--impl", default=study_default("tradeoff"), help=impls.help_text())
    p.add_argument("--fast-math-impl", default=study_default("fast_math"))
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--run", default="tradeoff,switches,slice",
                   help="parts to run (the others are only collected from existing records): "
                        "tradeoff, switches, slice; '' = regenerate the report only")
    p.add_argument("--only", default=None, help="comma-separated sweep names to run within --run")
    p.add_argument("--force", action="store_true",
                   help="run the points of the parts in --run again (another timing sample each)")
    p.add_argument("--impl3d", default=",".join(impls.for_study("switch3d")),
                   help="implementations (comma-separated) for the dam_break_3d switch timings and "
                        "the 2D/3D slice")
    p.add_argument("--compare-impls", default=",".join(impls.for_study("compare")),
                   help="an extra tradeoff sweep over implementations x precision at the base point "
                        "('' for none)")
    p.add_argument("--threads3d", type=option_type("--threads3d"), default=1)
    p.add_argument("--switch-steps", type=option_type("--switch-steps"), default=300)
    p.add_argument("--switch-repeat", type=option_type("--switch-repeat"), default=3)
    p.add_argument("--slice-end", type=option_type("--slice-end"), default=1.0)
    p.add_argument("--threshold", type=option_type("--threshold"), default=INACCURATE_FRONT_RMS)
    p.add_argument("--reports", default="reports")
    add_cluster_args(p)
    p.set_defaults(func=cmd_tradeoff)
