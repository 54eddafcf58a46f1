"""`numba-cuda`'s kernels checked on a machine without a GPU, in Numba's CUDA simulator
(NUMBA_ENABLE_CUDASIM=1, set in a subprocess: see tests/cudasim_numba_cuda.py).

One step against the O(N^2) oracle and three (2D) / two (3D) steps over two advance()
calls against the python reference, on jittered scenes where pairs collide, ghosts are
present and a particle leaves the domain. The simulator uses numpy arithmetic (no FMA), so
float64 must agree to rounding; on a GPU `test_agreement.py` runs the same implementation
for real. What the simulator cannot check: the GPU's rounding and memory model.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("numba")

SCRIPT = Path(__file__).with_name("cudasim_numba_cuda.py")


def _simulate(dim, spacing, steps, precision):
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    pr = subprocess.run([sys.executable, str(SCRIPT), str(dim), str(spacing), str(steps), precision],
                        capture_output=True, text=True, env=env, timeout=600)
    lines = [ln for ln in pr.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        pytest.fail(f"simulator run failed (rc {pr.returncode}):\n{pr.stdout[-2000:]}\n{pr.stderr[-4000:]}")
    out = json.loads(lines[-1])
    if "error" in out:
        if "numba-cuda not installed" in out["error"]:
            pytest.skip(out["error"])
        pytest.fail(out["error"])
    return out


@pytest.mark.parametrize("dim,spacing,steps", [(2, 0.05, 3), (3, 0.1, 2)], ids=["2d", "3d"])
def test_numba_cuda_kernels_in_simulator_f64(dim, spacing, steps):
    r = _simulate(dim, spacing, steps, "f64")
    # the scene exercises what it should
    assert r["min_fluid_pair_distance_l0"] < r["rlim_l0"], "no pair close enough to collide"
    assert r["ghosts_before"] >= 1 and r["ghosts_after"] > r["ghosts_before"]
    assert r["pushed_out_is_ghost"] and r["prepare_left_state_untouched"]
    # one step equals the brute-force oracle
    assert r["step1_types_equal"]
    assert r["step1_dpos"] < 1e-12 and r["step1_dvel"] < 1e-9 and r["step1_dprs_rel"] < 1e-9
    # several steps over two advance() calls equal the python reference
    assert r["types_equal"]
    assert r["dpos"] < 1e-12 and r["dvel"] < 1e-9 and r["dprs_rel"] < 1e-9


def test_numba_cuda_kernels_in_simulator_f32():
    r = _simulate(2, 0.05, 2, "f32")
    assert r["types_equal"]
    assert 0 < r["dpos"] < 1e-5           # float32 really used (not equal), and close
    assert r["dvel"] < 1e-4 and r["dprs_rel"] < 1e-4
