"""The long still-tank run: `emps still-tank` runs a closed tank at rest for many seconds and
measures, per window, the hydrostatic pressure profile, the surface and centre-of-mass
drift, the kinetic energy and leaks through the walls; reports/stability_still_tank_3d.md."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import load_case, option_type
from emps_bench.harness.core.errors import RunFailed
from emps_bench.harness.core.paths import OutputError, check_outputs, confined, safe_name, save_elsewhere, write_output
from emps_bench.harness.core.present import fmt_value, md_table, pyplot, save_png
from emps_bench.harness.run.drive import Driver
from emps_bench.harness.run.record import unsaved_folders
from emps_bench.harness.store import machine
from emps_bench.harness.studies.sweep import study_default
from emps_bench.impls.base import FLUID, GHOST, State, Unavailable


def leak_report(state: State, inner_hi: list, l0: float) -> dict:
    """Fluid beyond the inner faces of the walls: penetration depth and count
    (a particle more than one spacing past the face has gone through the first layer)."""
    fl = state.types == FLUID
    pos = state.pos[fl]
    lo_face = -0.5 * l0
    depth = np.zeros(len(pos))
    for a, hi in enumerate(inner_hi):
        hi_face = (hi - 1) * l0 + 0.5 * l0 if a < len(inner_hi) - 1 else hi * l0 + 0.5 * l0
        depth = np.maximum(depth, lo_face - pos[:, a])
        depth = np.maximum(depth, pos[:, a] - hi_face)
    return {"max_penetration_l0": float(depth.max() / l0) if len(depth) else 0.0,
            "through_first_layer": int((depth > l0).sum()),
            "n_ghost": int((state.types == GHOST).sum())}


def still_tank_long(case_name: str, impl: str, end_time: float, threads: int = 1,
                    precision: Optional[str] = None, window: float = 1.0,
                    log: Optional[Callable[[str], None]] = None) -> dict:
    """Run a closed still tank for end_time seconds and measure, per window of
    `window` seconds, the layer-averaged pressure against rho g (z_s - z), the
    surface and centre-of-mass heights, the kinetic energy and leaks."""
    from emps_bench.harness.case.params import derive_params
    from emps_bench.harness.case.scene import build_scene
    from emps_bench.harness.run.runner import check_memory
    from emps_bench.harness.run.stability import Monitor
    log = log or (lambda s: None)
    case = load_case(case_name, {"run.end_time": end_time})
    spec = impls.get(impl)
    ok, reason, cls = impls.availability(impl)
    if not ok:
        raise Unavailable(f"{impl} is not available here: {reason}")
    prec = precision or case.data["run"]["precision"]
    check_memory(case, spec, prec)
    scene = build_scene(case)
    params = derive_params(case)
    l0, dt = case.spacing, case.dt
    g = abs(case.data["physics"]["gravity"][-1])
    rho = case.data["physics"]["fluid_density"]
    fluid0 = scene.types == FLUID
    z_top0 = float(scene.pos[fluid0, -1].max())
    surface0 = z_top0 + 0.5 * l0
    com0 = float(scene.pos[fluid0, -1].mean())
    H = surface0 + 0.5 * l0          # depth from the floor's inner face
    inner = [int(round(x / l0)) for x in case.data["geometry"]["tank_inner"]]
    inner.append(int(round(case.data["geometry"]["wall_top"] / l0)))
    solver = Driver(impl, params, prec, threads)
    monitor = Monitor(case, params, scene.initial_state())
    solver.load(scene.initial_state())
    compile_s = solver.prepare()
    n_steps = case.n_steps
    out_every = case.output_every
    wsteps = int(round(window / dt))
    windows = []
    acc: dict = {}
    samples = 0
    solver_s = 0.0
    series = {"t": [], "ke": [], "u_max": [], "com_z": [], "n_fluid": [], "max_pen_l0": []}
    status, failure = "ok", None
    step = 0
    mass = rho * l0 ** case.dim
    while step < n_steps:
        k = min(out_every, n_steps - step)
        solver_s += solver.advance(k)
        step += k
        st = solver.state()
        fl = st.types == FLUID
        bad = monitor.check(step, st)      # the detectors of `emps run` (harness.run.stability)
        if bad:
            status, failure = "unstable", {"detector": bad[0], "detail": bad[1], "step": step,
                                           "t": step * dt}
            log(f"t = {step * dt:5.2f} s: unstable: {bad[0]}: {bad[1]}")
            break
        v2 = (st.vel[fl] ** 2).sum(axis=1)
        lk = leak_report(st, inner, l0)
        series["t"].append(step * dt)
        series["ke"].append(float(0.5 * mass * v2.sum()))
        series["u_max"].append(float(np.sqrt(v2.max())) if v2.size else 0.0)
        series["com_z"].append(float(st.pos[fl, -1].mean()))
        series["n_fluid"].append(int(fl.sum()))
        series["max_pen_l0"].append(lk["max_penetration_l0"])
        if step * dt > window + 0.5 * dt:    # skip the first window (initial pressure waves)
            layer = np.rint(st.pos[fl, -1] / l0).astype(int)
            for kk in np.unique(layer):
                sel = layer == kk
                a = acc.setdefault(int(kk), [0.0, 0.0, 0])
                a[0] += float(st.prs[fl][sel].sum())
                a[1] += float(st.pos[fl, -1][sel].sum())
                a[2] += int(sel.sum())
            samples += 1
        if step % wsteps == 0 or step == n_steps:
            t_end = step * dt
            w = {"t0": t_end - window, "t1": t_end, "leaks": lk,
                 "com_z_drift_l0": (series["com_z"][-1] - com0) / l0,
                 "ke": series["ke"][-1], "u_max": series["u_max"][-1],
                 "surface_z": float(st.pos[fl, -1].max() + 0.5 * l0)}
            if acc:
                layers = sorted(acc)
                z = np.array([acc[q][1] / acc[q][2] for q in layers])
                p = np.array([acc[q][0] / acc[q][2] for q in layers])
                depth = surface0 - z
                deep = depth > H / 3
                rel = np.abs(p[deep] - rho * g * depth[deep]) / (rho * g * depth[deep])
                slope, icpt = np.polyfit(z[deep], p[deep], 1)
                w.update({"p_rel_err_max": float(rel.max()), "p_rel_err_mean": float(rel.mean()),
                          "slope_over_rho_g": float(-slope / (rho * g)),
                          "p_bottom_over_rho_g_H": float(p[0] / (rho * g * (surface0 - z[0]))),
                          "layers": {"z": z.tolist(), "p": p.tolist()}, "samples": samples})
            windows.append(w)
            log(f"t = {t_end:5.2f} s: " + ", ".join(
                f"{k} {v:.4g}" for k, v in w.items() if isinstance(v, float)) + f", leaks {lk}")
            acc, samples = {}, 0
    solver.close()
    return {"case": case.name, "hash": case.hash, "impl": impl, "precision": prec, "threads": threads,
            "particles": scene.counts, "dt": dt, "steps": step, "end_time": end_time,
            "status": status, "failure": failure, "solver_s": solver_s, "compile_s": compile_s,
            "H": H, "surface0": surface0, "com0": com0, "l0": l0, "windows": windows, "series": series,
            "machine": machine.machine_info()["machine_id"]}


def write_still_tank_report(r: dict, out: Path) -> Path:
    plt = pyplot()
    fig, axs = plt.subplots(1, 3, figsize=(13, 4))
    s = r["series"]
    axs[0].semilogy(s["t"], np.maximum(s["ke"], 1e-30))
    axs[0].set_xlabel("t, s"); axs[0].set_ylabel("kinetic energy, J"); axs[0].grid(alpha=0.3)
    axs[1].plot(s["t"], (np.array(s["com_z"]) - r["com0"]) / r["l0"])
    axs[1].set_xlabel("t, s"); axs[1].set_ylabel("centre-of-mass z drift, l0")
    axs[1].grid(alpha=0.3)
    rho_g = 1000 * 9.8
    for w in r["windows"]:
        if "layers" in w:
            z, p = np.array(w["layers"]["z"]), np.array(w["layers"]["p"])
            axs[2].plot(p / 1e3, z, ".-", ms=3, lw=0.8, label=f"{w['t0']:.0f}-{w['t1']:.0f} s")
    zz = np.linspace(0, r["surface0"], 20)
    axs[2].plot(rho_g * (r["surface0"] - zz) / 1e3, zz, "k--", label="rho g (z_s - z)")
    axs[2].set_xlabel("layer-averaged pressure, kPa"); axs[2].set_ylabel("z, m")
    axs[2].legend(fontsize=6); axs[2].grid(alpha=0.3)
    fig.suptitle(f"{r['case']} on {r['impl']} ({r['precision']}), {r['end_time']} s", fontsize=9)
    fig.tight_layout()
    png = confined(out, f"stability_{safe_name('case.name', r['case'])}.png")
    save_png(fig, png, root=out, dpi=110)
    ws = [w for w in r["windows"] if "layers" in w]
    first, last = (ws[0], ws[-1]) if ws else ({}, {})
    lines = [f"# {r['case']}: long run at rest", "",
             f"Generated by `emps still-tank --impl {r['impl']} --end-time {r['end_time']}` on "
             f"{machine.machine_line()}; {r['particles']['fluid']:,} fluid + {r['particles']['wall']:,} wall "
             f"particles, dt = {r['dt']} s, {r['steps']} steps, solver {r['solver_s']:.1f} s, "
             f"status {r['status']}"
             + (f" ({r['failure']['detector']} at step {r['failure']['step']})" if r.get("failure") else "")
             + ".", "",
             "Per window of 1 s (the first second, with the initial pressure waves, is left out of the "
             "pressure averages, so the 0-1 s row has none): layer- and time-averaged fluid pressure against rho g (z_s - z) with "
             "z_s = top fluid site + l0/2; relative error over the lower two thirds of the column; "
             "slope of p(z) over rho g (1 = hydrostatic); centre-of-mass drift (in l0); fluid beyond the "
             "inner wall faces (max penetration in l0; count more than one spacing through) and ghosts.",
             "", f"![still tank](stability_{r['case']}.png)", ""]
    rows = []
    for w in r["windows"]:
        lk = w["leaks"]
        rows.append([f"{w['t0']:.0f}-{w['t1']:.0f}", fmt_value(w.get("p_rel_err_max"), ".3f"),
                     fmt_value(w.get("p_rel_err_mean"), ".3f"), fmt_value(w.get("slope_over_rho_g"), ".4f"),
                     fmt_value(w.get("p_bottom_over_rho_g_H"), ".4f"), fmt_value(w["com_z_drift_l0"], "+.4f"),
                     fmt_value(w["surface_z"], ".4f"), fmt_value(w["ke"], ".3g"), fmt_value(w["u_max"], ".3g"),
                     fmt_value(lk["max_penetration_l0"], ".3f"), str(lk["through_first_layer"]),
                     str(lk["n_ghost"])])
    lines += [md_table(headers=["window s", "p rel err max", "mean", "slope / rho g", "p bottom / rho g h",
                         "COM drift l0", "surface z m", "KE J", "u max m/s", "max pen. l0",
                         "through wall", "ghosts"], rows=rows), ""]
    if ws:
        lines += ["## Drift (first pressure window against the last)", "",
                  f"- slope / rho g: {first['slope_over_rho_g']:.4f} -> {last['slope_over_rho_g']:.4f} "
                  f"({last['slope_over_rho_g'] - first['slope_over_rho_g']:+.4f})",
                  f"- max relative pressure error (deep two thirds): {first['p_rel_err_max']:.3f} -> "
                  f"{last['p_rel_err_max']:.3f}",
                  f"- centre of mass: {first['com_z_drift_l0']:+.4f} l0 -> {last['com_z_drift_l0']:+.4f} l0 "
                  "(from the initial lattice)",
                  f"- kinetic energy: {first['ke']:.3g} J -> {last['ke']:.3g} J; max |u| {first['u_max']:.3g} -> "
                  f"{last['u_max']:.3g} m/s (sqrt(2 g H) = {math.sqrt(2 * 9.8 * r['H']):.3g} m/s)",
                  f"- surface height (top fluid particle + l0/2): {first['surface_z']:.4f} -> "
                  f"{last['surface_z']:.4f} m (initial {r['surface0']:.4f} m)",
                  f"- fluid through a wall layer at the end: {last['leaks']['through_first_layer']}; "
                  f"ghosts {last['leaks']['n_ghost']}; max penetration {last['leaks']['max_penetration_l0']:.3f} l0",
                  ""]
    path = confined(out, f"stability_{safe_name('case.name', r['case'])}.md")
    return write_output(path, "\n".join(lines) + "\n", root=out)


def cmd_still_tank(args) -> int:
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    out = Path(args.reports)
    name = safe_name("case.name", load_case(args.case).name)
    check_outputs((out / f"stability_{name}.md", out), (out / f"stability_{name}.png", out),
                  what="--reports")          # before the long run, not after it
    r = still_tank_long(args.case, args.impl, args.end_time, args.threads, args.precision, log=log)
    try:
        path = write_still_tank_report(r, out)
    except (OSError, OutputError) as exc:    # the run is not lost: its result is saved
        text = json.dumps(r, default=str, allow_nan=True) + "\n"
        saved, tried = save_elsewhere(f"emps-unsaved-still-tank-{name}.json", text, unsaved_folders())
        where = f"the result is saved to {saved}" if saved else f"the result could not be saved ({tried})"
        raise RunFailed(f"emps still-tank: report not written to {out} "
                        f"({getattr(exc, 'strerror', None) or exc}); {where}") from None
    print(f"wrote {path}")
    return 0 if r["status"] == "ok" else 1


# --------------------------------------------------------------------------- emps still-tank


def add_parser(sub) -> None:
    p = sub.add_parser("still-tank", help="long run of a closed tank at rest: hydrostatic drift, leaks")
    p.add_argument("case", nargs="?", default="still_tank_3d")
    p.add_argument("--impl", default=study_default("still_tank"), help=impls.help_text())
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--precision", choices=["f64", "f32"], default=None)
    p.add_argument("--end-time", type=option_type("--end-time"), default=10.0)
    p.add_argument("--reports", default="reports")
    p.set_defaults(func=cmd_still_tank)
