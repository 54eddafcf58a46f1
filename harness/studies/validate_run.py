"""`emps validate`: run a case and score it against the reference data sets the
case names (harness/studies/validate.py), or run a convergence study
(harness/studies/convergence.py).

    emps validate CASE --impl NAME [--threads N] [--set k=v ...] [--force]
    emps validate CASE --impl NAME --convergence 0.02,0.01,0.0075,0.005 [--force]

A case whose geometry does not match a reference it names is refused before
any run (exit status 2). Runs are recorded through the normal harness
(results/records/<machine>/<case>__validation.jsonl, or __convergence.jsonl),
so `emps report` regenerates the validation section from the records; a run
with a current record on this machine (same implementation and its version,
precision, threads, options, case hash and measurement definitions: studies/
current.py) is not repeated unless --force: the record is scored instead.
Figures go to reports/validation/.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import CaseError, load_case
from emps_bench.harness.core.errors import RunFailed
from emps_bench.harness.core.paths import OutputError, check_outputs, confined
from emps_bench.harness.core.present import pyplot, save_figure
from emps_bench.harness.studies.references import check_references, named_references
from emps_bench.harness.studies.validate import measurement_current, print_score, score
from emps_bench.harness.studies.validate_plots import plot_record


def cmd_validate(args) -> int:
    """With --json, stdout carries the JSON document only: every line of text goes to stderr."""
    import contextlib
    args.json_out = sys.stdout
    if not getattr(args, "json", False):
        return _validate(args)
    with contextlib.redirect_stdout(sys.stderr):
        return _validate(args)


def _emit_json(args, data: dict) -> None:
    print(json.dumps(data, indent=2, default=float), file=getattr(args, "json_out", None) or sys.stdout,
          flush=True)


def _validate(args) -> int:
    case = load_case(args.case, args.overrides)
    refs = named_references(case)
    if not refs:
        raise CaseError(f"observables: case '{case.name}' names no reference data set (front, "
                        "column_height, gauges, sensors or probes with a reference); nothing to validate")
    # the plots' folder, checked before any run (a run never finishes only to lose its plots)
    check_outputs((Path(args.reports) / "validation" / "plot.png", Path(args.reports)),
                  what="--reports")
    notes = check_references(case)
    for n in notes:
        print(f"reference {n}")
    if getattr(args, "record", None):
        return _score_record(case, args)
    if not args.impl:
        raise CaseError("--impl: name the implementation to run (or --record ID to score a record)")
    if getattr(args, "convergence", None):
        return _convergence(case, args)
    if getattr(args, "factors", False):
        return _factors(case, args)
    from emps_bench.harness.run.config import parse_impl_options
    from emps_bench.harness.run.runner import RunConfig, run_case
    from emps_bench.harness.studies.current import current_record
    extra = parse_impl_options(args.options)
    prior = None
    if not (args.force or args.no_record or args.steps is not None):
        prior = current_record(case, args.impl, args.threads or 1, extra,
                               args.precision or case.data["run"]["precision"])
    if prior is not None:
        print(f"current record {prior['id']} of this run (not repeated; --force runs again)")
        rec = prior
    else:
        cfg = RunConfig(impl=args.impl, steps=args.steps, threads=args.threads,
                        precision=args.precision, progress=sys.stderr.isatty(),
                        record=not args.no_record, tags={"bench": "validation"},
                        sample_sensors=True, extra=extra)
        res = run_case(case, cfg)
        rec = res.record
        if res.path is None:                 # --no-record: no record, so no record id either
            rec = {**rec, "id": None}
    sc = score(rec, case)
    print_score(sc)
    reports = confined(args.reports, "validation")
    try:
        pngs = plot_record(rec, case, reports)
    except (OSError, OutputError) as exc:    # the record is kept: say where it is
        raise RunFailed(f"emps validate: plots not written to {reports} "
                        f"({getattr(exc, 'strerror', None) or exc}); the run's record is "
                        + (f"{rec['id']}" if rec.get("id") else "not kept (--no-record)")) from None
    out = {"impl": args.impl, "case": case.name, "status": rec["status"], "record": rec["id"],
           "plots": [str(p) for p in pngs], **{k: v for k, v in sc.items() if k != "record"}}
    if "front" in out:
        out["front"] = {k: v for k, v in out["front"].items() if k != "points"}
    if pngs:
        out["plot"] = str(pngs[0])
    for p in pngs:
        print(f"  plot -> {p}")
    if args.json:
        _emit_json(args, out)
    return 0 if rec["status"] == "ok" else 1


def _score_record(case, args) -> int:
    """Score an existing record of this case (same case hash) without running."""
    from emps_bench.harness.store.results import load_records, results_dir
    recs = [r for r in load_records(results_dir()) if r.get("id") == args.record]
    if not recs:
        raise CaseError(f"--record: no record '{args.record}' under {results_dir()}/records")
    rec = recs[0]
    if rec.get("case", {}).get("hash") != case.hash:
        raise CaseError(f"--record {args.record}: made for case hash {rec.get('case', {}).get('hash')} "
                        f"('{rec.get('case', {}).get('name')}'), not this case's {case.hash}; allowed: a "
                        "record of the same case and overrides")
    print(f"record {rec['id']}: {rec['impl']['name']} {rec['impl']['threads']}T {rec['impl']['precision']} "
          f"on {rec['machine'].get('cpu_model')}, {rec['steps']} steps, {rec['status']}")
    sc = score(rec, case)
    print_score(sc)
    for p in plot_record(rec, case, confined(args.reports, "validation")):
        print(f"  plot -> {p}")
    if args.json:
        _emit_json(args, {k: v for k, v in sc.items()})
    return 0 if rec["status"] == "ok" else 1


# --------------------------------------------------------------------------- pressure factors
def _factors(case, args) -> int:
    from emps_bench.harness.run.config import parse_impl_options
    from emps_bench.harness.studies import pressure_factors as pf
    if not any(s.get("reference", "none") != "none" for s in case.data["observables"].get("sensors") or []):
        raise CaseError(f"--factors: case '{case.name}' has no pressure sensor with a reference; "
                        "allowed: a case whose observables.sensors name a data set")
    runs = pf.run_levels(case, args.impl, args.threads, args.precision, args.force,
                         not args.no_record, sys.stderr.isatty(), parse_impl_options(args.options))
    rows = pf.factor_rows(runs)
    print(f"pressure factors of {case.name} ({args.impl}, {args.threads} threads; each sensor: "
          "impact-peak ratio / impact-time difference [s] / plateau ratio, and the change against "
          "the baseline):")
    for line in pf.table_lines(rows):
        print(line)
    if args.json:
        _emit_json(args, {"case": case.name, "impl": args.impl, "threads": args.threads, "rows": rows})
    return 0


# --------------------------------------------------------------------------- convergence
def parse_spacings(text: str) -> list:
    try:
        hs = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CaseError(f"--convergence: '{text}' is not a comma-separated list of spacings in m") from None
    if len(hs) < 3 or any(not (h > 0 and math.isfinite(h)) for h in hs) or len(set(hs)) != len(hs):
        raise CaseError(f"--convergence: give three or more distinct spacings > 0 m, got '{text}'")
    return sorted(hs, reverse=True)


def convergence_cases(case, hs: list) -> list:
    from emps_bench.harness.studies.convergence import fixed_pad_overrides
    out = []
    for h in hs:
        ov = dict(case.overrides)
        ov.update(fixed_pad_overrides(case, h))
        out.append(load_case(case.path, ov))
    return out


def _convergence(case, args) -> int:
    from emps_bench.harness.run.config import parse_impl_options
    from emps_bench.harness.run.runner import RunConfig, run_case
    from emps_bench.harness.studies.current import current_record
    extra = parse_impl_options(getattr(args, "options", None))
    hs = parse_spacings(args.convergence)
    cases = convergence_cases(case, hs)
    recs = []
    for ch in cases:
        check_references(ch)
        rec = None if args.force else current_record(ch, args.impl, args.threads, extra,
                                                      args.precision or ch.data["run"]["precision"])
        if rec is not None:
            print(f"l0 = {ch.spacing:g} m: current record {rec['id']} (not repeated; --force runs again)")
        else:
            print(f"l0 = {ch.spacing:g} m: running {args.impl} ({args.threads} threads), "
                  f"{ch.n_steps} steps, domain pads {ch.data['geometry']['domain'].get('pad_min')} / "
                  f"{ch.data['geometry']['domain'].get('pad_max')} spacings", flush=True)
            res = run_case(ch, RunConfig(impl=args.impl, threads=args.threads, precision=args.precision,
                                         progress=sys.stderr.isatty(), record=not args.no_record,
                                         tags={"bench": "convergence"}, sample_sensors=True,
                                         extra=extra))
            rec = res.record if res.path else {**res.record, "id": None}
            if rec["status"] != "ok":
                print(f"  run {rec['id'] or '(not recorded)'} {rec['status']}: {rec.get('failure')}")
                return 1
        recs.append((ch, rec))
    res = convergence_from_records(recs)
    print_convergence(res)
    if res.get("sensors"):
        print_sensor_trend(res["sensors"])
    png = plot_convergence(res, confined(args.reports, "validation", f"{case.name}__convergence.png"))
    print(f"  plot -> {png}")
    if args.json:
        _emit_json(args, {k: v for k, v in res.items() if k != "studies"} |
                   {"studies": {k: {kk: vv for kk, vv in v.items() if kk not in ("x", "curves")}
                                for k, v in res["studies"].items()}})
    return 0


def convergence_from_records(recs: list) -> dict:
    """recs: [(case, record)] of one case at several spacings."""
    from emps_bench.harness.studies.convergence import study
    case0 = recs[0][0]
    refs = named_references(case0)
    g = math.sqrt(sum(x * x for x in case0.data["physics"]["gravity"]))
    studies = {}
    runs = []
    for ch, rec in recs:
        runs.append({"h": ch.spacing, "record": rec["id"], "impl": rec["impl"]["name"],
                     "threads": rec["impl"]["threads"], "particles": rec["particles"]["total"],
                     "fluid": rec["particles"]["fluid"],
                     "ghosts_end": (rec.get("series") or {}).get("n_ghost", [0])[-1],
                     "solver_s": rec["timings"]["solver_s"].get("median"),
                     "machine": rec["machine"].get("cpu_model")})
    if "front" in refs:
        ds = expdata.load(refs["front"])
        curves = []
        for ch, rec in recs:
            s = rec["series"]
            T = np.asarray(s["front_T"], float) * math.sqrt(ds.time_factor / 2.0)
            Z = np.asarray(s["front_Z"], float)
            zmax = rec["observables"].get("front_Zmax", float("inf"))
            # the part before the front reaches the far wall
            hit = np.nonzero(Z >= zmax - 1e-9)[0]
            n = int(hit[0]) if len(hit) else len(Z)
            curves.append((ch.spacing, T[:n], Z[:n]))
        T_e, Z_e = ds.columns["T"], ds.columns["Z"]
        st = study(curves, T_e[T_e > 0], Z_e[T_e > 0])
        st.update({"dataset": refs["front"], "label": ds.label, "xlabel": "T", "ylabel": "Z",
                   "scaling": ds.scaling})
        studies["front"] = st
        if all("front_Z_fixed" in (r.get("series") or {}) for _, r in recs):
            curves = []
            for ch, rec in recs:
                s = rec["series"]
                T = np.asarray(s["front_T"], float) * math.sqrt(ds.time_factor / 2.0)
                Z = np.asarray(s["front_Z_fixed"], float)
                zmax = rec["observables"].get("front_Zmax", float("inf"))
                hit = np.nonzero(Z >= zmax - 1e-9)[0]
                n = int(hit[0]) if len(hit) else len(Z)
                curves.append((ch.spacing, T[:n], Z[:n]))
            st = study(curves, T_e[T_e > 0], Z_e[T_e > 0])
            fh = case0.data["observables"]["measurement"]["front_height"]
            st.update({"dataset": refs["front"], "label": ds.label, "xlabel": "T", "ylabel": "Z",
                       "scaling": ds.scaling + f"; front of the fluid within {fh:g} m of the floor"})
            studies["front_fixed_height"] = st
    if "column_height" in refs and all(measurement_current(r, c) for c, r in recs):
        ds = expdata.load(refs["column_height"])
        curves = []
        for ch, rec in recs:
            col = rec["observables"]["measurements"]["column"]
            s = rec["series"]
            tau = np.asarray(s["t"], float) * ds.time_scale(g, col["a"])
            curves.append((ch.spacing, tau, np.asarray(s["colh_m"], float) / col["height"]))
        tau_e, H_e = ds.columns["tau"], ds.columns["H"]
        st = study(curves, tau_e, H_e)
        st.update({"dataset": refs["column_height"], "label": ds.label, "xlabel": "tau", "ylabel": "H",
                   "scaling": ds.scaling})
        studies["column_height"] = st
    out = {"case": case0.name, "runs": runs, "studies": studies}
    if "sensors" in refs and all(measurement_current(r, c) for c, r in recs):
        out["sensors"] = sensor_trend(recs)
    return out


def sensor_trend(recs: list) -> dict:
    """The impact metrics of each sensor at each spacing (harness/studies/impact_metrics.py),
    and the observed order of each metric's error between successive spacings."""
    rows: dict = {}
    for ch, rec in recs:
        for name, e in (score(rec, ch).get("sensors") or {}).items():
            rows.setdefault(name, []).append(
                {"h": ch.spacing, "peak_ratio": e["peak_ratio"], "impact_dt": e["impact_dt"],
                 "plateau_ratio": e["plateau_ratio"], "goals": e["goals"], "record": rec.get("id")})
    for name, rs in rows.items():
        for a, b in zip(rs, rs[1:]):
            for key, err in (("peak", lambda r: abs(r["peak_ratio"] - 1.0)),
                             ("plateau", lambda r: abs(r["plateau_ratio"] - 1.0))):
                ea, eb = err(a), err(b)
                b[f"{key}_order"] = (math.log(ea / eb) / math.log(a["h"] / b["h"])
                                     if ea > 0 and eb > 0 and math.isfinite(ea + eb) else float("nan"))
    return rows


