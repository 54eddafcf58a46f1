"""The pressure-factor study (harness/studies/pressure_factors.py): each level changes one
thing of the case, and the table's metrics and effects are those of the runs' series (runs
stood in by series made from the experiment itself, scaled per level)."""

import numpy as np
import pytest

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import load_case
from emps_bench.harness.run.measure import measurement_config, measurement_hash
from emps_bench.harness.studies import pressure_factors as pf
from emps_bench.harness.studies.validate import experiment_filtered

CASE = load_case("marin_obstacle_3d", ["run.end_time=1.5"])


def test_each_level_changes_one_thing():
    lvs = pf.levels(CASE)
    assert lvs[0].factor == "baseline"
    cases = [pf.level_case(CASE, lv) for lv in lvs]
    base = cases[0]
    hashes = {}
    for lv, ch in zip(lvs, cases):
        assert ch.n_steps == round(1.5 / ch.dt)            # the case's horizon kept
        if lv.read == "wall_face":
            assert ch.hash == base.hash                    # the baseline's run, read elsewhere
            continue
        if lv.factor == "output pressure":
            assert lv.options == {"output_pressure": "shepard"}
        else:
            assert pf.run_key(ch, lv.options) not in hashes, (lv.level, hashes.get(pf.run_key(ch, lv.options)))
        hashes.setdefault(pf.run_key(ch, lv.options), lv.level)
        if lv.spacing is not None:                         # the domain fixed in metres
            d0, d = base.data["geometry"]["domain"], ch.data["geometry"]["domain"]
            for k in ("pad_min", "pad_max"):
                assert np.allclose(np.multiply(d[k], ch.spacing), np.multiply(d0[k], base.spacing))
        if lv.factor == "sound speed and step":          # dt halved; c dt / l0 kept with c x 2
            assert ch.dt == pytest.approx(base.dt / 2)
            c0, c = (x.data["physics"]["sound_speed"] for x in (base, ch))
            assert c in (c0, 2 * c0)
        if lv.factor in ("sensor kernel", "time filter"):  # the measurement only: same flow
            assert ch.spacing == base.spacing and ch.dt == base.dt
            assert measurement_hash(ch.data) != measurement_hash(base.data)
    assert {lv.factor for lv in lvs} >= {"resolution", "sensor kernel", "time filter", "sensor source",
                                        "sound speed and step", "output pressure"}


def _fake_record(ch, scale: float, rid: str, wall_scale: float) -> dict:
    """A record whose sensors read the experiment's baseline-free pressure times `scale`
    (and `wall_scale` on the wall face) at every step of the case."""
    ds = expdata.load("marin_spheric2")
    t = np.round(np.arange(0, ch.n_steps + 1) * ch.dt, 10)
    window = float(measurement_config(ch)["filter_window"])
    series = {"t": t.tolist()}
    for p in pf.SENSORS:
        col = expdata.series_column(ds, p)
        te, ve = experiment_filtered(ds, col, window, True)     # the level's filter, as scored
        v = np.interp(t, te, ve)
        for suffix, k in (("", scale), ("_ma", scale), ("_wall", wall_scale), ("_wall_ma", wall_scale)):
            series[f"sensor_{p}{suffix}"] = (k * v).tolist()
    return {"id": rid, "status": "ok", "steps": ch.n_steps, "impl": {"name": "cpp", "threads": 1},
            "case": {"name": ch.name, "hash": ch.hash, "overrides": ch.overrides},
            "series": series, "timings": {"per_step_s": {"median": 0.01}},
            "observables": {"measurements": {"hash": measurement_hash(ch.data), "sampled_every_steps": 1}}}


def test_rows_give_each_level_its_effect(monkeypatch):
    from emps_bench.harness.run import runner
    lvs = pf.levels(CASE)
    scale = {lv.level: 0.8 + 0.02 * i for i, lv in enumerate(lvs)}
    calls = []

    def fake_run(ch, cfg):
        lv = next(lv for lv in lvs if lv.level == cfg.tags["level"])
        calls.append((lv.level, cfg.extra))
        return runner.RunResult(record=_fake_record(ch, scale[lv.level], f"r{len(calls)}", 0.5), path="x")
    monkeypatch.setattr(runner, "run_case", fake_run)
    monkeypatch.setattr("emps_bench.harness.studies.current.current_record", lambda *a, **k: None)
    runs = pf.run_levels(CASE, "cpp", 1, None, force=False, record=False, progress=False)
    assert len(runs) == len(lvs) and len(calls) == len(lvs) - 1       # the wall-face read: no run
    assert ("shepard, l0 0.04 m", {"output_pressure": "shepard"}) in calls
    rows = pf.factor_rows(runs)
    for lv, row in zip(lvs, rows):
        k = 0.5 if lv.read == "wall_face" else scale[lv.level]
        k0 = scale[lvs[0].level]
        for p in pf.SENSORS:
            m = row["sensors"][p]
            assert m["peak_ratio"] == pytest.approx(k, rel=0.01), (lv.level, p)
            assert m["plateau_ratio"] == pytest.approx(k, rel=0.01), (lv.level, p)
            assert abs(m["impact_dt"]) < 0.02           # a scaled impact crosses the threshold near it
            assert row["effect"][p]["peak_ratio"] == pytest.approx(k - k0, abs=0.01)
    lines = pf.table_lines(rows)
    assert len(lines) == len(rows) + 2 and all(lv.level in "".join(lines) for lv in lvs)


def test_factors_refuse_a_case_without_sensors(capsys):
    from emps_bench.harness.cli import main
    rc = main(["validate", "dam_break_2d", "--impl", "cpp", "--factors"])
    assert rc == 2
    assert "--factors" in capsys.readouterr().err
