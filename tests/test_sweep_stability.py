"""`emps sweep` (product, resume, metrics, classification), the stability
extremes that must not crash, and the physics switches.

Fast for CI: the python reference on small or short 2D cases; the switch test
runs every available implementation for a few steps on a small jittered scene.
"""

import math
import time

import numpy as np
import pytest
from conftest import require, threads_for
from oracle import jittered_state

from emps_bench import impls
from emps_bench.harness.case.case import CaseError, load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene, estimate_particles
from emps_bench.harness.cli import main
from emps_bench.harness.run.drive import states_at
from emps_bench.harness.run.runner import RunConfig, check_memory, run_case
from emps_bench.harness.store import machine
from emps_bench.harness.store.results import load_records, results_dir
from emps_bench.harness.studies.sweep import Entry, Sweep, SweepResult, parse_vary, run_sweep
from emps_bench.harness.studies.sweep_metrics import (
    INACCURATE_FRONT_RMS,
    classify,
    compute_metrics,
    pareto,
    series_difference,
)
from emps_bench.impls.base import FLUID, GHOST

SHORT = ["run.end_time=0.002", "run.output_every=5"]          # 20 steps at dt = 1e-4


# ----------------------------------------------------------------------------- the sweep
def test_parse_vary_kinds_and_product():
    ax = parse_vary("geometry.spacing=0.01,0.02,0.04")
    assert ax.kind == "case" and ax.values == [0.01, 0.02, 0.04]
    assert parse_vary("run.precision=f64,f32").kind == "precision"
    assert parse_vary("threads=1,2").kind == "threads"
    fm = parse_vary("impl.fast_math=true,false")
    assert fm.kind == "extra" and fm.values == [True, False]
    assert parse_vary("physics.gravity=[0.0,-9.8],[0.0,-1.0]").values == [[0.0, -9.8], [0.0, -1.0]]
    sw = Sweep("dam_break_2d", "taichi-cpu",
               [parse_vary("run.dt=1e-4,2e-4"), parse_vary("run.precision=f64,f32"), fm, ax])
    pts = sw.points()
    assert len(pts) == 2 * 2 * 2 * 3
    p = pts[-1]
    assert p.overrides == {"run.dt": 2e-4, "geometry.spacing": 0.04}    # precision is not a case field
    assert p.precision == "f32" and p.extra == {"fast_math": False}
    # the sweep id is a hash of the definition
    assert sw.id == Sweep("dam_break_2d", "taichi-cpu", list(sw.axes)).id
    assert sw.id != Sweep("dam_break_2d", "numba", list(sw.axes)).id
    for bad in ("run.dt", "run.precision=f16", "threads=0", "impl=nosuch"):
        with pytest.raises((CaseError, KeyError)):
            parse_vary(bad)


def test_sweep_product_records_and_resume(capsys):
    args = ["sweep", "dam_break_2d", "--impl", "python", "--vary", "run.dt=1e-4,2e-4",
            "--vary", "physics.terms.collision=true,false", "--vary", "run.precision=f64"]
    for s in SHORT:
        args += ["--set", s]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "ran 4, resumed 0" in out
    recs = load_records()
    assert len(recs) == 4
    assert len({r["tags"]["sweep"] for r in recs}) == 1
    assert len({r["case"]["hash"] for r in recs}) == 4
    assert {r["steps"] for r in recs} == {10, 20}
    assert all(r["impl"]["precision"] == "f64" for r in recs)
    # second invocation: everything resumed, nothing runs, no record added
    t0 = time.perf_counter()
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "ran 0, resumed 4" in out
    assert len(load_records()) == 4
    assert time.perf_counter() - t0 < 5
    # a record written by a plain `emps run` with the same case is reused too
    assert main(["run", "dam_break_2d", "--impl", "python", "--no-progress", "--set", "run.dt=4e-4"]
                + sum([["--set", s] for s in SHORT], [])) == 0
    capsys.readouterr()
    args2 = args[:4] + ["--vary", "run.dt=4e-4"] + args[6:]
    assert main(args2 + ["--dry-run"]) == 0
    assert "ran 0, resumed 1" in capsys.readouterr().out     # collision=true resumed, =false to run


