"""CPU timing of the threaded CPU solvers side by side (not an
implementation). Solvers of one thread count are created together and timed in
interleaved rounds (each round: every solver advances --chunk steps, clock read
after synchronize), so machine noise hits them alike; median ms per step.
    python3 -m tools.cpu_bench [--case dam_break_3d] [--threads 1,2]
        [--impls taichi-cpu,taichi-cpu-tuned,numba,openmp] [--python-steps 2]
An entry of --impls may carry solver options: `taichi-cpu-tuned[particle_order=cell]`
(options.extra; values parsed as `--set` parses them, TOML values, else strings; `True` /
`False` are booleans too).
"""

import argparse
import os
import sys

import numpy as np


def parse_entry(text: str) -> tuple[str, dict]:
    """`name` or `name[key=value;key=value]` -> (name, extra options)."""
    from emps_bench.harness.case.case import parse_override
    text = text.strip()
    if "[" not in text:
        return text, {}
    if not text.endswith("]"):
        raise SystemExit(f"--impls: '{text}': options go in brackets, name[key=value]")
    name, body = text[:-1].split("[", 1)
    extra = {}
    for kv in filter(None, body.split(";")):
        if "=" not in kv:
            raise SystemExit(f"--impls: '{text}': option '{kv}' is not key=value")
        k, v = parse_override(kv)
        extra[k] = {"True": True, "False": False}.get(v, v) if isinstance(v, str) else v
    return name, extra

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main():
    from emps_bench import impls
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.case.params import derive_params
    from emps_bench.harness.case.scene import build_scene
    from emps_bench.harness.run.drive import Driver
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="dam_break_3d")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--impls", default=",".join(n for n, s in impls.REGISTRY.items()
                                                if s.device == "cpu" and s.threads))
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--python-steps", type=int, default=2)
    a = ap.parse_args()
    c = load_case(a.case, a.set)
    sc = build_scene(c)
    p = derive_params(c)
    st0 = sc.initial_state()
    print(f"case {a.case} {a.set} N={sc.n}  cpus={os.cpu_count()}")
    rows = []
    for th in [int(x) for x in a.threads.split(",")]:
        solvers = {}
        for entry in a.impls.split(","):
            base, extra = parse_entry(entry)
            nm = entry.strip()
            ok, why, _ = impls.availability(base)
            if not ok:
                print(f"  {nm}: unavailable ({why})")
                continue
            sv = Driver(base, p, "f64", th, extra)
            sv.load(st0)
            prep = sv.prepare()
            sv.advance(2)
            solvers[nm] = (sv, prep, [])
        for _ in range(a.rounds):
            for nm, (sv, _, ts) in solvers.items():
                if hasattr(sv.solver, "_ensure"):
                    sv.solver._ensure()   # taichi: re-init outside the clock if another solver reset it
                ts.append(sv.advance(a.chunk) / a.chunk * 1e3)
        for nm, (sv, prep, ts) in solvers.items():
            rows.append((nm, th, float(np.median(ts)), min(ts), prep, sv.info().get("cache_warm")))
            print(f"  {nm:40s} threads={th}  ms/step median {np.median(ts):8.3f}  min {min(ts):8.3f}"
                  f"  prepare {prep:6.2f} s  cache_warm {sv.info().get('cache_warm')}", flush=True)
            sv.close()
    if a.python_steps:
        ref = impls.role_of("reference")
        with Driver(ref, p) as r:
            r.load(st0)
            r.advance(1)
            sec = r.advance(a.python_steps)
        print(f"  {ref:18s} threads=1  ms/step {1e3 * sec / a.python_steps:8.1f}"
              f"  ({a.python_steps} steps)")


if __name__ == "__main__":
    main()
