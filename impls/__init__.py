"""Registry of EMPS implementations: one name per implementation, used as the
registry key, test id, result field and report row.

Each entry declares what it supports (dimensions, precisions, threads, device,
options), its place in the reports (registration order is the report order; roles;
the paper's row it stands beside; its paper-style twin) and a loader. Benchmark plans,
report rows, tests and the support matrix are all derived from this one list. A loader that raises (ImportError, Unavailable, ...) makes the
implementation unavailable with that reason; importing this package never
fails because a native module or a GPU is missing.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from dataclasses import dataclass, field
from typing import Optional

from .base import Options, Params, Solver, State, Unavailable  # noqa: F401
from .options import PHASE_TIMING, Opt
from .options import validate as _validate_options

ROLES = ("reference", "baseline", "serial", "parallel", "gpu")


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
    bytes_per_cell: int = 32        # the cell grid's arrays, per cell (memory check)
    cells_per_re: int = 1           # default cells per influence radius (memory check)
    neighbour_slots_per_lattice_neighbour: float = 2.0   # neighbour-list slots (memory check)
    sources: tuple = ()             # files of the folder its version hashes (default: all)
    # its place in plans and reports:
    roles: tuple = ()               # ROLES: "reference" (python, the agreement reference),
                                    # "baseline" (speed-ups are against it, 1 thread),
                                    # "serial" / "parallel" (Table 2 and scaling candidates),
                                    # "gpu" (every GPU implementation)
    speed_rank: int = 99            # fastest first: picks the implementation of long runs
    twin: Optional[str] = None      # the paper-style variant a tuned one is measured against
    paper: tuple = (None, None)     # the paper's Table 1 row at 1 thread / at several
    phases: bool = False            # phase_times() reports per-phase seconds
    options: dict = field(default_factory=dict)   # options.extra schema: name -> Opt
    studies: tuple = ()             # studies that run it by default (tradeoff, switch3d, ...)
    devices_off: tuple = ()         # (options, threads) runs of `emps bench default` with one
                                    # speed device switched off (threads 0: all cores), so
                                    # Table 1 shows what each device buys

    def clamp_threads(self, threads: Optional[int]) -> int:
        """The threads a run of this implementation uses when `threads` are asked for: that
        many (at least 1) if it is multi-threaded, else 1 (the one place that decides it)."""
        return max(1, int(threads or 1)) if self.threads else 1

    def paper_label(self, threads: int) -> Optional[str]:
        return self.paper[0] if threads <= 1 else self.paper[1]

    def check_options(self, extra: Optional[dict]) -> dict:
        """Raises ValueError naming the option when `extra` does not fit the schema."""
        return _validate_options(self.name, self.options, extra)
    module: Optional[str] = None    # loader module (default impls.<family>; plugins name theirs)
    packages: tuple = ()            # distributions it runs on; their versions go into every record
    origin: Optional[dict] = None   # None: built in; else where it came from (impls/plugins.py)
    error: Optional[str] = None     # set: refused (invalid plugin, name clash); the reason

    def load(self):
        if self.error:
            raise Unavailable(self.error)
        mod = importlib.import_module(self.module or f"emps_bench.impls.{self.family.replace('-', '_')}")
        return getattr(mod, self.loader)(**self.loader_kwargs)


class _Registry(dict):
    """name -> ImplSpec. Reading it first adds the implementations of installed plugins and
    external-program specs (impls/plugins.py), once per process; registering does not."""

    def _full(self):
        if not _PLUGINS["loaded"]:
            _load_installed()
        return self

    def __iter__(self):
        return dict.__iter__(self._full())

    def __len__(self):
        return dict.__len__(self._full())

    def __contains__(self, key):
        return dict.__contains__(self._full(), key)

    def __getitem__(self, key):
        return dict.__getitem__(self._full(), key)

    def get(self, key, default=None):
        return dict.get(self._full(), key, default)

    def keys(self):
        return dict.keys(self._full())

    def values(self):
        return dict.values(self._full())

    def items(self):
        return dict.items(self._full())


REGISTRY: dict[str, ImplSpec] = _Registry()
_PLUGINS: dict = {"loaded": False, "names": []}


def register(spec: ImplSpec) -> None:
    REGISTRY[spec.name] = spec


def _load_installed() -> None:
    """The implementations of the entry-point group `emps_bench.implementations` and of the
    external-program specs named by EMPS_EXTERNAL_IMPLS; a broken one, or one whose name is
    taken, is registered refused, with the reason (impls/plugins.py)."""
    _PLUGINS["loaded"] = True
    from . import plugins
    taken = {n: s for n, s in dict.items(REGISTRY)}
    for spec in plugins.admit(plugins.discover(), taken):
        dict.__setitem__(REGISTRY, spec.name, spec)
        _PLUGINS["names"].append(spec.name)


def reload_plugins() -> list[str]:
    """Forget the installed implementations and look for them again (after installing one
    into a running process, and in tests); the names registered now."""
    for n in _PLUGINS["names"]:
        dict.pop(REGISTRY, n, None)
        _AVAIL.pop(n, None)
    _PLUGINS["names"] = []
    importlib.invalidate_caches()
    _load_installed()
    return list(_PLUGINS["names"])


def origin_fingerprint(name: str) -> str:
    """The version fingerprint of an implementation from outside the tree (its distribution's
    files, or its program and spec file)."""
    from . import plugins
    return plugins.fingerprint(get(name))


def packages() -> list[str]:
    """The distributions whose versions a record carries: every implementation's `packages`
    and the distribution of every installed plugin."""
    out: list[str] = []
    for s in REGISTRY.values():
        extra = [(s.origin or {}).get("distribution")] if s.origin else []
        for p in list(s.packages) + extra:
            if p and p not in out:
                out.append(p)
    return out


_TAICHI_OPTS = {"fast_math": Opt("bool", "Taichi's fast_math (off by default)"), **PHASE_TIMING}
_ORDER_INDEX = {"particle_order": Opt("choice", "particle loop order", choices=("index",))}
# the adaptive skin's rule (one rule in cpp / openmp, numba and the tuned Taichi variants)
_SKIN_COST = Opt("float", "a list rebuild's cost in exact-list passes: > 0 re-chooses the skin at "
                 "each rebuild as the one of least modelled cost per step at the measured "
                 "displacement rate; 0: skin_steps x that rate", min=0.0, max=1000.0)
_SKIN = {"skin": Opt("float", "Verlet skin in l0 (0: lists rebuilt at every position update)",
                     min=0.0, max=2.0),
         "cells_per_re": Opt("int", "cells per search radius re + skin", min=1, max=4),
         "skin_steps": Opt("int", "target steps between list rebuilds: the skin is re-chosen at "
                           "each rebuild from the measured displacement rate (0: the fixed skin)",
                           min=0, max=10000),
         "skin_cost": _SKIN_COST}
_ORDER_TUNED = {"particle_order": Opt("choice", "particle loop order (the fluid in cell order)",
                                      choices=("cell",)), **_SKIN}
# the output-pressure remedy (impls/python/solver.py, impls/cpp/src/pressure_remedy.hpp;
# docs/EMPS-SPEC.md section 2, step 8): the flow is the paper's either way
_OUTPUT_PRESSURE = {"output_pressure": Opt(
    "choice", "the output pressure (step 8): paper (default) or shepard (Shepard average over "
    "the re-neighbourhood, Wendland C2 weights; the flow is unchanged)", choices=("paper", "shepard"))}
_CPP_TUNED_OPTS = {
    **_OUTPUT_PRESSURE,
    "skin": Opt("float", "Verlet skin in l0 (0: candidate lists rebuilt at every position update)",
                min=0.0, max=2.0),
    "reorder": Opt("bool", "renumber the fluid in cell order at every rebuild"),
    "parallel_sort": Opt("bool", "the cell build's counting sort in parallel (openmp, > 1 thread)"),
    "schedule": Opt("str", "OpenMP loop schedule", pattern=r"(static|dynamic|guided|auto)(,[1-9][0-9]{0,5})?"),
    "eager_final_pressure": Opt("bool", "compute step 8 every step, not only at the end of advance()"),
    "fuse_viscosity": Opt("bool", "step 2 (viscosity, gravity) inside the exact-list pass after the "
                          "corrector, while the list is in the cache (0: a pass of its own)"),
    "fuse_collision": Opt("bool", "step 4 (collision) inside the exact-list pass after the predictor, "
                          "from the list and its r^2 just made (0: a pass of its own)"),
    "simd": Opt("bool", "the explicit AVX2 loops of the candidate build and the exact-list "
                "compaction (f64, where the CPU has AVX2; 0: the portable loops; the same lists)"),
    "list_cap": Opt("int", "initial neighbour-list slots per particle", min=1, max=4096),
    "cells_per_re": Opt("int", "cells per search radius re + skin", min=1, max=4),
    "skin_steps": Opt("int", "target steps between list rebuilds: the skin is re-chosen at each "
                      "rebuild from the measured displacement rate (0: the fixed skin)", min=0, max=10000),
    "skin_cost": _SKIN_COST,
    "thread_guard": Opt("bool", "run a step on 1 thread while another process takes a core (each "
                        "thread's CPU time against the step's wall time), probing the full team again later"),
    **PHASE_TIMING}
_CUDA_COMMON = {"pad": Opt("float", "cell padding (fraction of re) before a rebuild", min=0.0, max=1.0),
                "block": Opt("int", "threads per block", min=32, max=1024),
                "device": Opt("int", "CUDA device index", min=0, max=63)}
_NUMBA_SHARED = ("__init__.py", "common.py", "compat.py")

register(ImplSpec("python", "python", "pure-Python loops, bucket search of Algorithm 2 (reference)",
                  slow=True, bytes_per_particle=600, roles=("reference",), speed_rank=100,
                  paper=("Python", None), options=dict(_OUTPUT_PRESSURE)))
register(ImplSpec("cpp-classic", "cpp", "serial C++17, straightforward port of the paper's loops",
                  packages=("pybind11",),
                  precisions=("f64", "f32"), loader_kwargs={"variant": "cpp-classic"},
                  bytes_per_particle=112, speed_rank=9, paper=("C++", None), phases=True,
                  options=dict(PHASE_TIMING)))
register(ImplSpec("openmp-classic", "cpp", "C++17 + OpenMP on the paper's loops (the paper's OpenMP code)",
                  packages=("pybind11",),
                  precisions=("f64", "f32"), threads=True, loader_kwargs={"variant": "openmp-classic"},
                  bytes_per_particle=112, paper=(None, "OpenMP 6 cores"), phases=True,
                  options=dict(PHASE_TIMING)))
register(ImplSpec("cpp", "cpp", "serial C++17, tuned: Verlet (skin) lists, cell-ordered fluid (pybind11)",
                  packages=("pybind11",),
                  precisions=("f64", "f32"), loader_kwargs={"variant": "cpp"},
                  bytes_per_particle=640, cells_per_re=2, roles=("baseline", "serial"), speed_rank=5,
                  twin="cpp-classic", paper=("C++", None), phases=True, options=_CPP_TUNED_OPTS,
                  studies=("switch3d", "compare"),
                  devices_off=(({"skin": 0}, 1), ({"reorder": 0}, 1), ({"eager_final_pressure": 1}, 1),
                               ({"fuse_viscosity": 0}, 1), ({"fuse_collision": 0}, 1),
                               ({"simd": 0}, 1))))
register(ImplSpec("openmp", "cpp", "C++17 + OpenMP over particles (same source as cpp)",
                  packages=("pybind11",),
                  precisions=("f64", "f32"), threads=True, loader_kwargs={"variant": "openmp"},
                  bytes_per_particle=640, cells_per_re=2, roles=("parallel",), speed_rank=4, twin="openmp-classic",
                  paper=(None, "OpenMP 6 cores"), phases=True, options=_CPP_TUNED_OPTS,
                  devices_off=(({"parallel_sort": 0}, 0),)))
register(ImplSpec("numba", "numba", "Numba @njit(parallel=True), Verlet (skin) lists, cell-ordered fluid",
                  packages=("numba",),
                  precisions=("f64", "f32"), threads=True, cells_per_re=2,
                  sources=_NUMBA_SHARED + ("kernels.py", "lists.py", "solver.py"), roles=("serial", "parallel"),
                  speed_rank=6, phases=True, studies=("compare",),
                  options={**_SKIN,
                           "threading_layer": Opt("choice", "Numba threading layer",
                                                  choices=("default", "safe", "forksafe", "threadsafe",
                                                           "workqueue", "omp", "tbb")),
                           **PHASE_TIMING}))
register(ImplSpec("taichi-cpu", "taichi", "Taichi on the CPU, paper-style kernels, serial bucket build",
                  packages=("taichi",),
                  precisions=("f64", "f32"), threads=True,
                  loader_kwargs={"arch": "cpu", "tuned": False}, roles=("serial", "parallel"),
                  speed_rank=8, paper=("Taichi 1 core", "Taichi 6 cores"), phases=True,
                  options={**_TAICHI_OPTS, **_ORDER_INDEX},
                  studies=("tradeoff", "fast_math", "stability", "still_tank", "compare")))
register(ImplSpec("taichi-cpu-tuned", "taichi", "Taichi on the CPU, Verlet (skin) lists, the rebuild launched only when flagged",
                  packages=("taichi",),
                  precisions=("f64", "f32"), threads=True,
                  loader_kwargs={"arch": "cpu", "tuned": True}, roles=("serial", "parallel"),
                  speed_rank=7, twin="taichi-cpu", paper=("Taichi 1 core", "Taichi 6 cores"),
                  phases=True, options={**_TAICHI_OPTS, **_ORDER_TUNED},
                  studies=("switch3d", "compare")))
register(ImplSpec("taichi-gpu", "taichi", "Taichi on CUDA, paper-style kernels, serial bucket build",
                  packages=("taichi",),
                  device="gpu", precisions=("f64", "f32"),
                  loader_kwargs={"arch": "cuda", "tuned": False}, roles=("gpu",),
                  paper=("Taichi GPU", None), phases=True, options={**_TAICHI_OPTS, **_ORDER_INDEX}))
register(ImplSpec("taichi-gpu-tuned", "taichi", "Taichi on CUDA, Verlet (skin) lists rebuilt inside the step kernel",
                  packages=("taichi",),
                  device="gpu", precisions=("f64", "f32"),
                  loader_kwargs={"arch": "cuda", "tuned": True}, roles=("gpu",), speed_rank=2,
                  twin="taichi-gpu", paper=("Taichi GPU", None), phases=True,
                  options={**_TAICHI_OPTS, **_ORDER_TUNED}))
register(ImplSpec("numba-cuda", "numba", "numba-cuda kernels, one thread per particle",
                  packages=("numba", "numba-cuda"),
                  device="gpu", precisions=("f64", "f32"), loader="load_cuda",
                  sources=_NUMBA_SHARED + ("gpu_kernels.py", "gpu_solver.py"), roles=("gpu",), phases=True,
                  options=dict(PHASE_TIMING)))
register(ImplSpec("cuda-classic", "cuda", "CUDA, one thread per particle, linked-list buckets as the paper's",
                  device="gpu", precisions=("f64", "f32"), loader_kwargs={"variant": "cuda-classic"},
                  roles=("gpu",), speed_rank=3, paper=("CUDA", None), options=dict(_CUDA_COMMON)))
register(ImplSpec("cuda", "cuda", "CUDA tuned: sorted cells, fused kernels, resident state, CUDA graph",
                  device="gpu", precisions=("f64", "f32"), loader_kwargs={"variant": "cuda"},
                  roles=("gpu",), speed_rank=1, twin="cuda-classic", paper=("CUDA", None),
                  options={**_CUDA_COMMON,
                           "deterministic": Opt("bool", "order inside each cell by original index"),
                           "tpp": Opt("choice", "threads per particle", choices=(1, 2, 4, 8, 16, 32)),
                           "cell_div": Opt("int", "cells per 1.1 re", min=1, max=2),
                           "chunk": Opt("int", "steps per captured graph", min=1, max=1024),
                           "graph": Opt("bool", "replay the step loop as a CUDA graph"),
                           "conditional": Opt("bool", "rebuilds in conditional graph nodes"),
                           "skin": Opt("float", "Verlet skin in l0 (0: walk the cells at every use)",
                                       min=0.0, max=2.0),
                           "list_cap": Opt("int", "candidate slots per particle (0: from the load)",
                                           min=0, max=4096),
                           "fluid_launch": Opt("bool", "viscosity and gradient kernels over the fluid list only")}))

_AVAIL: dict[str, tuple] = {}


def _load_plugins() -> None:
    """EMPS_IMPL_PLUGINS=mod1,mod2: modules that register() further implementations (out of
    the tree, or test doubles); one that fails to import is reported, never fatal."""
    import os
    for mod in filter(None, (m.strip() for m in os.environ.get("EMPS_IMPL_PLUGINS", "").split(","))):
        try:
            importlib.import_module(mod)
        except Exception as exc:
            sys.stderr.write(f"emps: warning: EMPS_IMPL_PLUGINS: {mod}: {type(exc).__name__}: {exc}\n")


_load_plugins()


def names() -> list[str]:
    """Every implementation, in report order (the order of registration)."""
    return list(REGISTRY)


def rank(name: str) -> int:
    """Report position of `name` (unknown names last)."""
    order = names()
    return order.index(name) if name in order else len(order)


def with_role(role: str) -> list[str]:
    """The implementations of one role, in report order."""
    if role not in ROLES:
        raise ValueError(f"role '{role}': allowed {', '.join(ROLES)}")
    return [n for n, s in REGISTRY.items() if role in s.roles]


def by_speed(candidates=None) -> list[str]:
    """`candidates` (default: all), fastest first by speed_rank, report order within a rank."""
    pool = list(REGISTRY) if candidates is None else [n for n in candidates if n in REGISTRY]
    return sorted(pool, key=lambda n: (REGISTRY[n].speed_rank, rank(n)))


def for_study(study: str) -> list[str]:
    """The implementations a study runs by default, in report order."""
    return [n for n, s in REGISTRY.items() if study in s.studies]


GROUPS = ("cpu", "gpu", "all")


def select(expr: str) -> list[str]:
    """A comma-separated list of names, or a group of GROUPS: the reference first, then every
    implementation of that device in report order (`make check`'s list, derived from here)."""
    words = [w.strip() for w in str(expr).split(",") if w.strip()]
    if len(words) == 1 and words[0] in GROUPS:
        ref = role_of("reference")
        return [ref] + [n for n, s in REGISTRY.items()
                        if n != ref and words[0] in ("all", s.device) and not s.error]
    for w in words:
        get(w)
    return words


def role_of(role: str) -> str:
    """The one implementation of a single-member role (reference, baseline)."""
    found = with_role(role)
    if len(found) != 1:
        raise LookupError(f"registry: role '{role}' has {len(found)} implementations, expected 1")
    return found[0]


class UnknownImplementation(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return self.args[0]


def help_text(what: str = "implementation") -> str:
    """An --impl help text naming every registered implementation."""
    return f"{what}; one of: {', '.join(names())} (`emps list`: which run here)"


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
