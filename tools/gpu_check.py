"""GPU checks and GPU benchmarks of the CUDA implementations, in one script.

    python3 -m tools.gpu_check --out DIR [--stages device,agree,sanitize,det,bench,full3d,ncu,latency]
                                 [--budget SECONDS] [--quick]

Builds nothing: the project must be installed first (`pip install --no-build-isolation
--no-deps .`, which builds emps_cuda and emps_cpp through CMake). Runs on a machine with
an NVIDIA GPU (tools/gpu_session.sh). Every timed or whole run is made by the harness
runner and lands as a record in results/records/<machine>/ (studies gpu-variants,
gpu-full3d, gpu-latency); DIR/gpu_check.json summarises the stages with those record ids
and the card's name; a compact table is printed last.

Stages (spec sections 2 and 5):
  device    card name (nvidia-smi), device properties, device-to-device copy ceiling
  agree     python vs cuda-classic vs cuda (and cpp when built) on dam_break_2d from the
            harness's initial state, over the cuda option variants: max |dpos| after 1
            step (< 1e-12 m) and 100 steps (< 1e-9 m), types identical; a coarse 3D
            dam break too
  sanitize  compute-sanitizer memcheck / racecheck / initcheck on small cases
  det       cuda deterministic mode: two runs bitwise identical
  bench     records of the cuda option variants: dam_break_3d whole run (10,000 steps),
            MARIN at 0.02 and 0.01 m, float64 and float32
  full3d    a GPU implementation's whole dam_break_3d run against a CPU reference run by
            observables (both records; the reference is the newest whole CPU run of the
            same case in the records, from any machine, else run here): front within
            1 l0 at every output, ghost count within 1 % of the particles
  ncu, latency   Nsight Compute (tools/gpu_profile.py)
Scheme checked: docs/EMPS-SPEC.md. Deviations: none.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import traceback

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import Case, load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.run.check import observable_agreement as agreement_of_series
from emps_bench.harness.run.check import state_agreement
from emps_bench.harness.run.drive import states_at
from emps_bench.harness.run.runner import RunConfig, run_case
from emps_bench.harness.store.keys import impl_version
from emps_bench.harness.store.results import read_records

from . import gpu_profile
from .gpu_common import Session, avail, diff, initial, sh

SANITIZERS = ("memcheck", "racecheck")
BENCH_CASES = ("dam_break_3d", "marin_0.02", "marin_0.01")


def stage_device(s: Session) -> None:
    from emps_bench import emps_cuda
    smi = sh("nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm,"
             "clocks.mem,power.limit,temperature.gpu --format=csv")
    with open(s.path("nvidia-smi.txt"), "w") as f:
        f.write(sh("nvidia-smi") + "\n" + smi)
    name = sh("nvidia-smi --query-gpu=name --format=csv,noheader").strip().splitlines()
    dev = dict(emps_cuda.device_info())
    dev["nvidia_smi_name"] = name[0] if name else None
    dev["nvidia_smi_query"] = smi.strip()
    bws = []
    nbytes = 1 << 30
    for _ in range(3):
        bws.append(emps_cuda.d2d_bandwidth(nbytes, 20))
    dev["d2d_copy_bytes"] = nbytes
    dev["d2d_bandwidth_GBps"] = [round(b / 1e9, 1) for b in bws]
    dev["d2d_ceiling_GBps"] = round(max(bws) / 1e9, 1)
    s.results["device"] = dev
    s.log(f"device: {dev['nvidia_smi_name']} ({dev['name']}), cc {dev['compute_capability']}, "
        f"{dev['multiprocessors']} SMs, driver {dev['driver_version']}; d2d copy ceiling "
        f"{dev['d2d_ceiling_GBps']} GB/s (read + write)")
    for nm in ("cuda", "cuda-classic", "cpp", "openmp", "cpp-classic"):
        ok, why = avail(nm)
        s.results.setdefault("availability", {})[nm] = "ok" if ok else why


AGREE_CONFIGS = [
    ("cuda-classic", {}),
    ("cuda", {}),
    ("cuda", {"deterministic": False}),
    ("cuda", {"tpp": 1}),
    ("cuda", {"tpp": 16}),
    ("cuda", {"tpp": 32}),
    ("cuda", {"cell_div": 2}),
    ("cuda", {"graph": False}),
    ("cuda", {"conditional": False}),
    ("cuda", {"pad": 0.02}),
    ("cpp", {}),
    ("cpp-classic", {}),
]


def stage_agree(s: Session) -> None:
    res = {"dam_break_2d": {}, "dam_break_3d_l0_0.04": {}}
    s.results["agree"] = res
    # --- 2D, reference python
    case, scene, params, st0 = initial("dam_break_2d")
    t = time.perf_counter()
    ref, _, _ = states_at("python", params, st0, [1, 100])
    s.log(f"agree: python dam_break_2d 100 steps in {time.perf_counter() - t:.1f} s "
        f"({scene.n} particles)")
    for name, extra in AGREE_CONFIGS:
        key = name + (json.dumps(extra, sort_keys=True) if extra else "")
        ok, why = avail(name)
        if not ok:
            res["dam_break_2d"][key] = {"skipped": why}
            continue
        try:
            got, secs, info = states_at(name, params, st0, [1, 100], extra=extra)
            r1, r100 = diff(ref[1], got[1]), diff(ref[100], got[100])
            passed = (state_agreement(ref[1], got[1], 1)["ok"]
                      and state_agreement(ref[100], got[100], 100)["ok"])
            res["dam_break_2d"][key] = {"step1": r1, "step100": r100, "pass": passed,
                                        "graph": info.get("graph"), "rebuilds": info.get("rebuilds")}
            s.log(f"agree 2D {key:32s} 1 step {r1['max_dpos_m']:.2e} m, 100 steps "
                f"{r100['max_dpos_m']:.2e} m, types {'same' if r100['types_equal'] else 'DIFFER'}"
                f" -> {'PASS' if passed else 'FAIL'}  [{info.get('graph', '')}; rebuilds "
                f"{info.get('rebuilds')}]")
        except Exception as exc:  # noqa: BLE001
            res["dam_break_2d"][key] = {"error": f"{type(exc).__name__}: {exc}"}
            s.log(f"agree 2D {key}: ERROR {type(exc).__name__}: {exc}")
            traceback.print_exc()
    s.save()
    # --- 3D coarse (exercises the y axis); reference cpp when built, else python (5 steps)
    case, scene, params, st0 = initial("dam_break_3d", ["geometry.spacing=0.04"])
    ok_cpp, _ = avail("cpp")
    if ok_cpp:
        refname, steps = "cpp", [1, 100]
    else:
        refname, steps = "python", [1, 20]
    t = time.perf_counter()
    ref, _, _ = states_at(refname, params, st0, steps)
    res["dam_break_3d_l0_0.04"]["reference"] = refname
    res["dam_break_3d_l0_0.04"]["particles"] = scene.n
    s.log(f"agree 3D l0=0.04 ({scene.n} particles): reference {refname}, {steps[-1]} steps in "
        f"{time.perf_counter() - t:.1f} s")
    for name, extra in [("cuda-classic", {}), ("cuda", {}), ("cuda", {"cell_div": 2, "tpp": 2})]:
        key = name + (json.dumps(extra, sort_keys=True) if extra else "")
        try:
            got, _, info = states_at(name, params, st0, steps, extra=extra)
            r1, rn = diff(ref[steps[0]], got[steps[0]]), diff(ref[steps[1]], got[steps[1]])
            passed = all(state_agreement(ref[st], got[st], st)["ok"] for st in steps)
            res["dam_break_3d_l0_0.04"][key] = {"step1": r1, f"step{steps[1]}": rn, "pass": passed}
            s.log(f"agree 3D {key:32s} 1 step {r1['max_dpos_m']:.2e} m, {steps[1]} steps "
                f"{rn['max_dpos_m']:.2e} m -> {'PASS' if passed else 'FAIL'}")
        except Exception as exc:  # noqa: BLE001
            res["dam_break_3d_l0_0.04"][key] = {"error": f"{type(exc).__name__}: {exc}"}
            s.log(f"agree 3D {key}: ERROR {exc}")
    s.save()


def inner_sanitize(steps: int) -> None:
    """What compute-sanitizer runs: every variant, a few steps, small cases."""
    for case_name, ov in (("dam_break_2d", []), ("dam_break_3d", ["geometry.spacing=0.04"])):
        case, scene, params, st0 = initial(case_name, ov)
        for name, prec, extra in [("cuda-classic", "f64", {}), ("cuda", "f64", {}),
                                  ("cuda", "f64", {"graph": False}),
                                  ("cuda", "f64", {"conditional": False}),
                                  ("cuda", "f32", {"deterministic": False, "cell_div": 2}),
                                  ("cuda-classic", "f32", {})]:
            got, _, info = states_at(name, params, st0, [1, steps], prec, 1, extra)
            print(f"sanitize-run {case_name} {name} {prec} {extra}: ok, graph={info.get('graph')}",
                  flush=True)


def stage_sanitize(s: Session) -> None:
    res = {}
    s.results["sanitize"] = res
    cs = shutil.which("compute-sanitizer") or "/usr/local/cuda/bin/compute-sanitizer"
    if not os.path.exists(cs):
        res["skipped"] = "compute-sanitizer not found"
        return
    logf = s.path("sanitizer.log")
    steps_of = {"memcheck": 12, "racecheck": 4, "initcheck": 4, "synccheck": 4}
    for tool in s.opts["sanitizers"]:
        steps = steps_of[tool]
        if s.left() < 60:
            res[tool] = "skipped (time budget)"
            continue
        cmd = [cs, "--tool", tool, "--error-exitcode", "7", "--print-limit", "20",
               sys.executable, "-m", "tools.gpu_check", "--inner-sanitize", str(steps)]
        t = time.perf_counter()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=max(30, min(240, s.left() - 30)))
            rc, text = p.returncode, p.stdout + p.stderr
        except subprocess.TimeoutExpired as exc:
            rc, text = "timeout", str(exc.stdout or "") + str(exc.stderr or "")
        with open(logf, "a") as f:
            f.write(f"==== {tool} rc={rc}\n{text}\n")
        summary = [ln for ln in text.splitlines() if "ERROR SUMMARY" in ln or "RACECHECK SUMMARY" in ln]
        res[tool] = {"rc": rc, "summary": summary[-1] if summary else None,
                     "seconds": round(time.perf_counter() - t, 1)}
        s.log(f"sanitize {tool}: rc={rc} {summary[-1] if summary else text[-300:]}")
        s.save()


def stage_det(s: Session) -> None:
    res = {}
    s.results["det"] = res
    case, scene, params, st0 = initial("dam_break_3d")
    steps = 300 if s.quick else 1000
    for extra in ({"deterministic": True}, {"deterministic": False}):
        runs = [states_at("cuda", params, st0, [steps], "f64", 1, extra)[0][steps] for _ in range(2)]
        same = bool(np.array_equal(runs[0].pos, runs[1].pos) and np.array_equal(runs[0].vel, runs[1].vel)
                    and np.array_equal(runs[0].prs, runs[1].prs))
        d = diff(runs[0], runs[1])
        key = "deterministic" if extra["deterministic"] else "atomic_order"
        res[key] = {"steps": steps, "bitwise_identical": same, **d}
        s.log(f"det {key}: {steps} steps of dam_break_3d twice: bitwise identical {same}, "
            f"max |dpos| {d['max_dpos_m']:.2e} m")
    s.save()


def _record_row(rec: dict) -> dict:
    ps = rec["timings"].get("per_step_s") or {}
    return {"record": rec["id"], "status": rec["status"], "impl": rec["impl"]["name"],
            "precision": rec["impl"]["precision"], "steps": rec["steps"],
            "ms_per_step": ps.get("median", float("nan")) * 1e3,
            "ns_per_particle_step": rec["timings"].get("ns_per_particle_step"),
            "info": rec["impl"].get("info") or {}}


def _bench_runs(s: Session, label: str, case: Case, cfgs: list, warm: int, steps) -> None:
    rows = s.results.setdefault("bench", {}).setdefault(label, {"runs": {}})
    for name, prec, extra, n_steps in cfgs:
        if s.left() < 40:
            break
        key = f"{name} {prec} {json.dumps(extra, sort_keys=True) if extra else ''}".strip()
        try:
            rec = run_case(case, RunConfig(impl=name, precision=prec, extra=dict(extra),
                                           steps=n_steps, warmup_steps=warm, repeat=1,
                                           tags={"study": "gpu-variants", "point": key})).record
            rows["particles"] = rec["particles"].get("total")
            r = rows["runs"][key] = _record_row(rec)
            s.log(f"bench {label} {key:44s} {r['ms_per_step']:8.3f} ms/step "
                  f"({r['ns_per_particle_step']:.2f} ns/particle-step) record {r['record']}")
        except Exception as exc:  # noqa: BLE001 - one failed variant must not end the stage
            rows["runs"][key] = {"error": f"{type(exc).__name__}: {exc}"}
            s.log(f"bench {label} {key}: ERROR {exc}")
        s.save()


def stage_bench(s: Session) -> None:
    if "dam_break_3d" in s.opts["bench_cases"]:
        case = load_case("dam_break_3d")
        cfgs = [("cuda", "f64", {}), ("cuda", "f64", {"tpp": 8}), ("cuda", "f64", {"tpp": 32}),
                ("cuda", "f64", {"cell_div": 2, "tpp": 16}), ("cuda", "f64", {"conditional": False}),
                ("cuda", "f64", {"graph": False}), ("cuda", "f64", {"deterministic": False}),
                ("cuda", "f32", {}), ("cuda", "f32", {"tpp": 32}),
                ("cuda-classic", "f64", {}), ("cuda-classic", "f32", {})]
        _bench_runs(s, "dam_break_3d", case, [c + (None,) for c in cfgs], 10, None)
    for label, ov, warm, nst in (("marin_0.02", ["geometry.spacing=0.02"], 50, 300),
                                 ("marin_0.01", ["geometry.spacing=0.01", "run.dt=2.5e-4"], 30, 150)):
        if label not in s.opts["bench_cases"] or s.left() < 60:
            continue
        cfgs = [("cuda", "f64", {}), ("cuda", "f64", {"tpp": 1, "cell_div": 1}),
                ("cuda", "f64", {"tpp": 2, "cell_div": 1}), ("cuda", "f64", {"tpp": 4, "cell_div": 1}),
                ("cuda", "f64", {"tpp": 1, "cell_div": 2}), ("cuda", "f64", {"tpp": 2, "cell_div": 2}),
                ("cuda", "f32", {}), ("cuda", "f32", {"tpp": 1, "cell_div": 2}),
                ("cuda-classic", "f64", {}), ("cuda-classic", "f32", {})]
        if s.quick:
            cfgs = [cfgs[0], cfgs[1], cfgs[4], cfgs[6], cfgs[8]]
        _bench_runs(s, label, load_case("marin_obstacle_3d", ov),
                    [c + (nst if c[0] == "cuda" else max(20, nst // 5),) for c in cfgs], warm, nst)


# --- full3d: two records compared by observables -----------------------------------------

def reference_names(checked: str) -> list[str]:
    """The CPU implementations whose whole run is a reference for `checked`: the baseline,
    then the parallel ones by speed (registry roles), never `checked` itself."""
    names = [impls.role_of("baseline")] + impls.by_speed(impls.with_role("parallel"))
    return [n for n in dict.fromkeys(names)
            if n and n != checked and impls.get(n).device == "cpu"]


def reference_record(case: Case, steps: int, records: list, checked: str) -> dict | None:
    """The reference record over `steps` steps of `case` (any machine, any thread count,
    with its observable series): of the current source of its implementation where one
    exists, the newest."""
    names = reference_names(checked)
    ok = [r for r in records if r.get("case", {}).get("hash") == case.hash
          and r.get("status") == "ok" and r.get("steps") == steps
          and r.get("impl", {}).get("name") in names
          and r.get("impl", {}).get("precision") == "f64" and not r["impl"].get("extra")
          and (r.get("series") or {}).get("front_x")]
    if not ok:
        return None
    current = {n: impl_version(n) for n in {r["impl"]["name"] for r in ok}}
    return max(ok, key=lambda r: ((r.get("tags") or {}).get("impl_version")
                                  == current[r["impl"]["name"]], r.get("date", "")))


def observable_agreement(rec: dict, ref: dict, l0: float, n_particles: int) -> dict:
    """Front (in l0) and ghost count (in % of the particles) of `rec` against `ref` at
    their common output steps: the harness's agreement rule (harness.run.check)."""
    agree = agreement_of_series(rec["series"], ref["series"], l0, n_particles)
    return {"outputs_compared": agree["outputs_compared"],
            "max_front_dev_l0": agree["front_dev_l0"],
            "max_ghost_dev_pct": agree["ghost_dev_pct"], "pass": agree["ok"]}


