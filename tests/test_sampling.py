"""Sensors sampled as the data are: a case that asks (observables.measurement.sample_in_runs)
has its pressure sensors sampled every `sample_every` steps by `emps run` and `emps bench`
too, in an untimed measurement pass, while the timed repeats stop at the outputs only."""

from __future__ import annotations

from pathlib import Path

from emps_bench.harness.case.case import load_case
from emps_bench.harness.report.context import sampled_between_outputs
from emps_bench.harness.run.measure import sampling_of_runs
from emps_bench.harness.run.runner import RunConfig, run_case

ROOT = Path(__file__).resolve().parents[1]


def _case(tmp_path: Path, in_runs: bool) -> Path:
    text = (ROOT / "cases" / "dam_break_2d.toml").read_text()
    text = text.replace('name = "dam_break_2d"', 'name = "sampled_2d"', 1)
    text = text.replace("front_height = 0.04", "front_height = 0.04\nsample_every = 5\n"
                        f"sample_in_runs = {'true' if in_runs else 'false'}", 1)
    text += '\n[[observables.sensors]]\nname = "W1"\nat = [0.99, 0.03]\nnormal = [-1.0, 0.0]\n'
    p = tmp_path / "sampled_2d.toml"
    p.write_text(text)
    return p


def _run(path: Path, sample) -> dict:
    case = load_case(str(path))
    res = run_case(case, RunConfig(impl="cpp", steps=400, repeat=2, record=False,
                                   sample_sensors=sample))
    assert res.record["status"] == "ok"
    return res.record


def test_the_case_decides_and_the_timed_repeats_are_not_cut(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    asks, plain = _case(tmp_path / "a", True), _case(tmp_path / "b", False)
    assert sampling_of_runs(load_case(str(asks))) == "pass"
    assert sampling_of_runs(load_case(str(plain))) is False
    measured = _run(asks, "pass")
    outputs_only = _run(plain, False)
    inside = _run(asks, True)                       # emps validate's way: in the timed repeat
    m = measured["observables"]["measurements"]
    assert m["sampled_every_steps"] == 5
    assert measured["timings"]["measurement_pass_s"] > 0
    # the timed repeats are chunked as a run without sensors, the validate-style run is not
    assert measured["timings"]["per_step_s"]["n"] == outputs_only["timings"]["per_step_s"]["n"]
    assert inside["timings"]["per_step_s"]["n"] > 4 * measured["timings"]["per_step_s"]["n"]
    # the sensor series is the same flow, sampled at the same rate either way
    assert measured["series"]["sensor_W1"] == inside["series"]["sensor_W1"]
    assert measured["series"]["step"] == outputs_only["series"]["step"]
    # the report times the measured run as a benchmark, the validate-style one not
    assert not sampled_between_outputs(measured)
    assert sampled_between_outputs(inside)
