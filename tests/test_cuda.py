"""cuda-specific tests of emps_cuda (cuda-classic, cuda). The generic agreement tests
of every implementation are in test_agreement.py, the kernels' logic on the CPU (the host
launcher emps_cuda_host) in test_cuda_host.py; here: that the CUDA sources compile
for sm_90 with nvcc without spills in the hot kernels (no GPU needed; skipped only when
nvcc is absent), that an installed
project with nvcc has emps_cuda, the error path, and, on a GPU, agreement with the
Python reference, determinism, original particle order and float32. GPU tests skip
with the reason from impls.availability (CI has no GPU)."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import require

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import states_at

SRC = Path(__file__).resolve().parent.parent / "impls" / "cuda" / "src"
NVCC = shutil.which("nvcc")
HOT_KERNELS = ("k_visc_pred", "k_coll_pres", "k_grad_corr", "k_lists", "c_visc", "c_coll", "c_pres",
               "c_grad")


_gpu = require      # skips with the reason from impls.availability


CUDA_UNITS = ("emps_cuda.cu", "engine_classic.cu", "engine_tuned.cu")


@pytest.mark.skipif(NVCC is None, reason="nvcc not found on PATH: the CUDA sources cannot be compiled here")
def test_cuda_sources_compile_for_sm90(tmp_path):
    """nvcc compiles every CUDA unit of emps_cuda with the project's flags into sm_90 code;
    every hot kernel (the step kernels, the Verlet list build, the classic stages) is there
    in float64 and float32, with no stack frame or register spills; the tuned unit has
    every rebuild kernel and no separate latch kernel (K1 and K3 latch the rebuild)."""
    entries = []
    for unit in CUDA_UNITS:
        obj = tmp_path / (unit + ".o")
        cmd = [NVCC, "-std=c++17", "-O3", "-lineinfo", "--expt-relaxed-constexpr",
               "-gencode=arch=compute_90,code=[sm_90,compute_90]", "-Xptxas=-v", "-c",
               str(SRC / unit), "-o", str(obj)]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        assert p.returncode == 0, (unit, p.stderr[-4000:])
        cur = None
        for line in p.stderr.splitlines():
            m = re.search(r"Compiling entry function '(\w+)' for 'sm_90'", line)
            if m:
                cur = m.group(1)
                continue
            m = re.search(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads", line)
            if m and cur:
                entries.append((unit, cur, *m.groups()))
                cur = None
    names = [e[1] for e in entries]
    for k in HOT_KERNELS:
        for t in ("d", "f"):   # mangled template argument: double / float
            assert any(k in n and f"I{t}" in n for n in names), f"{k}<{t}> missing from the sm_90 build"
    for unit, name, stack, st, ld in entries:
        if any(k in name for k in HOT_KERNELS):
            assert (int(stack), int(st), int(ld)) == (0, 0, 0), f"{name}: stack/spills {stack}/{st}/{ld}"
    tuned = [e[1] for e in entries if e[0] == "engine_tuned.cu"]
    for k in ("k_cells", "k_scan", "k_scatter", "k_segsort", "k_gather", "k_copyback", "k_lists",
              "k_fscatter"):
        assert any(k in n for n in tuned), f"{k} missing from engine_tuned.cu"
    assert not any("k_latch" in n for n in tuned), "the tuned engine should latch in K1 / K3"


def test_kernel_bodies_compile_without_cuda(tmp_path):
    """The kernels' per-particle bodies (cuda_bodies.hpp) build with the plain C++ compiler,
    no CUDA headers: what the host launcher (emps_cuda_host, tests/test_cuda_host.py) needs."""
    cxx = shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler on PATH")
    src = tmp_path / "bodies.cpp"
    src.write_text('#include "cuda_bodies.hpp"\n'
                   "template void emps::classic_pres<double>(const emps::DP<double>&, const int*, "
                   "const int*, const double*, const int8_t*, double*, int);\n")
    p = subprocess.run([cxx, "-std=c++17", "-fsyntax-only", "-Wall", "-I", str(SRC), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-4000:]


def _project_installed() -> bool:
    try:
        importlib.metadata.distribution("emps-bench")
        return True
    except importlib.metadata.PackageNotFoundError:
        return False


@pytest.mark.skipif(NVCC is None, reason="nvcc not found on PATH: emps_cuda is not expected to be built")
def test_emps_cuda_built_when_nvcc_present():
    if not _project_installed():
        pytest.skip("the project is not pip-installed here (source checkout only)")
    assert importlib.util.find_spec("emps_bench.emps_cuda") is not None, (
        "nvcc is on PATH and the project is installed, but emps_cuda was not built: see the "
        "'emps_cuda:' lines of the CMake output")


# The native module emps_cuda built directly (no Driver) on purpose: its own option guard
# and error path are what these tests check.
def _module():
    if importlib.util.find_spec("emps_bench.emps_cuda") is None:
        pytest.skip("emps_cuda not built (no nvcc when the project was installed)")
    from emps_bench import emps_cuda
    return emps_cuda


def _params_dict(case_name="dam_break_2d"):
    p = derive_params(load_case(case_name))
    return {"dim": p.dim, "l0": p.l0, "re": p.re, "n0": p.n0, "A1": p.A1, "A2": p.A2, "A3": p.A3,
            "rho_fluid": p.rho_fluid, "rho_wall": p.rho_wall, "dt": p.dt,
            "restitution": p.restitution, "rlim": p.rlim, "viscosity": p.viscosity,
            "collision": p.collision, "g": list(p.g), "domain_min": list(p.domain_min),
            "domain_max": list(p.domain_max)}


def test_unavailable_reason_is_given():
    ok, reason, _ = impls.availability("cuda")
    if ok:
        pytest.skip("a CUDA device is available here")
    assert reason and ("not built" in reason or "no CUDA device" in reason), reason


def test_bad_options_raise_value_error():
    mod = _module()
    for bad in ({"tpp": 3}, {"cell_div": 7}, {"chunk": 0}, {"pad": 0.0}, {"variant": "cuda-x"},
                {"block": 100}, {"skin": -1.0}, {"skin": 3.0}, {"list_cap": -1}):
        od = {"variant": "cuda", **bad}
        with pytest.raises(ValueError):
            mod.Engine(_params_dict(), od)


def test_cuda_errors_carry_the_cuda_message():
    mod = _module()
    count, reason = mod.device_count()
    if count > 0:
        with pytest.raises(mod.CudaError, match="CUDA error cudaErrorInvalidDevice"):
            mod.Engine(_params_dict(), {"variant": "cuda", "device": count + 5})
    else:
        assert reason.startswith("cudaGetDeviceCount")
        with pytest.raises(mod.CudaError, match="CUDA error cuda"):
            mod.Engine(_params_dict(), {"variant": "cuda"})


# ------------------------------------------------------------------ GPU
def _run(name, case, steps, precision="f64", extra=None):
    _gpu(name)
    states, _, info = states_at(name, derive_params(case), build_scene(case).initial_state(),
                                [steps], precision, 1, extra)
    return states[steps], info


@pytest.fixture(scope="module")
def python_ref_2d():
    case = load_case("dam_break_2d")
    out, _, _ = states_at(impls.role_of("reference"), derive_params(case),
                          build_scene(case).initial_state(), [1, 20])
    return case, out


@pytest.mark.gpu
@pytest.mark.parametrize("name,extra", [("cuda-classic", {}), ("cuda", {}),
                                        ("cuda", {"deterministic": False}),
                                        ("cuda", {"tpp": 1, "cell_div": 2}),
                                        ("cuda", {"graph": False}),
                                        ("cuda", {"conditional": False}),
                                        ("cuda", {"fluid_launch": False}),
                                        ("cuda", {"skin": 0.15}),
                                        ("cuda", {"skin": 0.05, "tpp": 1}),
                                        ("cuda", {"skin": 0.3, "graph": False}),
                                        ("cuda", {"skin": 0.3, "conditional": False}),
                                        ("cuda", {"skin": 0.15, "list_cap": 8})])
def test_gpu_agrees_with_python_2d(python_ref_2d, name, extra):
    _gpu(name)
    case, ref = python_ref_2d
    for steps, tol in ((1, 1e-12), (20, 1e-9)):
        st, _ = _run(name, case, steps, extra=extra)
        assert np.array_equal(st.types, ref[steps].types)
        assert np.max(np.abs(st.pos - ref[steps].pos)) < tol


@pytest.mark.gpu
@pytest.mark.parametrize("extra", [None, {"skin": 0.3}], ids=str)
def test_gpu_deterministic_mode_is_bitwise_repeatable(extra):
    _gpu("cuda")
    case = load_case("dam_break_3d", ["geometry.spacing=0.04"])
    a, info = _run("cuda", case, 200, extra=extra)
    b, _ = _run("cuda", case, 200, extra=extra)
    assert info["deterministic"].startswith("yes")
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel) and np.array_equal(a.prs, b.prs)


@pytest.mark.gpu
def test_gpu_state_keeps_original_order():
    _gpu("cuda")
    case = load_case("dam_break_3d", ["geometry.spacing=0.04"])
    scene = build_scene(case)
    st, _ = _run("cuda", case, 0)
    assert np.array_equal(st.pos, scene.pos) and np.array_equal(st.types, scene.types)
    st, info = _run("cuda", case, 50)
    walls = scene.types == 1
    assert np.array_equal(st.pos[walls], scene.pos[walls])   # walls never move
    assert int(info["rebuilds"]) >= 0


@pytest.mark.gpu
@pytest.mark.parametrize("name", ["cuda-classic", "cuda"])
def test_gpu_float32_runs(name):
    _gpu(name)
    case = load_case("dam_break_2d")
    st, info = _run(name, case, 200, precision="f32")
    assert info["precision"] == "f32"
    assert not np.isnan(st.pos).any()
    ref, _ = _run(name, case, 200)
    assert np.max(np.abs(st.pos - ref.pos)) < 0.1 * derive_params(case).l0


@pytest.mark.gpu
@pytest.mark.parametrize("extra", [{}, {"skin": 0.15}, {"skin": 0.3, "tpp": 1},
                                   {"skin": 0.15, "conditional": False}], ids=str)
def test_gpu_matches_the_host_launcher(extra):
    """The device kernels and the host launcher (the same bodies on the CPU) agree to rounding
    (FMA contraction on the device) over 100 steps, with about as many rebuilds."""
    _gpu("cuda")
    if importlib.util.find_spec("emps_bench.emps_cuda_host") is None:
        pytest.skip("emps_cuda_host not built")
    from emps_bench import emps_cuda_host
    case = load_case("dam_break_2d")
    p = derive_params(case)
    st0 = build_scene(case).initial_state()
    dev, info = _run("cuda", case, 100, extra=extra)
    host = emps_cuda_host.Engine(_params_dict(), {"variant": "cuda", **extra})
    host.load(st0.pos, st0.vel, st0.prs, st0.types)
    host.advance(100)
    pos, _, _, types = host.state()
    assert np.array_equal(types, dev.types)
    assert np.max(np.abs(pos - dev.pos)) < 1e-9 * max(1.0, p.l0)
    assert abs(int(info["rebuilds"]) - int(host.info()["rebuilds"])) <= 1