def _whole_run(case: Case, name: str, steps: int, threads: int = 1) -> dict:
    return run_case(case, RunConfig(impl=name, steps=steps, threads=threads, repeat=1,
                                    tags={"study": "gpu-full3d"})).record


def stage_full3d(s: Session) -> None:
    impl = s.opts["full3d_impl"]
    res = {"impl": impl}
    s.results["full3d"] = res
    case = load_case("dam_break_3d")
    params = derive_params(case)
    steps = min(case.n_steps, 2 * case.output_every) if s.quick else case.n_steps
    rec = _whole_run(case, impl, steps)
    res["record"] = rec["id"]
    ref = reference_record(case, steps, read_records(warn=False).records, impl)
    if ref is None:
        for name in reference_names(impl):
            if avail(name)[0]:
                thr = impls.get(name).clamp_threads(os.cpu_count())
                ref = _whole_run(case, name, steps, thr)
                break
    if ref is None:
        res["error"] = "no CPU reference implementation is available and no reference record exists"
        s.log(f"full3d: {res['error']}")
        s.save()
        return
    res.update(observable_agreement(rec, ref, params.l0, rec["particles"]["total"]))
    res.update({"reference_record": ref["id"], "steps": steps,
                "reference": f"{ref['impl']['name']} threads={ref['impl']['threads']} on "
                             f"{ref['machine'].get('machine_slug')}"})
    s.log(f"full3d {impl} (record {rec['id']}) vs {res['reference']} (record {ref['id']}): "
          f"{steps} steps, {res['outputs_compared']} outputs: max |dfront| "
          f"{res['max_front_dev_l0']:.3f} l0, max dghost {res['max_ghost_dev_pct']:.3f}% -> "
          f"{'PASS' if res['pass'] else 'FAIL'}")
    s.save()


