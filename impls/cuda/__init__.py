"""`cuda-classic` and `cuda`: CUDA EMPS solvers (pybind11 module `emps_cuda`).

Scheme: docs/EMPS-SPEC.md section 2, engines in src/engine_tuned.cu and
src/engine_classic.cu (their headers say how each variant follows the spec), kernel bodies in
src/cuda_bodies.hpp. `load(variant)` returns the Solver class or
raises ImportError (module not built: no nvcc at install time) or Unavailable (no
usable CUDA device, with the cudaGetDeviceCount message). Deviations: see solver.py.
"""

from __future__ import annotations

from emps_bench.impls.base import Unavailable

VARIANTS = ("cuda-classic", "cuda")


def _module():
    try:
        from emps_bench import emps_cuda  # top-level native module installed by the project's CMake build
    except ImportError as exc:
        raise ImportError(f"emps_cuda is not built (nvcc missing when the project was "
                          f"installed, or the build failed): {exc}") from exc
    return emps_cuda


def device_reason() -> str | None:
    """None when a CUDA device is usable, else why not."""
    mod = _module()
    count, reason = mod.device_count()
    if count < 1:
        return f"no CUDA device: {reason}"
    return None


def load(variant: str = "cuda"):
    if variant not in VARIANTS:
        raise Unavailable(f"unknown CUDA variant '{variant}'; allowed: {', '.join(VARIANTS)}")
    reason = device_reason()
    if reason:
        raise Unavailable(reason)
    from .solver import CudaSolver
    return type(f"CudaSolver_{variant.replace('-', '_')}", (CudaSolver,), {"VARIANT": variant})
