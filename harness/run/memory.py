"""One memory estimate for a whole run, checked before anything is allocated.

The parts, in bytes (upper bounds from index arithmetic alone, no particle built):

  scene_builder   the lattice the builder enumerates (indices, masks) for the tank's box
  particles       the harness's copies of the state (scene, initial state, load copy, read-backs)
  implementation  the implementation's own per-particle arrays (ImplSpec.bytes_per_particle)
  neighbour_lists per-particle neighbour slots (ImplSpec.neighbour_slots_per_lattice_neighbour)
  cells           the cell grid over the padded domain, width re / cells_per_re, 2 M + 1 spare
                  cells per side (ImplSpec.bytes_per_cell each)
  output_series   output and check events, the observables' series (Python floats)

For a GPU implementation, implementation + neighbour_lists + cells must also fit the free
memory of the GPU. The budget is 80 % of the memory available (MemAvailable, or the
address-space limit of the process, or EMPS_MEMORY_LIMIT when set: bytes, or with a K, M,
G suffix), checked by `emps run`, `bench`, `sweep`, `check`, `validate` and `info`. A
refusal names the field that drives the largest part.
"""

from __future__ import annotations

import math
import os
import resource
from typing import Optional

from emps_bench.harness.case.case import Case, CaseError
from emps_bench.harness.store import machine

FRACTION = 0.8
BASE_BYTES = 48 * 2**20          # interpreter, numpy, the implementation's code
PY_FLOAT_BYTES = 32              # a float in a Python list (object + pointer)
EVENT_BYTES = 120                # an int in the event set and list


def parse_bytes(text: str) -> int:
    t = text.strip().upper().rstrip("B")
    mult = 1
    for suffix, m in (("K", 2**10), ("M", 2**20), ("G", 2**30), ("T", 2**40)):
        if t.endswith(suffix):
            t, mult = t[:-1], m
            break
    try:
        v = float(t)
    except ValueError:
        raise CaseError(f"EMPS_MEMORY_LIMIT = {text!r}: allowed: a number of bytes, optionally "
                        f"with a K, M or G suffix") from None
    if not math.isfinite(v) or v <= 0:
        raise CaseError(f"EMPS_MEMORY_LIMIT = {text!r}: allowed: a positive, finite size")
    return int(v * mult)


def host_budget() -> tuple[Optional[int], str]:
    """Memory this process may use: the smallest of MemAvailable, RLIMIT_AS and EMPS_MEMORY_LIMIT."""
    cands = []
    avail = machine.available_memory_bytes()
    if avail:
        cands.append((avail, "memory available"))
    try:
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft not in (resource.RLIM_INFINITY, -1) and soft > 0:
            cands.append((soft, "address-space limit (ulimit -v)"))
    except (OSError, ValueError):
        pass
    env = os.environ.get("EMPS_MEMORY_LIMIT")
    if env:
        cands.append((parse_bytes(env), "EMPS_MEMORY_LIMIT"))
    if not cands:
        return None, "memory available"
    return min(cands)


def _grid_sites(case: Case) -> tuple[int, int]:
    """(lattice sites of the builder's box, upper bound on particles)."""
    from emps_bench.harness.case.scene import estimate_particles, grid
    n_inner, k_top, lo, hi = grid(case)
    sites = 1
    for a in range(case.dim):
        sites *= hi[a] - lo[a] + 1
    return sites, estimate_particles(case)


def cell_count(case: Case, cells_per_re: int = 1) -> int:
    """Cells of the padded domain at width re / cells_per_re, 2 M + 1 spare per side."""
    lo, hi = case.domain()
    re = float(case.data["physics"]["influence_radius"]) * case.spacing
    w = re / cells_per_re
    n = 1
    for a in range(case.dim):
        n *= int(min((hi[a] - lo[a]) / w, 1e18)) + 2 * cells_per_re + 1
    return n


