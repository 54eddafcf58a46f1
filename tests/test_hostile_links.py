"""Every writer goes through the one confinement: no symbolic link at or below its base folder
(the base included) is followed; files are written to a temporary file in their folder and
renamed into place, so a link at the target is replaced, never written through."""

from __future__ import annotations

import json
import os

import pytest

from emps_bench.harness.cli import main
from emps_bench.harness.core.paths import OutputError, confined, ensure_dir, write_output
from emps_bench.harness.store.results import append_record


def _store(res):
    from conftest import minimal_record
    append_record(minimal_record("r1"), res / "records" / "m" / "x__runs.jsonl")


def test_report_does_not_write_through_a_linked_readme(tmp_path, capsys):
    res, out = tmp_path / "results", tmp_path / "reports"
    _store(res)
    out.mkdir()
    secret = tmp_path / "secret.txt"
    secret.write_text("keep me\n")
    os.symlink(secret, out / "README.md")
    os.symlink(tmp_path / "created-by-report.csv", out / "table1.csv")     # dangling
    main(["report", "--results", str(res), "--out", str(out)])
    assert secret.read_text() == "keep me\n"
    assert not (tmp_path / "created-by-report.csv").exists()


def test_a_linked_records_folder_is_refused(tmp_path, capsys):
    res = tmp_path / "results"
    res.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, res / "records")
    from conftest import minimal_record
    with pytest.raises(OutputError, match="symbolic link"):
        append_record(minimal_record("r1"), res / "records" / "m" / "x__runs.jsonl", res)
    assert not any(elsewhere.rglob("*"))


def test_a_linked_shard_lock_is_not_followed(tmp_path):
    res = tmp_path / "results"
    shard = res / "records" / "m" / "x__runs.jsonl"
    shard.parent.mkdir(parents=True)
    victim = tmp_path / "victim"
    victim.write_text("")
    os.symlink(victim, shard.with_suffix(".jsonl.lock"))
    from conftest import minimal_record
    with pytest.raises(OutputError, match="symbolic link"):
        append_record(minimal_record("r1"), shard, res)
    assert victim.read_text() == ""


def test_a_linked_snapshots_folder_is_refused(tmp_path, monkeypatch):
    from emps_bench.harness.run.render import snapshot_run_dir
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reports").mkdir()
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", tmp_path / "reports" / "snapshots")
    with pytest.raises(OutputError, match="symbolic link"):
        snapshot_run_dir("dam_break_2d", "cpp")
    assert not any((tmp_path / "elsewhere").iterdir())


def test_the_base_folder_itself_is_checked(tmp_path):
    (tmp_path / "real").mkdir()
    os.symlink(tmp_path / "real", tmp_path / "out")
    with pytest.raises(OutputError, match="symbolic link"):
        confined(tmp_path / "out", "a.csv")
    with pytest.raises(OutputError, match="symbolic link"):
        ensure_dir(tmp_path / "out", "sub")
    with pytest.raises(OutputError):
        confined(tmp_path / "real", "..", "x")


def test_write_output_replaces_a_link_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "t"
    target.write_text("old")
    os.symlink(target, tmp_path / "f.json")
    write_output(tmp_path / "f.json", json.dumps({"a": 1}))
    assert target.read_text() == "old"
    assert not (tmp_path / "f.json").is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json", "t"]
