"""`taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`, `taichi-gpu-tuned`: one Taichi source.

`load(arch, tuned)` returns a Solver class bound to the architecture ("cpu" or
"cuda") and variant; it raises Unavailable when Taichi cannot give that
architecture here (ti.init(arch=ti.cuda) silently falls back to the CPU on a
machine without a GPU: that is detected and reported). ti.gpu is never used.
"""

from __future__ import annotations

import os


def verbose() -> bool:
    """EMPS_VERBOSE=1 (`emps --verbose`): Taichi's banner and warnings are shown."""
    return os.environ.get("EMPS_VERBOSE") == "1"


def quiet_environment() -> None:
    """Before Taichi is imported: no banner, its log at errors only, and no wrapped print
    buffer (which it announces when sys.stdout is not the console's); unless verbose."""
    if verbose():
        return
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    os.environ.setdefault("TI_LOG_LEVEL", "error")
    os.environ.setdefault("TI_ENABLE_PYBUF", "0")


def load(arch: str = "cpu", tuned: bool = False):
    from emps_bench.impls.base import Unavailable
    quiet_environment()
    try:
        import taichi  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"taichi not installed ({exc})") from None
    from . import runtime, solver
    if arch not in ("cpu", "cuda"):
        raise Unavailable(f"unknown taichi arch '{arch}' (allowed: cpu, cuda)")
    if arch == "cuda":
        runtime.probe_cuda()           # raises Unavailable with the reason
    return solver.make_solver_class(arch, tuned)
