"""A host is not a machine type: the machine file, records kept per host, the make-like reuse
keyed on the host, this host's table beside the published records of its type, and
`emps compare` pairing like code with like across machines."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from emps_bench.harness.cli import main
from emps_bench.harness.store import compare, machine
from emps_bench.harness.store.results import load_records
from tests.conftest import minimal_record

BENCH = ["bench", "resolution", "--profile", "quick", "--impls", "python", "--case", "dam_break_2d",
         "--steps", "5", "--repeat", "1"]


@pytest.fixture
def host_file(tmp_path, monkeypatch):
    """Switch this process to another host (its own machine file); switch back after."""
    def use(name: str) -> Path:
        path = tmp_path / "hosts" / name / "machine.json"
        monkeypatch.setenv("EMPS_MACHINE_FILE", str(path))
        machine.machine_info.cache_clear()
        machine._EPHEMERAL.clear()
        return path
    yield use
    monkeypatch.undo()
    machine.machine_info.cache_clear()
    machine._EPHEMERAL.clear()


def test_machine_file_made_once_with_the_type_facts(host_file):
    path = host_file("a")
    m = machine.machine_info()
    data = json.loads(path.read_text())
    assert data["host_id"] == m["host_id"] and len(m["host_id"]) == 12
    assert data["machine_id"] == m["machine_id"]
    assert data["facts"]["cpu_model"] == m["cpu_model"]
    machine.machine_info.cache_clear()
    assert machine.machine_info()["host_id"] == m["host_id"]        # kept, not regenerated
    host_file("b")
    assert machine.machine_info()["host_id"] != m["host_id"]        # another host


@pytest.mark.parametrize("content, why", [
    (b"{not json", "not JSON"),
    (b'["a list"]', "not a JSON object"),
    (b'{"host_id": "XYZ"}', "host_id must be 12 lowercase hex digits"),
    (b'{"host_id": "0123456789ab", "host_name": "a b"}', "host_name must match"),
    (b"x" * (machine.MACHINE_FILE_MAX + 1), "larger than"),
])
def test_a_bad_machine_file_is_left_alone_and_runs_go_on(host_file, capsys, content, why):
    path = host_file("bad")
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    m = machine.machine_info()
    h = machine.host(m)
    assert not h["persistent"] and why in h["note"]
    assert path.read_bytes() == content                        # never overwritten
    assert "lasts for this process only" in capsys.readouterr().err
    assert machine.machine_info()["host_id"] == m["host_id"]    # one id for the process


def test_a_machine_file_of_another_type_or_a_link_is_not_used(host_file, tmp_path):
    path = host_file("other")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"host_id": "0123456789ab", "machine_id": "not-this-type"}))
    assert machine.machine_info()["host_id"] != "0123456789ab"
    path2 = host_file("link")
    path2.parent.mkdir(parents=True)
    (tmp_path / "target.json").write_text(json.dumps({"host_id": "0123456789ab"}))
    os.symlink(tmp_path / "target.json", path2)
    h = machine.host(machine.machine_info())
    assert not h["persistent"] and "not a regular file" in h["note"]


def test_emps_machine_names_the_host(host_file, capsys):
    path = host_file("named")
    assert main(["machine", "--name", "lab-node-7"]) == 0
    assert json.loads(path.read_text())["host_name"] == "lab-node-7"
    capsys.readouterr()
    assert main(["machine", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["host_name"] == "lab-node-7" and out["records_folder"].endswith(out["host_id"] + "/")
    assert main(["machine", "--name", "no spaces allowed"]) == 2
    assert "--name: must match" in capsys.readouterr().err


def test_another_hosts_records_of_the_same_type_are_not_reused(host_file, capsys):
    host_file("published")
    assert main(BENCH) == 0
    first = load_records()
    assert len(first) == 4
    pub_host = first[0]["machine"]["host_id"]
    capsys.readouterr()
    me = host_file("mine")                                    # same machine type, new host
    assert main(BENCH) == 0
    out = capsys.readouterr().out
    assert "4 run, 0 up to date" in out
    recs = load_records()
    mine = [r for r in recs if r["machine"]["host_id"] != pub_host]
    assert len(mine) == 4 and {r["machine"]["machine_id"] for r in recs} == {first[0]["machine"]["machine_id"]}
    # this host's shards are its own folder: the other host's are untouched
    hid = machine.machine_info()["host_id"]
    assert all(f"/{hid}/" in r["_source"].replace(os.sep, "/") or r["_source"].startswith(
        f"{machine.machine_info()['machine_slug']}/{hid}/") for r in mine)
    assert me.exists()
    # the table ends beside the published host of the same type: ratio and both record ids
    assert "beside the published records of its machine type" in out
    pub_ids = {r["id"] for r in first}
    assert any(i in out for i in pub_ids) and any(r["id"] in out for r in mine)
    assert main(BENCH) == 0
    assert "0 run, 4 up to date" in capsys.readouterr().out      # this host's own records: reused


def _rec(rid, machine_id, version, date, median=1e-3, commit="a" * 40):
    return minimal_record(rid, date=date, impl={"name": "cpp", "precision": "f64", "threads": 1},
                          steps=100, machine={"machine_id": machine_id, "machine_slug": f"cpu2-{machine_id}"},
                          timings={"per_step_s": {"median": median}},
                          tags={"impl_version": version}, source={"commit": commit, "dirty": False})


def test_compare_machines_pairs_only_equal_implementation_versions():
    recs = [_rec("a1", "m1", "v1", "2026-01-01T00:00:00+00:00"),
            _rec("b1", "m2", "v2", "2026-02-01T00:00:00+00:00", median=2e-3)]
    res = compare.compare(compare.resolve("machine:m1", recs), compare.resolve("machine:m2", recs))
    assert res["rows"] == []
    reasons = {u["reason"] for u in res["unpaired"]}
    assert any("implementation versions differ (A v1, B v2; A is the older code)" in r for r in reasons)
    # with the same version on both sides, that pair is compared (and the other is not used)
    recs.append(_rec("b0", "m2", "v1", "2026-01-02T00:00:00+00:00", median=1.1e-3))
    res = compare.compare(compare.resolve("machine:m1", recs), compare.resolve("machine:m2", recs))
    assert len(res["rows"]) == 1 and res["rows"][0]["b_records"] == ["b0"]
    assert res["rows"][0]["ratio"] == pytest.approx(1.1)
    # a record naming no version never pairs across machines
    recs2 = [_rec("a1", "m1", None, "2026-01-01T00:00:00+00:00"), _rec("b1", "m2", "v1", "2026-01-02T00:00:00+00:00")]
    res = compare.compare(compare.resolve("machine:m1", recs2), compare.resolve("machine:m2", recs2))
    assert not res["rows"] and "A recorded no implementation version" in res["unpaired"][0]["reason"]


def test_compare_commits_marks_a_version_change_and_the_older_side():
    recs = [_rec("a1", "m1", "v1", "2026-01-01T00:00:00+00:00", commit="a" * 40),
            _rec("b1", "m1", "v2", "2026-02-01T00:00:00+00:00", commit="b" * 40)]
    res = compare.compare(compare.resolve("commit:aaaaaaa", recs), compare.resolve("commit:bbbbbbb", recs))
    assert len(res["rows"]) == 1 and not res["rows"][0]["versions_equal"]
    assert any("versions differ: A v1, B v2 (A is the older code)" in n for n in res["rows"][0]["notes"])


def test_compare_on_the_published_records_never_pairs_different_versions():
    """On the committed records: every pair across the two 2-core machine types is of equal
    implementation versions, and the numba rows of different versions are not paired."""
    from emps_bench.harness.store.results import read_records
    root = Path(__file__).resolve().parents[1] / "results"
    recs = read_records(root, warn=False).records
    slugs = sorted({r["machine"].get("machine_slug") for r in recs if (r["machine"].get("machine_slug") or "").startswith("cpu2-")})
    if len(slugs) < 2:
        pytest.skip("fewer than two 2-core machine types in the published records")
    res = compare.compare(compare.resolve(f"machine:{slugs[0]}", recs), compare.resolve(f"machine:{slugs[1]}", recs))
    byid = {r["id"]: r for r in recs}
    for row in res["rows"]:
        va = {(byid[i].get("tags") or {}).get("impl_version") for i in row["a_records"]}
        vb = {(byid[i].get("tags") or {}).get("impl_version") for i in row["b_records"]}
        assert va == vb and None not in va
    for u in res["unpaired"]:
        if u["impl"] == "numba" and "versions differ" in u["reason"]:
            break
    else:
        pytest.fail("expected the numba rows of different versions to be listed as not paired")


def test_report_shows_each_host_of_a_type_apart(host_file, tmp_path, capsys):
    """Two hosts of one machine type: Table 1 has a table for each (grouped: adjacent, under
    the same type), never one merged table."""
    pytest.importorskip("pandas")
    bench = ["bench", "default", "--impls", "cpp", "--steps", "5", "--repeat", "1"]
    ids = []
    for name in ("lab-a", "lab-b"):
        host_file(name)
        assert main(["machine", "--name", name]) == 0
        assert main(bench) == 0
        ids.append(machine.machine_info()["host_id"])
    capsys.readouterr()
    out = tmp_path / "report"
    assert main(["report", "--out", str(out)]) == 0
    md = (out / "README.md").read_text()
    table1 = md.split("## Table 1")[1].split("\n## ")[0]
    heads = [ln for ln in table1.splitlines() if ln.startswith("### ")]
    mid = machine.machine_info()["machine_id"]
    assert len(heads) == 2, heads
    for name, hid in zip(("lab-a", "lab-b"), ids):
        assert any(f", {name} (machine `{mid}`, host `{hid}`)" in h for h in heads), heads


ZEN5_VM = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n" \
          "model name\t: AMD EPYC\nstepping\t: 1\n\nprocessor\t: 1\ncpu family\t: 25\n"


@pytest.mark.parametrize("text, want", [
    (ZEN5_VM, "AMD EPYC (family 26 model 2 stepping 1)"),       # a generic name: its CPU ids added
    (ZEN5_VM.replace("cpu family\t: 26", "cpu family\t: 25"), "AMD EPYC (family 25 model 2 stepping 1)"),
    ("model name\t: AMD EPYC 7763 64-Core Processor\ncpu family\t: 25\n",
     "AMD EPYC 7763 64-Core Processor"),                        # a name with its model kept as it is
    ("model name\t: Intel Xeon\n", "Intel Xeon"),               # nothing to add
    ("processor\t: 0\nBogoMIPS\t: 50.00\n", None),              # no model name (some ARM kernels)
])
def test_a_cpu_model_without_a_generation_gets_the_cpu_ids(text, want):
    assert machine.cpu_model_from(text) == want


def test_two_generations_behind_one_generic_name_are_two_machine_types(host_file, monkeypatch):
    ids = []
    for fam in ("25", "26"):
        text = ZEN5_VM.replace("cpu family\t: 26", f"cpu family\t: {fam}")
        monkeypatch.setattr(machine, "_cpu_model", lambda t=text: machine.cpu_model_from(t))
        host_file(f"zen-{fam}")
        m = machine.machine_info()
        ids.append(m["machine_id"])
        assert m["cpu_model"].endswith(f"(family {fam} model 2 stepping 1)")
    assert ids[0] != ids[1]