def print_convergence(res: dict) -> None:
    print(f"convergence study: {res['case']}, domain fixed in metres")
    for r in res["runs"]:
        print(f"  l0 {r['h']:g} m: {r['particles']:,} particles ({r['fluid']:,} fluid), "
              f"{r['ghosts_end']} ghosts at the end"
              + (f", record {r['record']}" if r['record'] else ""))
    for name, st in res["studies"].items():
        o = st["order"]
        print(f"{name} vs {st['dataset']} on {st['xlabel']} in [{st['grid'][0]:.2f}, {st['grid'][1]:.2f}] "
              f"({st['n_exp_points']} experimental points):")
        print(f"  {'l0 [m]':>8} {'RMS vs exp':>11} {'max vs exp':>11} {'RMS vs finest':>14} "
              f"{'time shift':>11} {'RMS shifted':>12}")
        for r in st["rows"]:
            print(f"  {r['h']:8.4g} {r['rms_vs_exp']:11.4f} {r['max_vs_exp']:11.4f} "
                  f"{r['rms_vs_finest']:14.4f} {r['time_shift']:+11.3f} {r['rms_shifted']:12.4f}")
        print(f"  observed order p = {o['p']:.3f} (fit e = C (h^p - h_f^p) over {o['n']} coarser runs, "
              f"log-residual {o['fit_rms_log']:.3f}); three-grid orders "
              + ", ".join(f"{t['p']:.2f}" for t in st["triples"])
              + ("" if st["asymptotic"] else "  [not in the asymptotic range]"))
        print("  successive differences (RMS, mean): " + "; ".join(
            f"{d['h'][0]:g}->{d['h'][1]:g}: {d['rms_diff']:.4f}, {d['mean_diff']:+.4f}" for d in st["successive"]))
        ex = st.get("extrapolated")
        if ex:
            print(f"  Richardson-extrapolated (p = {ex['p_used']:.2f}{', assumed' if ex['p_assumed'] else ''}): RMS vs exp {ex['rms_vs_exp']:.4f} (max {ex['max_vs_exp']:.4f}; "
                  f"time shift {ex['time_shift']:+.3f} -> {ex['rms_shifted']:.4f}); finest run's "
                  f"resolution error {ex['finest_resolution_error']:.4f}")