# --- summary and command line ------------------------------------------------------------

def table(results: dict) -> str:
    lines = ["", "=" * 78, "GPU check summary"]
    dev = results.get("device", {})
    lines.append(f"card: {dev.get('nvidia_smi_name')}  driver {dev.get('driver_version')}  "
                 f"d2d ceiling {dev.get('d2d_ceiling_GBps')} GB/s")
    for case_key, rows in results.get("agree", {}).items():
        for k, r in rows.items():
            if isinstance(r, dict) and "pass" in r:
                s1 = r["step1"]["max_dpos_m"]
                sn = [v for kk, v in r.items() if kk.startswith("step") and kk != "step1"][0]["max_dpos_m"]
                lines.append(f"agree {case_key:22s} {k:34s} {s1:9.2e} {sn:9.2e} "
                             f"{'PASS' if r['pass'] else 'FAIL'}")
            elif isinstance(r, dict):
                lines.append(f"agree {case_key:22s} {k:34s} {r.get('skipped') or r.get('error')}"[:150])
    for tool, r in results.get("sanitize", {}).items():
        lines.append(f"sanitize {tool:10s} {r if isinstance(r, str) else (r.get('rc'), r.get('summary'))}")
    for k, r in results.get("det", {}).items():
        lines.append(f"det {k:14s} bitwise identical: {r['bitwise_identical']} (max dpos {r['max_dpos_m']:.1e})")
    for label, rows in results.get("bench", {}).items():
        for k, r in rows.get("runs", {}).items():
            if "error" in r:
                lines.append(f"bench {label:12s} {k:44s} ERROR {r['error'][:60]}")
            else:
                lines.append(f"bench {label:12s} {k:44s} {r['ms_per_step']:8.3f} ms/step "
                             f"{r['ns_per_particle_step']:7.2f} ns/p-step  {r['record']}")
    f3 = results.get("full3d", {})
    if "max_front_dev_l0" in f3:
        lines.append(f"full3d {f3['impl']} vs {f3['reference']}: front {f3['max_front_dev_l0']:.3f} l0, "
                     f"ghosts {f3['max_ghost_dev_pct']:.3f}% over {f3['outputs_compared']} outputs -> "
                     f"{'PASS' if f3['pass'] else 'FAIL'}")
    elif f3:
        lines.append(f"full3d: {f3.get('error')}")
    for r in results.get("ncu", {}).get("kernels", []):
        lines.append(f"ncu {r.get('kernel', '')[:34]:34s} t={r.get('gpu__time_duration.sum')} "
                     f"dram={r.get('dram_GBps')} GB/s ({r.get('dram_pct_of_copy_ceiling')}%) "
                     f"L1={r.get('l1_GBps')} L2={r.get('l2_GBps')}")
    return "\n".join(lines)


