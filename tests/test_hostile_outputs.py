"""Every output a command names is checked before the work (one helper, check_outputs): a
full, read-only or non-folder target is a clean exit 2 with nothing run; work that finished
but could not be written is saved where the records go, and the message says where."""

from __future__ import annotations

import json
import os
import sys

import pytest

from emps_bench.harness.cli import main

ROOT_USER = hasattr(os, "geteuid") and os.geteuid() == 0


def _no_run(monkeypatch):
    import emps_bench.harness.run.runner as runner
    monkeypatch.setattr(runner, "execute", lambda *a, **k: pytest.fail("ran before the check"))
    monkeypatch.setattr(runner, "execute_isolated", lambda *a, **k: pytest.fail("ran before the check"))


def test_report_out_under_a_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "results" / "records").mkdir(parents=True)
    rc = main(["report", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "afile" / "r")])
    assert rc == 2 and "not a folder" in capsys.readouterr().err


@pytest.mark.skipif(sys.platform != "linux", reason="/dev/full")
def test_report_out_dev_full(tmp_path, capsys):
    (tmp_path / "results" / "records").mkdir(parents=True)
    rc = main(["report", "--results", str(tmp_path / "results"), "--out", "/dev/full/reports"])
    assert rc == 2 and "report output" in capsys.readouterr().err


@pytest.mark.skipif(ROOT_USER, reason="root writes anywhere")
def test_validate_reports_read_only_before_the_run(tmp_path, capsys, monkeypatch):
    _no_run(monkeypatch)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc = main(["validate", "dam_break_2d", "--impl", "python", "--steps", "1",
                   "--reports", str(ro)])
    finally:
        ro.chmod(0o700)
    assert rc == 2 and "--reports" in capsys.readouterr().err


def test_sweep_json_and_plot_checked_before_the_runs(tmp_path, capsys, monkeypatch):
    _no_run(monkeypatch)
    (tmp_path / "afile").write_text("x")
    for flag in ("--json", "--plot"):
        rc = main(["sweep", "dam_break_2d", "--impl", "python", "--steps", "1", "--vary",
                   "run.dt=1e-4", flag, str(tmp_path / "afile" / "out")])
        assert rc == 2, flag
        assert "not a folder" in capsys.readouterr().err
    (tmp_path / "adir").mkdir()
    rc = main(["sweep", "dam_break_2d", "--impl", "python", "--steps", "1", "--vary",
               "run.dt=1e-4", "--json", str(tmp_path / "adir")])
    assert rc == 2 and "not a regular file" in capsys.readouterr().err


def test_bench_availability_file_under_a_file(tmp_path, capsys, monkeypatch):
    _no_run(monkeypatch)
    res = tmp_path / "results"
    res.mkdir()
    (res / "availability").write_text("a file\n")
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(res))
    rc = main(["bench", "default", "--impls", "python", "--steps", "1", "--repeat", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "not a folder" in err and "Traceback" not in err


def test_still_tank_outputs_checked_before_the_run(tmp_path, capsys, monkeypatch):
    import emps_bench.harness.studies.still_tank as st
    monkeypatch.setattr(st, "still_tank_long", lambda *a, **k: pytest.fail("ran before the check"))
    (tmp_path / "afile").write_text("x")
    rc = main(["still-tank", "still_tank_2d", "--impl", "python", "--end-time", "0.01",
               "--reports", str(tmp_path / "afile")])
    assert rc == 2 and "--reports" in capsys.readouterr().err


def test_still_tank_result_saved_when_the_report_cannot_be_written(tmp_path, capsys, monkeypatch):
    import emps_bench.harness.studies.still_tank as st
    monkeypatch.setattr(st, "still_tank_long", lambda *a, **k: {"case": "still_tank_2d", "x": 1})

    def boom(r, out):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(st, "write_still_tank_report", boom)
    rc = main(["still-tank", "still_tank_2d", "--impl", "python", "--end-time", "0.01",
               "--reports", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 1 and "No space left" in err and "saved to" in err, err
    (saved,) = (tmp_path / "results" / "unsaved").glob("emps-unsaved-still-tank-*.json")
    assert json.loads(saved.read_text())["x"] == 1
