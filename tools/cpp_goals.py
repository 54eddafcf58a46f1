"""Side-by-side run-length timing of the emps_cpp variants (a measurement script, not a test).

    python -m tools.cpp_goals [--case dam_break_3d] [--dt 1e-4] [--steps 10000]
                              [--chunk 100] [--config cpp --config cpp-classic:1:@2000 ...]

Every configuration is loaded from the same initial state; then chunks of --chunk steps of
every configuration run in turn, so the configurations share the machine's noise, until
each has run its steps (a configuration NAME[:THREADS[:@STEPS][:busy][:key=value...]] may
stop earlier, at @STEPS: a slow one measured over the first STEPS steps, said so in the output;
`busy` runs its chunks while a process spins on one core, the bench plans' busy-core condition,
harness.plan.busy). Taichi's solvers share one runtime per process, re-initialised for each
thread count, so configurations of two Taichi thread counts are refused.
Reported per configuration: the steps run, wall and process CPU seconds (the process runs
one configuration at a time, so its CPU time is that configuration's), ns per particle-step
(all particles, the unit `emps bench` prints) by CPU and wall time, rebuilds, the skin, the
thread guard's summary, the phases; and for every pair measured over the same first steps,
the ratios of CPU and of wall time per step to the first configuration's. The load average
(min / mean / max over the chunks) is printed with it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.plan.busy import spinning
from emps_bench.harness.run.drive import Driver


def parse_config(cfg: str, steps: int):
    parts = cfg.split(":")
    name = parts[0]
    threads = int(parts[1]) if len(parts) > 1 and parts[1] else 1
    extra, limit, busy = {}, steps, False
    for kv in parts[2:]:
        if kv.startswith("@"):
            limit = min(steps, int(kv[1:]))
            continue
        if kv == "busy":
            busy = True
            continue
        k, v = kv.split("=", 1)
        extra[k] = v
    return name, threads, extra, limit, busy


def run(case_name: str, dt: str | None, steps: int, chunk: int, configs: list[str]) -> dict:
    case = load_case(case_name, [f"run.dt={dt}"] if dt else [])
    p = derive_params(case)
    s0 = build_scene(case).initial_state()
    n = len(s0.types)
    parsed = [parse_config(cfg, steps) for cfg in configs]
    taichi = {t for name, t, *_ in parsed if name.startswith("taichi-cpu")}
    if len(taichi) > 1:
        raise SystemExit(f"Taichi configurations at thread counts {sorted(taichi)}: one "
                         f"process holds one Taichi runtime (re-initialised at every switch); "
                         f"measure each thread count in its own run")
    runs = []
    for cfg, (name, threads, extra, limit, busy) in zip(configs, parsed):
        d = Driver(name, p, "f64", threads, extra)
        d.load(s0)
        d.prepare()
        runs.append({"cfg": cfg, "d": d, "limit": limit, "busy": busy, "done": 0, "cpu": 0.0,
                     "wall": 0.0, "cpu_at": {}, "wall_at": {}})
    loads = []
    done = 0
    while done < steps:
        k = min(chunk, steps - done)
        for r in runs:
            m = min(k, r["limit"] - r["done"])
            if m <= 0:
                continue
            with spinning(1) if r["busy"] else contextlib.nullcontext():
                c0, w0 = time.process_time(), time.perf_counter()
                r["d"].advance(m)
                r["wall"] += time.perf_counter() - w0
                r["cpu"] += time.process_time() - c0
            r["done"] += m
            r["cpu_at"][r["done"]] = r["cpu"]
            r["wall_at"][r["done"]] = r["wall"]
        done += k
        loads.append(os.getloadavg()[0])
    out = []
    first = runs[0]
    for r in runs:
        info = r["d"].info()
        pt = r["d"].phase_times()
        row = {"config": r["cfg"], "steps": r["done"], "cpu_s": round(r["cpu"], 2),
               "wall_s": round(r["wall"], 2),
               "ns_per_particle_step_cpu": round(r["cpu"] / r["done"] / n * 1e9, 1),
               "ns_per_particle_step_wall": round(r["wall"] / r["done"] / n * 1e9, 1),
               "rebuilds": info.get("rebuilds"), "skin_l0": info.get("skin_l0"),
               "thread_guard": info.get("thread_guard_steps"),
               "phases_s": {k: round(v, 2) for k, v in pt.items() if v > 0.005}}
        same = first["cpu_at"].get(r["done"])
        if r is not first and same:
            row["cpu_ratio_to_first_over_same_steps"] = round(r["cpu"] / same, 2)
            row["wall_ratio_to_first_over_same_steps"] = round(
                r["wall"] / first["wall_at"][r["done"]], 3)
        out.append(row)
        r["d"].close()
    return {"case": case_name, "dt": dt or "case", "particles": n, "steps": steps,
            "load_min_mean_max": [round(min(loads), 2), round(sum(loads) / len(loads), 2),
                                  round(max(loads), 2)], "runs": out}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="dam_break_3d")
    ap.add_argument("--dt", default=None)
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--chunk", type=int, default=100)
    ap.add_argument("--config", action="append", default=None)
    a = ap.parse_args(argv)
    res = run(a.case, a.dt, a.steps, a.chunk, a.config or ["cpp", "cpp-classic:1:@1000"])
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
