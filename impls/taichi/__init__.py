"""`taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`, `taichi-gpu-tuned`: one Taichi source.

`load(arch, tuned)` returns a Solver class bound to the architecture ("cpu" or
"cuda") and variant; it raises Unavailable when Taichi cannot give that
architecture here (ti.init(arch=ti.cuda) silently falls back to the CPU on a
machine without a GPU: that is detected and reported). ti.gpu is never used.
"""

from __future__ import annotations


def load(arch: str = "cpu", tuned: bool = False):
    from impls.base import Unavailable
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
