"""Registry of EMPS implementations: one name per implementation, used as the
registry key, test id, result field and report row.

Each entry declares what it supports (dimensions, precisions, threads, device)
and a loader. A loader that raises (ImportError, Unavailable, ...) makes the
implementation unavailable with that reason; importing this package never
fails because a native module or a GPU is missing.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from dataclasses import dataclass, field
from typing import Callable, Optional

from .base import Options, Params, Solver, State, Unavailable  # noqa: F401


@dataclass
class ImplSpec:
    name: str
    family: str                     # folder under impls/
    description: str
    device: str = "cpu"             # "cpu" | "gpu"
    dims: tuple = (2, 3)
    precisions: tuple = ("f64",)
    threads: bool = False           # accepts --threads > 1
    slow: bool = False              # benchmarks run a few steps and extrapolate
    loader: str = "load"            # function in impls.<family> returning the Solver class
    loader_kwargs: dict = field(default_factory=dict)
    bytes_per_particle: int = 200   # estimate for the memory check, float64
    sources: tuple = ()             # files of the folder its version hashes (default: all)

    def load(self):
        mod = importlib.import_module(f"impls.{self.family.replace('-', '_')}")
        return getattr(mod, self.loader)(**self.loader_kwargs)


REGISTRY: dict[str, ImplSpec] = {}


def register(spec: ImplSpec) -> None:
    REGISTRY[spec.name] = spec


register(ImplSpec("python", "python", "pure-Python loops, bucket search of Algorithm 2 (reference)",
                  slow=True, bytes_per_particle=600))
register(ImplSpec("cpp-classic", "cpp", "serial C++17, straightforward port of the paper's loops",
                  precisions=("f64", "f32"), loader_kwargs={"variant": "cpp-classic"},
                  bytes_per_particle=112))
register(ImplSpec("openmp-classic", "cpp", "C++17 + OpenMP on the paper's loops (the paper's OpenMP code)",
                  precisions=("f64", "f32"), threads=True, loader_kwargs={"variant": "openmp-classic"},
                  bytes_per_particle=112))
register(ImplSpec("cpp", "cpp", "serial C++17, tuned: Verlet (skin) lists, cell-ordered fluid (pybind11)",
                  precisions=("f64", "f32"), loader_kwargs={"variant": "cpp"},
                  bytes_per_particle=640))
register(ImplSpec("openmp", "cpp", "C++17 + OpenMP over particles (same source as cpp)",
                  precisions=("f64", "f32"), threads=True, loader_kwargs={"variant": "openmp"},
                  bytes_per_particle=640))
_NUMBA_SHARED = ("__init__.py", "common.py", "compat.py")
register(ImplSpec("numba", "numba", "Numba @njit(parallel=True), prange over particles",
                  precisions=("f64", "f32"), threads=True,
                  sources=_NUMBA_SHARED + ("solver.py",)))
register(ImplSpec("taichi-cpu", "taichi", "Taichi on the CPU, paper-style kernels, serial bucket build",
                  precisions=("f64", "f32"), threads=True,
                  loader_kwargs={"arch": "cpu", "tuned": False}))
register(ImplSpec("taichi-cpu-tuned", "taichi", "Taichi on the CPU, parallel counting-sort cell lists",
                  precisions=("f64", "f32"), threads=True,
                  loader_kwargs={"arch": "cpu", "tuned": True}))
register(ImplSpec("taichi-gpu", "taichi", "Taichi on CUDA, paper-style kernels, serial bucket build",
                  device="gpu", precisions=("f64", "f32"),
                  loader_kwargs={"arch": "cuda", "tuned": False}))
register(ImplSpec("taichi-gpu-tuned", "taichi", "Taichi on CUDA, parallel counting-sort cell lists",
                  device="gpu", precisions=("f64", "f32"),
                  loader_kwargs={"arch": "cuda", "tuned": True}))
register(ImplSpec("numba-cuda", "numba", "numba-cuda kernels, one thread per particle",
                  device="gpu", precisions=("f64", "f32"), loader="load_cuda",
                  sources=_NUMBA_SHARED + ("gpu_solver.py",)))
register(ImplSpec("cuda-classic", "cuda", "CUDA, one thread per particle, linked-list buckets as the paper's",
                  device="gpu", precisions=("f64", "f32"), loader_kwargs={"variant": "cuda-classic"}))
register(ImplSpec("cuda", "cuda", "CUDA tuned: sorted cells, fused kernels, resident state, CUDA graph",
                  device="gpu", precisions=("f64", "f32"), loader_kwargs={"variant": "cuda"}))

_AVAIL: dict[str, tuple] = {}


def names() -> list[str]:
    return list(REGISTRY)


class UnknownImplementation(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return self.args[0]


def get(name: str) -> ImplSpec:
    if name not in REGISTRY:
        raise UnknownImplementation(
            f"--impl: unknown implementation '{name}'; allowed: {', '.join(REGISTRY)}")
    return REGISTRY[name]


def solver_class(name: str):
    """The Solver class of `name`, or raise Unavailable with the reason."""
    ok, reason, cls = availability(name)
    if not ok:
        raise Unavailable(f"{name}: {reason}")
    return cls


def availability(name: str) -> tuple[bool, Optional[str], Optional[type]]:
    if name not in _AVAIL:
        spec = get(name)
        try:
            # a loader's chatter (Taichi prints its arch on stdout) goes to stderr;
            # a private buffer, since a module may keep the stream it saw at import
            chatter = io.StringIO()
            try:
                with contextlib.redirect_stdout(chatter):
                    cls = spec.load()
            finally:
                if chatter.getvalue():
                    sys.stderr.write(chatter.getvalue())
            _AVAIL[name] = (True, None, cls)
        except Unavailable as exc:
            _AVAIL[name] = (False, str(exc), None)
        except ModuleNotFoundError as exc:
            _AVAIL[name] = (False, f"not installed or not built ({exc})", None)
        except Exception as exc:  # any import-time failure marks it unavailable
            _AVAIL[name] = (False, f"{type(exc).__name__}: {exc}", None)
    ok, reason, cls = _AVAIL[name]
    if reason:
        reason = " ".join(reason.split())       # one line, for tables and skips
        _AVAIL[name] = (ok, reason, cls)
    return _AVAIL[name]
