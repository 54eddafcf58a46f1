"""`numba` (CPU, @njit(parallel=True)) and `numba-cuda` (numba-cuda kernels).

`load()` returns the CPU Solver class; `load_cuda()` the CUDA one, or raises
Unavailable with the reason when numba.cuda finds no usable GPU.
"""

from .cache import fresh_cache

fresh_cache()        # numba's cache in step with every source file here (cache.py)


def load():
    try:
        import numba  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"numba not installed ({exc})") from None
    from .solver import NumbaSolver
    return NumbaSolver


def load_cuda():
    from emps_bench.impls.base import Unavailable

    from .compat import restore_numpy_aliases
    restore_numpy_aliases()             # numba-cuda 0.30 with numpy >= 2.5 (see compat.py)
    try:
        from numba import cuda
    except ImportError as exc:
        raise ImportError(f"numba-cuda not installed ({exc})") from None
    try:
        ok = cuda.is_available()
    except Exception as exc:  # driver problems
        raise Unavailable(f"numba.cuda: {type(exc).__name__}: {exc}") from None
    if not ok:
        reason = "numba.cuda.is_available() is False (no CUDA GPU or driver)"
        try:
            cuda.detect()
        except Exception as exc:
            reason += f": {exc}"
        raise Unavailable(reason)
    from .gpu_solver import NumbaCudaSolver
    return NumbaCudaSolver
