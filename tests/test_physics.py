"""Physical oracles: hydrostatic pressure in a tank at rest; the python
reference's dam-break front against Martin & Moyce (1952)."""

import numpy as np
import pytest
from conftest import require, threads_for

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.runner import RunConfig, run_case
from emps_bench.harness.studies.validate import front_error

# Measured (python reference, still_tank_2d, 2 s at dt = 5e-4, averaged over
# t >= 1 s): the layer-averaged pressure lies within 9% of rho g h over the lower
# two thirds of the column (depth > H/3); asserted: 12%. The column keeps an
# undamped acoustic oscillation (nu = 1e-6): kinetic energy about 0.5% of M g H,
# max |u| about 0.5 to 0.7 m/s. The initial square lattice is not at rest under
# this scheme: the particles rearrange (median displacement 1.6 l0 after 2 s,
# a third of them more than 2 l0, a few up to 5.6 l0) while the column as a whole
# stays put. Asserted: KE < 1.5% of M g H, late max |u| < 0.4 sqrt(2 g H),
# median displacement < 2.5 l0, centre of mass within 0.5 l0 of its start.
HYDRO_TOL = 0.12


@pytest.mark.slow
def test_still_tank_hydrostatic(impl):
    require(impl)
    case = load_case("still_tank_2d")
    res = run_case(case, RunConfig(impl=impl, threads=threads_for(impl), record=False,
                                   keep_state=True))
    rec = res.record
    assert rec["status"] == "ok", rec["failure"]
    s = res.series
    assert s["n_fluid"][-1] == rec["particles"]["fluid"], "no particle may be lost"
    assert s["n_ghost"][-1] == 0
    H = 0.32
    M = rec["particles"]["fluid"] * 1000 * 0.02 ** 2
    late_ke = [k for k, t in zip(s["ke"], s["t"]) if t >= 1.0]
    ke_frac = float(np.mean(late_ke)) / (M * 9.8 * H)
    scene = build_scene(case)
    f0 = scene.types == 0
    disp = np.median(np.linalg.norm(res.state.pos[f0] - scene.pos[f0], axis=1)) / 0.02
    com = np.linalg.norm(res.state.pos[f0].mean(axis=0) - scene.pos[f0].mean(axis=0)) / 0.02
    late_u = max(u for u, t in zip(s["u_max"], s["t"]) if t >= 1.0)
    prof = rec["observables"]["hydrostatic"]
    z, p = np.array(prof["z"]), np.array(prof["p"])
    surface = 0.30 + 0.02 / 2          # top fluid site + l0/2
    depth = surface - z
    deep = depth > H / 3
    rel = np.abs(p[deep] - 1000 * 9.8 * depth[deep]) / (1000 * 9.8 * depth[deep])
    print(f"{impl}: hydrostatic relative error by layer (deep two thirds): "
          f"max {rel.max():.3f}, mean {rel.mean():.3f}; KE/(M g H) {ke_frac:.4f}; "
          f"late max |u| {late_u:.3f} m/s; median displacement {disp:.2f} l0; "
          f"centre of mass moved {com:.3f} l0")
    assert rel.max() < HYDRO_TOL
    assert ke_frac < 0.015
    assert late_u < 0.4 * np.sqrt(2 * 9.8 * H)
    assert disp < 2.5
    assert com < 0.5


# Measured for the python reference on dam_break_2d (dt = 1e-4, to t = 0.4 s):
# RMS 0.147, max 0.206 in Z over 13 Martin & Moyce points (ahead of the experiment
# early on, as the spec says of the classic code). Asserted: RMS < 0.2.
FRONT_RMS_TOL = 0.20


@pytest.mark.slow
def test_python_dam_break_2d_front():
    case = load_case("dam_break_2d", ["run.end_time=0.4"])
    res = run_case(case, RunConfig(impl="python", record=False))
    assert res.record["status"] == "ok"
    s = res.series
    x = np.array(s["front_x"])
    far_wall = 0.99                      # inner face of the far wall: (50 - 1) l0 + l0 / 2
    before = x < far_wall - 0.02         # until the surge reaches the far wall
    assert before.sum() > 20
    n = int(np.argmin(before)) if not before.all() else len(x)
    assert np.all(np.diff(x[:n]) >= -1e-9), "the front must advance monotonically"
    assert x[-1] > x[0] + 0.5
    err = front_error(s, res.record["observables"]["front_Zmax"])
    print(f"python dam_break_2d front vs Martin & Moyce: RMS {err['rms']:.4f}, max {err['max']:.4f}, "
          f"{err['n_points']} points")
    assert err["n_points"] >= 10
    assert err["rms"] < FRONT_RMS_TOL
