"""Profiler stages of the GPU tools (Nsight Compute), for `cuda`:

  ncu      counters of the step kernels (bytes moved, time) at the fastest configuration
           of the bench stage -> achieved bandwidth against the measured copy ceiling
  latency  dam_break_3d step time (graph replay and stream launches, two records made by
           the harness runner) against the sum of the step's kernel durations (ncu):
           launches per step, the gap between them, occupancy and L1 throughput per kernel

The profiled process is this module again (`--inner-ncu`, `--inner-latency`), driven by
the harness's one run loop. Scheme checked: docs/EMPS-SPEC.md. Deviations: none.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import shutil
import sys

import numpy as np

from emps_bench.harness.run.drive import Driver
from emps_bench.harness.run.runner import RunConfig, run_case

from .gpu_common import Session, initial, run_tool

NCU_METRICS = ["gpu__time_duration.sum", "dram__bytes_read.sum", "dram__bytes_write.sum",
               "lts__t_bytes.sum", "l1tex__t_bytes.sum",
               "sm__throughput.avg.pct_of_peak_sustained_elapsed",
               "gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed",
               "l1tex__throughput.avg.pct_of_peak_sustained_active",
               "sm__warps_active.avg.pct_of_peak_sustained_active"]
LATENCY_STEPS = 4
_MARIN = {"marin_0.02": ["geometry.spacing=0.02"],
          "marin_0.01": ["geometry.spacing=0.01", "run.dt=2.5e-4"]}
_US = {"ns": 1e-3, "nsecond": 1e-3, "us": 1.0, "usecond": 1.0, "ms": 1e3, "msecond": 1e3}


def _ncu() -> str | None:
    p = shutil.which("ncu") or "/usr/local/cuda/bin/ncu"
    return p if os.path.exists(p) else None


def inner_ncu(case_label: str, tpp: int, div: int) -> None:
    case, scene, params, st0 = initial("marin_obstacle_3d", _MARIN[case_label])
    with Driver("cuda", params, "f64", 1, {"graph": False, "tpp": tpp, "cell_div": div}) as d:
        d.load(st0)
        d.prepare()
        d.advance(4)
    print("inner-ncu done", flush=True)


def inner_latency(steps: int) -> None:
    """dam_break_3d on `cuda` without the graph: warm, then `steps` steps between
    cuProfilerStart/Stop, so ncu (--profile-from-start off) sees one window of whole steps."""
    import ctypes
    case, scene, params, st0 = initial("dam_break_3d")
    with Driver("cuda", params, "f64", 1, {"graph": False}) as d:
        d.load(st0)
        d.prepare()
        d.advance(20)
        cu = ctypes.CDLL("libcuda.so.1")
        cu.cuProfilerStart()
        d.advance(steps)
        cu.cuProfilerStop()
    print("inner-latency done", flush=True)


def parse_ncu_csv(text: str) -> list:
    lines = [ln for ln in text.splitlines() if ln.startswith('"')]
    if not lines:
        return []
    by: dict = {}
    for row in csv.DictReader(io.StringIO("\n".join(lines))):
        if "Metric Name" not in row:
            continue
        d = by.setdefault((row.get("ID"), row.get("Kernel Name")),
                          {"kernel": (row.get("Kernel Name") or "")[:120]})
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


def latency_table(rows: list, steps: int) -> dict:
    """ncu rows of `steps` whole steps -> per kernel name: launches and microseconds per
    step, mean achieved occupancy and L1 throughput (% of peak), longest first."""
    by: dict = {}
    for r in rows:
        t = r.get("gpu__time_duration.sum")
        if not isinstance(t, float) or not t:
            continue
        us = t * _US.get(r.get("_unit_time", "ns"), 1e-3)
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


def stage_latency(s: Session) -> None:
    """Where a dam_break_3d step's time goes on `cuda`: the sum of its kernels' durations
    (ncu, each kernel replayed alone) against the step time of the graph replay, so the
    difference is launch and dependency latency between kernels."""
    res = {"case": "dam_break_3d", "impl": "cuda", "precision": "f64", "records": {}}
    s.results["latency"] = res
    case = initial("dam_break_3d")[0]
    for graph in (True, False):
        rec = run_case(case, RunConfig(impl="cuda", steps=1000, warmup_steps=200, repeat=2,
                                       extra={"graph": graph},
                                       tags={"study": "gpu-latency"})).record
        key = "graph" if graph else "stream"
        res["records"][key] = rec["id"]
        res[f"us_per_step_{key}"] = rec["timings"]["per_step_s"]["median"] * 1e6
    ncu = _ncu()
    if ncu is None:
        res["ncu"] = "ncu not found"
        s.save()
        return
    text = run_tool([ncu, "--target-processes", "all", "--clock-control", "none", "--csv",
                     "--profile-from-start", "off", "--metrics", ",".join(NCU_METRICS),
                     sys.executable, "-m", "tools.gpu_profile", "--inner-latency",
                     str(LATENCY_STEPS)], max(30, min(240, s.left() - 20)))
    with open(s.path("ncu_latency.csv"), "w") as f:
        f.write(text)
    kernels = latency_table(parse_ncu_csv(text), LATENCY_STEPS)
    res["kernels"] = kernels
    if kernels:
        ksum = sum(v["us_per_step"] for v in kernels.values())
        res["kernel_us_per_step"] = ksum
        res["launches_per_step"] = sum(v["launches_per_step"] for v in kernels.values())
        res["gap_us_per_step_graph"] = res["us_per_step_graph"] - ksum
        s.log(f"latency: step {res['us_per_step_graph']:.1f} us (graph), "
              f"{res['us_per_step_stream']:.1f} us (stream); kernels {ksum:.1f} us in "
              f"{res['launches_per_step']:.1f} launches per step; gap "
              f"{res['gap_us_per_step_graph']:.1f} us")
        for k, v in kernels.items():
            s.log(f"  {k[:30]:30s} {v['launches_per_step']:5.1f} x  {v['us_per_step']:7.2f} us  "
                  f"occupancy {v['occupancy_pct']}  L1 {v['l1_pct']}")
    else:
        s.log("latency: ncu gave no kernel rows (see ncu_latency.csv)")
    s.save()


def _best_config(s: Session, label: str) -> tuple:
    """(tpp, cell_div) of the fastest f64 `cuda` run of the bench stage at `label`."""
    best, bt = (1, 1), float("inf")
    for r in s.results.get("bench", {}).get(label, {}).get("runs", {}).values():
        if r.get("impl") == "cuda" and r.get("precision") == "f64" \
                and r.get("ns_per_particle_step", bt) < bt:
            bt = r["ns_per_particle_step"]
            best = (int(r["info"].get("tpp", 1)), int(r["info"].get("cell_div", 1)))
    return best


def stage_ncu(s: Session) -> None:
    res = {}
    s.results["ncu"] = res
    ncu = _ncu()
    if ncu is None:
        res["skipped"] = "ncu not found"
        return
    tpp, div = _best_config(s, "marin_0.02")
    res["config"] = {"case": "marin_0.02", "tpp": tpp, "cell_div": div, "precision": "f64"}
    base = [ncu, "--target-processes", "all", "--clock-control", "none", "--csv",
            "--kernel-name", "regex:k_(visc_pred|coll_pres|grad_corr)", "--launch-skip", "3",
            "--launch-count", "4"]
    inner = [sys.executable, "-m", "tools.gpu_profile", "--inner-ncu", "marin_0.02",
             str(tpp), str(div)]
    text = ""
    for extra in (["--metrics", ",".join(NCU_METRICS)], ["--section", "SpeedOfLight"]):
        text = run_tool(base + extra + inner, max(30, min(200, s.left() - 20)))
        with open(s.path("ncu.csv"), "a") as f:
            f.write(f"==== {' '.join(extra)}\n{text}\n")
        if '"Metric Value"' in text:
            break
    rows = parse_ncu_csv(text)
    res["kernels"] = rows
    ceiling = s.results.get("device", {}).get("d2d_ceiling_GBps")
    for r in rows:
        t = r.get("gpu__time_duration.sum")
        b = (r.get("dram__bytes_read.sum") or 0) + (r.get("dram__bytes_write.sum") or 0)
        if t:
            tsec = t * _US.get(r.get("_unit_time", "ns"), 1e-3) * 1e-6
            r["dram_GBps"] = b / tsec / 1e9 if b else None
            r["l2_GBps"] = (r.get("lts__t_bytes.sum") or 0) / tsec / 1e9
            r["l1_GBps"] = (r.get("l1tex__t_bytes.sum") or 0) / tsec / 1e9
            if ceiling and r["dram_GBps"]:
                r["dram_pct_of_copy_ceiling"] = 100 * r["dram_GBps"] / ceiling
        s.log(f"ncu {r.get('kernel', '?')[:40]:40s} " + ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()
            if k != "kernel"))
    s.save()


STAGES = {"ncu": stage_ncu, "latency": stage_latency}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="gpu_profile", description="the profiled process of "
                                 "tools.gpu_check's ncu and latency stages")
    ap.add_argument("--inner-ncu", nargs=3, default=None)
    ap.add_argument("--inner-latency", type=int, default=None)
    a = ap.parse_args(argv)
    if a.inner_latency is not None:
        inner_latency(a.inner_latency)
    elif a.inner_ncu is not None:
        inner_ncu(a.inner_ncu[0], int(a.inner_ncu[1]), int(a.inner_ncu[2]))
    else:
        ap.error("run the ncu and latency stages through tools.gpu_check")
    return 0


if __name__ == "__main__":
    sys.exit(main())