STAGES = {"device": stage_device, "agree": stage_agree, "sanitize": stage_sanitize,
          "det": stage_det, "bench": stage_bench, "full3d": stage_full3d, **gpu_profile.STAGES}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="gpu_check", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/gpu-check")
    ap.add_argument("--stages", default="device,agree,sanitize,det,bench,full3d,ncu")
    ap.add_argument("--budget", type=float, default=1e9, help="seconds; later stages are cut short")
    ap.add_argument("--quick", action="store_true", help="fewer configurations, full3d over 2 outputs")
    ap.add_argument("--sanitizers", default=",".join(SANITIZERS),
                    help="compute-sanitizer tools (memcheck,racecheck,initcheck,synccheck)")
    ap.add_argument("--bench-cases", default=",".join(BENCH_CASES))
    ap.add_argument("--full3d-impl", default="cuda", help="implementation checked by full3d")
    ap.add_argument("--inner-sanitize", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.inner_sanitize is not None:
        inner_sanitize(a.inner_sanitize)
        return 0
    stages = [x.strip() for x in a.stages.split(",") if x.strip()]
    bad = [x for x in stages if x not in STAGES]
    if bad:
        ap.error(f"--stages: unknown {', '.join(bad)}; allowed: {', '.join(STAGES)}")
    s = Session(out=a.out, deadline=time.time() + a.budget, quick=a.quick,
                opts={"sanitizers": [x for x in a.sanitizers.split(",") if x],
                      "bench_cases": [x for x in a.bench_cases.split(",") if x],
                      "full3d_impl": a.full3d_impl})
    # the implementation each stage runs: full3d its --full3d-impl, every other stage cuda
    for need in dict.fromkeys(a.full3d_impl if st == "full3d" else "cuda" for st in stages):
        ok, why = avail(need)
        if not ok:
            s.log(f"gpu_check: {need} unavailable: {why}")
            s.results["error"] = f"{need} unavailable: {why}"
            s.save()
            return 2
    rc = 0
    for st in stages:
        if s.left() < 20:
            s.log(f"stage {st}: skipped (time budget)")
            s.results.setdefault("skipped_stages", []).append(st)
            continue
        t = time.perf_counter()
        try:
            STAGES[st](s)
        except Exception as exc:  # noqa: BLE001 - the next stage still runs
            rc = 1
            s.results.setdefault("stage_errors", {})[st] = f"{type(exc).__name__}: {exc}"
            s.log(f"stage {st}: ERROR {type(exc).__name__}: {exc}")
            traceback.print_exc()
        s.results.setdefault("stage_seconds", {})[st] = round(time.perf_counter() - t, 1)
        s.save()
    s.log(table(s.results))
    return rc


if __name__ == "__main__":
    sys.exit(main())
