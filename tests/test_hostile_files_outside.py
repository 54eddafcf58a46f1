"""Files outside the results and reports folders: a failed save leaves no truncated file
anywhere (written whole or not at all), it goes beside the records first; Numba's cache goes
under the user's cache folder, never into the source tree."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_failed_save_leaves_no_truncated_file(monkeypatch, tmp_path):
    from emps_bench.harness.core import paths
    from emps_bench.harness.run.record import rescue
    home, tmp = tmp_path / "home", tmp_path / "tmp"
    home.mkdir()
    tmp.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    real = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            raise OSError(28, "No space left on device")

        def __getattr__(self, k):
            return getattr(self.f, k)
    monkeypatch.setattr(paths.os, "fdopen", lambda fd, *a, **k: Full(real(fd, *a, **k)))
    msg = rescue({"id": "abc123", "status": "ok"}, tmp_path / "x.jsonl", OSError(28, "full"))
    monkeypatch.setattr(paths.os, "fdopen", real)
    assert "could not be saved anywhere" in msg
    left = [p for d in (home, tmp, tmp_path / "results") if d.exists() for p in d.rglob("*")
            if p.is_file()]
    assert left == [], left


def test_rescue_goes_beside_the_records_first(tmp_path):
    from emps_bench.harness.run.record import rescue
    msg = rescue({"id": "abc123", "status": "ok"}, tmp_path / "x.jsonl", OSError(28, "full"))
    saved = tmp_path / "results" / "unsaved" / "emps-unsaved-abc123.json"
    assert f"saved to {saved}" in msg
    assert json.loads(saved.read_text())["id"] == "abc123"


def test_numba_cache_dir_is_under_the_user_cache(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    code = ("import emps_bench, os; print(os.environ['NUMBA_CACHE_DIR'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=tmp_path, check=True).stdout.strip()
    assert out == str(tmp_path / "cache" / "emps-bench" / "numba")
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=tmp_path, check=True).stdout.strip()
    assert out == str(tmp_path / "mine")


def test_numba_writes_no_cache_into_the_source_tree(tmp_path):
    import pytest
    pytest.importorskip("numba")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    src = ROOT / "impls" / "numba" / "__pycache__"
    before = {p.name for p in src.glob("*.nbi")} if src.exists() else set()
    code = ("import emps_bench.impls.numba.kernels as k, numba, os; "
            "print(numba.config.CACHE_DIR)")
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().endswith(str(Path("emps-bench") / "numba"))
    after = {p.name for p in src.glob("*.nbi")} if src.exists() else set()
    assert after <= before
