"""pytest-benchmark micro-benchmarks of the single emps_cpp kernels (neighbour build,
viscosity, pressure, gradient, and the neighbour list) on dam_break_3d (19,136
particles) after 200 steps, for cpp-classic, cpp and openmp (1 and 2 threads).
Skipped by default (pyproject addopts has --benchmark-skip); run with
    pytest -m kernel_bench --benchmark-enable tests/bench/test_kernels_cpp.py
Each kernel runs on the current state without advancing time."""

from __future__ import annotations

import numpy as np
import pytest

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.impls.base import Options, State

pytestmark = pytest.mark.kernel_bench

CONFIGS = [("cpp-classic", 1), ("cpp", 1), ("openmp", 1), ("openmp", 2)]
KERNELS = ["neighbour_build", "viscosity", "pressure", "gradient", "neighbour_list"]
_CACHE: dict = {}


def _solver(name, threads):
    key = (name, threads)
    if key not in _CACHE:
        ok, reason, cls = impls.availability(name)
        if not ok:
            pytest.skip(f"{name} unavailable: {reason}")
        case = load_case("dam_break_3d")
        sc = build_scene(case)
        s = cls(derive_params(case), Options(threads=threads))
        s.load(State(sc.pos.copy(), sc.vel.copy(), np.zeros(sc.n), sc.types.copy()))
        s.advance(200)
        _CACHE[key] = s
    return _CACHE[key]


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name,threads", CONFIGS, ids=[f"{n}-{t}t" for n, t in CONFIGS])
def test_kernel(benchmark, name, threads, kernel):
    s = _solver(name, threads)
    if name == "cpp-classic" and kernel == "neighbour_list":
        pytest.skip("cpp-classic has no neighbour list")
    benchmark.group = kernel
    benchmark.extra_info.update({"impl": name, "threads": threads, "particles": 19136})
    benchmark(s.kernel, kernel, 1)
