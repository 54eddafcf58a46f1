"""A case's own experiment: data-set files with a header (harness/case/datafile.py), the one
loader for built-in and file data sets, the semantic pass (kind against observable, columns,
scales, overlapping time windows), scores of the same kind as the built-ins, the opt-in
cell-centred lattice and the example case validated end to end."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import require

from emps_bench.harness.case import datafile, expdata
from emps_bench.harness.case.case import CaseError, load_case
from emps_bench.harness.case.scene import build_scene, lattice_extents
from emps_bench.harness.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "user_experiment"

FRONT = """# citation: Test, A. (2000) A front. J. Test 1:1-2
# kind: front
# column T: time, T = t sqrt(2 g / L)
# column Z: front from the back wall, Z = z / L
# scale L: width of block column
T,Z
0.5,1.1
1.0,1.3
1.5,1.7
"""

SENSOR = """# citation: Test, B. (2001) Pressure at the floor. J. Test 2:3-4
# kind: sensor_pressure
# column t: time [ms]
# column P1: floor pressure, P1 = p / (rho g H)
# column P2: floor pressure [kPa]
# scale H: 0.3 m
t,P1,P2
0,1.0,2.94
100,1.0,2.94
200,1.2,3.50
300,1.0,2.94
"""


def _case(tmp_path: Path, body: str, name="d.csv", ref=None, extra="", case="dam_break_2d") -> Path:
    (tmp_path / name).write_text(body)
    src = (ROOT / "cases" / f"{case}.toml").read_text()
    if ref is not None:
        src = src.replace('reference = "martin_moyce_1952_n2eq2"', f'reference = "{ref}"')
    p = tmp_path / "my_case.toml"
    p.write_text(src + extra)
    return p


# --------------------------------------------------------------------------- the loader
def test_file_data_set_units_and_scalings(tmp_path):
    (tmp_path / "s.csv").write_text(SENSOR)
    ds = expdata.load_file(tmp_path / "s.csv")
    assert ds.kind == "sensor_pressure" and ds.time_column == "t" and ds.value_columns == ["P1", "P2"]
    sc = ds.scale_lengths({})
    assert np.allclose(ds.to_seconds([100.0], 9.8, sc), [0.1])
    assert np.allclose(ds.to_data_value("P1", [1000 * 9.8 * 0.3], 1000.0, 9.8, sc), [1.0])
    assert np.allclose(ds.to_data_value("P2", [2940.0], 1000.0, 9.8, sc), [2.94])
    (tmp_path / "f.csv").write_text(FRONT)
    f = expdata.load_file(tmp_path / "f.csv")
    sc = f.scale_lengths({"column": {"width": 0.25, "height": 0.5}})
    assert np.allclose(f.to_data_time([0.1], 9.8, sc), [0.1 * np.sqrt(2 * 9.8 / 0.25)])
    assert np.allclose(f.to_seconds(f.to_data_time([0.3], 9.8, sc), 9.8, sc), [0.3])


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.replace("# citation: Test, A. (2000) A front. J. Test 1:1-2\n", ""), "no '# citation"),
    (lambda s: s.replace("# kind: front", "# kind: wave"), ":2: kind: 'wave'"),
    (lambda s: s.replace("# column Z: front from the back wall, Z = z / L\n", ""), "no '# column Z"),
    (lambda s: s.replace("Z = z / L", "Z = z / L / 2"), ":4: column Z: scaling"),
    (lambda s: s.replace("T = t sqrt(2 g / L)", "time [min]"), ":3: column T: unit [min]"),
    (lambda s: s.replace("# scale L: width of block column\n", ""), "scale 'L' has no"),
    (lambda s: s.replace("# scale L: width of block column", "# scale L: half a metre"), ":5: scale L"),
    (lambda s: s.replace("1.0,1.3", "1.0,abc"), ":8: column Z: 'abc' is not a number"),
    (lambda s: s.replace("1.0,1.3", "1.0,1.3,7"), ":8: 3 fields"),
    (lambda s: s.replace("1.5,1.7", "0.7,1.7"), ":9: column T (time) decreases"),
    (lambda s: s.replace("1.0,1.3", "1.0,inf"), "not a finite number"),
    (lambda s: s.replace("Z = z / L", "Z [Pa]"), "a front data set's values are lengths"),
])
def test_malformed_data_files_name_the_file_and_line(tmp_path, edit, needle):
    p = tmp_path / "bad.csv"
    p.write_text(edit(FRONT))
    with pytest.raises(datafile.DatasetError) as e:
        expdata.load_file(p)
    assert str(p) in str(e.value) and needle in str(e.value), str(e.value)


def test_bounded_read(tmp_path, monkeypatch):
    with pytest.raises(datafile.DatasetError, match="not a regular file"):
        expdata.load_file(tmp_path)
    with pytest.raises(datafile.DatasetError, match="no such file"):
        expdata.load_file(tmp_path / "nope.csv")
    p = tmp_path / "big.csv"
    p.write_text(FRONT)
    monkeypatch.setattr(datafile, "MAX_BYTES", 10)
    with pytest.raises(datafile.DatasetError, match="allowed: at most 10"):
        expdata.load_file(p)
    monkeypatch.undo()
    q = tmp_path / "latin.csv"
    q.write_bytes(FRONT.encode().replace(b"A front", b"A fr\xf6nt"))
    with pytest.raises(datafile.DatasetError, match=r"latin.csv:1: not UTF-8"):
        expdata.load_file(q)


# --------------------------------------------------------------------------- the semantic pass
def test_case_names_a_file_relative_to_itself(tmp_path):
    c = load_case(str(_case(tmp_path, FRONT, ref="d.csv")))
    assert c.data["observables"]["front"]["reference"] == "d.csv"


@pytest.mark.parametrize("body, ref, extra, needle", [
    (SENSOR, "d.csv", "", "of kind 'sensor_pressure'"),                      # kind mismatch
    (FRONT, "missing.csv", "", "no such file"),
    (FRONT, "martin_moyce_1952_n2eq2_height", "", "allowed: martin_moyce_1952_n2eq2, "),
    (FRONT.replace("0.5,1.1\n1.0,1.3\n1.5,1.7", "50,1.1\n60,1.3\n70,1.7"), "d.csv", "",
     "the time windows must overlap"),
    (FRONT.replace("width of block column", "width of block pool"), "d.csv", "", "no fluid block 'pool'"),
])
def test_case_refuses_a_data_set_that_does_not_fit(tmp_path, body, ref, extra, needle):
    p = _case(tmp_path, body, ref=ref, extra=extra)
    with pytest.raises(CaseError) as e:
        load_case(str(p))
    assert "observables.front.reference" in str(e.value) and needle in str(e.value), str(e.value)


def test_sensor_column_must_exist(tmp_path):
    extra = """