def print_sensor_trend(rows: dict) -> None:
    from emps_bench.harness.studies.impact_metrics import describe
    print(f"sensors against the experiment at each spacing ({describe()}); order = "
          "log(e_coarse / e_fine) / log(h_coarse / h_fine) of |ratio - 1|:")
    print(f"  {'sensor':>6} {'l0 [m]':>7} {'peak':>6} {'order':>6} {'impact dt':>10} {'plateau':>8} {'order':>6}  goals")
    for name, rs in rows.items():
        for r in rs:
            g = ", ".join(f"{k} {'met' if v else 'missed' if v is False else 'n/a'}"
                          for k, v in r["goals"].items())
            print(f"  {name:>6} {r['h']:7.4g} {r['peak_ratio']:6.2f} {r.get('peak_order', float('nan')):6.2f} "
                  f"{r['impact_dt']:+10.3f} {r['plateau_ratio']:8.2f} {r.get('plateau_order', float('nan')):6.2f}  {g}")


def plot_convergence(res: dict, path: Path) -> Path:
    from emps_bench.harness.studies.validate_plots import STYLES
    plt = pyplot()
    studies = res["studies"]
    n = max(1, len(studies))
    fig, axes = plt.subplots(1, n, figsize=(6.4 * n, 4.8), squeeze=False)
    for ax, (name, st) in zip(axes[0], studies.items()):
        ds = expdata.load(st["dataset"])
        xe = ds.columns["T" if st["xlabel"] == "T" else "tau"]
        ye = ds.columns["Z" if st["ylabel"] == "Z" else "H"]
        ax.plot(xe, ye, "ko", mfc="none", ms=5, label=st["label"])
        x = np.asarray(st["x"])
        for k, (h, y) in enumerate(st["curves"].items()):
            row = st["rows"][k]
            ax.plot(x, y, STYLES[k % 4], lw=1.1,
                    label=f"l0 = {float(h):g} m (RMS {row['rms_vs_exp']:.3f})")
        ex = st.get("extrapolated")
        if ex:
            ax.plot(x, ex["curve"], "k-", lw=2.0, alpha=0.5,
                    label=f"Richardson, p = {ex['p_used']:.2f}{' (assumed)' if ex['p_assumed'] else ''} "
                          f"(RMS {ex['rms_vs_exp']:.3f})")
        ax.set_xlabel(st["xlabel"])
        ax.set_ylabel(st["ylabel"])
        ax.set_title(f"{res['case']}: {name}, domain fixed in metres", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    return save_figure(fig, path, dpi=100, bbox_inches="tight")
