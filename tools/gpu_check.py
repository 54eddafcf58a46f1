"""GPU checks and GPU benchmarks of the CUDA implementations, in one script.

    python3 -m tools.gpu_check --out DIR [--stages device,agree,sanitize,det,bench,full3d,ncu]
                                 [--budget SECONDS] [--quick]

Builds nothing: the project must be installed first (`pip install --no-build-isolation
--no-deps .`, which builds emps_cuda and emps_cpp through CMake). Runs on a machine with
an NVIDIA GPU (`make gpu-check`) and writes DIR/gpu_check.json (all numbers, with the
card's name), DIR/gpu_check.log and the tool logs; prints a compact table last.

Stages (spec sections 2 and 5):
  device    card name (nvidia-smi), device properties, device-to-device copy ceiling
  agree     python vs cuda-classic vs cuda (and cpp/openmp when built) on dam_break_2d
            from the harness's initial state: max |dpos| after 1 step (< 1e-12 m) and
            100 steps (< 1e-9 m), types identical; a coarse 3D dam break too
  sanitize  compute-sanitizer memcheck / racecheck / initcheck on small cases
  det       cuda deterministic mode: two runs bitwise identical
  bench     dam_break_3d whole run (10,000 steps), MARIN at 0.02 and 0.01 m: solver time,
            ns per particle-step, float64 and float32
  full3d    cuda vs cpp (or openmp) over the whole dam_break_3d by observables: front within
            1 l0 at every output, ghost count within 1% of the particles
  ncu       Nsight Compute counters of the step kernels (bytes moved, time) -> achieved
            bandwidth against the measured copy ceiling
  latency   dam_break_3d step time (graph replay, stream launches) against the sum of the
            step's kernel durations (ncu): launches per step, gap, occupancy, L1 per kernel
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

import impls
from impls.base import State

from harness.case import load_case
from harness.drive import Driver, states_at
from harness.machine import machine_info
from harness.params import derive_params
from harness.scene import build_scene

RESULTS: dict = {}
OUT = "."
DEADLINE = float("inf")
FULL3D_IMPL = "cuda"
REF_CACHE = None
T0 = time.time()


def log(*a) -> None:
    msg = " ".join(str(x) for x in a)
    print(msg, flush=True)


def save() -> None:
    with open(os.path.join(OUT, "gpu_check.json"), "w") as f:
        json.dump(RESULTS, f, indent=1, default=str)


def left() -> float:
    return DEADLINE - time.time()


# ---------------------------------------------------------------- helpers
def initial(case_name: str, overrides=None):
    case = load_case(case_name, overrides or [])
    scene = build_scene(case)
    params = derive_params(case)
    st = scene.initial_state()
    return case, scene, params, st


def make(name: str, params, precision="f64", extra=None, threads=1) -> Driver:
    return Driver(name, params, precision, threads, extra)


def snapshots(name, params, st0, steps_list, precision="f64", extra=None, threads=1):
    """States after each cumulative step count in steps_list, and solver seconds."""
    return states_at(name, params, st0, steps_list, precision, threads, extra)


def diff(a: State, b: State) -> dict:
    dpos = float(np.max(np.abs(a.pos - b.pos))) if len(a.types) else 0.0
    dvel = float(np.max(np.abs(a.vel - b.vel))) if len(a.types) else 0.0
    dprs = float(np.max(np.abs(a.prs - b.prs))) if len(a.types) else 0.0
    return {"max_dpos_m": dpos, "max_dvel": dvel, "max_dprs_Pa": dprs,
            "types_equal": bool(np.array_equal(a.types, b.types)),
            "nan": bool(np.isnan(b.pos).any())}


def avail(name: str):
    ok, why, _ = impls.availability(name)
    return ok, why


def sh(cmd: str, timeout=30) -> str:
    try:
        return subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=timeout).stdout
    except Exception as exc:  # noqa: BLE001
        return f"({cmd}: {exc})"


# ---------------------------------------------------------------- stages
def stage_device(quick: bool) -> None:
    import emps_cuda
    smi = sh("nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm,"
             "clocks.mem,power.limit,temperature.gpu --format=csv")
    with open(os.path.join(OUT, "nvidia-smi.txt"), "w") as f:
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
    RESULTS["device"] = dev
    log(f"device: {dev['nvidia_smi_name']} ({dev['name']}), cc {dev['compute_capability']}, "
        f"{dev['multiprocessors']} SMs, driver {dev['driver_version']}; d2d copy ceiling "
        f"{dev['d2d_ceiling_GBps']} GB/s (read + write)")
    for nm in ("cuda", "cuda-classic", "cpp", "openmp", "cpp-classic"):
        ok, why = avail(nm)
        RESULTS.setdefault("availability", {})[nm] = "ok" if ok else why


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


def stage_agree(quick: bool) -> None:
    res = {"dam_break_2d": {}, "dam_break_3d_l0_0.04": {}}
    RESULTS["agree"] = res
    # --- 2D, reference python
    case, scene, params, st0 = initial("dam_break_2d")
    t = time.perf_counter()
    ref, _, _ = snapshots("python", params, st0, [1, 100])
    log(f"agree: python dam_break_2d 100 steps in {time.perf_counter() - t:.1f} s "
        f"({scene.n} particles)")
    for name, extra in AGREE_CONFIGS:
        key = name + (json.dumps(extra, sort_keys=True) if extra else "")
        ok, why = avail(name)
        if not ok:
            res["dam_break_2d"][key] = {"skipped": why}
            continue
        try:
            got, secs, info = snapshots(name, params, st0, [1, 100], extra=extra)
            r1, r100 = diff(ref[1], got[1]), diff(ref[100], got[100])
            passed = (r1["max_dpos_m"] < 1e-12 and r100["max_dpos_m"] < 1e-9
                      and r1["types_equal"] and r100["types_equal"])
            res["dam_break_2d"][key] = {"step1": r1, "step100": r100, "pass": passed,
                                        "graph": info.get("graph"), "rebuilds": info.get("rebuilds")}
            log(f"agree 2D {key:32s} 1 step {r1['max_dpos_m']:.2e} m, 100 steps "
                f"{r100['max_dpos_m']:.2e} m, types {'same' if r100['types_equal'] else 'DIFFER'}"
                f" -> {'PASS' if passed else 'FAIL'}  [{info.get('graph', '')}; rebuilds "
                f"{info.get('rebuilds')}]")
        except Exception as exc:  # noqa: BLE001
            res["dam_break_2d"][key] = {"error": f"{type(exc).__name__}: {exc}"}
            log(f"agree 2D {key}: ERROR {type(exc).__name__}: {exc}")
            traceback.print_exc()
    save()
    # --- 3D coarse (exercises the y axis); reference cpp when built, else python (5 steps)
    case, scene, params, st0 = initial("dam_break_3d", ["geometry.spacing=0.04"])
    ok_cpp, _ = avail("cpp")
    if ok_cpp:
        refname, steps = "cpp", [1, 100]
    else:
        refname, steps = "python", [1, 20]
    t = time.perf_counter()
    ref, _, _ = snapshots(refname, params, st0, steps)
    res["dam_break_3d_l0_0.04"]["reference"] = refname
    res["dam_break_3d_l0_0.04"]["particles"] = scene.n
    log(f"agree 3D l0=0.04 ({scene.n} particles): reference {refname}, {steps[-1]} steps in "
        f"{time.perf_counter() - t:.1f} s")
    for name, extra in [("cuda-classic", {}), ("cuda", {}), ("cuda", {"cell_div": 2, "tpp": 2})]:
        key = name + (json.dumps(extra, sort_keys=True) if extra else "")
        try:
            got, _, info = snapshots(name, params, st0, steps, extra=extra)
            r1, rn = diff(ref[steps[0]], got[steps[0]]), diff(ref[steps[1]], got[steps[1]])
            passed = (r1["max_dpos_m"] < 1e-12 and rn["max_dpos_m"] < 1e-9 and rn["types_equal"])
            res["dam_break_3d_l0_0.04"][key] = {"step1": r1, f"step{steps[1]}": rn, "pass": passed}
            log(f"agree 3D {key:32s} 1 step {r1['max_dpos_m']:.2e} m, {steps[1]} steps "
                f"{rn['max_dpos_m']:.2e} m -> {'PASS' if passed else 'FAIL'}")
        except Exception as exc:  # noqa: BLE001
            res["dam_break_3d_l0_0.04"][key] = {"error": f"{type(exc).__name__}: {exc}"}
            log(f"agree 3D {key}: ERROR {exc}")
    save()


def inner_sanitize(steps: int) -> None:
    """What compute-sanitizer runs: every variant, a few steps, small cases."""
    for case_name, ov in (("dam_break_2d", []), ("dam_break_3d", ["geometry.spacing=0.04"])):
        case, scene, params, st0 = initial(case_name, ov)
        for name, prec, extra in [("cuda-classic", "f64", {}), ("cuda", "f64", {}),
                                  ("cuda", "f64", {"graph": False}),
                                  ("cuda", "f64", {"conditional": False}),
                                  ("cuda", "f32", {"deterministic": False, "cell_div": 2}),
                                  ("cuda-classic", "f32", {})]:
            got, _, info = snapshots(name, params, st0, [1, steps], prec, extra)
            print(f"sanitize-run {case_name} {name} {prec} {extra}: ok, graph={info.get('graph')}",
                  flush=True)


def stage_sanitize(quick: bool) -> None:
    res = {}
    RESULTS["sanitize"] = res
    cs = shutil.which("compute-sanitizer") or "/usr/local/cuda/bin/compute-sanitizer"
    if not os.path.exists(cs):
        res["skipped"] = "compute-sanitizer not found"
        return
    logf = os.path.join(OUT, "sanitizer.log")
    steps_of = {"memcheck": 12, "racecheck": 4, "initcheck": 4, "synccheck": 4}
    for tool in SANITIZERS:
        steps = steps_of[tool]
        if left() < 60:
            res[tool] = "skipped (time budget)"
            continue
        cmd = [cs, "--tool", tool, "--error-exitcode", "7", "--print-limit", "20",
               sys.executable, "-m", "tools.gpu_check", "--inner-sanitize", str(steps)]
        t = time.perf_counter()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=max(30, min(240, left() - 30)))
            rc, text = p.returncode, p.stdout + p.stderr
        except subprocess.TimeoutExpired as exc:
            rc, text = "timeout", str(exc.stdout or "") + str(exc.stderr or "")
        with open(logf, "a") as f:
            f.write(f"==== {tool} rc={rc}\n{text}\n")
        summary = [ln for ln in text.splitlines() if "ERROR SUMMARY" in ln or "RACECHECK SUMMARY" in ln]
        res[tool] = {"rc": rc, "summary": summary[-1] if summary else None,
                     "seconds": round(time.perf_counter() - t, 1)}
        log(f"sanitize {tool}: rc={rc} {summary[-1] if summary else text[-300:]}")
        save()


def stage_det(quick: bool) -> None:
    res = {}
    RESULTS["det"] = res
    case, scene, params, st0 = initial("dam_break_3d")
    steps = 300 if quick else 1000
    for extra in ({"deterministic": True}, {"deterministic": False}):
        runs = [snapshots("cuda", params, st0, [steps], "f64", extra)[0][steps] for _ in range(2)]
        same = bool(np.array_equal(runs[0].pos, runs[1].pos) and np.array_equal(runs[0].vel, runs[1].vel)
                    and np.array_equal(runs[0].prs, runs[1].prs))
        d = diff(runs[0], runs[1])
        key = "deterministic" if extra["deterministic"] else "atomic_order"
        res[key] = {"steps": steps, "bitwise_identical": same, **d}
        log(f"det {key}: {steps} steps of dam_break_3d twice: bitwise identical {same}, "
            f"max |dpos| {d['max_dpos_m']:.2e} m")
    save()


def timed_run(name, params, st0, warm, steps, precision="f64", extra=None):
    with make(name, params, precision, extra) as s:
        s.load(st0)
        s.prepare()
        s.advance(warm)
        secs = s.advance(steps)
        st = s.state()
        info = s.info()
    bad = bool(np.isnan(st.pos).any())
    return secs, info, st, bad


def stage_bench(quick: bool) -> None:
    res = RESULTS.setdefault("bench", {})
    # --- dam_break_3d, whole run
    case, scene, params, st0 = initial("dam_break_3d")
    steps = case.n_steps
    rows = res.setdefault("dam_break_3d", {"particles": scene.n, "steps": steps, "runs": {}})
    cfgs = [("cuda", "f64", {}), ("cuda", "f64", {"tpp": 8}), ("cuda", "f64", {"tpp": 32}),
            ("cuda", "f64", {"cell_div": 2, "tpp": 16}), ("cuda", "f64", {"conditional": False}),
            ("cuda", "f64", {"graph": False}), ("cuda", "f64", {"deterministic": False}),
            ("cuda", "f32", {}), ("cuda", "f32", {"tpp": 32}),
            ("cuda-classic", "f64", {}), ("cuda-classic", "f32", {})]
    if "dam_break_3d" not in BENCH_CASES:
        cfgs = []
    for name, prec, extra in cfgs:
        if left() < 40:
            break
        key = f"{name} {prec} {json.dumps(extra, sort_keys=True) if extra else ''}".strip()
        try:
            secs, info, st, bad = timed_run(name, params, st0, 0, steps, prec, extra)
            rows["runs"][key] = {"seconds": secs, "us_per_step": secs / steps * 1e6,
                                 "ns_per_particle_step": secs / steps / scene.n * 1e9,
                                 "nan": bad, "info": info}
            log(f"bench dam_break_3d {key:44s} {secs:8.3f} s ({secs / steps * 1e6:7.1f} us/step)"
                f" tpp={info.get('tpp', 1)} rebuilds={info.get('rebuilds')}")
        except Exception as exc:  # noqa: BLE001
            rows["runs"][key] = {"error": f"{type(exc).__name__}: {exc}"}
            log(f"bench dam_break_3d {key}: ERROR {exc}")
        save()
    # --- MARIN at 0.02 and 0.01
    for label, ov, warm, nst in (("marin_0.02", ["geometry.spacing=0.02"], 50, 300),
                                 ("marin_0.01", ["geometry.spacing=0.01", "run.dt=2.5e-4"], 30, 150)):
        if label not in BENCH_CASES:
            continue
        if left() < 60:
            break
        case, scene, params, st0 = initial("marin_obstacle_3d", ov)
        rows = res.setdefault(label, {"particles": scene.n, "warmup_steps": warm, "steps": nst,
                                      "runs": {}})
        cfgs = [("cuda", "f64", {}), ("cuda", "f64", {"tpp": 1, "cell_div": 1}),
                ("cuda", "f64", {"tpp": 2, "cell_div": 1}), ("cuda", "f64", {"tpp": 4, "cell_div": 1}),
                ("cuda", "f64", {"tpp": 1, "cell_div": 2}), ("cuda", "f64", {"tpp": 2, "cell_div": 2}),
                ("cuda", "f32", {}), ("cuda", "f32", {"tpp": 1, "cell_div": 2}),
                ("cuda-classic", "f64", {}), ("cuda-classic", "f32", {})]
        if quick:
            cfgs = [cfgs[0], cfgs[1], cfgs[4], cfgs[6], cfgs[8]]
        for name, prec, extra in cfgs:
            if left() < 30:
                break
            key = f"{name} {prec} {json.dumps(extra, sort_keys=True) if extra else ''}".strip()
            n_steps = nst if name == "cuda" else max(20, nst // 5)
            try:
                secs, info, st, bad = timed_run(name, params, st0, warm if name == "cuda" else 5,
                                                n_steps, prec, extra)
                ns = secs / n_steps / scene.n * 1e9
                rows["runs"][key] = {"seconds": secs, "steps": n_steps, "ns_per_particle_step": ns,
                                     "ms_per_step": secs / n_steps * 1e3, "nan": bad, "info": info}
                log(f"bench {label} ({scene.n}) {key:40s} {ns:7.2f} ns/particle-step "
                    f"({secs / n_steps * 1e3:7.2f} ms/step) rebuilds={info.get('rebuilds')}")
            except Exception as exc:  # noqa: BLE001
                rows["runs"][key] = {"error": f"{type(exc).__name__}: {exc}"}
                log(f"bench {label} {key}: ERROR {exc}")
            save()


def observe_run(name, case, scene, params, st0, nsteps, every, threads=1, extra=None, budget=None):
    from harness.observables import Observer
    obs = Observer(case, scene, params)
    with make(name, params, "f64", extra, threads) as s:
        s.load(st0)
        s.prepare()
        obs.record(0, s.state())
        t = time.perf_counter()
        while s.step < nsteps:
            s.advance(min(every, nsteps - s.step))
            obs.record(s.step, s.state())
            if budget is not None and time.perf_counter() - t > budget:
                break
        return obs.series, time.perf_counter() - t, s.step


def _reference_series(case, scene, params, st0, nsteps, every):
    """The CPU reference run of full3d (openmp on all cores, else cpp), or None.
    Kept in REF_CACHE (JSON, keyed by case hash and steps) so that each GPU
    implementation, checked in its own process, reuses one reference run."""
    key = {"case_hash": case.hash, "nsteps": nsteps, "every": every}
    if REF_CACHE and os.path.exists(REF_CACHE):
        try:
            with open(REF_CACHE) as f:
                c = json.load(f)
            if c.get("key") == key:
                return c["ref"]
        except (OSError, ValueError, KeyError):
            pass
    for name, threads in (("openmp", os.cpu_count() or 1), ("cpp", 1)):
        ok, why = avail(name)
        if not ok:
            RESULTS["full3d"][f"{name}_unavailable"] = why
            continue
        budget = max(30.0, min(REF_BUDGET, left() - 60))
        ser, secs, done = observe_run(name, case, scene, params, st0, nsteps, every, threads,
                                      budget=budget)
        ref = {"name": name, "threads": threads, "series": ser, "seconds": secs, "done": done,
               "machine": machine_info().get("machine_slug")}
        if REF_CACHE:
            tmp = REF_CACHE + ".tmp"
            with open(tmp, "w") as f:
                json.dump({"key": key, "ref": ref}, f, default=float)
            os.replace(tmp, REF_CACHE)
        return ref
    return None


def stage_full3d(quick: bool) -> None:
    """FULL3D_IMPL (default cuda) vs the CPU reference over the whole dam_break_3d, by
    observables: front within 1 l0 at every output, ghost count within 1 % of the particles."""
    impl = FULL3D_IMPL
    res = {"impl": impl}
    RESULTS["full3d"] = res
    case, scene, params, st0 = initial("dam_break_3d")
    nsteps, every = case.n_steps, case.output_every
    if quick:
        nsteps = min(nsteps, 2 * every)
    ok, why = avail(impl)
    if not ok:
        res["error"] = f"{impl} unavailable: {why}"
        log(f"full3d: {res['error']}")
        save()
        return
    ser_c, secs_c, _ = observe_run(impl, case, scene, params, st0, nsteps, every)
    res[impl] = {"seconds_with_outputs": secs_c, "final_front_Z": ser_c["front_Z"][-1],
                 "final_n_ghost": ser_c["n_ghost"][-1]}
    log(f"full3d {impl}: {nsteps} steps with {len(ser_c['step'])} outputs in {secs_c:.2f} s; "
        f"final Z {ser_c['front_Z'][-1]:.3f}, ghosts {ser_c['n_ghost'][-1]}")
    ref = _reference_series(case, scene, params, st0, nsteps, every)
    if ref is None:
        # fall back: python over a few steps (positions), say so
        res["reference"] = "python (cpp/openmp not available), 3 steps by positions"
        ref_s, _, _ = snapshots("python", params, st0, [3])
        got, _, _ = snapshots(impl, params, st0, [3])
        res["vs_python_3_steps"] = diff(ref_s[3], got[3])
        log(f"full3d: no cpp/openmp; {impl} vs python after 3 steps: {res['vs_python_3_steps']}")
        save()
        return
    ser_r, name, threads, done = ref["series"], ref["name"], ref["threads"], ref["done"]
    m = min(len(ser_r["step"]), len(ser_c["step"]))
    l0 = params.l0
    fx_c = np.array(ser_c["front_x"][:m], dtype=float)
    fx_r = np.array(ser_r["front_x"][:m], dtype=float)
    front_dev = float(np.nanmax(np.abs(fx_c - fx_r)) / l0)
    gh_dev = float(np.max(np.abs(np.array(ser_c["n_ghost"][:m]) - np.array(ser_r["n_ghost"][:m])))
                   / scene.n * 100)
    passed = front_dev <= 1.0 and gh_dev <= 1.0
    res.update({"reference": f"{name} threads={threads} on {ref.get('machine', 'this machine')}",
                "reference_steps": done,
                "reference_seconds": ref["seconds"], "outputs_compared": m,
                "max_front_dev_l0": front_dev, "max_ghost_dev_pct": gh_dev, "pass": passed,
                "front_x_gpu": ser_c["front_x"], "front_x_ref": ser_r["front_x"],
                "n_ghost_gpu": ser_c["n_ghost"], "n_ghost_ref": ser_r["n_ghost"]})
    log(f"full3d {impl} vs {name} (threads {threads}): {done}/{nsteps} steps, {m} outputs: max "
        f"|dfront| {front_dev:.3f} l0, max dghost {gh_dev:.3f}% -> {'PASS' if passed else 'FAIL'}")
    save()


NCU_METRICS = ["gpu__time_duration.sum", "dram__bytes_read.sum", "dram__bytes_write.sum",
               "lts__t_bytes.sum", "l1tex__t_bytes.sum",
               "sm__throughput.avg.pct_of_peak_sustained_elapsed",
               "gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed",
               "l1tex__throughput.avg.pct_of_peak_sustained_active",
               "sm__warps_active.avg.pct_of_peak_sustained_active"]


def inner_ncu(case_label: str, tpp: int, div: int) -> None:
    ov = {"marin_0.02": ["geometry.spacing=0.02"],
          "marin_0.01": ["geometry.spacing=0.01", "run.dt=2.5e-4"]}[case_label]
    case, scene, params, st0 = initial("marin_obstacle_3d", ov)
    with make("cuda", params, "f64", {"graph": False, "tpp": tpp, "cell_div": div}) as s:
        s.load(st0)
        s.prepare()
        s.advance(4)
    print("inner-ncu done", flush=True)


def inner_latency(steps: int) -> None:
    """dam_break_3d on `cuda` without the graph: warm, then `steps` steps between
    cuProfilerStart/Stop, so ncu (--profile-from-start off) sees one window of whole steps."""
    import ctypes
    case, scene, params, st0 = initial("dam_break_3d")
    with make("cuda", params, "f64", {"graph": False}) as s:
        s.load(st0)
        s.prepare()
        s.advance(20)
        cu = ctypes.CDLL("libcuda.so.1")
        cu.cuProfilerStart()
        s.advance(steps)
        cu.cuProfilerStop()
    print("inner-latency done", flush=True)


LATENCY_STEPS = 4


def latency_table(rows: list, steps: int) -> dict:
    """ncu rows of `steps` whole steps -> per kernel name: launches and microseconds per
    step, mean achieved occupancy and L1 throughput (% of peak), longest first."""
    by: dict = {}
    for r in rows:
        t = r.get("gpu__time_duration.sum")
        if not isinstance(t, float) or not t:
            continue
        us = t * {"ns": 1e-3, "nsecond": 1e-3, "us": 1.0, "usecond": 1.0, "ms": 1e3,
                  "msecond": 1e3}.get(r.get("_unit_time", "ns"), 1e-3)
        k = (r.get("kernel") or "?").split("(")[0].split("<")[0].replace("void ", "").strip()
        d = by.setdefault(k, {"launches": 0, "us": 0.0, "occupancy_pct": [], "l1_pct": []})
        d["launches"] += 1
        d["us"] += us
        for key, name in (("occupancy_pct", "sm__warps_active.avg.pct_of_peak_sustained_active"),
                          ("l1_pct", "l1tex__throughput.avg.pct_of_peak_sustained_active")):
            if isinstance(r.get(name), float):
                d[key].append(r[name])
    return {k: {"launches_per_step": d["launches"] / steps, "us_per_step": d["us"] / steps,
                "occupancy_pct": float(np.mean(d["occupancy_pct"])) if d["occupancy_pct"] else None,
                "l1_pct": float(np.mean(d["l1_pct"])) if d["l1_pct"] else None}
            for k, d in sorted(by.items(), key=lambda kv: -kv[1]["us"])}


def stage_latency(quick: bool) -> None:
    """Where a dam_break_3d step's time goes on `cuda`: the sum of its kernels' durations
    (ncu, each kernel replayed alone) against the step time of the graph replay, so the
    difference is launch and dependency latency between kernels; with achieved occupancy
    and L1 / L2 throughput per kernel."""
    res = {"case": "dam_break_3d", "impl": "cuda", "precision": "f64"}
    RESULTS["latency"] = res
    case, scene, params, st0 = initial("dam_break_3d")
    for graph in (True, False):
        with make("cuda", params, "f64", {"graph": graph}) as s:
            s.load(st0)
            s.prepare()
            s.advance(200)
            res["us_per_step_graph" if graph else "us_per_step_stream"] = s.advance(1000) * 1e3
    ncu = shutil.which("ncu") or "/usr/local/cuda/bin/ncu"
    if not os.path.exists(ncu):
        res["ncu"] = "ncu not found"
        save()
        return
    cmd = [ncu, "--target-processes", "all", "--clock-control", "none", "--csv",
           "--profile-from-start", "off", "--metrics", ",".join(NCU_METRICS),
           sys.executable, "-m", "tools.gpu_check", "--inner-latency", str(LATENCY_STEPS)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=max(30, min(240, left() - 20)))
        text = p.stdout + p.stderr
    except subprocess.TimeoutExpired as exc:
        text = f"timeout {exc}"
    with open(os.path.join(OUT, "ncu_latency.csv"), "w") as f:
        f.write(text)
    kernels = latency_table(parse_ncu_csv(text), LATENCY_STEPS)
    res["kernels"] = kernels
    if kernels:
        ksum = sum(v["us_per_step"] for v in kernels.values())
        res["kernel_us_per_step"] = ksum
        res["launches_per_step"] = sum(v["launches_per_step"] for v in kernels.values())
        res["gap_us_per_step_graph"] = res["us_per_step_graph"] - ksum
        log(f"latency: step {res['us_per_step_graph']:.1f} us (graph), {res['us_per_step_stream']:.1f} "
            f"us (stream); kernels {ksum:.1f} us in {res['launches_per_step']:.1f} launches per step; "
            f"gap {res['gap_us_per_step_graph']:.1f} us")
        for k, v in kernels.items():
            log(f"  {k[:30]:30s} {v['launches_per_step']:5.1f} x  {v['us_per_step']:7.2f} us  "
                f"occupancy {v['occupancy_pct']}  L1 {v['l1_pct']}")
    else:
        log("latency: ncu gave no kernel rows (see ncu_latency.csv)")
    save()


def stage_ncu(quick: bool) -> None:
    res = {}
    RESULTS["ncu"] = res
    ncu = shutil.which("ncu") or "/usr/local/cuda/bin/ncu"
    if not os.path.exists(ncu):
        res["skipped"] = "ncu not found"
        return
    best = pick_best("marin_0.02")
    tpp, div = best
    res["config"] = {"case": "marin_0.02", "tpp": tpp, "cell_div": div, "precision": "f64"}
    base = [ncu, "--target-processes", "all", "--clock-control", "none", "--csv",
            "--kernel-name", "regex:k_(visc_pred|coll_pres|grad_corr)", "--launch-skip", "3",
            "--launch-count", "4"]
    inner = [sys.executable, "-m", "tools.gpu_check", "--inner-ncu", "marin_0.02", str(tpp), str(div)]
    text = ""
    for extra in (["--metrics", ",".join(NCU_METRICS)], ["--section", "SpeedOfLight"]):
        try:
            p = subprocess.run(base + extra + inner, capture_output=True, text=True,
                               timeout=max(30, min(200, left() - 20)))
            text = p.stdout + p.stderr
            ok = p.returncode == 0 and '"Metric Value"' in p.stdout
        except subprocess.TimeoutExpired as exc:
            text, ok = f"timeout {exc}", False
        with open(os.path.join(OUT, "ncu.csv"), "a") as f:
            f.write(f"==== {' '.join(extra)}\n{text}\n")
        if ok:
            break
    rows = parse_ncu_csv(text)
    res["kernels"] = rows
    ceiling = RESULTS.get("device", {}).get("d2d_ceiling_GBps")
    for r in rows:
        t = r.get("gpu__time_duration.sum")
        b = (r.get("dram__bytes_read.sum") or 0) + (r.get("dram__bytes_write.sum") or 0)
        if t:
            tsec = t * {"ns": 1e-9, "us": 1e-6, "usecond": 1e-6, "ms": 1e-3, "msecond": 1e-3,
                        "nsecond": 1e-9, "s": 1.0}.get(r.get("_unit_time", "ns"), 1e-9)
            r["dram_GBps"] = b / tsec / 1e9 if b else None
            r["l2_GBps"] = (r.get("lts__t_bytes.sum") or 0) / tsec / 1e9
            r["l1_GBps"] = (r.get("l1tex__t_bytes.sum") or 0) / tsec / 1e9
            if ceiling and r["dram_GBps"]:
                r["dram_pct_of_copy_ceiling"] = 100 * r["dram_GBps"] / ceiling
        log(f"ncu {r.get('kernel', '?')[:40]:40s} " + ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()
            if k not in ("kernel",)))
    save()


def parse_ncu_csv(text: str) -> list:
    import csv
    import io
    lines = [ln for ln in text.splitlines() if ln.startswith('"')]
    if not lines:
        return []
    rd = csv.DictReader(io.StringIO("\n".join(lines)))
    by: dict = {}
    for row in rd:
        if "Metric Name" not in row:
            continue
        k = (row.get("ID"), row.get("Kernel Name"))
        d = by.setdefault(k, {"kernel": (row.get("Kernel Name") or "")[:120]})
        try:
            v = float(str(row["Metric Value"]).replace(",", ""))
        except ValueError:
            v = row["Metric Value"]
        d[row["Metric Name"]] = v
        if row["Metric Name"] in ("gpu__time_duration.sum", "Duration"):
            d["_unit_time"] = row.get("Metric Unit", "ns")
            if row["Metric Name"] == "Duration":
                d["gpu__time_duration.sum"] = v
    return list(by.values())


def pick_best(label: str) -> tuple:
    runs = RESULTS.get("bench", {}).get(label, {}).get("runs", {})
    best, bt = (1, 1), float("inf")
    for key, r in runs.items():
        if key.startswith("cuda f64") and "ns_per_particle_step" in r and r["ns_per_particle_step"] < bt:
            bt = r["ns_per_particle_step"]
            best = (int(r["info"].get("tpp", 1)), int(r["info"].get("cell_div", 1)))
    return best


def table() -> str:
    lines = ["", "=" * 78, "GPU check summary"]
    dev = RESULTS.get("device", {})
    lines.append(f"card: {dev.get('nvidia_smi_name')}  driver {dev.get('driver_version')}  "
                 f"d2d ceiling {dev.get('d2d_ceiling_GBps')} GB/s")
    ag = RESULTS.get("agree", {})
    for case_key, rows in ag.items():
        for k, r in rows.items():
            if isinstance(r, dict) and "pass" in r:
                s1 = r["step1"]["max_dpos_m"]
                sn = [v for kk, v in r.items() if kk.startswith("step") and kk != "step1"][0]["max_dpos_m"]
                lines.append(f"agree {case_key:22s} {k:34s} {s1:9.2e} {sn:9.2e} "
                             f"{'PASS' if r['pass'] else 'FAIL'}")
            elif isinstance(r, dict):
                lines.append(f"agree {case_key:22s} {k:34s} {r.get('skipped') or r.get('error')}"[:150])
    for tool, r in RESULTS.get("sanitize", {}).items():
        lines.append(f"sanitize {tool:10s} {r if isinstance(r, str) else (r.get('rc'), r.get('summary'))}")
    for k, r in RESULTS.get("det", {}).items():
        lines.append(f"det {k:14s} bitwise identical: {r['bitwise_identical']} (max dpos {r['max_dpos_m']:.1e})")
    for label, rows in RESULTS.get("bench", {}).items():
        for k, r in rows.get("runs", {}).items():
            if "error" in r:
                lines.append(f"bench {label:12s} {k:44s} ERROR {r['error'][:60]}")
            elif label == "dam_break_3d":
                lines.append(f"bench {label:12s} {k:44s} {r['seconds']:8.3f} s  {r['us_per_step']:7.1f} us/step")
            else:
                lines.append(f"bench {label:12s} {k:44s} {r['ns_per_particle_step']:7.2f} ns/p-step")
    f3 = RESULTS.get("full3d", {})
    if "max_front_dev_l0" in f3:
        lines.append(f"full3d {f3.get('impl', 'cuda')} vs {f3['reference']}: front {f3['max_front_dev_l0']:.3f} l0, ghosts "
                     f"{f3['max_ghost_dev_pct']:.3f}% over {f3['outputs_compared']} outputs -> "
                     f"{'PASS' if f3['pass'] else 'FAIL'}")
    elif f3:
        lines.append(f"full3d: {f3.get('reference')}")
    for r in RESULTS.get("ncu", {}).get("kernels", []):
        lines.append(f"ncu {r.get('kernel', '')[:34]:34s} t={r.get('gpu__time_duration.sum')} "
                     f"dram={r.get('dram_GBps')} GB/s ({r.get('dram_pct_of_copy_ceiling')}%) "
                     f"L1={r.get('l1_GBps')} L2={r.get('l2_GBps')} sm%={r.get('sm__throughput.avg.pct_of_peak_sustained_elapsed')}")
    return "\n".join(lines)


SANITIZERS = ["memcheck", "racecheck"]
BENCH_CASES = ["dam_break_3d", "marin_0.02", "marin_0.01"]
REF_BUDGET = 150.0

STAGES = {"device": stage_device, "agree": stage_agree, "sanitize": stage_sanitize,
          "det": stage_det, "bench": stage_bench, "full3d": stage_full3d, "ncu": stage_ncu,
          "latency": stage_latency}


def main(argv=None) -> int:
    global OUT, DEADLINE, REF_BUDGET, FULL3D_IMPL, REF_CACHE
    ap = argparse.ArgumentParser(prog="gpu_check", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/gpu-check")
    ap.add_argument("--stages", default="device,agree,sanitize,det,bench,full3d,ncu")
    ap.add_argument("--budget", type=float, default=1e9, help="seconds; later stages are cut short")
    ap.add_argument("--quick", action="store_true", help="fewer configurations")
    ap.add_argument("--sanitizers", default=",".join(SANITIZERS),
                    help="compute-sanitizer tools (memcheck,racecheck,initcheck,synccheck)")
    ap.add_argument("--bench-cases", default=",".join(BENCH_CASES))
    ap.add_argument("--ref-budget", type=float, default=REF_BUDGET,
                    help="seconds for the CPU reference run of full3d")
    ap.add_argument("--full3d-impl", default="cuda", help="GPU implementation checked by full3d")
    ap.add_argument("--ref-cache", default=None,
                    help="JSON file keeping full3d's CPU reference run between processes")
    ap.add_argument("--inner-sanitize", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--inner-ncu", nargs=3, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--inner-latency", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.inner_sanitize is not None:
        inner_sanitize(a.inner_sanitize)
        return 0
    if a.inner_latency is not None:
        inner_latency(a.inner_latency)
        return 0
    if a.inner_ncu is not None:
        inner_ncu(a.inner_ncu[0], int(a.inner_ncu[1]), int(a.inner_ncu[2]))
        return 0
    SANITIZERS[:] = [x for x in a.sanitizers.split(",") if x]
    BENCH_CASES[:] = [x for x in a.bench_cases.split(",") if x]
    REF_BUDGET = a.ref_budget
    FULL3D_IMPL, REF_CACHE = a.full3d_impl, a.ref_cache
    OUT = a.out
    os.makedirs(OUT, exist_ok=True)
    DEADLINE = time.time() + a.budget
    stages = [x.strip() for x in a.stages.split(",") if x.strip()]
    # the implementation each stage runs: full3d its --full3d-impl, every other stage cuda
    for need in dict.fromkeys(FULL3D_IMPL if st == "full3d" else "cuda" for st in stages):
        ok, why = avail(need)
        if not ok:
            log(f"gpu_check: {need} unavailable: {why}")
            RESULTS["error"] = f"{need} unavailable: {why}"
            save()
            return 2
    rc = 0
    for st in stages:
        if left() < 20:
            log(f"stage {st}: skipped (time budget)")
            RESULTS.setdefault("skipped_stages", []).append(st)
            continue
        t = time.perf_counter()
        try:
            STAGES[st](a.quick)
        except Exception as exc:  # noqa: BLE001
            rc = 1
            RESULTS.setdefault("stage_errors", {})[st] = f"{type(exc).__name__}: {exc}"
            log(f"stage {st}: ERROR {type(exc).__name__}: {exc}")
            traceback.print_exc()
        RESULTS.setdefault("stage_seconds", {})[st] = round(time.perf_counter() - t, 1)
        save()
    log(table())
    return rc


if __name__ == "__main__":
    sys.exit(main())
