"""Blow-up detectors and stability limits (spec section 6).

A run that goes unstable stops and is recorded as status "unstable" with the
detector that fired, the step and the time; never as a crash. The detectors:
  nonfinite          NaN or inf in a non-ghost position, velocity or pressure
  early_leak         a fluid particle left the domain before run.stability.early_leak_time
  mass_leak          more than max_ghost_fraction of the fluid became ghosts
  speed_above_sound  max |u| > max_speed_over_c * c
  energy_blowup      kinetic energy > ke_growth_factor * (initial potential + kinetic energy)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from emps_bench.harness.case.case import Case
from emps_bench.impls.base import FLUID, GHOST, Params, State


@dataclass
class Limits:
    Cc: float
    Cu_est: float
    u_est: float
    c_over_u_est: float
    warnings: list


def courant(case: Case, scene_blocks: dict) -> Limits:
    """Cc = c dt / l0 and an estimate of Cu from the free-fall speed sqrt(2 g H)
    of the tallest fluid block (spec Eqs. 14-15)."""
    ph = case.data["physics"]
    g = math.sqrt(sum(x * x for x in ph["gravity"])) if ph["terms"]["gravity"] else 0.0
    H = max(b["height"] for b in scene_blocks.values())
    u_est = math.sqrt(2 * g * H)
    Cc = ph["sound_speed"] * case.dt / case.spacing
    Cu = u_est * case.dt / case.spacing
    warns = []
    if Cc > 1.0:
        warns.append(f"Cc = c dt / l0 = {Cc:.3g} > 1.0 (paper Eq. 15): expect instability; "
                     f"allowed: run.dt <= {case.spacing / ph['sound_speed']:.3g} s")
    if Cu > 0.2:
        warns.append(f"estimated Cu = sqrt(2 g H) dt / l0 = {Cu:.3g} > 0.2 (paper Eq. 14); "
                     f"allowed: run.dt <= {0.2 * case.spacing / max(u_est, 1e-30):.3g} s")
    ratio = ph["sound_speed"] / u_est if u_est > 0 else float("inf")
    return Limits(Cc=Cc, Cu_est=Cu, u_est=u_est, c_over_u_est=ratio, warnings=warns)


class Monitor:
    def __init__(self, case: Case, params: Params, state0: State):
        st = case.data["run"]["stability"]
        self.early_leak_time = float(st["early_leak_time"])
        self.max_speed = float(st["max_speed_over_c"]) * params.c
        self.ke_factor = float(st["ke_growth_factor"])
        self.max_ghost_fraction = float(st["max_ghost_fraction"])
        fluid = state0.types == FLUID
        self.n_fluid0 = int(fluid.sum())
        self.mass = mass = params.rho_fluid * params.l0 ** params.dim
        g = math.sqrt(sum(x * x for x in params.g))
        z = state0.pos[fluid, -1]
        pe = mass * g * float((z - z.min()).sum()) if z.size else 0.0
        ke = 0.5 * mass * float((state0.vel[fluid] ** 2).sum())
        # floor: the energy of every fluid particle moving at one tenth of c
        self.budget = max(pe + ke, 0.5 * mass * self.n_fluid0 * (0.1 * params.c) ** 2)
        self.dt = params.dt

    def check(self, step: int, state: State):
        """None, or (detector, detail)."""
        live = state.types != GHOST
        for name, arr in (("position", state.pos[live]), ("velocity", state.vel[live]),
                          ("pressure", state.prs[live])):
            bad = ~np.isfinite(arr)
            if bad.any():
                count = int(bad.any(axis=-1).sum()) if arr.ndim > 1 else int(bad.sum())
                return "nonfinite", f"non-finite {name} in {count} particles"
        fluid = state.types == FLUID
        lost = self.n_fluid0 - int(fluid.sum())
        t = step * self.dt
        if lost > 0 and t <= self.early_leak_time + 1e-12:
            return "early_leak", f"{lost} fluid particles left the domain by t = {t:.4g} s"
        if lost > self.max_ghost_fraction * self.n_fluid0:
            return "mass_leak", f"{lost} of {self.n_fluid0} fluid particles left the domain"
        if fluid.any():
            v2 = np.einsum("ij,ij->i", state.vel[fluid], state.vel[fluid])
            u_max = float(np.sqrt(v2.max()))
            if u_max > self.max_speed:
                return "speed_above_sound", f"max |u| = {u_max:.4g} m/s > {self.max_speed:.4g} m/s"
            ke = 0.5 * self.mass * float(v2.sum())
            if ke > self.ke_factor * self.budget:
                return "energy_blowup", (f"kinetic energy {ke:.4g} J > {self.ke_factor:g} x "
                                         f"the initial energy budget {self.budget:.4g} J")
        return None
