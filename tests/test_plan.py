"""The one plan engine (harness.plan.plan): one run key with the implementation version for bench
and sweep alike, one index, one resume loop; records tagged with their study and point and
sharded by study name."""

from __future__ import annotations

import json

from emps_bench.harness.cli import main
from emps_bench.harness.store import keys
from emps_bench.harness.store.results import load_records, results_dir

SHORT = ["run.end_time=0.002", "run.output_every=1"]


def _sweep_args(name="plan_probe"):
    args = ["sweep", "dam_break_2d", "--impl", "cpp", "--vary", "run.dt=1e-4,2e-4", "--name", name]
    for s in SHORT:
        args += ["--set", s]
    return args


def test_records_carry_study_point_and_version_and_shard_by_study(capsys):
    assert main(_sweep_args()) == 0
    recs = load_records()
    assert len(recs) == 2
    for r in recs:
        assert r["tags"]["study"] == "plan_probe"
        assert set(r["tags"]["point"]) == {"run.dt"}
        assert r["tags"]["impl_version"] == keys.impl_version("cpp")
    shards = sorted(p.name for p in (results_dir() / "records").rglob("*.jsonl"))
    assert shards == ["dam_break_2d__plan_probe.jsonl"]


def test_a_record_of_another_implementation_version_is_never_reused(capsys):
    assert main(_sweep_args()) == 0
    assert "ran 2, resumed 0" in capsys.readouterr().out
    assert main(_sweep_args()) == 0
    assert "ran 0, resumed 2" in capsys.readouterr().out
    # the same records, as if made by older solver code
    shard = next((results_dir() / "records").rglob("*.jsonl"))
    lines = [json.loads(x) for x in shard.read_text().splitlines()]
    for r in lines:
        r["tags"]["impl_version"] = "0123456789ab"
    shard.write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert main(_sweep_args()) == 0
    assert "ran 2, resumed 0" in capsys.readouterr().out


def test_bench_and_sweep_share_one_key():
    rec = {"case": {"hash": "h"}, "impl": {"name": "cpp", "precision": "f64", "threads": 1,
                                            "extra": {"b": 1, "a": 2}},
           "steps_requested": 10, "machine": {"machine_id": "t", "host_id": "m"},
           "tags": {"impl_version": "v", "profile": "full"}, "status": "ok", "date": "1"}
    k = keys.record_key(rec)
    assert k == keys.run_key("h", "cpp", "f64", 1, 10, "m", "v", "full", {"a": 2, "b": 1})
    idx = keys.RecordIndex([rec, {**rec, "status": "error"}, {**rec, "date": "2", "id": "new"}])
    assert idx.get([("other",), k])["id"] == "new"          # latest ok record, first matching key
    assert len(idx.samples(k)) == 2                          # the error run is not a sample
    # no version recorded: satisfies no plan
    old = {**rec, "tags": {"profile": "full"}}
    assert keys.record_key(old) != k


def test_bench_runs_are_not_cut_by_pressure_sensors(capsys):
    """MARIN has sensors sampled every step in a measurement run; a benchmark run samples
    them at its outputs only, so its timed chunks span whole output intervals."""
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.run.runner import RunConfig, run_case
    case = load_case("marin_obstacle_3d", {"geometry.spacing": 0.1, "run.output_every": 10})
    meas = run_case(case, RunConfig(impl="cpp", steps=20, warmup_steps=0, record=False,
                                    sample_sensors=True))
    bench = run_case(case, RunConfig(impl="cpp", steps=20, warmup_steps=0, record=False))
    assert meas.record["observables"]["measurements"]["sampled_every_steps"] == 1
    assert bench.record["observables"]["measurements"]["sampled_every_steps"] == 10
    assert meas.record["timings"]["per_step_s"]["n"] > bench.record["timings"]["per_step_s"]["n"]
    # a short run is timed in MIN_CHUNKS chunks (2 steps each here), never one per step
    from emps_bench.harness.run.timed import MIN_CHUNKS
    assert bench.record["timings"]["per_step_s"]["n"] == MIN_CHUNKS < 20