def test_sweep_metrics_front_error_and_finest():
    sw = Sweep("dam_break_2d", "python", [parse_vary("run.dt=1e-4,2e-4")],
               {"run.end_time": 0.06, "run.output_every": 50, "geometry.spacing": 0.04})
    res = run_sweep(sw)
    assert [e.action for e in res.entries] == ["ran", "ran"]
    fine, coarse = (e.metrics for e in res.entries)
    assert fine["vs_finest"] == 0.0 and fine["finest"] == "run.dt=0.0001"
    assert coarse["vs_finest"] is not None and coarse["vs_finest"] >= 0
    assert fine["front_n"] >= 1 and math.isfinite(fine["front_rms"])   # T = 0.41 point
    assert fine["class"] in ("stable", "inaccurate") and fine["solver_s"] > 0
    assert not (results_dir() / "sweeps").exists()     # the records are the store


def test_series_difference_and_pareto():
    a = {"series": {"front_T": [0, 1, 2], "front_Z": [1.0, 2.0, 3.0]}}
    b = {"series": {"front_T": [0, 0.5, 1, 1.5, 2, 3], "front_Z": [1.1, 1.6, 2.1, 2.6, 3.1, 9.0]}}
    assert series_difference(b, a) == pytest.approx(0.1)
    assert series_difference(a, a) == 0.0
    p = {"series": {"t": [0, 1], "probe_H2": [0.1, 0.2], "probe_H4": [0.0, 0.0]}}
    q = {"series": {"t": [0, 1], "probe_H2": [0.1, 0.3], "probe_H4": [0.0, 0.1]}}
    assert series_difference(q, p) == pytest.approx(math.sqrt(0.02 / 4))
    pts = [(1.0, 0.5), (2.0, 0.2), (3.0, 0.3), (0.5, 0.9), (4.0, 0.1), (2.0, float("nan"))]
    assert pareto(pts) == [3, 0, 1, 4]


def test_classification_rules():
    ok = {"status": "ok", "failure": None}
    assert classify(ok, 0.1)["class"] == "stable"
    assert classify(ok, INACCURATE_FRONT_RMS + 0.01)["class"] == "inaccurate"
    assert classify(ok, float("nan"))["class"] == "inaccurate"
    assert classify(ok, None)["class"] == "stable"                 # no comparable point
    assert classify(ok, None, probe_rms=0.5)["class"] == "inaccurate"
    un = {"status": "unstable", "failure": {"detector": "nonfinite", "step": 30, "t": 0.03,
                                           "detail": "x"}}
    c = classify(un, 0.0)
    assert c["class"] == "unstable" and c["detector"] == "nonfinite" and c["step"] == 30
    assert classify({"status": "error", "failure": {"detector": "exception"}}, 0.0)["class"] == "error"
    assert classify(None, None)["class"] == "not run"


def test_blowup_dt_is_classified_unstable_within_a_few_steps():
    # dt = 1e-2: Cc = 11, Cu ~ 1.6: everything blows up at once
    sw = Sweep("dam_break_2d", "python", [parse_vary("run.dt=1e-2")],
               {"run.end_time": 0.5, "run.stability.check_every": 1, "run.output_every": 1})
    res = run_sweep(sw)
    (e,) = res.entries
    m = e.metrics
    assert e.record["status"] == "unstable"
    assert m["class"] == "unstable"
    assert m["detector"] in {"early_leak", "nonfinite", "speed_above_sound", "energy_blowup",
                             "mass_leak"}
    assert 1 <= m["step"] <= 10
    assert "vs_finest" not in m          # an unstable run is no reference and has no error


# ----------------------------------------------------------------------------- extremes
def _run_extreme(name, steps=None, overrides=()):
    case = load_case(name, list(overrides))
    res = run_case(case, RunConfig(impl="python", steps=steps, keep_state=True))
    return case, res


def _inside(case, st, margin_l0=1.0):
    """Fluid within the tank's inner faces, up to margin_l0 spacings into a wall."""
    l0 = case.spacing
    fl = st.types == FLUID
    x, z = st.pos[fl, 0], st.pos[fl, -1]
    nx = round(case.data["geometry"]["tank_inner"][0] / l0)
    return bool(np.all(x >= -0.5 * l0 - margin_l0 * l0) and np.all(x <= (nx - 0.5) * l0 + margin_l0 * l0)
                and np.all(z >= -0.5 * l0 - margin_l0 * l0))


def test_single_fluid_particle():
    case, res = _run_extreme("extreme_single_particle", steps=400)
    rec, st = res.record, res.state
    assert rec["status"] == "ok", rec["failure"]
    assert rec["particles"]["fluid"] == 1
    assert (st.types == FLUID).sum() == 1 and np.all(np.isfinite(st.pos))
    z = st.pos[st.types == FLUID, -1][0]
    # fell from 0.1 m (free fall reaches the floor at t = 0.14 s) and was stopped by the wall
    assert z < 0.1 - 0.5 * 9.8 * 0.1 ** 2 and z > -0.5 * case.spacing - case.spacing
    assert _inside(case, st)


