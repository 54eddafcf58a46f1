"""Validation harness: water-height gauge and pressure-sensor oracles, the
reference data loader and scalings, refusal of a case whose geometry does not
match the data it names, the convergence-study arithmetic, and the
measurement hash kept apart from the flow hash."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import require

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.cli import main
from emps_bench.harness.run.measure import Measurer, centred_moving_average, measurement_hash
from emps_bench.harness.studies.convergence import fixed_pad_overrides, observed_order, richardson, study
from emps_bench.harness.studies.references import ReferenceMismatch, check_references
from emps_bench.harness.studies.validate import best_time_shift
from emps_bench.impls.base import FLUID, State

G = 9.8
RHO = 1000.0


def _gauge_case(name: str, at, extra=None):
    ov = {"observables.gauges": [{"name": "G", "at": at},
                                 {"name": "Gp", "at": at, "method": "highest_particle"}]}
    ov.update(extra or {})
    return load_case(name, ov)


# --------------------------------------------------------------------------- gauges
@pytest.mark.parametrize("name,at", [("still_tank_2d", [0.14]), ("still_tank_3d", [0.09, 0.09])])
def test_gauge_reads_still_water_depth_from_the_floor_face(name, at):
    case = _gauge_case(name, at)
    scene = build_scene(case)
    l0 = case.spacing
    st = scene.initial_state()
    m = Measurer(case, scene, l0, case.dim)
    fluid = st.types == FLUID
    depth = st.pos[fluid, -1].max() + l0 / 2 - (-l0 / 2)     # top face - floor face
    h = m.gauge(st, m.gauges[0])
    assert abs(h - depth) < 0.1 * l0, (h, depth)
    assert abs(m.gauge(st, m.gauges[1]) - depth) < 1e-12     # the old definition, floor-referenced
    # a splash droplet above the surface does not count: 3 l0 above it, not at all; 1.5 l0
    # above it (inside the kernel support), by less than a tenth of a spacing
    for gap, tol in ((3.0, 1e-12), (1.5, 0.1 * l0)):
        drop = np.array([at + [st.pos[fluid, -1].max() + l0 / 2 + gap * l0]])
        st2 = State(np.vstack([st.pos, drop]), np.vstack([st.vel, np.zeros_like(drop)]),
                    np.zeros(st.pos.shape[0] + 1), np.append(st.types, FLUID).astype(np.int8))
        assert abs(m.gauge(st2, m.gauges[0]) - h) <= tol, gap
        assert m.gauge(st2, m.gauges[1]) > depth + gap * l0    # the old one counts the splash


def test_gauge_dry_floor_reads_zero_and_flags_a_line_at_a_wall():
    case = _gauge_case("dam_break_2d", [0.8])
    scene = build_scene(case)
    st = scene.initial_state()
    m = Measurer(case, scene, case.spacing, 2)
    assert m.gauge(st, m.gauges[0]) < 0.05 * case.spacing and not m.warnings
    bad = _gauge_case("dam_break_2d", [0.99])
    mb = Measurer(bad, build_scene(bad), bad.spacing, 2)
    assert any("kernel support" in w for w in mb.describe()["warnings"])


def test_column_height_at_the_back_wall_reads_the_column():
    case = load_case("dam_break_2d_long")
    scene = build_scene(case)
    st = scene.initial_state()
    m = Measurer(case, scene, case.spacing, 2)
    h = m.column_height(st)
    assert abs(h - scene.blocks["column"]["height"]) < 0.1 * case.spacing


# --------------------------------------------------------------------------- pressure sensors
def test_sensor_kernel_average_of_a_hydrostatic_field():
    """Fluid pressure set to rho g (depth): a sensor on the side wall and on the floor
    reads rho g (depth at the sensor)."""
    ov = {"observables.sensors": [
        {"name": "S", "at": [0.3, 0.12], "normal": [-1.0, 0.0]},
        {"name": "F", "at": [0.15, 0.0], "normal": [0.0, 1.0]}]}
    case = load_case("still_tank_2d", ov)
    scene = build_scene(case)
    l0 = case.spacing
    st = scene.initial_state()
    fluid = st.types == FLUID
    top = st.pos[fluid, -1].max() + l0 / 2
    st.prs[fluid] = RHO * G * (top - st.pos[fluid, -1])
    m = Measurer(case, scene, l0, 2)
    depth_S = top - (-l0 / 2 + 0.12)
    assert abs(m.sensor(st, 0) - RHO * G * depth_S) < 0.02 * RHO * G * depth_S
    # the side-wall sensor was snapped onto the model's wall face
    assert abs(m.sensor_pts[0][0] - (14 * l0 + l0 / 2)) < 1e-12
    # on the floor face the kernel sees only the fluid above: its mean depth is less than
    # the full depth by about the kernel's half-height
    assert 0.9 * RHO * G * (top + l0 / 2) < m.sensor(st, 1) < RHO * G * (top + l0 / 2)


def test_sensor_in_a_still_tank_run_reads_rho_g_h():
    """EMPS pressure, time-averaged over 1-2 s, at a side-wall sensor: rho g h within 10 %
    (measured: 2125 Pa raw mean / 2161 Pa filtered against 2156 Pa at 0.1 m)."""
    require("cpp")
    from emps_bench.harness.run.runner import RunConfig, run_case
    ov = {"observables.sensors": [{"name": "S", "at": [0.3, 0.1], "normal": [-1.0, 0.0]}],
          "observables.gauges": [{"name": "G", "at": [0.14]}]}
    case = load_case("still_tank_2d", ov)
    res = run_case(case, RunConfig(impl="cpp", record=False, sample_sensors=True))
    s = res.series
    t = np.asarray(s["t"])
    late = t >= 1.0
    h = float(np.mean(np.asarray(s["gauge_G"])[late]))
    want = RHO * G * (h - 0.1)
    # the wall-face read (recorded beside every sensor): measured 0.96 rho g (h - z) here
    for key in ("sensor_S", "sensor_S_ma", "sensor_S_wall", "sensor_S_wall_ma"):
        got = float(np.mean(np.asarray(s[key])[late]))
        assert abs(got - want) < 0.10 * want, (key, got, want)
    assert abs(h - 0.32) < 0.5 * case.spacing
    meas = res.record["observables"]["measurements"]
    assert meas["filter_window_s"] == 0.01 and meas["sample_every"] == 1
    assert meas["sampled_every_steps"] == 1
    # a run that does not ask (a benchmark) samples at its outputs only, and says so
    res2 = run_case(case, RunConfig(impl="cpp", record=False, steps=200))
    assert res2.record["observables"]["measurements"]["sampled_every_steps"] == case.output_every


def test_centred_moving_average_is_a_box_filter():
    ts = np.arange(0, 1.0001, 0.001)
    v = np.where(ts >= 0.5, 1.0, 0.0)
    ma = centred_moving_average(ts, v, np.array([0.4, 0.5, 0.6]), 0.01)
    assert ma[0] == 0.0 and ma[2] == 1.0 and abs(ma[1] - 6 / 11) < 1e-12


# --------------------------------------------------------------------------- references
def test_loader_reads_every_data_file_and_its_scaling():
    for name, spec in expdata.SPECS.items():
        ds = expdata.load(name)
        assert ds.header and any("Original publication" in h or "Martin" in h or "MARIN" in h
                                 for h in ds.header), name
        assert ds.scaling and ds.kind == spec["kind"]
        assert ds.path.parent.name == "data"
        for col in ds.columns.values():
            assert len(col) > 0
    assert expdata.load("martin_moyce_1952_n2eq2").time_factor == 2.0
    assert expdata.load("martin_moyce_1952_n2eq1").time_factor == 1.0
    assert expdata.load("martin_moyce_1952_n2eq1").aspect_ratio == 1.0
    assert expdata.load("martin_moyce_1952_n2eq2_height").time_factor == 1.0   # tau, not n tau
    ds = expdata.load("martin_moyce_1952_n2eq2")
    assert set(ds.columns["source"]) == {"ocellaris"} and len(ds.columns["T"]) == 15
    m = expdata.load("marin_spheric2")
    for k in range(1, 9):
        assert expdata.series_column(m, f"P{k}") == f"P{k}_Pa"
    assert expdata.series_column(m, "H1") == "H1_x0496_m"
    old = expdata.load("marin_kleefsman_2005")
    t = m.columns["t_s"][:500]
    assert np.allclose(m.columns["H2_x0992_m"][:500], np.interp(t, old.columns["t_s"], old.columns["H2_m"]))
    pos = expdata.positions()
    assert pos["P1"]["x"] == 0.8245 and pos["H4"]["x"] == 2.638 and math.isnan(pos["H2"]["z"])
    # a time in s times time_scale is the data set's dimensionless time
    assert abs(ds.time_scale(9.8, 0.26) - math.sqrt(2 * 9.8 / 0.26)) < 1e-12


def test_square_column_against_n2eq2_data_is_refused(capsys):
    rc = main(["validate", "dam_break_2d", "--impl", "python", "--no-record",
               "--set", "geometry.fluid.0.max=[0.25,0.25]"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "aspect ratio" in err and "martin_moyce_1952_n2eq1" in err


def test_height_reference_in_a_short_tank_is_refused(capsys):
    rc = main(["validate", "dam_break_2d", "--impl", "python", "--no-record",
               "--set", "observables.column_height.fluid_block=column",
               "--set", "observables.column_height.reference=martin_moyce_1952_n2eq2_height"])
    assert rc == 2
    assert "reflection" in capsys.readouterr().err


def test_marin_gauge_away_from_the_experiment_is_refused():
    case = load_case("marin_obstacle_3d")
    assert check_references(case)
    bad = load_case("marin_obstacle_3d", ["observables.gauges.1.at=[1.2, 0.5]"])
    with pytest.raises(ReferenceMismatch, match="H2"):
        check_references(bad)
    flat = load_case("marin_obstacle_3d", ["geometry.fluid.0.max=[3.22, 1.0, 0.3]"])
    with pytest.raises(ReferenceMismatch, match="water column"):
        check_references(flat)


def test_matching_references_pass():
    for name in ("dam_break_2d", "dam_break_3d", "dam_break_2d_square", "dam_break_2d_long"):
        assert check_references(load_case(name))


def test_measurements_do_not_change_the_flow_hash():
    a = load_case("still_tank_2d")
    b = load_case("still_tank_2d", {"observables.gauges": [{"name": "G", "at": [0.14]}]})
    c = load_case("still_tank_2d", {"observables.gauges": [{"name": "G", "at": [0.16]}]})
    assert a.hash == b.hash == c.hash
    assert measurement_hash(b.data) != measurement_hash(c.data)


# --------------------------------------------------------------------------- convergence
def test_observed_order_and_richardson_on_synthetic_data():
    x = np.linspace(0, 3, 301)
    f_star = 1 + x + 0.2 * np.sin(x)
    p, C = 1.5, 0.8
    hs = [0.02, 0.01, 0.0075, 0.005]
    curves = [(h, x, f_star + C * h ** p * (1 + x)) for h in hs]
    st = study(curves, x[::30], f_star[::30])
    assert abs(st["order"]["p"] - p) < 0.01
    assert all(abs(t["p"] - p) < 0.01 for t in st["triples"])
    assert st["asymptotic"]
    assert st["extrapolated"]["rms_vs_exp"] < 1e-4
    assert st["rows"][-1]["rms_vs_exp"] > 10 * st["extrapolated"]["rms_vs_exp"]
    fo = observed_order([0.04, 0.02], [0.3 * (0.04 ** 2 - 0.01 ** 2), 0.3 * (0.02 ** 2 - 0.01 ** 2)], 0.01)
    assert abs(fo["p"] - 2.0) < 0.01
    r = richardson(np.array([1.0 + 0.01 ** 2]), np.array([1.0 + 0.02 ** 2]), 0.01, 0.02, 2.0)
    assert abs(r[0] - 1.0) < 1e-12


def test_best_time_shift_recovers_a_known_shift():
    T = np.linspace(0, 4, 401)
    Z = 1 + T ** 1.5 / 2
    Te = np.linspace(0.4, 3.3, 15)
    Ze = 1 + (Te - 0.25) ** 1.5 / 2          # the experiment lags by 0.25
    ts = best_time_shift(T, Z, Te, Ze)
    assert abs(ts["shift"] - 0.25) < 0.006 and ts["rms_shifted"] < 1e-3


def test_convergence_pads_fixed_in_metres():
    case = load_case("dam_break_2d")
    for h in (0.02, 0.01, 0.0075, 0.005):
        c = load_case("dam_break_2d", fixed_pad_overrides(case, h))
        lo, hi = c.domain()
        assert np.allclose(lo, case.domain()[0]) and np.allclose(hi, case.domain()[1])


def test_marin_scores_of_the_experiment_itself_are_zero(tmp_path):
    """The experiment's own record, sampled as a run would be, scores RMS ~ 0 and a peak
    ratio of 1 (gauges, sensors, peak time), and draws its figures."""
    from emps_bench.harness.run.measure import measurement_hash
    from emps_bench.harness.studies.validate import score
    from emps_bench.harness.studies.validate_plots import plot_marin
    case = load_case("marin_obstacle_3d")
    ds = expdata.load("marin_spheric2")
    t = np.round(np.arange(0, 7.0, 0.01), 10)
    te = ds.columns["t_s"]
    s = {"t": t.tolist()}
    for k in range(1, 5):
        s[f"gauge_H{k}"] = np.interp(t, te, ds.columns[expdata.series_column(ds, f"H{k}")]).tolist()
    for k in range(1, 9):
        col = ds.columns[f"P{k}_Pa"]
        v = col - col[te < 0.3].mean()
        s[f"sensor_P{k}"] = np.interp(t, te, v).tolist()
        s[f"sensor_P{k}_ma"] = centred_moving_average(te, v, t, 0.01)
    rec = {"id": "x", "impl": {"name": "exp", "threads": 1}, "steps": 14000, "series": s,
           "observables": {"measurements": {"hash": measurement_hash(case.data)}}}
    sc = score(rec, case)
    for name, e in sc["gauges"].items():
        assert e["rms"] < 2e-3, name
    p1 = sc["sensors"]["P1"]
    assert p1["rms"] < 50 and abs(p1["peak_ratio"] - 1) < 0.05 and abs(p1["peak_dt"]) <= 0.01
    for k in range(1, 5):
        e = sc["sensors"][f"P{k}"]
        assert abs(e["plateau_ratio"] - 1) < 0.02 and abs(e["impact_dt"]) <= 0.01, (k, e)
        assert e["goals"] == {"peak": True, "impact_time": True, "plateau": True}
    assert 0.39 < p1["t_peak_exp"] < 0.45 and 9000 < p1["peak_exp"] < 11000
    for what in ("gauges", "sensors"):
        assert plot_marin({"experiment as a run": s}, case, tmp_path / f"{what}.png", what).exists()


def test_impact_metrics_on_a_synthetic_impact():
    """A ramp to a peak then a plateau: the threshold crossing, the windowed peak (a later,
    larger maximum outside the window does not count) and the plateau mean are found, on
    both sides, with the goals they meet."""
    from emps_bench.harness.studies.impact_metrics import IMPACT_FRACTION, impact_metrics
    t = np.round(np.arange(0, 6.0001, 0.001), 10)

    def series(t_imp, peak, plateau):
        v = np.where(t < t_imp, 0.0, np.where(t < t_imp + 0.02, peak * (t - t_imp) / 0.02, plateau))
        v[(t >= t_imp + 0.02) & (t < t_imp + 0.03)] = peak
        v[(t > 3.0) & (t < 3.1)] = 5 * peak          # a late slam: not the impact peak
        return v
    ve = series(0.40, 10000.0, 3000.0)
    vs = series(0.43, 8000.0, 2500.0)
    e = impact_metrics(t, vs, t, ve, (0.0, 6.0))
    level = IMPACT_FRACTION * 5 * 10000.0            # the measured peak of the whole record
    assert e["impact_threshold_Pa"] == pytest.approx(level)
    # the global maximum sets the threshold; the crossing of it is then after the slam's
    # start: make the threshold from the impact itself by scoring the impact period only
    e = impact_metrics(t, vs, t, ve, (0.0, 2.0))
    assert e["impact_threshold_Pa"] == pytest.approx(IMPACT_FRACTION * 10000.0)
    assert e["t_impact_exp"] == pytest.approx(0.40 + 0.02 * IMPACT_FRACTION, abs=1e-6)
    assert e["t_impact_sim"] == pytest.approx(0.43 + 0.02 * IMPACT_FRACTION * 10000 / 8000, abs=1e-6)
    assert e["peak_ratio"] == pytest.approx(0.8) and e["peak_exp"] == 10000.0
    assert e["plateau_ratio"] == pytest.approx(2500.0 / 3000.0)
    assert e["goals"] == {"peak": True, "impact_time": True, "plateau": True}
    late = impact_metrics(t, series(0.50, 6000.0, 1000.0), t, ve, (0.0, 2.0))
    assert late["goals"] == {"peak": False, "impact_time": False, "plateau": False}
    # never reaching the threshold: no impact time, and the goal is undefined
    dry = impact_metrics(t, np.zeros_like(t), t, ve, (0.0, 2.0))
    assert math.isnan(dry["t_impact_sim"]) and dry["goals"]["impact_time"] is None
