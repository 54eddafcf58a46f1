"""Side-by-side timing of the emps_cpp variants (a measurement script, not a test).

    python -m tools.cpp_bench [--case dam_break_3d] [--start 200] [--steps 10]
                              [--rounds 15] [--config cpp-classic --config cpp ...]

Every configuration is loaded from the same initial state and advanced to --start
steps; then --rounds rounds run --steps steps of every configuration in turn, so the
configurations share the machine's noise. Reported per configuration: the minimum
and median ms per step over the rounds, ns per particle-step, the phase shares of the
fastest round, and bytes per particle. From openmp at 1 thread: the serial fraction (the serial cell
build, `neighbour_build`) and Amdahl P = 1 - serial share; from openmp at n threads:
the speed-up, the parallel efficiency and the P that the speed-up implies,
P = (1 - 1/S) / (1 - 1/n). A configuration is NAME[:THREADS[:key=value...]], e.g.
openmp:2:schedule=dynamic,64 (keys go to Options.extra).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import Driver

DEFAULT_CONFIGS = ["cpp-classic", "cpp", "openmp:1", "openmp:2"]


def parse_config(cfg: str):
    parts = cfg.split(":")
    name = parts[0]
    threads = int(parts[1]) if len(parts) > 1 and parts[1] else 1
    extra = {}
    for kv in parts[2:]:
        k, v = kv.split("=", 1)
        extra[k] = v
    return name, threads, extra


def run(case_name: str, configs: list[str], start: int, steps: int, rounds: int,
        overrides: list[str] | None = None) -> dict:
    case = load_case(case_name, overrides or [])
    sc = build_scene(case)
    p = derive_params(case)
    st0 = sc.initial_state()
    sims = []
    for cfg in configs:
        name, threads, extra = parse_config(cfg)
        d = Driver(name, p, "f64", threads, extra)
        d.load(st0)
        d.prepare()
        d.advance(start)
        s = d.solver
        s._sim.reset_phase_times()
        sims.append((cfg, s, []))
    best_phases = {}
    for _ in range(rounds):
        for cfg, s, times in sims:
            before = s.phase_times()
            t0 = time.perf_counter()
            s.advance(steps)
            times.append((time.perf_counter() - t0) / steps)
            if times[-1] == min(times):   # phase shares of the fastest (least disturbed) round
                after = s.phase_times()
                best_phases[cfg] = {k: after[k] - before.get(k, 0.0) for k in after}
    out = {"case": case.name, "particles": int(sc.n), "start_step": start, "steps_per_round": steps,
           "rounds": rounds, "cpu_count": os.cpu_count(),
           "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
           "configs": {}}
    for cfg, s, times in sims:
        pt = dict(best_phases[cfg])
        tot = pt.pop("total")
        out["configs"][cfg] = {
            "ms_per_step_min": min(times) * 1e3,
            "ms_per_step_median": statistics.median(times) * 1e3,
            "ns_per_particle_step_min": min(times) / sc.n * 1e9,
            "phase_share": {k: v / tot for k, v in pt.items() if v > 0},
            "bytes_per_particle": s.memory_bytes() / sc.n,
            "info": {k: v for k, v in s.info().items() if k in ("compiler", "flags", "threads",
                                                                "schedule", "cells_per_re")},
        }
    c = out["configs"]
    derived = {}
    if "cpp-classic" in c and "cpp" in c:
        for stat in ("min", "median"):
            derived[f"classic_over_cpp_{stat}"] = (c["cpp-classic"][f"ms_per_step_{stat}"]
                                                   / c["cpp"][f"ms_per_step_{stat}"])
    one = next((k for k in c if k.startswith("openmp:1")), None)
    if one:
        serial = c[one]["phase_share"].get("neighbour_build", 0.0)
        derived["serial_share_1t"] = serial
        derived["amdahl_P_from_phases"] = 1.0 - serial
        for k in c:
            if k.startswith("openmp:") and k != one:
                n = parse_config(k)[1]
                for stat in ("min", "median"):
                    S = c[one][f"ms_per_step_{stat}"] / c[k][f"ms_per_step_{stat}"]
                    derived[f"{k}_speedup_{stat}"] = S
                    derived[f"{k}_efficiency_{stat}"] = S / n
                    if n > 1:
                        derived[f"{k}_amdahl_P_{stat}"] = (1 - 1 / S) / (1 - 1 / n)
    out["derived"] = derived
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="dam_break_3d")
    ap.add_argument("--config", action="append", help="NAME[:THREADS[:key=value...]]")
    ap.add_argument("--start", type=int, default=200, help="steps before timing")
    ap.add_argument("--steps", type=int, default=10, help="steps per round")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--set", action="append", default=[], help="case override, e.g. run.dt=5e-4")
    ap.add_argument("--json", help="write the result here")
    a = ap.parse_args(argv)
    res = run(a.case, a.config or DEFAULT_CONFIGS, a.start, a.steps, a.rounds, a.set)
    print(f"{res['case']}: {res['particles']} particles, steps {res['start_step']}.., "
          f"{res['rounds']} rounds x {res['steps_per_round']} steps, {res['cpu_count']} CPUs, "
          f"load {res['loadavg_1min']}")
    for cfg, r in res["configs"].items():
        shares = " ".join(f"{k}={v * 100:.1f}%" for k, v in r["phase_share"].items())
        print(f"  {cfg:28s} min {r['ms_per_step_min']:8.3f} ms/step  median "
              f"{r['ms_per_step_median']:8.3f}  {r['ns_per_particle_step_min']:7.1f} ns/particle-step  "
              f"{r['bytes_per_particle']:6.0f} B/particle  [{shares}]")
    for k, v in res["derived"].items():
        print(f"  {k}: {v:.4f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
