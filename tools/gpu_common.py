"""What the GPU tools share: the session (output folder, collected results, time budget),
scene set-up through the harness, state differences and shell calls.

The measurements themselves go through the harness: every timed run and every whole run
is made by harness.run.runner.run_case (the timing rules, one record each, written to
results/records/); the session's JSON (DIR/gpu_check.json) only summarises them with the
record ids, and holds what is not a run (device properties, sanitizer and profiler output).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from dataclasses import dataclass, field

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.impls.base import State


@dataclass
class Session:
    out: str
    deadline: float = float("inf")
    quick: bool = False
    opts: dict = field(default_factory=dict)      # stage settings from the command line
    results: dict = field(default_factory=dict)

    def log(self, *a) -> None:
        print(" ".join(str(x) for x in a), flush=True)

    def save(self) -> None:
        os.makedirs(self.out, exist_ok=True)
        tmp = os.path.join(self.out, "gpu_check.json.tmp")
        with open(tmp, "w") as f:
            json.dump(self.results, f, indent=1, default=str)
        os.replace(tmp, os.path.join(self.out, "gpu_check.json"))

    def left(self) -> float:
        return self.deadline - time.time()

    def path(self, name: str) -> str:
        return os.path.join(self.out, name)


def initial(case_name: str, overrides=None):
    case = load_case(case_name, overrides or [])
    scene = build_scene(case)
    return case, scene, derive_params(case), scene.initial_state()


def diff(a: State, b: State) -> dict:
    n = len(a.types)
    return {"max_dpos_m": float(np.max(np.abs(a.pos - b.pos))) if n else 0.0,
            "max_dvel": float(np.max(np.abs(a.vel - b.vel))) if n else 0.0,
            "max_dprs_Pa": float(np.max(np.abs(a.prs - b.prs))) if n else 0.0,
            "types_equal": bool(np.array_equal(a.types, b.types)),
            "nan": bool(np.isnan(b.pos).any())}


def avail(name: str) -> tuple:
    ok, why, _ = impls.availability(name)
    return ok, why


def sh(cmd: str, timeout=30) -> str:
    try:
        return subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=timeout).stdout
    except Exception as exc:  # noqa: BLE001 - a missing tool is reported in the output
        return f"({cmd}: {exc})"


def run_tool(cmd: list, timeout: float) -> str:
    """A profiler or sanitizer run: its stdout and stderr, or the timeout as text."""
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        return p.stdout + p.stderr
    except subprocess.TimeoutExpired as exc:
        return f"timeout {exc}"
