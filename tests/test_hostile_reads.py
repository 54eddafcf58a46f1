"""Reads of user-named files are bounded: a regular file only (a device, FIFO or folder is
refused at once, never read forever or waited on), at most a size bound; a clean exit 2."""

from __future__ import annotations

import os
import sys

import pytest

from emps_bench.harness.cli import main

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="uses /dev/zero and FIFOs")


def _err(capsys):
    return capsys.readouterr().err


def test_matrix_update_readme_dev_zero_is_refused(capsys):
    assert main(["matrix", "--update-readme", "/dev/zero"]) == 2
    assert "not a regular file" in _err(capsys)


def test_matrix_update_readme_fifo_is_refused_without_waiting(tmp_path, capsys):
    fifo = tmp_path / "README.md"
    os.mkfifo(fifo)
    assert main(["matrix", "--update-readme", str(fifo)]) == 2
    assert "not a regular file" in _err(capsys)


def test_matrix_update_readme_too_large(tmp_path, capsys):
    big = tmp_path / "README.md"
    with open(big, "wb") as f:
        f.truncate(64 * 2**20)          # sparse: 64 MiB of zeros
    assert main(["matrix", "--update-readme", str(big)]) == 2
    assert "bytes; allowed: a regular file of at most" in _err(capsys)


def test_discussion_file_is_bounded_and_read_before_any_run(tmp_path, capsys, monkeypatch):
    import emps_bench.harness.studies.stability_map as sm
    monkeypatch.setattr(sm, "run_sweep", lambda *a, **k: pytest.fail("ran before the check"))
    rc = main(["stability-map", "dam_break_2d", "--impl", "python", "--dt", "1e-4", "--c", "20",
               "--nu", "1e-6", "--discussion-file", "/dev/zero", "--reports", str(tmp_path)])
    assert rc == 2
    assert "--discussion-file /dev/zero: not a regular file" in _err(capsys)


def test_snapshot_meta_json_is_bounded(tmp_path, capsys):
    run = tmp_path / "snap"
    run.mkdir()
    (run / "step_0000000.vtu").write_text("")
    os.symlink("/dev/zero", run / "meta.json")
    assert main(["render", str(run)]) == 2
    assert "meta.json" in _err(capsys)


def test_case_file_that_is_a_fifo_is_refused(tmp_path, capsys):
    fifo = tmp_path / "case.toml"
    os.mkfifo(fifo)
    assert main(["info", str(fifo)]) == 2          # refused at once, not waited on
    assert "case" in _err(capsys)


def test_the_bounded_reader_itself(tmp_path):
    from emps_bench.harness.core.paths import InputError, read_bounded
    p = tmp_path / "f"
    p.write_bytes(b"x" * 100)
    assert read_bounded(p, "f", 100) == b"x" * 100
    with pytest.raises(InputError, match="100 bytes"):
        read_bounded(p, "f", 99)
    with pytest.raises(InputError, match="not a regular file"):
        read_bounded(tmp_path, "f")
    with pytest.raises(InputError, match="cannot be read"):
        read_bounded(tmp_path / "missing", "f")
