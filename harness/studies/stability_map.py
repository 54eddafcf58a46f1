"""The stability map: `emps stability-map` sweeps dt x sound speed x viscosity on the one sweep
engine (harness.studies.sweep), classifies every point (stable, inaccurate, unstable with its
detector) and writes reports/stability_<case>.md and its figure from the records."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import check_number, option_type, parse_override
from emps_bench.harness.core.paths import check_outputs, confined, read_text_bounded, safe_name, write_output
from emps_bench.harness.core.present import fmt_value, md_table, pyplot, save_png
from emps_bench.harness.plan.distributed import add_cluster_args
from emps_bench.harness.store import machine
from emps_bench.harness.studies.sweep import Axis, Sweep, SweepResult, run_sweep, study_default
from emps_bench.harness.studies.sweep_command import result_table
from emps_bench.harness.studies.sweep_metrics import INACCURATE_FRONT_RMS


def stability_sweep(case: str, impl: str, threads: int, dts: list, cs: list, nus: list,
                    end_time: float, check_every: int) -> Sweep:
    return Sweep(case, impl, [Axis("physics.kinematic_viscosity", nus), Axis("physics.sound_speed", cs),
                              Axis("run.dt", dts)],
                 {"run.end_time": end_time, "run.stability.check_every": check_every}, threads,
                 name=f"stability_{case}", timed=False)     # its points are accuracy points


def measured_boundary(res: SweepResult) -> list[dict]:
    """Per (nu, c): largest dt that finished, smallest dt that went unstable."""
    groups: dict = {}
    for e in res.entries:
        nu = e.point.labels.get("physics.kinematic_viscosity")
        c = e.point.labels.get("physics.sound_speed")
        groups.setdefault((nu, c), []).append(e)
    out = []
    for (nu, c), es in sorted(groups.items()):
        es = sorted(es, key=lambda e: e.case.dt)
        l0 = es[0].case.spacing
        fin = [e for e in es if e.metrics.get("class") in ("stable", "inaccurate")]
        st = [e for e in es if e.metrics.get("class") == "stable"]
        un = [e for e in es if e.metrics.get("class") == "unstable"]
        out.append({
            "nu": nu, "c": c,
            "max_dt_finished": fin[-1].case.dt if fin else None,
            "max_Cc_finished": fin[-1].case.dt * c / l0 if fin else None,
            "max_dt_stable": st[-1].case.dt if st else None,
            "max_Cc_stable": st[-1].case.dt * c / l0 if st else None,
            "min_dt_unstable": un[0].case.dt if un else None,
            "min_Cc_unstable": un[0].case.dt * c / l0 if un else None,
            "first_unstable": (f"{un[0].metrics.get('detector')} @ step {un[0].metrics.get('step')}"
                               if un else None),
            "Cu_est_at_min_unstable": un[0].metrics.get("Cu_est") if un else None,
        })
    return out


DETECTOR_CODE = {"early_leak": "L", "mass_leak": "M", "speed_above_sound": "S", "nonfinite": "N",
                 "energy_blowup": "E", "exception": "X"}
CLASS_STYLE = {"stable": ("o", "tab:green"), "inaccurate": ("s", "tab:orange"),
               "unstable": ("x", "tab:red"), "error": ("*", "k")}


def plot_stability(res: SweepResult, path: Path, title: str) -> Path:
    plt = pyplot()
    nus = sorted({e.point.labels["physics.kinematic_viscosity"] for e in res.entries})
    fig, axes = plt.subplots(1, len(nus), figsize=(max(4.2 * len(nus), 8), 5.0), squeeze=False,
                             sharey=True)
    e0 = res.entries[0]
    l0 = e0.case.spacing
    u_est = None
    for e in res.entries:
        if e.record:
            u_est = e.record["case"]["Cu_est"] * l0 / e.record["case"]["dt"]
            break
    dts = sorted({e.case.dt for e in res.entries})
    cs = sorted({e.case.data["physics"]["sound_speed"] for e in res.entries})
    for ax, nu in zip(axes[0], nus):
        for e in res.entries:
            if e.point.labels["physics.kinematic_viscosity"] != nu:
                continue
            cls = e.metrics.get("class", "not run")
            mk, col = CLASS_STYLE.get(cls, ("+", "grey"))
            ax.scatter([e.case.dt], [e.case.data["physics"]["sound_speed"]], marker=mk, c=col, s=50)
            if cls == "unstable":
                ax.annotate(DETECTOR_CODE.get(e.metrics.get("detector"), "?"),
                            (e.case.dt, e.case.data["physics"]["sound_speed"]), fontsize=6,
                            xytext=(2, 3), textcoords="offset points", color="tab:red")
        x = np.geomspace(min(dts) / 1.5, max(dts) * 1.5, 50)
        ax.plot(x, l0 / x, "b-", lw=1, label="Cc = c dt / l0 = 1 (Eq. 15)")
        ax.plot(x, 0.05 * l0 / x, "b:", lw=0.8, label="Cc = 0.05")
        ax.plot(x, 3 * l0 / x, "b--", lw=0.8, label="Cc = 3")
        if u_est:
            ax.axvline(0.2 * l0 / u_est, color="m", lw=1,
                       label=f"Cu = 0.2 with u = sqrt(2gH) = {u_est:.2f} m/s (Eq. 14)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(min(dts) / 1.5, max(dts) * 1.5)
        ax.set_ylim(min(cs) / 1.3, max(cs) * 1.3)
        ax.set_yticks(cs)
        ax.set_yticklabels([f"{c:g}" for c in cs])
        ax.minorticks_off()
        ax.set_xlabel("dt, s")
        ax.set_title(f"nu = {nu:g} m^2/s", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("sound speed c, m/s")
    for cls, (mk, col) in CLASS_STYLE.items():
        axes[0][-1].scatter([], [], marker=mk, c=col, label=cls)
    h, lab = axes[0][-1].get_legend_handles_labels()
    lab = lab + ["detector: " + ", ".join(f"{v} {k}" for k, v in DETECTOR_CODE.items())]
    h = h + [plt.Line2D([], [], ls="none")]
    fig.legend(h, lab, fontsize=7, loc="lower center", ncol=5, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    save_png(fig, path, dpi=110)
    plt.close(fig)
    return path


def write_stability_report(res: SweepResult, out: Path, args) -> Path:
    case = safe_name("case.name", res.entries[0].case.name if res.entries and res.entries[0].case
                     else Path(res.sweep.case).stem)
    png = plot_stability(res, out / f"stability_{case}.png",
                         f"{case} to t = {args.end_time} s on {res.sweep.impl}: stable / inaccurate "
                         f"(front RMS > {args.threshold:g}) / unstable")
    bnd = measured_boundary(res)
    l0 = res.entries[0].case.spacing
    lines = [f"# Stability map: {case}", "",
             f"Generated by `emps stability-map {case} --impl {res.sweep.impl}` (sweep {res.sweep.id}) "
             f"from real runs on {machine.machine_line()}.", "",
             f"- Axes: dt = {', '.join(f'{d:g}' for d in sorted({e.case.dt for e in res.entries}))} s; "
             f"c = {', '.join(f'{c:g}' for c in sorted({e.case.data['physics']['sound_speed'] for e in res.entries}))} m/s; "
             f"nu = {', '.join(f'{n:g}' for n in sorted({e.point.labels['physics.kinematic_viscosity'] for e in res.entries}))} m^2/s; "
             f"l0 = {l0} m; end time {args.end_time} s; stability check every {args.check_every} steps.",
             "- Classes: **unstable** = a detector of `harness.run.stability` fired (detector @ step); "
             f"**inaccurate** = finished but front RMS error against Martin & Moyce > {args.threshold:g}; "
             "**stable** otherwise.",
             "- Stated limits (paper Eqs. 14-15): Cc = c dt / l0 <= 1.0; Cu = u_max dt / l0 <= 0.2; "
             "the Cu line uses u = sqrt(2 g H) of the water column.", "",
             f"![stability map](stability_{case}.png)", "",
             "## Measured boundary per (nu, c)", ""]
    rows = [[f"{b['nu']:g}", f"{b['c']:g}", fmt_value(b["max_dt_stable"], "g"), fmt_value(b["max_Cc_stable"], ".3g"),
             fmt_value(b["max_dt_finished"], "g"), fmt_value(b["max_Cc_finished"], ".3g"),
             fmt_value(b["min_dt_unstable"], "g"), fmt_value(b["min_Cc_unstable"], ".3g"),
             fmt_value(b["Cu_est_at_min_unstable"], ".3g"), b["first_unstable"] or "-"] for b in bnd]
    lines += [md_table(headers=["nu", "c", "max stable dt", "Cc", "max finished dt", "Cc",
                         "min unstable dt", "Cc", "Cu est", "detector"], rows=rows), ""]
    lines += stability_findings(res, bnd) + [""]
    if getattr(args, "discussion", None):
        lines += [args.discussion, ""]
    lines += ["## Every run", ""]
    rows = []
    for e in sorted(res.entries, key=lambda e: (e.point.labels["physics.kinematic_viscosity"],
                                               e.point.labels["physics.sound_speed"], e.case.dt)):
        m = e.metrics
        rows.append([f"{e.point.labels['physics.kinematic_viscosity']:g}",
                     f"{e.point.labels['physics.sound_speed']:g}", f"{e.case.dt:g}",
                     fmt_value(m.get("Cc"), ".3g"), fmt_value(m.get("Cu_est"), ".3g"), fmt_value(m.get("max_Cu"), ".3g"),
                     m.get("class", ""), m.get("detector") or "-", fmt_value(m.get("step"), "d"),
                     fmt_value(m.get("front_rms"), ".3f"), fmt_value(m.get("solver_s"), ".3g")])
    lines += [md_table(headers=["nu", "c", "dt", "Cc", "Cu est", "max Cu", "class", "detector", "step",
                         "front RMS", "solver s"], rows=rows), ""]
    return write_output(confined(out, f"stability_{case}.md"), "\n".join(lines) + "\n", root=out)


def stability_findings(res: SweepResult, bnd: list) -> list[str]:
    """Where the measured boundary differs from Cc <= 1 and Cu <= 0.2, counted over the runs."""
    fin = [e for e in res.entries if e.metrics.get("class") in ("stable", "inaccurate")]
    un = [e for e in res.entries if e.metrics.get("class") == "unstable"]
    out = ["## Measured boundary against the stated limits", ""]
    if not fin and not un:
        return out + ["No runs yet."]
    cc_fin_over = [e for e in fin if e.metrics["Cc"] > 1.0 + 1e-9]
    cc_un_under = [e for e in un if e.metrics["Cc"] <= 1.0 + 1e-9]
    cu_fin_over = [e for e in fin if e.metrics["Cu_est"] > 0.2 + 1e-9]
    cu_un_under = [e for e in un if e.metrics["Cu_est"] <= 0.2 + 1e-9]
    both_ok_un = [e for e in un if e.metrics["Cc"] <= 1.0 + 1e-9 and e.metrics["Cu_est"] <= 0.2 + 1e-9]
    both_over_fin = [e for e in fin if e.metrics["Cc"] > 1.0 + 1e-9 or e.metrics["Cu_est"] > 0.2 + 1e-9]
    lo = [b["max_Cc_finished"] for b in bnd if b["max_Cc_finished"] and b["min_Cc_unstable"]
          and b["Cu_est_at_min_unstable"] is not None and b["Cu_est_at_min_unstable"] <= 0.2]
    hi = [b["min_Cc_unstable"] for b in bnd if b["max_Cc_finished"] and b["min_Cc_unstable"]
          and b["Cu_est_at_min_unstable"] is not None and b["Cu_est_at_min_unstable"] <= 0.2]

    def pts(es):
        return "; ".join(f"nu {e.point.labels['physics.kinematic_viscosity']:g}, c {e.case.data['physics']['sound_speed']:g}, "
                         f"dt {e.case.dt:g} (Cc {e.metrics['Cc']:.3g}, Cu est {e.metrics['Cu_est']:.3g}"
                         + (f", {e.metrics.get('detector')} @ {e.metrics.get('step')}" if e.metrics.get("class") == "unstable" else "")
                         + ")" for e in es[:8]) + ("; ..." if len(es) > 8 else "")
    out += [f"- {len(fin)} runs finished, {len(un)} went unstable.",
            f"- Finished although Cc > 1 (the Cc limit is conservative there): {len(cc_fin_over)}"
            + (f": {pts(cc_fin_over)}" if cc_fin_over else "") + ".",
            f"- Unstable although Cc <= 1: {len(cc_un_under)}" + (f": {pts(cc_un_under)}" if cc_un_under else "") + ".",
            f"- Finished although the estimated Cu > 0.2: {len(cu_fin_over)}" + (f": {pts(cu_fin_over)}" if cu_fin_over else "") + ".",
            f"- Unstable although the estimated Cu <= 0.2: {len(cu_un_under)}" + (f": {pts(cu_un_under)}" if cu_un_under else "") + ".",
            f"- Unstable inside both stated limits: {len(both_ok_un)}" + (f": {pts(both_ok_un)}" if both_ok_un else "") + "."]
    if lo and hi:
        br = [f"c {b['c']:g}, nu {b['nu']:g}: ({b['max_Cc_finished']:.3g}, {b['min_Cc_unstable']:.3g}]"
              for b in bnd if b["max_Cc_finished"] and b["min_Cc_unstable"]
              and b["Cu_est_at_min_unstable"] is not None and b["Cu_est_at_min_unstable"] <= 0.2]
        common = (f"a common critical Cc in ({max(lo):.3g}, {min(hi):.3g}]" if max(lo) < min(hi) else
                  f"no single critical Cc fits every group (largest finished {max(lo):.3g} > smallest "
                  f"unstable {min(hi):.3g}): the boundary is not a pure Cc line")
        out += [f"- Where Cc decides (estimated Cu <= 0.2 at the first unstable dt), the critical Cc per "
                f"(c, nu) lies in (last finished, first unstable]: {'; '.join(br)}. Over all of them: {common}; "
                f"median bracket ({float(np.median(lo)):.3g}, {float(np.median(hi)):.3g}]."]
    mcu = [e.metrics.get("max_Cu") for e in fin if e.metrics.get("max_Cu") is not None]
    if mcu:
        out += [f"- Largest measured Cu = u_max dt / l0 in a finished run: {max(mcu):.3g} "
                f"(the stated limit is 0.2; runs with measured Cu > 0.2 that finished: "
                f"{sum(x > 0.2 for x in mcu)})."]
    _ = both_over_fin
    return out


def _floats(s: str, field: str = "value") -> list:
    return [check_number(field, x, -math.inf, math.inf) for x in s.split(",") if x.strip()]


def cmd_stability_map(args) -> int:
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    base = dict(parse_override(s) for s in args.overrides)
    sw = stability_sweep(args.case, args.impl, args.threads, _floats(args.dt, "--dt"),
                         _floats(args.c, "--c"), _floats(args.nu, "--nu"), args.end_time,
                         args.check_every)
    sw.base_overrides.update(base)
    if args.discussion_file:             # read (bounded) and outputs checked before any run
        args.discussion = read_text_bounded(args.discussion_file, "--discussion-file", 1 * 2**20)
    check_outputs((Path(args.reports) / "stability.md", Path(args.reports)), what="--reports")
    log(f"== stability map {sw.id}: {len(sw.points())} points on {sw.impl}")
    res = run_sweep(sw, log=log, threshold=args.threshold)
    path = write_stability_report(res, Path(args.reports), args)
    print(result_table(res))
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------- emps stability-map


def add_parser(sub) -> None:
    p = sub.add_parser("stability-map", help="dt x c x nu stability map (resumable) and its report")
    p.add_argument("case", nargs="?", default="dam_break_2d")
    p.add_argument("--impl", default=study_default("stability"), help=impls.help_text())
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--dt", default="1e-4,2e-4,4e-4,6e-4,7.5e-4,9e-4,1.05e-3,1.2e-3,1.5e-3,1.8e-3")
    p.add_argument("--c", default="11,22,33,44,66")
    p.add_argument("--nu", default="1e-6,1e-4,1e-3,1e-2")
    p.add_argument("--end-time", type=option_type("--end-time"), default=0.4)
    p.add_argument("--check-every", type=option_type("--check-every"), default=10)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--threshold", type=option_type("--threshold"), default=INACCURATE_FRONT_RMS)
    p.add_argument("--discussion-file", default=None, help="markdown to insert after the boundary table")
    p.add_argument("--reports", default="reports")
    add_cluster_args(p)
    p.set_defaults(func=cmd_stability_map)
