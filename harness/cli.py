"""`emps`: the command line of emps-bench.

  emps list                                  implementations, available or why not
  emps info CASE [--set k=v ...]             particle counts, n0, lambda, steps, Courant numbers (JSON)
  emps run CASE --impl NAME [options]        one run, one record in results/
  emps check CASE --impls a,b,... [--steps N]    agreement (exit 1 on disagreement)
  emps validate CASE --impl NAME             score against the case's reference data, plots under reports/
                                             (--convergence h1,h2,h3,...: convergence study)
Further subcommands (bench, report, sweep, tradeoff, stability-map, still-tank, render,
matrix, compare, results) come from the modules of COMMANDS: each command module declares its
subcommand with add_parser(subparsers), and a new command is that module and its entry.

Global flags: --version; --verbose (third-party start-up output, e.g. Taichi's banner and
warnings, which is otherwise silenced).

Exit status: 0 ok; 1 disagreement / failed run; 2 bad input or unavailable
implementation (no record written). Runs execute their implementation in a child process
(EMPS_IN_PROCESS=1: in this one); with --cluster / --scheduler (sweep, tradeoff,
stability-map, bench) on the workers of a Dask cluster (harness.plan.distributed).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from emps_bench.harness.core.errors import BadInput, RunFailed
from emps_bench import impls
from emps_bench.harness.case.case import CaseError, load_case, option_type
from emps_bench.harness.plan import bench
from emps_bench.harness.report import matrix, report
from emps_bench.harness.run import render
from emps_bench.harness.store import archive, compare
from emps_bench.harness.studies import stability_map, still_tank, sweep_command, tradeoff
from emps_bench.impls.base import Unavailable

# every module that adds a subcommand (its add_parser(sub)), in `emps --help` order
COMMANDS = (bench, report, sweep_command, tradeoff, stability_map, still_tank, render, matrix, compare,
            archive)


def _case_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("case", help="case name in cases/ or a path to a .toml file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any case field, e.g. --set run.dt=5e-4 (repeatable)")


def _run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=option_type("--steps"), default=None,
                   help="number of steps (default: end_time / dt)")
    p.add_argument("--threads", type=option_type("--threads"), default=1,
                   help="threads for threaded CPU implementations")
    p.add_argument("--precision", choices=["f64", "f32"], default=None,
                   help="floating-point precision (default: the case's run.precision)")
    p.add_argument("--strict", action="store_true",
                   help="dt beyond the stability limits (Cc > 1, Cu > 0.2) is an error, not a warning")
    p.add_argument("--option", dest="options", action="append", default=[], metavar="KEY=VALUE",
                   help="an option of the implementation (its registry entry lists them, e.g. "
                        "--option output_pressure=smoothed for python / cpp / openmp; repeatable)")



def cmd_list(args) -> int:
    rows = []
    for name, spec in impls.REGISTRY.items():
        ok, reason, _ = impls.availability(name)
        rows.append({"name": name, "available": ok, "reason": reason, "device": spec.device,
                     "precisions": list(spec.precisions), "threads": spec.threads,
                     "description": spec.description, "origin": spec.origin})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        state = "available" if r["available"] else f"unavailable: {r['reason']}"
        o = r["origin"] or {}
        src = (f"  [{o['distribution']} {o.get('version', '')}]" if o.get("distribution")
               else f"  [external: {o['spec_file']}]" if o.get("spec_file") else "")
        print(f"{r['name']:18s} {r['device']:4s} {'/'.join(r['precisions']):8s} "
              f"{'threads' if r['threads'] else '       '}  {state}{src}")
    return 0


def case_info(case) -> dict:
    from emps_bench.harness.case.params import derive_params, lattice_constants
    from emps_bench.harness.case.scene import lattice_extents
    from emps_bench.harness.run import memory
    from emps_bench.harness.run.runner import build_scene_cached
    from emps_bench.harness.run.stability import courant
    est = memory.check(case)
    scene = build_scene_cached(case)
    p = derive_params(case)
    n0, lam_l02, nn = lattice_constants(case.dim, case.data["physics"]["influence_radius"])
    lim = courant(case, scene.blocks)
    return {
        "case": case.name, "hash": case.hash, "overrides": case.overrides,
        "dimension": case.dim, "spacing_m": case.spacing,
        "particles": {k: v for k, v in scene.counts.items() if k != "lattice"},
        "geometry_lattice": lattice_extents(case, scene),
        "n0": n0, "lambda_m2": p.lam, "lambda_over_l0_sq": lam_l02, "lattice_neighbours": nn,
        "re_m": p.re, "A1": p.A1, "A2": p.A2, "A3": p.A3,
        "dt_s": case.dt, "end_time_s": case.data["run"]["end_time"], "steps": case.n_steps,
        "output_every": case.output_every,
        "Cc": lim.Cc, "Cu_estimated": lim.Cu_est, "u_estimated_m_s": lim.u_est,
        "c_over_u_estimated": lim.c_over_u_est, "warnings": lim.warnings,
        "domain_m": {"min": list(p.domain_min), "max": list(p.domain_max)},
        "observables": case.observables,
        "memory_estimate_bytes": {**est["parts"], "total": est["host_bytes"],
                                  "note": "the harness with a reference implementation; "
                                          "`emps run` checks the chosen one's"},
    }


def cmd_info(args) -> int:
    case = load_case(args.case, args.overrides)
    info = case_info(case)
    if case.name == "marin_obstacle_3d":
        paper = {0.04: 36014, 0.03: 68505, 0.02: 181298}
        info["paper_particles"] = paper.get(round(case.spacing, 6))
    print(json.dumps(info, indent=2))
    return 0


def cmd_run(args) -> int:
    from emps_bench.harness.run.measure import sampling_of_runs
    from emps_bench.harness.run.config import parse_impl_options
    from emps_bench.harness.run.runner import RunConfig, run_case, validate_config
    case = load_case(args.case, args.overrides)
    cfg = RunConfig(impl=args.impl, steps=args.steps, threads=args.threads, precision=args.precision,
                    repeat=args.repeat, warmup_steps=args.warmup, strict=args.strict,
                    progress=not args.no_progress and sys.stderr.isatty() or args.progress,
                    record=not args.no_record, sample_sensors=sampling_of_runs(case),
                    extra=parse_impl_options(args.options))
    validate_config(case, cfg)          # before any folder is made from these names
    if args.snapshots:
        from emps_bench.harness.run.render import parse_snapshots, snapshot_run_dir
        cfg.snapshot_every = parse_snapshots(args.snapshots)
        cfg.snapshot_dir = str(snapshot_run_dir(case.name, args.impl))
        cfg.tags = {**cfg.tags, "snapshots": cfg.snapshot_dir}
    res = run_case(case, cfg)
    rec = res.record
    if cfg.snapshot_dir:
        from emps_bench.harness.run.render import finish_snapshots
        print(f"  snapshots -> {finish_snapshots(cfg.snapshot_dir, rec)}")
    t = rec["timings"]
    ps = t.get("per_step_s", {})
    print(f"{rec['impl']['name']} on {case.name}: status {rec['status']}"
          + (f" ({rec['failure']['detector']} at step {rec['failure']['step']}: {rec['failure']['detail']})"
             if rec["failure"] else ""))
    print(f"  particles {rec['particles']['total']:,}, steps {rec['steps']}/{rec['steps_requested']}, "
          f"precision {rec['impl']['precision']}, threads {rec['impl']['threads']}")
    if ps:
        print(f"  per step {ps['median'] * 1e3:.3f} ms (median; p25 {ps['p25'] * 1e3:.3f}, "
              f"p75 {ps['p75'] * 1e3:.3f}), {t['ns_per_particle_step']:.1f} ns/particle-step")
    print(f"  setup {t.get('setup_s', 0):.3f} s, compile {t.get('compile_s', 0):.3f} s, "
          f"solver {t['solver_s'].get('median', 0):.3f} s, output {t['output_s']:.3f} s")
    noisy = (t.get("noise") or {}).get("unstable")
    if noisy:
        print(f"  warning: unstable timing: {noisy}")
    if res.path:
        print(f"  record {rec['id']} -> {res.path}")
    return 0 if rec["status"] == "ok" else 1


def cmd_check(args) -> int:
    if args.contract:
        return cmd_contract(args)
    from emps_bench.harness.run.check import check
    if not args.case or not args.impls:
        raise BadInput("emps check: give CASE --impls a,b,... (agreement) or --contract NAME")
    case = load_case(args.case, args.overrides)
    names = impls.select(args.impls)
    for n in names:
        impls.get(n)
    res = check(case, names, args.steps, threads=args.threads, skip_unavailable=args.skip_unavailable)
    print(res.table())
    print(res.verdict)
    if res.unstable:      # as `emps run` classifies these runs: not a clean agreement
        print(f"emps: error: check: {res.verdict} (the runs were classified as `emps run` "
              "classifies them: harness/run/stability.py)", file=sys.stderr)
    return res.exit_status


def cmd_contract(args) -> int:
    """The implementation contract on one implementation: a table, exit 0 / 1 / 2."""
    from emps_bench.harness.run.contract import run_contract, table
    name = args.contract
    impls.get(name)
    ok, reason, _ = impls.availability(name)
    if not ok:
        raise Unavailable(f"{name} is not available here: {reason}")
    outcomes = run_contract(name)
    print(table(name, outcomes))
    return 1 if any(o.status == "fail" for o in outcomes) else 0


def cmd_validate(args) -> int:
    """Scores against the reference data sets the case names (harness/studies/validate_run.py)."""
    from emps_bench.harness.studies.validate_run import cmd_validate as run_validate
    return run_validate(args)


def version() -> str:
    """The installed package's version, else the source tree's pyproject.toml."""
    from importlib import metadata
    try:
        return metadata.version("emps-bench")
    except metadata.PackageNotFoundError:
        import tomllib
        from pathlib import Path
        with open(Path(__file__).resolve().parent.parent / "pyproject.toml", "rb") as f:
            return tomllib.load(f)["project"]["version"]


def cmd_machine(args) -> int:
    """This host and its machine type; --name gives the host a name (kept in its machine file)."""
    from emps_bench.harness.store import machine
    m = machine.name_host(args.name) if args.name else machine.machine_info()
    h = machine.host(m)
    out = {"host_id": m["host_id"], "host_name": m.get("host_name"), "machine_file": h["machine_file"],
           "persistent": h["persistent"], "machine_id": m["machine_id"], "machine_slug": m["machine_slug"],
           "cpu_model": m["cpu_model"], "logical_cores": m["logical_cores"],
           "physical_cores": m["physical_cores"], "ram_bytes": m["ram_bytes"], "gpus": m["gpus"],
           "records_folder": f"results/records/{machine.host_slug(m)}/"}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"host      {m.get('host_name') or '(unnamed: emps machine --name NAME)'} (id {m['host_id']}"
          + ("" if h["persistent"] else ", this process only: no machine file") + ")")
    print(f"file      {h['machine_file']}" + (f" ({h['note']})" if h.get("note") else ""))
    print(f"type      {m['cpu_model']}, {m['logical_cores']} logical / {m['physical_cores']} physical "
          f"cores, {m['ram_bytes'] / 2**30:.0f} GiB"
          + "".join(f"; {g['name']} (driver {g['driver']})" for g in m["gpus"])
          + f" (machine_id {m['machine_id']})")
    print(f"records   {out['records_folder']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="emps", description="EMPS cross-implementation benchmark harness",
        epilog="Records go to ./results/ (the results folder of the current directory), or to "
               "$EMPS_RESULTS_DIR where it is set; `emps report` writes reports/ beside the results "
               "folder (--out to choose). Built-in cases are found by name from any folder, a "
               "case file of your own by its path. This host's id and name: `emps machine`.")
    ap.add_argument("--version", action="version", version=f"emps-bench {version()}")
    ap.add_argument("--verbose", action="store_true",
                    help="show third-party start-up output (Taichi's banner and warnings)")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("list", help="implementations, available or why not")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("machine", help="this host (its id, name and machine file) and its machine type")
    p.add_argument("--name", default=None, help="name this host (letters, digits, _ . -; at most 40)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_machine)

    p = sub.add_parser("info", help="case summary as JSON")
    _case_args(p)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("run", help="run a case on one implementation and write a record")
    _case_args(p)
    p.add_argument("--impl", required=True, help=impls.help_text())
    _run_args(p)
    p.add_argument("--repeat", type=option_type("--repeat"), default=1,
                   help="repeat the timed run (median and spread)")
    p.add_argument("--warmup", type=option_type("--warmup"), default=None,
                   help="warm-up steps before timing")
    p.add_argument("--no-record", action="store_true", help="do not write a record")
    p.add_argument("--progress", action="store_true", help="progress bar even when not a terminal")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--snapshots", default=None, metavar="every=N",
                   help="write VTK snapshots (position, velocity, pressure, type) every N steps "
                        "under reports/snapshots/ (git-ignored); `emps render DIR` draws them")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("check", help="agreement between implementations (spec section 5); "
                                     "--contract NAME: the implementation contract on one")
    p.add_argument("case", nargs="?", default=None, help="case name in cases/ or a path to a .toml file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any case field, e.g. --set run.dt=5e-4 (repeatable)")
    p.add_argument("--impls", default=None,
                   help=impls.help_text("comma-separated implementations, the first the reference; "
                                        "or cpu / gpu / all (the reference, then those of the registry)"))
    p.add_argument("--contract", default=None, metavar="NAME",
                   help="run the implementation contract (impls/CONTRACT.md) on NAME: a pass/fail "
                        "table; exit 0 all pass, 1 a failure, 2 bad input or unavailable")
    p.add_argument("--steps", type=option_type("--steps"), default=1)
    p.add_argument("--threads", type=option_type("--threads"), default=2)
    p.add_argument("--skip-unavailable", action="store_true",
                   help="skip unavailable implementations (with the reason) instead of failing")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("validate", help="score against the reference data sets the case names (front, "
                                        "column height, MARIN gauges and sensors); --convergence study")
    _case_args(p)
    p.add_argument("--impl", required=False, default=None,
                   help=impls.help_text("implementation to run (required unless --record)"))
    _run_args(p)
    p.add_argument("--reports", default="reports", help="folder for the plot")
    p.add_argument("--no-record", action="store_true")
    p.add_argument("--json", action="store_true")
    p.add_argument("--convergence", default=None, metavar="H1,H2,H3[,...]",
                   help="convergence study: run at these spacings (m) with the domain fixed in metres")
    p.add_argument("--factors", action="store_true",
                   help="the pressure-factor study: the case and one controlled change of it per level "
                        "(resolution, sensor kernel and filter, sensor source, sound speed and step, "
                        "output pressure), each level's effect on the sensors' impact metrics")
    p.add_argument("--force", action="store_true",
                   help="run again even with a current record (a plain run, --convergence, --factors)")
    p.add_argument("--record", default=None, metavar="ID",
                   help="score an existing record (results/records) instead of running")
    p.set_defaults(func=cmd_validate)

    for mod in COMMANDS:
        mod.add_parser(sub)
    for p in sub.choices.values():      # `emps CMD --verbose` as well as `emps --verbose CMD`
        if not any("--verbose" in a.option_strings for a in p._actions):
            p.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS,
                           help="show third-party start-up output")
    return ap


def set_verbose(on: bool) -> None:
    """Third-party start-up output (Taichi's banner, its log below errors) shown or silenced;
    the environment carries it to the child processes that run implementations."""
    if on:
        os.environ["EMPS_VERBOSE"] = "1"
    else:
        os.environ.pop("EMPS_VERBOSE", None)
        os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")


def main(argv=None) -> int:
    from emps_bench.harness.run import runner
    ap = build_parser()
    args = ap.parse_args(argv)
    set_verbose(bool(getattr(args, "verbose", False)) or os.environ.get("EMPS_VERBOSE") == "1")
    # every run of the command line executes its implementation in a child process (a native
    # crash becomes an `error` record); EMPS_IN_PROCESS=1 runs it in this process instead
    before = runner.ISOLATE
    runner.ISOLATE = os.environ.get("EMPS_IN_PROCESS", "0") in ("", "0")
    try:
        if getattr(args, "cluster", None) or getattr(args, "scheduler", None):
            from emps_bench.harness.plan.distributed import using  # the plan's runs on a Dask cluster
            with using(args.cluster, args.scheduler):
                return int(args.func(args) or 0)
        return int(args.func(args) or 0)
    except (CaseError, BadInput, Unavailable, impls.UnknownImplementation) as exc:
        print(f"emps: error: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"emps: error: {exc}", file=sys.stderr)
        return 1
    except (ArithmeticError, ValueError, RuntimeError, OSError, RecursionError) as exc:
        # the input was accepted, the work failed: a failed run (1), never "bad input"
        if os.environ.get("EMPS_VERBOSE") == "1":
            import traceback
            traceback.print_exc()
        print(f"emps: error: the {getattr(args, 'command', 'command')} failed: "
              f"{type(exc).__name__}: {str(exc)[:500]}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("emps: interrupted", file=sys.stderr)
        return 130
    finally:
        runner.ISOLATE = before


if __name__ == "__main__":
    sys.exit(main())
