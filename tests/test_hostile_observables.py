"""Hostile observables: what the schema alone lets through (wrong coordinate counts, a
zero sensor normal, a missing fluid block, duplicate names, points far outside the tank, an
averaging window longer than the run) is refused by the one semantic pass, naming the field
and the allowed range; and observers that fail at run time leave a classified record."""

from __future__ import annotations

import copy

import pytest

from emps_bench.harness.case.case import Case, CaseError, load_case
from emps_bench.harness.run.record import failure_result
from emps_bench.harness.run.runner import RunConfig, run_case

M3 = "marin_obstacle_3d"
D2 = "dam_break_2d"


def refused(case: str, overrides: dict) -> str:
    with pytest.raises(CaseError) as info:
        load_case(case, overrides)
    return str(info.value)


@pytest.mark.parametrize("overrides,field,allowed", [
    ({"observables.gauges.0.at": [0.5]}, "observables.gauges.0.at", "needs 2"),
    ({"observables.gauges.1.at": [0.4]},
     "observables.gauges.1.at", "needs 2"),
    ({"observables.sensors.0.at": [0.8, 0.02]}, "observables.sensors.0.at", "needs 3"),
    ({"observables.sensors.0.normal": [1.0, 0.0]}, "observables.sensors.0.normal", "needs 3"),
    ({"observables.sensors.0.normal": [0.0, 0.0, 0.0]}, "observables.sensors.0.normal",
     "length > 0"),
    ({"observables.column_height": {"fluid_block": "nosuch"}},
     "observables.column_height.fluid_block", "allowed: ["),
    ({"observables.gauges.1.name": "H1"}, "observables.gauges.1.name", "unique"),
    ({"observables.sensors.1.name": "P1"}, "observables.sensors.1.name", "unique"),
    ({"observables.probes.1.name": "H2"}, "observables.probes.1.name", "unique"),
    ({"observables.sensors.1.name": "P1_ma"}, "observables.sensors.1.name", "moving average"),
    ({"observables.gauges.0.at": [50.0, 0.5]}, "observables.gauges.0.at.0", "allowed: ["),
    ({"observables.probes.0.at": [0.5, -3.0]}, "observables.probes.0.at.1", "allowed: ["),
    ({"observables.sensors.0.at": [0.8245, 0.471, 40.0]}, "observables.sensors.0.at.2",
     "allowed: ["),
    ({"observables.measurement.filter_window": 9.0}, "observables.measurement.filter_window",
     "allowed: (0, 8.0]"),
])
def test_observable_refused_naming_field(overrides, field, allowed):
    msg = refused(M3, overrides)
    assert field in msg and allowed in msg, msg


def test_column_height_in_2d_refused():
    msg = refused(D2, {"observables.column_height": {"fluid_block": "colum"}})
    assert "observables.column_height.fluid_block" in msg and "column" in msg


def test_gauge_2d_wrong_count_refused():
    msg = refused(D2, {"observables.gauges": [{"name": "g", "at": [0.5, 0.1]}]})
    assert "observables.gauges.0.at" in msg and "needs 1" in msg


def test_the_shipped_cases_still_load():
    for name in (M3, D2, "dam_break_3d", "still_tank_2d"):
        load_case(name)
    load_case(D2, {"observables.gauges": [{"name": "g", "at": [0.5]}],
                   "observables.column_height": {"fluid_block": "column"}})


def _unchecked_case() -> Case:
    """An accepted case whose observers cannot be built (a case made in memory, past the
    semantic pass): column height on a block that does not exist."""
    c = load_case(D2)
    data = copy.deepcopy(c.data)
    data["observables"]["column_height"] = {"fluid_block": "nosuch"}
    return Case(name=c.name, path=c.path, data=data)


@pytest.mark.parametrize("isolate", [False, True])
def test_observer_failure_is_a_classified_record(isolate):
    case = _unchecked_case()
    res = run_case(case, RunConfig(impl="python", steps=2, record=False, warmup_steps=0,
                                   isolate=isolate))
    rec = res.record
    assert rec["status"] == "error"
    assert rec["failure"]["detector"] == "observers", rec["failure"]
    assert "nosuch" in rec["failure"]["detail"]


def test_failure_result_survives_broken_observers():
    out = failure_result(_unchecked_case(), "signal", "killed")
    assert out["status"] == "error" and out["series"]["step"] == []