def estimate(case: Case, spec=None, precision: str = "f64", steps: Optional[int] = None,
             extra: Optional[dict] = None) -> dict:
    """Bytes per part (see the module docstring); spec None: the harness's own parts plus
    a reference implementation's (ImplSpec defaults)."""
    from emps_bench import impls
    spec = spec or impls.ImplSpec("estimate", "none", "ImplSpec defaults, for the harness's own parts")
    dim = case.dim
    sites, n = _grid_sites(case)
    steps = case.n_steps if steps is None else int(steps)
    f = 0.6 if precision == "f32" else 1.0
    extra = extra or {}
    try:
        m = int(extra.get("cells_per_re", spec.cells_per_re))
    except (TypeError, ValueError, OverflowError):
        m = spec.cells_per_re
    m = min(max(m, 1), 4)
    from emps_bench.harness.case.params import lattice_constants
    _, _, nn = lattice_constants(dim, float(case.data["physics"]["influence_radius"]))
    out_every = case.output_every
    check_every = int(case.data["run"]["stability"]["check_every"])
    n_out = steps // out_every + 2
    n_events = n_out + steps // check_every + 2
    n_cols = 12 + len(case.data["observables"].get("probes", [])) + 3
    parts = {
        "scene_builder": sites * (16 * dim + 8),
        "particles": n * (16 * dim + 9) * 5,
        "implementation": int(n * spec.bytes_per_particle * f),
        "neighbour_lists": int(n * nn * spec.neighbour_slots_per_lattice_neighbour * 4),
        "cells": cell_count(case, m) * spec.bytes_per_cell,
        "output_series": n_out * n_cols * PY_FLOAT_BYTES + n_events * EVENT_BYTES,
    }
    return {"parts": parts, "particles_max": n, "lattice_sites": sites, "cells_per_re": m,
            "host_bytes": sum(parts.values()) + BASE_BYTES,
            "device_bytes": (parts["implementation"] + parts["neighbour_lists"] + parts["cells"])
            if spec.device == "gpu" else 0, "device": spec.device}


_DRIVERS = {
    "scene_builder": ("geometry.spacing", "a coarser spacing or a smaller tank"),
    "particles": ("geometry.spacing", "a coarser spacing"),
    "implementation": ("geometry.spacing", "a coarser spacing"),
    "neighbour_lists": ("geometry.spacing", "a coarser spacing"),
    "cells": ("geometry.domain", "a smaller domain (min, max, pad_min, pad_max) or a coarser "
              "spacing"),
    "output_series": ("--steps / run.end_time", "fewer steps or a larger run.output_every"),
}


def _gib(b: float) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**27 else f"{b / 2**20:.1f} MiB"


def check(case: Case, spec=None, precision: str = "f64", steps: Optional[int] = None,
          extra: Optional[dict] = None) -> dict:
    """The estimate, or CaseError when it does not fit 80 % of the budget (host, and GPU
    memory for a GPU implementation)."""
    est = estimate(case, spec, precision, steps, extra)
    name = spec.name if spec is not None else "the harness"
    parts = est["parts"]
    avail, where = host_budget()
    if avail is not None and est["host_bytes"] > FRACTION * avail:
        big = max(parts, key=parts.get)
        field, fix = _DRIVERS[big]
        detail = ", ".join(f"{k} {_gib(v)}" for k, v in sorted(parts.items(), key=lambda kv: -kv[1])
                           if v >= 2**20)
        value = {"geometry.spacing": f" = {case.spacing} m",
                 "geometry.domain": f" = {case.domain()}",
                 "--steps / run.end_time": f" = {steps if steps is not None else case.n_steps} steps"}
        raise CaseError(f"{field}{value.get(field, '')}: {name} would need about "
                        f"{_gib(est['host_bytes'])} ({detail}; up to {est['particles_max']:,} "
                        f"particles), more than {FRACTION:.0%} of the {_gib(avail)} {where}; "
                        f"allowed: {fix}")
    if est["device"] == "gpu":
        g = machine.gpus()
        free = g[0]["memory_free_mib"] * 2**20 if g else None
        if free is not None and est["device_bytes"] > FRACTION * free:
            raise CaseError(f"geometry.spacing = {case.spacing} m: {name} would need about "
                            f"{_gib(est['device_bytes'])} of GPU memory, more than {FRACTION:.0%} of "
                            f"the {_gib(free)} free on {g[0]['name']}; allowed: a coarser spacing "
                            f"or a smaller domain")
    return est
