"""Run the `numba-cuda` kernels in Numba's CUDA simulator (no GPU needed) and compare
them with the O(N^2) oracle (one step) and the python reference (several steps, over
two advance() calls), on random jittered scenes with ghosts and close pairs.

Run by tests/test_numba_cuda_sim.py in a subprocess, because NUMBA_ENABLE_CUDASIM must be
set before numba is first imported. Prints one JSON object per scene on stdout.

    NUMBA_ENABLE_CUDASIM=1 python tests/cudasim_numba_cuda.py 2 0.05 3 f64

The simulator runs each CUDA thread as a Python thread with numpy arithmetic: it checks
the kernels' logic (cell sort, prefix scan, cell ranges, collision, pressure, gradient,
ghost handling, the deferred end-of-step pressure), not the GPU's rounding (no FMA) or its
memory model.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))   # the O(N^2) oracle lives with the tests

import numpy as np  # noqa: E402

if os.environ.get("NUMBA_ENABLE_CUDASIM") != "1":
    sys.exit("set NUMBA_ENABLE_CUDASIM=1 (this script checks numba-cuda in the CUDA simulator)")

from oracle import jittered_state  # noqa: E402
from oracle import step as oracle_step

from emps_bench import impls  # noqa: E402
from emps_bench.harness.case.case import load_case  # noqa: E402
from emps_bench.harness.case.params import derive_params  # noqa: E402
from emps_bench.harness.case.scene import build_scene  # noqa: E402
from emps_bench.harness.run.drive import Driver, states_at  # noqa: E402
from emps_bench.impls.base import FLUID, GHOST  # noqa: E402


def scene(dim: int, spacing: float, seed: int = 5):
    """dam_break_{dim}d at a coarse spacing, jittered (tests/oracle.py jittered_state: pairs
    closer than rlim, random velocities, ghosts), and the highest live fluid particle
    pushed out of the domain's top in the first step."""
    case = load_case(f"dam_break_{dim}d", [f"geometry.spacing={spacing}"])
    p = derive_params(case)
    st = jittered_state(build_scene(case), seed)
    live = np.nonzero(st.types == FLUID)[0]
    top = live[np.argmax(st.pos[live, -1])]
    st.pos[top, -1] = p.domain_max[-1] - 0.1 * spacing
    st.vel[top, -1] = 10.0 * spacing / p.dt
    return p, st, int(top)


def min_fluid_pair_distance(pos, types) -> float:
    """Smallest distance between a live fluid particle and any other live particle."""
    live = np.nonzero(types != GHOST)[0]
    fl = np.nonzero(types == FLUID)[0]
    dd = np.linalg.norm(pos[fl][:, None, :] - pos[live][None, :, :], axis=2)
    dd[fl[:, None] == live[None, :]] = np.inf
    return float(dd.min())


def main(argv):
    dim, spacing, steps, precision = int(argv[0]), float(argv[1]), int(argv[2]), argv[3]
    ok, reason, _ = impls.availability("numba-cuda")
    if not ok:
        print(json.dumps({"error": f"numba-cuda unavailable in the simulator: {reason}"}))
        return 1
    p, st, top = scene(dim, spacing)
    want1 = oracle_step(p, st.copy())
    want = states_at("python", p, st, [steps])[0][steps]

    t0 = time.perf_counter()
    with Driver("numba-cuda", p, precision) as d:      # advance() synchronizes
        d.load(st)
        d.prepare()
        untouched = bool(np.array_equal(d.state().pos, st.pos) and np.array_equal(d.state().vel, st.vel))
        d.advance(1)
        got1 = d.state()
        d.advance(steps - 1)
        got = d.state()
    scale = max(1.0, float(np.abs(want.prs).max()))
    out = {
        "dim": dim, "spacing": spacing, "n": int(st.pos.shape[0]), "steps": steps,
        "precision": precision, "sim_s": round(time.perf_counter() - t0, 1),
        "prepare_left_state_untouched": untouched,
        "min_fluid_pair_distance_l0": min_fluid_pair_distance(st.pos, st.types) / spacing,
        "rlim_l0": p.rlim / spacing,
        "ghosts_before": int((st.types == GHOST).sum()),
        "ghosts_after": int((want.types == GHOST).sum()),
        "pushed_out_is_ghost": bool(got1.types[top] == GHOST),
        "step1_types_equal": bool(np.array_equal(got1.types, want1.types)),
        "step1_dpos": float(np.abs(got1.pos - want1.pos).max()),
        "step1_dvel": float(np.abs(got1.vel - want1.vel).max()),
        "step1_dprs_rel": float(np.abs(got1.prs - want1.prs).max()) / max(1.0, float(np.abs(want1.prs).max())),
        "types_equal": bool(np.array_equal(got.types, want.types)),
        "dpos": float(np.abs(got.pos - want.pos).max()),
        "dvel": float(np.abs(got.vel - want.vel).max()),
        "dprs_rel": float(np.abs(got.prs - want.prs).max()) / scale,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
