"""Shared fixtures. Every implementation test is written once and run for every
registered implementation through the `impl` fixture; an implementation that is
unavailable here is skipped with its reason (never silently)."""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from emps_bench import impls  # noqa: E402

# the test session is one host of its own: its machine file in a temporary folder, never the
# user's (~/.config/emps-bench/machine.json); child processes inherit it
_HOST_DIR = tempfile.mkdtemp(prefix="emps-test-host-")
os.environ["EMPS_MACHINE_FILE"] = os.path.join(_HOST_DIR, "machine.json")
atexit.register(shutil.rmtree, _HOST_DIR, True)

ALL_IMPLS = list(impls.REGISTRY)


def require(name: str):
    ok, reason, cls = impls.availability(name)
    if not ok:
        pytest.skip(f"{name} unavailable: {reason}")
    return cls


@pytest.fixture(params=ALL_IMPLS)
def impl(request):
    """Every implementation, the python reference included."""
    require(request.param)
    return request.param


@pytest.fixture(params=[n for n in ALL_IMPLS if n != "python"])
def other_impl(request):
    """Every implementation but the reference."""
    require(request.param)
    return request.param


@pytest.fixture(autouse=True)
def _isolated_results(tmp_path, monkeypatch):
    """Records written by tests go to a temporary folder, never to results/."""
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(tmp_path / "results"))
    # the command line runs implementations in a child process; tests that call main() run
    # them in-process (faster) unless they unset this (tests/test_bad_input.py does)
    monkeypatch.setenv("EMPS_IN_PROCESS", "1")
    monkeypatch.chdir(ROOT)
    yield


def minimal_record(rec_id: str, **fields) -> dict:
    """The smallest valid record (harness.store.results.RECORD_SCHEMA), for tests of the store."""
    rec = {"record_version": 1, "id": rec_id, "date": "2026-01-01T00:00:00+00:00", "status": "ok",
           "failure": None, "impl": {"name": "python", "precision": "f64", "threads": 1},
           "case": {"name": "dam_break_2d", "hash": "0" * 16}, "particles": {"total": 1},
           "steps": 1, "steps_requested": 1, "timings": {}, "machine": {"machine_id": "m"}}
    rec.update(fields)
    return rec


def drive(name: str, params, state, precision: str = "f64", threads: int = 1,
          extra=None, prepare: bool = True):
    """A Driver (the one run loop) of `name`, loaded with `state` and prepared; skips the
    test with the reason when `name` cannot run here. The caller closes it."""
    from emps_bench.harness.run.drive import Driver
    require(name)
    d = Driver(name, params, precision, threads, extra)
    d.load(state)
    if prepare:
        d.prepare()
    return d


def threads_for(name: str) -> int:
    return min(2, os.cpu_count() or 1) if impls.REGISTRY[name].threads else 1


# --- scenes shared by the generic tests (test_contract.py) and the backend files ------------

@pytest.fixture(scope="session")
def case2d():
    """(params, initial state) of dam_break_2d."""
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.case.params import derive_params
    from emps_bench.harness.case.scene import build_scene
    c = load_case("dam_break_2d")
    return derive_params(c), build_scene(c).initial_state()


@pytest.fixture(scope="session")
def ref2d(case2d):
    """The reference's dam_break_2d states after 1 and 20 steps."""
    from emps_bench.harness.run.drive import states_at
    p, s = case2d
    return states_at(impls.role_of("reference"), p, s, [1, 20])[0]


@pytest.fixture(scope="session")
def jittered2d():
    """dam_break_2d jittered, random velocities, a few ghosts: every particle moves."""
    from oracle import jittered_state

    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.case.params import derive_params
    from emps_bench.harness.case.scene import build_scene
    c = load_case("dam_break_2d")
    return derive_params(c), jittered_state(build_scene(c), 3)


# Under pytest-xdist (`make test`: 2 processes) the tests known to take minutes start first,
# so that no worker is left running one of them alone at the end. A stable sort: the files'
# own order is kept within each part (a module's tests stay together).
_LONG_FIRST = ("tests/test_physics.py::", "tests/test_hostile_input.py::",
               "tests/test_taichi.py::test_no_misaligned", "tests/test_numba_cuda_sim.py::",
               "tests/test_cpp.py::test_cpp_openmp_fronts", "tests/test_bench_report.py::")


def pytest_collection_modifyitems(config, items):
    if not getattr(config.option, "numprocesses", None) and "PYTEST_XDIST_WORKER" not in os.environ:
        return
    items.sort(key=lambda it: 0 if it.get_closest_marker("slow")
               or it.nodeid.startswith(_LONG_FIRST) else 1)
