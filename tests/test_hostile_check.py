"""`emps check` and `emps still-tank` on a destroyed flow: the solvers are watched as
`emps run` watches them (harness.run.stability.Monitor), so a flow whose fluid has left the
domain is never a plain AGREE: 'agree, but unstable: <impl>: <detector>', exit 1."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from emps_bench.impls import availability

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent

# the column thrown upwards out of an open domain that ends at its top
DESTROYED = ["--set", "physics.gravity=[0.0,1000.0]", "--set", "geometry.domain.pad_max=[3.0,0.0]",
             "--set", "geometry.domain.max=[1.0,0.5]"]
PAIR = "cpp,openmp"


@pytest.fixture(autouse=True)
def _need_cpp():
    for n in PAIR.split(","):
        if not availability(n)[0]:
            pytest.skip(f"{n} unavailable")


def _emps(tmp: Path, *argv) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("EMPS_IN_PROCESS", "EMPS_IMPL_PLUGINS")}
    env.update({"EMPS_RESULTS_DIR": str(tmp / "results"), "EMPS_CASES_DIR": str(ROOT / "cases"),
                "EMPS_MEMORY_LIMIT": "2G", "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])})
    return subprocess.run([sys.executable, "-m", "emps_bench.harness.cli", *argv], cwd=tmp, env=env,
                          capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("steps", ["100", "1000"], ids=["state", "observables"])
def test_check_destroyed_flow_is_not_a_plain_agree(tmp_path, steps):
    r = _emps(tmp_path, "check", "dam_break_2d", "--impls", PAIR, "--steps", steps, *DESTROYED)
    assert r.returncode == 1, (r.returncode, r.stdout[-1500:], r.stderr[-1500:])
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("agree, but unstable: ") and "early_leak" in last, last
    assert "Traceback" not in r.stderr


def test_check_healthy_flow_still_agrees(tmp_path):
    r = _emps(tmp_path, "check", "dam_break_2d", "--impls", PAIR, "--steps", "5")
    assert r.returncode == 0, (r.stdout[-1500:], r.stderr[-1500:])
    assert r.stdout.strip().splitlines()[-1] == "AGREE"


def test_check_library_reports_the_detector():
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.run.check import check
    case = load_case("dam_break_2d", {
        "physics.gravity": [0.0, 1000.0], "geometry.domain.pad_max": [3.0, 0.0],
        "geometry.domain.max": [1.0, 0.5]})
    res = check(case, PAIR.split(","), 50, threads=1)
    assert res.ok and set(res.unstable) == {"cpp", "openmp"}
    assert res.unstable["cpp"][0] == "early_leak"
    assert res.exit_status == 1 and res.verdict.startswith("agree, but unstable: cpp: early_leak")


def test_still_tank_classified_as_emps_run(tmp_path):
    """A still tank opened and thrown upwards: the still-tank study's own solver loop uses the
    same detectors (it saw only non-finite positions)."""
    from emps_bench.harness.studies.still_tank import still_tank_long
    text = (ROOT / "cases" / "still_tank_2d.toml").read_text()
    text = text.replace('top = "closed"', 'top = "open"').replace(
        "gravity = [0.0, -9.8]", "gravity = [0.0, 1000.0]").replace(
        "pad_max = [3.0, 4.0]", "pad_max = [3.0, 0.0]")
    path = tmp_path / "thrown_tank.toml"
    path.write_text(text)
    r = still_tank_long(str(path), "cpp", end_time=0.1)
    assert r["status"] == "unstable", r["status"]
    assert r["failure"]["detector"] in ("early_leak", "mass_leak"), r["failure"]