def test_fluid_touching_the_lid():
    case, res = _run_extreme("extreme_lid_contact", steps=100)
    rec, st = res.record, res.state
    assert rec["status"] == "ok", rec["failure"]
    scene = build_scene(case)
    k_top = round(case.data["geometry"]["wall_top"] / case.spacing)
    fl0 = scene.types == FLUID
    assert np.isclose(scene.pos[fl0, -1].max(), k_top * case.spacing)   # touches the lid row
    assert (st.types == FLUID).sum() == fl0.sum() and (st.types == GHOST).sum() == 0
    assert np.all(np.isfinite(st.pos)) and np.all(np.isfinite(st.prs))
    assert _inside(case, st) and st.pos[st.types == FLUID, -1].max() < (k_top + 1) * case.spacing
    assert rec["observables"]["max_p"] > 0


def test_water_layer_one_particle_thick():
    case, res = _run_extreme("extreme_one_layer", steps=300)
    rec, st = res.record, res.state
    assert rec["status"] == "ok", rec["failure"]
    assert rec["particles"]["fluid"] == 11
    assert (st.types == FLUID).sum() == 11 and np.all(np.isfinite(st.pos))
    assert _inside(case, st)


def test_water_column_one_particle_wide():
    case, res = _run_extreme("extreme_one_column", steps=300)
    rec, st = res.record, res.state
    assert rec["status"] == "ok", rec["failure"]
    assert rec["observables"]["front_L"] == pytest.approx(case.spacing)
    z = np.array(res.series["front_Z"])
    assert np.all(np.isfinite(z)) and z[-1] >= z[0]
    assert _inside(case, st)


def test_millions_of_particles_refused_before_building(monkeypatch, capsys):
    case = load_case("dam_break_3d", ["geometry.spacing=0.002"])
    n = estimate_particles(case)
    assert n > 3_000_000
    spec = impls.get("python")
    # with 1 GiB free, millions of particles do not fit: a clear refusal, no scene built
    monkeypatch.setattr(machine, "available_memory_bytes", lambda: 2**30)
    import emps_bench.harness.run.runner as runner
    monkeypatch.setattr(runner, "build_scene_cached",
                        lambda c: pytest.fail("the scene must not be built before the memory check"))
    with pytest.raises(CaseError) as ei:
        check_memory(case, spec, "f64")
    msg = str(ei.value)
    assert "geometry.spacing = 0.002" in msg and f"{n:,}" in msg and "coarser" in msg and "GiB" in msg
    with pytest.raises(CaseError):
        run_case(case, RunConfig(impl="python", steps=1))
    monkeypatch.setattr(machine, "available_memory_bytes", lambda: 100 * 2**30)
    assert check_memory(case, spec, "f64") == n
    # the sweep reports a refused point and goes on; no record is written
    monkeypatch.setattr(machine, "available_memory_bytes", lambda: 2**30)
    res = run_sweep(Sweep("dam_break_3d", "python", [parse_vary("geometry.spacing=0.002")],
                          {"run.end_time": 1e-4}))
    (e,) = res.entries
    assert e.action == "refused" and "coarser" in e.message and e.metrics["class"] == "refused"
    assert load_records() == []
    # and the CLI says so with exit code 2, with this machine's real memory
    monkeypatch.undo()
    t0 = time.perf_counter()
    rc = main(["run", "dam_break_3d", "--impl", "python", "--steps", "1",
               "--set", "geometry.spacing=0.0004"])
    assert rc == 2 and "coarser" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 5


# ----------------------------------------------------------------------------- switches
def _jittered(case, seed=3):
    return jittered_state(build_scene(case), seed, ghosts=False)


def _advance(name, case, st, steps=3):
    require(name)
    return states_at(name, derive_params(case), st, [steps], threads=threads_for(name))[0][steps]


@pytest.mark.parametrize("term", ["viscosity", "collision", "gravity"])
def test_physics_switches_honoured(other_impl, term):
    """Each switch off gives the python reference's result (and the switch matters)."""
    base = ["geometry.spacing=0.05", "physics.kinematic_viscosity=1e-3"]
    on = load_case("dam_break_2d", base)
    off = load_case("dam_break_2d", base + [f"physics.terms.{term}=false"])
    st = _jittered(on)
    ref_on = _advance("python", on, st)
    ref_off = _advance("python", off, st)
    assert np.abs(ref_on.pos - ref_off.pos).max() > 1e-10, f"switching {term} off changes nothing"
    got = _advance(other_impl, off, st)
    assert np.array_equal(got.types, ref_off.types)
    assert np.abs(got.pos - ref_off.pos).max() < 1e-9
    assert np.abs(got.vel - ref_off.vel).max() < 1e-7


