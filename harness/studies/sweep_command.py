"""`emps sweep CASE --impl NAME --vary FIELD=V1,V2,... [--vary ...]`: a sweep (harness.studies.sweep)
run or resumed, printed as a table, with --json / --plot on request; the table and the solver
time / error plot the other studies print and draw too."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from emps_bench import impls
from emps_bench.harness.case.case import CaseError, option_type, parse_override
from emps_bench.harness.core.errors import RunFailed
from emps_bench.harness.core.paths import check_outputs, safe_name, write_output
from emps_bench.harness.core.present import fmt_value, pyplot, save_figure
from emps_bench.harness.plan.distributed import add_cluster_args
from emps_bench.harness.studies.sweep import Sweep, SweepResult, parse_vary, run_sweep
from emps_bench.harness.studies.sweep_metrics import INACCURATE_FRONT_RMS, fmt_labels, pareto


def plot_tradeoff(results: dict, path: Path, title: str = "", key: str = "front_rms",
                  ylabel: str = "front RMS error vs Martin & Moyce (Z)") -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5.5))
    allpts, alllab = [], []
    markers = "osD^v<>ph*"
    for n, (name, res) in enumerate(results.items()):
        xs, ys, labs = [], [], []
        for e in res.entries:
            m = e.metrics
            if m.get("class") in ("stable", "inaccurate") and m.get(key) is not None and m.get("solver_s"):
                xs.append(m["solver_s"])
                ys.append(m[key])
                labs.append(f"{name}: {fmt_labels(e.point.labels)}")
        ax.scatter(xs, ys, marker=markers[n % len(markers)], s=40, label=name, alpha=0.8)
        allpts += list(zip(xs, ys))
        alllab += labs
    idx = pareto(allpts)
    for i in idx:      # only the Pareto-optimal points are labelled (the report's tables list all)
        ax.annotate(alllab[i], allpts[i], fontsize=6, alpha=0.8, xytext=(4, -8),
                    textcoords="offset points")
    if idx:
        ax.plot([allpts[i][0] for i in idx], [allpts[i][1] for i in idx], "k--", lw=1,
                label="Pareto front")
    if allpts:
        ax.set_xscale("log")
        if key == "vs_finest":
            ax.set_yscale("symlog", linthresh=0.01)
    else:
        ax.text(0.5, 0.5, "no finished runs yet", ha="center", transform=ax.transAxes)
    ax.set_xlabel("solver time, s (this machine)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return save_figure(fig, path, dpi=110)


def result_table(res: SweepResult) -> str:
    keys = [a.key for a in res.sweep.axes]
    head = keys + ["status", "class", "steps", "solver s", "front RMS", "vs finest", "Cc", "max Cu"]
    rows = [head]
    for e in res.entries:
        m = e.metrics
        cls = m.get("class", "")
        if cls == "unstable":
            cls += f" ({m.get('detector')} @ {m.get('step')})"
        rows.append([str(e.point.labels.get(k)) for k in keys] + [
            e.record["status"] if e.record else e.action, cls, fmt_value(m.get("steps"), "d"),
            fmt_value(m.get("solver_s"), ".3g"), fmt_value(m.get("front_rms", m.get("probe_rms_m")), ".3f"),
            fmt_value(m.get("vs_finest"), ".3f"), fmt_value(m.get("Cc"), ".3g"), fmt_value(m.get("max_Cu"), ".3g")])
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows)


def cmd_sweep(args) -> int:
    if args.name is not None:
        safe_name("--name", args.name)
    axes = [parse_vary(v) for v in args.vary]
    if not axes:
        raise CaseError("--vary: give at least one axis, e.g. --vary run.dt=1e-4,2e-4")
    base = dict(parse_override(s) for s in args.overrides)
    sw = Sweep(case=args.case, impl=args.impl, axes=axes, base_overrides=base,
               threads=args.threads, precision=args.precision, steps=args.steps, name=args.name,
               repeat=args.repeat)
    impls.get(sw.impl)
    check_outputs(args.json, args.plot, what="output")     # before any run, not after
    n = len(sw.points())
    print(f"sweep {sw.id} ({sw.name or sw.case}): {n} points on {sw.impl}", file=sys.stderr)
    res = run_sweep(sw, dry_run=args.dry_run, threshold=args.threshold, force=args.force,
                    log=lambda s: print(s, file=sys.stderr, flush=True))
    print(result_table(res))
    print(f"ran {res.ran}, resumed {res.resumed}, "
          f"refused {sum(e.action == 'refused' for e in res.entries)}, "
          f"unavailable {sum(e.action == 'unavailable' for e in res.entries)}")
    if args.json:
        write_output(args.json, json.dumps(
            {"sweep": sw.id, "definition": sw.definition(),
             "points": [{"labels": e.point.labels, "action": e.action, "metrics": e.metrics}
                        for e in res.entries]}, indent=1, default=str) + "\n")
    if args.plot:
        plot_tradeoff({sw.name or sw.case: res}, Path(args.plot), title=f"sweep {sw.id}")
    done = [e for e in res.entries if e.record and e.record.get("status") in ("ok", "unstable")]
    if not args.dry_run and not done:
        raise RunFailed(f"emps sweep: no point ran to a result ({len(res.entries)} points: "
                        + ", ".join(sorted({e.record['status'] if e.record else e.action
                                            for e in res.entries})) + ")")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run the product of parameter values (resumable), with metrics")
    p.add_argument("case", help="case name in cases/ or a path to a .toml file")
    p.add_argument("--impl", required=True, help=impls.help_text())
    p.add_argument("--vary", action="append", default=[], metavar="FIELD=V1,V2,...",
                   help="an axis: any case field, or run.precision, threads, impl, impl.KEY "
                        "(RunConfig.extra, e.g. impl.fast_math=true,false); repeatable, product")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="fixed override for every point")
    p.add_argument("--threads", type=option_type("--threads"), default=1)
    p.add_argument("--precision", choices=["f64", "f32"], default=None)
    p.add_argument("--steps", type=option_type("--steps"), default=None, help="steps per run (default: the case's)")
    p.add_argument("--repeat", type=option_type("--repeat"), default=1)
    p.add_argument("--name", default=None, help="a name for the sweep (its study tag and record file)")
    p.add_argument("--threshold", type=option_type("--threshold"), default=INACCURATE_FRONT_RMS,
                   help=f"front RMS error above which a finished run is 'inaccurate' "
                        f"(default {INACCURATE_FRONT_RMS})")
    p.add_argument("--dry-run", action="store_true", help="list what would run, run nothing")
    p.add_argument("--force", action="store_true",
                   help="run every point even if a record exists (another timing sample)")
    p.add_argument("--json", default=None, help="write the points and metrics to this file")
    p.add_argument("--plot", default=None, help="write a solver time / error plot (png)")
    add_cluster_args(p)
    p.set_defaults(func=cmd_sweep)
