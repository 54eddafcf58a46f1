"""The common solver interface every EMPS implementation in `impls/` follows.

The harness builds the initial state and the parameters from a case and hands
the same `Params` and `State` to every implementation; no implementation reads
case files. Scheme: docs/EMPS-SPEC.md (copied rules in README, "Adding an
implementation").

Life cycle, timed separately by the harness:
    solver = SolverClass(params, options)    # setup (allocation)
    solver.load(state)                       # setup (copy in)
    solver.prepare()                         # compile / JIT / warm caches
    solver.advance(n)                        # solver time (n steps)
    solver.synchronize()                     # before every clock read
    solver.state()                           # copy out (output time)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FLUID, WALL, GHOST = 0, 1, -1


@dataclass(frozen=True)
class Params:
    """Everything the scheme needs, in SI units, derived from a case."""
    dim: int
    l0: float
    re: float                 # influence radius, m
    n0: float
    lam: float                # lambda, m^2
    A1: float                 # 2 nu d / (n0 lambda)
    A2: float                 # c^2 / n0
    A3: float                 # -d / n0
    rho_fluid: float
    rho_wall: float
    nu: float
    c: float
    g: tuple                  # length dim; zero vector when the gravity term is off
    dt: float
    restitution: float        # e
    rlim: float               # collision distance, m
    viscosity: bool
    collision: bool
    gravity: bool
    domain_min: tuple         # length dim
    domain_max: tuple


@dataclass
class State:
    """Particle state. Arrays are float64 (dim columns) and int8 types."""
    pos: np.ndarray
    vel: np.ndarray
    prs: np.ndarray
    types: np.ndarray

    def copy(self) -> "State":
        return State(self.pos.copy(), self.vel.copy(), self.prs.copy(), self.types.copy())


@dataclass
class Options:
    precision: str = "f64"    # "f64" | "f32"
    threads: int = 1
    extra: dict = field(default_factory=dict)


class Unavailable(RuntimeError):
    """Raised by an implementation's loader: it cannot run here (reason)."""


class Solver:
    """Base class. Subclasses implement load/advance/state; the rest is optional."""

    def __init__(self, params: Params, options: Options):
        self.params = params
        self.options = options

    def load(self, state: State) -> None:
        raise NotImplementedError

    def prepare(self) -> None:
        """Compile / JIT everything advance() needs, without changing the state."""

    def advance(self, nsteps: int) -> None:
        raise NotImplementedError

    def synchronize(self) -> None:
        """Wait for queued device work (GPU implementations)."""

    def state(self) -> State:
        raise NotImplementedError

    def solver_seconds(self):
        """Seconds of the last advance() by the implementation's own clock, or None (the
        harness's clock rules). External programs report theirs (impls/external)."""
        return None

    def phase_times(self) -> dict:
        """Cumulative seconds per phase since load(), e.g. {'neighbour_build': 0.3}.
        Optional; used for the serial fraction (Amdahl P)."""
        return {}

    def info(self) -> dict:
        """Implementation-specific metadata for the record (compiler, variant, ...)."""
        return {}

    def close(self) -> None:
        pass


class BucketGrid:
    """The scheme's parameters as 3-component vectors (2D runs as 3D with y = 0)
    and the bucket grid of the paper's Algorithm 2: width re, one spare bucket on
    each side, a single bucket layer in y for 2D."""

    def __init__(self, p: Params):
        if p.dim == 3:
            self.g = tuple(p.g)
            self.dmin, self.dmax = tuple(p.domain_min), tuple(p.domain_max)
        else:
            self.g = (p.g[0], 0.0, p.g[1])
            self.dmin = (p.domain_min[0], 0.0, p.domain_min[1])
            self.dmax = (p.domain_max[0], 0.0, p.domain_max[1])
        self.db = p.re
        self.nbx = int((self.dmax[0] - self.dmin[0]) / self.db) + 3
        self.nby = 1 if p.dim == 2 else int((self.dmax[1] - self.dmin[1]) / self.db) + 3
        self.nbz = int((self.dmax[2] - self.dmin[2]) / self.db) + 3
        self.nb = self.nbx * self.nby * self.nbz

    def adopt(self, obj) -> None:
        """Copy g, dmin, dmax, db, nbx, nby, nbz, nb onto obj."""
        for k in ("g", "dmin", "dmax", "db", "nbx", "nby", "nbz", "nb"):
            setattr(obj, k, getattr(self, k))