# ----------------------------------------------------------------------------- reports
def test_stability_map_and_reports_from_python_runs(tmp_path):
    import argparse

    from emps_bench.harness.studies.stability_map import measured_boundary, stability_sweep, write_stability_report
    sw = stability_sweep("dam_break_2d", "python", 1, [1e-3, 1e-2], [22.0], [1e-6], 0.02, 1)
    sw.base_overrides["geometry.spacing"] = 0.04
    res = run_sweep(sw)
    classes = [e.metrics["class"] for e in res.entries]
    assert classes[1] == "unstable" and classes[0] in ("stable", "inaccurate")
    (b,) = measured_boundary(res)
    assert b["max_dt_finished"] == 1e-3 and b["min_dt_unstable"] == 1e-2
    assert b["min_Cc_unstable"] == pytest.approx(22 * 1e-2 / 0.04)
    args = argparse.Namespace(end_time=0.02, threshold=INACCURATE_FRONT_RMS, check_every=1)
    md = write_stability_report(res, tmp_path, args)
    text = md.read_text()
    assert "Cc = c dt / l0 <= 1.0" in text and "unstable" in text
    assert (tmp_path / "stability_dam_break_2d.png").stat().st_size > 1000


def test_tradeoff_report_collects_without_running(tmp_path, capsys):
    rc = main(["tradeoff", "--impl", "python", "--impl3d", "python", "--fast-math-impl", "",
               "--run", "", "--reports", str(tmp_path)])
    assert rc == 0
    text = (tmp_path / "tradeoff.md").read_text()
    assert "Pareto-optimal settings" in text and "Taichi fast_math" in text and "Not run" in text
    assert load_records() == []


def test_still_tank_driver_and_report(tmp_path):
    from emps_bench.harness.studies.still_tank import still_tank_long, write_still_tank_report
    r = still_tank_long("still_tank_2d", "python", end_time=0.1, window=0.05)
    assert r["status"] == "ok" and r["steps"] == 200 and len(r["windows"]) == 2
    w = r["windows"][-1]
    assert w["leaks"]["through_first_layer"] == 0 and w["leaks"]["n_ghost"] == 0
    assert "slope_over_rho_g" in w and math.isfinite(w["slope_over_rho_g"])
    md = write_still_tank_report(r, tmp_path).read_text()
    assert "Drift" in md and "through wall" in md


def test_marin_probe_metrics_from_a_record():
    """H2/H4 error against the MARIN measurements and against the finest run (synthetic series)."""
    from emps_bench.harness.studies.sweep import Point
    case = load_case("marin_obstacle_3d", ["run.end_time=2.0"])
    t = np.arange(0, 2.0001, 0.01)
    def rec(spacing, h2, status="ok"):
        return {"id": f"r{spacing}", "status": status, "failure": None, "steps": len(t), "impl": {"precision": "f64"},
                "case": {"Cc": 0.4, "Cu_est": 0.1, "dt": 5e-4}, "particles": {"total": 1},
                "timings": {"solver_s": {"median": 1.0}, "per_step_s": {"median": 1e-3}},
                "observables": {"max_Cu": 0.1},
                "series": {"t": t.tolist(), "probe_H2": (np.full_like(t, h2)).tolist(),
                           "probe_H4": np.zeros_like(t).tolist()}}
    sw = Sweep("marin_obstacle_3d", "python", [parse_vary("geometry.spacing=0.02,0.04")])
    c2 = load_case("marin_obstacle_3d", ["run.end_time=2.0", "geometry.spacing=0.02"])
    entries = [Entry(Point({"geometry.spacing": 0.02}, {}, "python", None, 1, {}), c2, "resumed", rec(0.02, 0.1)),
               Entry(Point({"geometry.spacing": 0.04}, {}, "python", None, 1, {}), case, "resumed", rec(0.04, 0.15))]
    res = SweepResult(sw, entries)
    compute_metrics(res)
    fine, coarse = entries[0].metrics, entries[1].metrics
    assert set(fine["probes"]) == {"H2", "H4"} and fine["probe_rms_m"] > 0
    assert fine["vs_finest"] == 0.0
    assert coarse["vs_finest"] == pytest.approx(math.sqrt(0.05 ** 2 / 2))
    assert fine["class"] in ("stable", "inaccurate")