[[observables.sensors]]
name = "P9"
at = [0.2, 0.0]
normal = [0.0, 1.0]
reference = "d.csv"
"""
    p = _case(tmp_path, SENSOR, extra=extra, case="still_tank_2d")
    with pytest.raises(CaseError, match=r"observables.sensors.0.reference = 'd.csv'.*no value column 'P9'"):
        load_case(str(p))


def test_cli_exit_2_names_the_file_and_field(tmp_path, capsys):
    p = _case(tmp_path, FRONT.replace("# kind: front", "# kind: wave"), ref="d.csv")
    assert main(["validate", str(p), "--impl", "cpp", "--no-record"]) == 2
    err = capsys.readouterr().err
    assert "observables.front.reference" in err and "d.csv:2" in err


# --------------------------------------------------------------------------- scores
def test_sensor_scores_peaks_and_window(tmp_path):
    from emps_bench.harness.run.measure import measurement_hash
    from emps_bench.harness.studies.validate import score
    extra = """
[observables.measurement]
filter_window = 0.001

[[observables.sensors]]
name = "P1"
at = [0.15, 0.0]
normal = [0.0, 1.0]
reference = "d.csv"

[[observables.sensors]]
name = "F"
at = [0.15, 0.0]
normal = [0.0, 1.0]
reference = "d.csv"
column = "P2"
"""
    c = load_case(str(_case(tmp_path, SENSOR, extra=extra, case="still_tank_2d")))
    t = np.arange(0, 0.401, 0.01)
    p = np.full_like(t, 1000 * 9.8 * 0.3) * np.where(np.isclose(t, 0.21), 1.3, 1.0)
    rec = {"id": "x", "impl": {"name": "cpp", "threads": 1}, "steps": 800,
           "series": {"t": list(t), "sensor_P1": list(p), "sensor_P1_ma": list(p),
                      "sensor_F": list(p), "sensor_F_ma": list(p)},
           "observables": {"measurements": {"hash": measurement_hash(c.data), "sampled_every_steps": 1}}}
    sc = score(rec, c)["datasets"]
    e = sc["sensor P1"]
    assert e["n_points"] == 4 and e["t_from_s"] == 0 and e["t_to_s"] == pytest.approx(0.3)
    assert e["max"] == pytest.approx(0.2) and e["peak_exp"] == pytest.approx(1.2)
    assert e["peak_sim"] == pytest.approx(1.3) and e["t_peak_sim_s"] == pytest.approx(0.21)
    assert e["t_peak_exp_s"] == pytest.approx(0.2) and "1 ms" in e["filter"]
    assert sc["sensor F"]["unit"] == "kPa" and sc["sensor F"]["rms"] < 0.3


# --------------------------------------------------------------------------- geometry
def test_cell_centred_lattice_holds_the_nominal_size():
    c = load_case("dam_break_2d", {"geometry.lattice": "cell_centred", "geometry.spacing": 0.025})
    s = build_scene(c)
    ext = lattice_extents(c, s)
    assert [r["lattice_m"] for r in ext["blocks"]["column"]] == [0.25, 0.5]
    assert s.counts["fluid"] == 10 * 20
    fl = s.pos[s.types == 0]
    assert fl.min(axis=0) == pytest.approx([0.0125, 0.0125]) and fl.max(axis=0) == pytest.approx([0.2375, 0.4875])
    assert ext["tank"][0]["lattice_m"] == pytest.approx(1.0)
    v = load_case("dam_break_2d", {"geometry.spacing": 0.025})
    assert lattice_extents(v, build_scene(v))["blocks"]["column"][0]["lattice_m"] == pytest.approx(0.275)


def test_published_counts_unchanged_and_marin_rounding_reported():
    c = load_case("dam_break_3d")
    assert build_scene(c).counts["total"] == 19136
    m = load_case("marin_obstacle_3d")
    ext = lattice_extents(m, build_scene(m))
    assert ext["lattice"] == "vertex"
    assert ext["tank"][0]["nominal_m"] == 3.22 and ext["tank"][0]["lattice_m"] == pytest.approx(3.20)


# --------------------------------------------------------------------------- end to end
def test_example_validates_end_to_end_with_cpp(tmp_path, capsys, monkeypatch):
    require("cpp")
    for f in EXAMPLE.iterdir():
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(tmp_path / "results"))
    case = str(tmp_path / "koshizuka_oka_1996.toml")
    rc = main(["validate", case, "--impl", "cpp", "--json", "--reports", str(tmp_path / "rep"),
               "--set", "geometry.spacing=0.0146", "--set", "run.end_time=0.15"])
    out = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out)
    e = doc["datasets"]["front"]
    assert e["dataset"] == "koshizuka_oka_1996_front.csv" and e["n_points"] >= 3
    assert np.isfinite(e["rms"]) and e["max"] >= e["rms"] and "shift" in e["time_shift"]
    assert any(Path(p).name.endswith("koshizuka_oka_1996_front.png") for p in doc["plots"])
    assert all(Path(p).is_file() for p in doc["plots"])
    # the record scores the same again
    rc = main(["validate", case, "--record", doc["record"], "--json", "--reports", str(tmp_path / "rep"),
               "--set", "geometry.spacing=0.0146", "--set", "run.end_time=0.15"])
    again = json.loads(capsys.readouterr().out)
    assert rc == 0 and again["datasets"]["front"]["rms"] == pytest.approx(e["rms"])
