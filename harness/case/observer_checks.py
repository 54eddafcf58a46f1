"""The semantic pass's checks of a case's observers (harness.case.case._check_semantics):
what the schema alone lets through. Gauges and probes stand on vertical lines (dim - 1
horizontal coordinates), sensors at points (dim coordinates, a non-zero normal of dim
components); all of them inside the tank, within OBSERVER_MARGIN spacings of its inner
faces; names unique (each is one series: gauge_<name>, probe_<name>, sensor_<name> and its
moving average sensor_<name>_ma); the column height on a fluid block of the case; the
sensors' averaging window no longer than the run. Each refusal is a CaseError naming the
field and the allowed range (the error class is the caller's: harness.case.case.CaseError)."""

from __future__ import annotations

import math

def check_observables(data: dict, blocks: list, need_len, CaseError: type) -> None:
    """Gauges, probes, sensors, column height and the averaging window: coordinates per
    dimension, inside the tank (within OBSERVER_MARGIN spacings of its inner faces), unique
    names (one series each), a known fluid block, a window no longer than the run."""
    geo, run, obs = data["geometry"], data["run"], data["observables"]
    dim, l0 = data["physics"]["dimension"], geo["spacing"]
    margin = OBSERVER_MARGIN * l0
    inner = list(geo["tank_inner"]) + [geo["wall_top"]]

    def inside(path: str, vec: list, axes: range, what: str) -> None:
        for a in axes:
            lo, hi = -margin, inner[a] + margin
            if not lo <= vec[a] <= hi:
                raise CaseError(f"{path}.{a} = {vec[a]} m: {what} far outside the tank; allowed: "
                                f"[{lo:.6g}, {hi:.6g}] m (the tank's inner extent [0, {inner[a]:.6g}] m "
                                f"within {OBSERVER_MARGIN:g} spacings)")

    def unique(kind: str, items: list) -> None:
        seen: dict = {}
        for i, it in enumerate(items):
            if it["name"] in seen:
                raise CaseError(f"observables.{kind}.{i}.name = '{it['name']}': already the name of "
                                f"observables.{kind}.{seen[it['name']]} (its series would be lost); "
                                f"allowed: a name unique among the {kind}")
            seen[it["name"]] = i

    for kind in ("probes", "gauges"):
        items = obs.get(kind) or []
        for i, it in enumerate(items):
            need_len(f"observables.{kind}.{i}.at", it["at"], dim - 1, "horizontal position")
            inside(f"observables.{kind}.{i}.at", it["at"], range(dim - 1), "a vertical line")
        unique(kind, items)
    sensors = obs.get("sensors") or []
    for i, sn in enumerate(sensors):
        need_len(f"observables.sensors.{i}.at", sn["at"], dim,
                 "horizontal position(s), then height above the floor face")
        need_len(f"observables.sensors.{i}.normal", sn["normal"], dim, "one per dimension")
        if math.sqrt(sum(float(c) ** 2 for c in sn["normal"])) < 1e-12:
            raise CaseError(f"observables.sensors.{i}.normal = {sn['normal']}: the zero vector; "
                            f"allowed: a face normal into the fluid of length > 0")
        inside(f"observables.sensors.{i}.at", sn["at"], range(dim), "a sensor point")
    unique("sensors", sensors)
    names = {sn["name"] for sn in sensors}
    for i, sn in enumerate(sensors):        # sensor_<name>_ma is the filtered series of <name>
        if sn["name"].endswith("_ma") and sn["name"][:-3] in names:
            raise CaseError(f"observables.sensors.{i}.name = '{sn['name']}': its series "
                            f"sensor_{sn['name']} is the moving average of sensor "
                            f"'{sn['name'][:-3]}'; allowed: a name not ending in _ma beside it")
    colh = obs.get("column_height")
    if colh and colh["fluid_block"] not in blocks:
        raise CaseError(f"observables.column_height.fluid_block = '{colh['fluid_block']}': no such "
                        f"fluid block; allowed: {blocks}")
    fw = (obs.get("measurement") or {}).get("filter_window")
    if fw is not None and sensors and fw > run["end_time"]:
        raise CaseError(f"observables.measurement.filter_window = {fw} s is longer than the run "
                        f"(run.end_time = {run['end_time']} s); allowed: (0, {run['end_time']}] s")


# how far (in spacings) outside the tank's inner faces a gauge, probe or sensor may stand: the
# model's wall face lies up to l0/2 outside the nominal one, a sensor sits on it
OBSERVER_MARGIN = 2.0
