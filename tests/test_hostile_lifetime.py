"""Process lifetime and plans: the solver child of `emps` ends with its parent (SIGKILL of
`emps` included), quietly; one plan at a time per results folder (a second waits for it,
bounded by --wait-timeout, or with --no-wait skips and says so, exit 1)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def _env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("EMPS_IN_PROCESS", "EMPS_IMPL_PLUGINS")}
    env.update({"EMPS_RESULTS_DIR": str(tmp / "results"), "EMPS_CASES_DIR": str(ROOT / "cases"),
                "ENABLE_TAICHI_HEADER_PRINT": "0", "EMPS_MEMORY_LIMIT": "2G",
                "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])})
    return env


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"spawn_main" in cmd:
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _wait_child(pid: int, timeout: float = 120.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        kids = _children(pid)
        if kids:
            return kids[0]
        time.sleep(0.1)
    raise AssertionError("no solver child appeared")


def _gone_within(pid: int, seconds: float) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return not _alive(pid)


def test_solver_child_dies_with_a_killed_emps(tmp_path):
    """SIGKILL of `emps run`: its solver child ends within seconds, not at its next message,
    and says nothing (no BrokenPipe traceback)."""
    p = subprocess.Popen([sys.executable, "-m", "emps_bench.harness.cli", "run", "dam_break_2d",
                          "--impl", "python", "--steps", "20000", "--no-record", "--no-progress"],
                         cwd=tmp_path, env=_env(tmp_path), stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    child = None
    try:
        child = _wait_child(p.pid)
        time.sleep(4.0)                  # the child is in its run (imports, scene, first chunk)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        assert _gone_within(child, 5.0), "the solver child outlived its killed parent"
        _, err = p.communicate(timeout=30)
        assert "Traceback" not in err and "BrokenPipe" not in err, err[-2000:]
    finally:
        for pid in ([child] if child else []):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        if p.poll() is None:
            p.kill()


def test_watchdog_ends_child_of_a_thread_spawned_run(tmp_path):
    """Where the death signal does not apply (a run started from a thread other than the
    main one; other systems), the watchdog on the lifeline pipe ends the child."""
    script = textwrap.dedent("""
        import os, signal, sys, threading, time
        from emps_bench.harness.case.case import load_case
        from emps_bench.harness.run.runner import RunConfig, produce_record
        case = load_case("dam_break_2d")
        cfg = RunConfig(impl="python", steps=20000, record=False, isolate=True, warmup_steps=0)
        threading.Thread(target=produce_record, args=(case, cfg), daemon=True).start()
        time.sleep(600)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path, env=_env(tmp_path),
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    child = None
    try:
        child = _wait_child(p.pid)
        time.sleep(4.0)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        assert _gone_within(child, 5.0), "the solver child outlived its killed parent"
        _, err = p.communicate(timeout=30)
        assert "Traceback" not in err and "BrokenPipe" not in err, err[-2000:]
    finally:
        for pid in ([child] if child else []):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        if p.poll() is None:
            p.kill()


# --- one plan per results folder ------------------------------------------------------
HOLD = textwrap.dedent("""
    import sys, time
    from emps_bench.harness.plan.plan import claim_results
    with claim_results(what="holder"):
        print("held", flush=True)
        time.sleep(float(sys.argv[1]))
""")

BENCH = ["bench", "default", "--profile", "quick", "--impls", "cpp", "--threads", "1",
         "--case", "dam_break_2d", "--steps", "2"]


def _holder(tmp: Path, seconds: float) -> subprocess.Popen:
    h = subprocess.Popen([sys.executable, "-c", HOLD, str(seconds)], cwd=tmp, env=_env(tmp),
                         stdout=subprocess.PIPE, text=True)
    assert h.stdout.readline().strip() == "held"
    return h


def _emps(tmp: Path, *argv, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "emps_bench.harness.cli", *argv], cwd=tmp,
                          env=_env(tmp), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def _records(tmp: Path) -> list:
    return list((tmp / "results").rglob("*.jsonl")) if (tmp / "results").exists() else []


def test_second_plan_no_wait_skips(tmp_path):
    from emps_bench.impls import availability
    if not availability("cpp")[0]:
        pytest.skip("cpp unavailable")
    h = _holder(tmp_path, 60)
    try:
        r = _emps(tmp_path, *BENCH, "--no-wait")
    finally:
        h.kill()
        h.wait()
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "skipped" in r.stderr and "in use" in r.stderr and "Traceback" not in r.stderr
    assert not [f for f in _records(tmp_path) if "records" in f.parts]


def test_second_plan_waits_bounded(tmp_path):
    from emps_bench.impls import availability
    if not availability("cpp")[0]:
        pytest.skip("cpp unavailable")
    h = _holder(tmp_path, 60)
    try:
        t0 = time.monotonic()
        r = _emps(tmp_path, *BENCH, "--wait-timeout", "2")
        waited = time.monotonic() - t0
    finally:
        h.kill()
        h.wait()
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "waiting for it" in r.stdout + r.stderr
    assert "still in use" in r.stderr and waited >= 2.0
    assert not [f for f in _records(tmp_path) if "records" in f.parts]


def test_second_plan_runs_after_the_first(tmp_path):
    from emps_bench.impls import availability
    if not availability("cpp")[0]:
        pytest.skip("cpp unavailable")
    h = _holder(tmp_path, 3)
    r = _emps(tmp_path, *BENCH, "--wait-timeout", "120")
    h.wait(30)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert "waiting for it" in r.stdout + r.stderr


def test_claim_file_link_not_followed(tmp_path):
    (tmp_path / "results").mkdir()
    target = tmp_path / "elsewhere"
    target.write_text("")
    os.symlink(target, tmp_path / "results" / ".plan.lock")
    r = _emps(tmp_path, *BENCH)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "symbolic link" in r.stderr and "Traceback" not in r.stderr
    assert target.read_text() == ""


def test_claim_is_reentrant_and_released(tmp_path, monkeypatch):
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(tmp_path / "results"))
    from emps_bench.harness.plan.plan import claim_results, _HELD
    with claim_results():
        with claim_results():
            assert len(_HELD) == 1
    assert not _HELD
    h = _holder(tmp_path, 0.1)          # another process gets it once released
    h.wait(30)
    assert h.returncode == 0
