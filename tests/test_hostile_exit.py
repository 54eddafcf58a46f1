"""Exit status: 2 bad input (nothing run), 1 a failed run or study, 0 success; an empty
result is said."""

from __future__ import annotations

import os

import pytest

from emps_bench.harness.cli import main


def test_an_error_mid_study_is_a_failed_run_not_bad_input(monkeypatch, capsys):
    import emps_bench.harness.studies.sweep_command as sc

    def numpy_like(*a, **k):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")
    monkeypatch.setattr(sc, "run_sweep", numpy_like)
    rc = main(["sweep", "dam_break_2d", "--impl", "python", "--steps", "1", "--vary", "run.dt=1e-4"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "failed" in err and "broadcast" in err


def test_sweep_with_every_point_refused_exits_1(capsys):
    rc = main(["sweep", "dam_break_2d", "--impl", "python", "--steps", "1", "--vary",
               "impl.nonexistent_option=1,2"])
    out = capsys.readouterr()
    assert rc == 1, out.err
    assert "no point ran to a result" in out.err


@pytest.mark.parametrize("kind", ["missing", "file", "loop"])
def test_report_on_an_unusable_records_folder_is_bad_input(tmp_path, capsys, kind):
    res = tmp_path / "results"
    res.mkdir()
    if kind == "file":
        (res / "records").write_text("x")
    elif kind == "loop":
        os.symlink(res / "records", res / "records")
    rc = main(["report", "--results", str(res), "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "records" in err
    assert not (tmp_path / "rep" / "README.md").exists()


def test_report_on_an_empty_store_says_so(tmp_path, capsys):
    (tmp_path / "results" / "records").mkdir(parents=True)
    rc = main(["report", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "rep")])
    assert rc == 0
    assert "the report is empty" in capsys.readouterr().err


def test_tradeoff_run_bogus_is_bad_input(monkeypatch, capsys):
    import emps_bench.harness.studies.tradeoff as tr
    monkeypatch.setattr(tr, "run_sweep", lambda *a, **k: pytest.fail("ran"))
    assert main(["tradeoff", "--run", "bogus"]) == 2
    assert "--run: 'bogus'" in capsys.readouterr().err
