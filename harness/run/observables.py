"""Observables (spec section 4), computed by the harness from a State, the
same for every implementation. Only what the case asks for is computed,
besides the always-on scalars (counts, kinetic energy, max |u|, max p, Cu).
Experiment-like measurements (water-height gauges, the residual column height
at the back wall, wall pressure sensors) are defined in harness.run.measure and
recorded whenever the case defines them (observables.gauges / sensors /
column_height): gauge_<name> [m], colh_m [m], sensor_<name> [Pa] (raw, at the
output step) and sensor_<name>_ma [Pa] (centred moving average).
"""

from __future__ import annotations

import math

import numpy as np

from emps_bench.harness.case.case import Case
from emps_bench.harness.case.scene import Scene
from emps_bench.harness.run.measure import Measurer
from emps_bench.impls.base import FLUID, GHOST, Params, State


ALWAYS_ON = ("step", "t", "n_fluid", "n_ghost", "ke", "u_max", "p_max", "Cu")


def empty_series() -> dict:
    """The always-on series, empty: what a run that observed nothing records."""
    return {k: [] for k in ALWAYS_ON}


class Observer:
    """Collects the time series of one run."""

    def __init__(self, case: Case, scene: Scene, params: Params):
        self.case, self.params = case, params
        self.l0 = params.l0
        self.dim = params.dim
        self.origin = float(getattr(scene, "origin", 0.0))   # l0/2 on the cell-centred lattice
        self.mass = params.rho_fluid * self.l0 ** self.dim
        self.wanted = set(case.observables)
        g = case.data["physics"]["gravity"]
        self.g_mag = math.sqrt(sum(x * x for x in g))
        obs = case.data["observables"]
        self.series: dict = empty_series()
        if "front" in self.wanted:
            blk = scene.blocks[obs["front"]["fluid_block"]]
            self.front_L = blk["width"]
            self.x_wall = blk["x_index"][0] * self.l0 - self.l0 / 2 + self.origin
            inner_x = scene.counts["lattice"]["inner"][0]
            self.front_Zmax = ((inner_x - 1) * self.l0 + self.l0 / 2 + self.origin
                               - self.x_wall) / self.front_L
            self.series.update({"front_x": [], "front_Z": [], "front_T": []})
        if "probes" in self.wanted:
            self.probes = [(p["name"], p["at"]) for p in obs["probes"]]
            for name, _ in self.probes:
                self.series[f"probe_{name}"] = []
        if "hydrostatic" in self.wanted:
            self.avg_from = float(obs.get("hydrostatic", {}).get("average_from", 0.0))
            self.hydro_sum: dict = {}
            self.hydro_n = 0
        self.dt = params.dt
        self.meas = Measurer(case, scene, self.l0, self.dim)
        fh = (obs.get("measurement") or {}).get("front_height")
        self.front_h = float(fh) if (fh is not None and "front" in self.wanted) else None
        if self.front_h is not None:
            self.series["front_Z_fixed"] = []
        for g in self.meas.gauges:
            self.series[f"gauge_{g['name']}"] = []
        if self.meas.colh:
            self.series["colh_m"] = []
        for sn in self.meas.sensors:
            self.series[f"sensor_{sn['name']}"] = []
        self._sampled = -1
        self._finished = False

    # --- experiment-like measurements ------------------------------------------
    @property
    def sample_every(self) -> int:
        """Steps between pressure-sensor samples (0: none); the runner adds these steps
        to its events and calls sample() there."""
        return self.meas.sample_every

    def sample_steps(self, n_steps: int) -> set:
        k = self.sample_every
        return set(range(0, n_steps + 1, k)) if k else set()

    def sample(self, step: int, state: State) -> None:
        if (not self.meas.sensors or not self.meas.sample_every or step == self._sampled
                or step % self.meas.sample_every):
            return
        self._sampled = step
        self.meas.sample(step * self.dt, state)

    # --- always-on ------------------------------------------------------
    def scalars(self, state: State) -> dict:
        fluid = state.types == FLUID
        v2 = np.einsum("ij,ij->i", state.vel[fluid], state.vel[fluid]) if fluid.any() else np.zeros(0)
        u_max = float(np.sqrt(v2.max())) if v2.size else 0.0
        live = state.types != GHOST
        return {
            "n_fluid": int(fluid.sum()),
            "n_ghost": int((state.types == GHOST).sum()),
            "ke": float(0.5 * self.mass * v2.sum()),
            "u_max": u_max,
            "p_max": float(state.prs[live].max()) if live.any() else 0.0,
            "Cu": u_max * self.dt / self.l0,
        }

    def front(self, state: State) -> float:
        """x of the front: max x of fluid with z < z_floor + 2 l0, plus l0/2.
        z_floor is the bottom wall's inner face, -l0/2."""
        fluid = state.types == FLUID
        z = state.pos[:, -1]
        m = fluid & (z < -self.l0 / 2 + self.origin + 2 * self.l0)
        if not m.any():
            return float("nan")
        return float(state.pos[m, 0].max() + self.l0 / 2)

    def front_fixed(self, state: State) -> float:
        """The front of the fluid within front_height (m, fixed) of the floor face, + l0/2."""
        fluid = state.types == FLUID
        m = fluid & (state.pos[:, -1] < -self.l0 / 2 + self.origin + self.front_h)
        if not m.any():
            return float("nan")
        return float(state.pos[m, 0].max() + self.l0 / 2)

    def probe_height(self, state: State, at) -> float:
        fluid = state.types == FLUID
        hd2 = np.zeros(len(state.types))
        for a, c in enumerate(at):
            hd2 += (state.pos[:, a] - c) ** 2
        m = fluid & (hd2 <= (1.5 * self.l0) ** 2)
        if not m.any():
            return 0.0
        return float(state.pos[m, -1].max() + self.l0 / 2)

    def record(self, step: int, state: State) -> dict:
        t = step * self.dt
        s = self.scalars(state)
        self.series["step"].append(step)
        self.series["t"].append(t)
        for k, v in s.items():
            self.series[k].append(v)
        if "front" in self.wanted:
            xf = self.front(state)
            Z = (xf - self.x_wall) / self.front_L
            self.series["front_x"].append(xf)
            self.series["front_Z"].append(Z)
            self.series["front_T"].append(t * math.sqrt(2 * self.g_mag / self.front_L))
            if self.front_h is not None:
                self.series["front_Z_fixed"].append((self.front_fixed(state) - self.x_wall) / self.front_L)
        if "probes" in self.wanted:
            for name, at in self.probes:
                self.series[f"probe_{name}"].append(self.probe_height(state, at))
        if self.meas.gauges or self.meas.colh or self.meas.sensors:
            pos_count = self.meas._counting(state) if (self.meas.gauges or self.meas.colh) else None
            for g in self.meas.gauges:
                self.series[f"gauge_{g['name']}"].append(self.meas.gauge(state, g, pos_count))
            if self.meas.colh:
                self.series["colh_m"].append(self.meas.column_height(state, pos_count))
            if self.meas.sensors:
                if step != self._sampled:
                    self._sampled = step
                    vals = self.meas.sample(t, state)
                else:
                    vals = self.meas.last_sample()
                for name, v in vals.items():
                    self.series.setdefault(f"sensor_{name}", []).append(v)
        if "hydrostatic" in self.wanted and t >= self.avg_from - 1e-12:
            fluid = state.types == FLUID
            layer = np.rint(state.pos[fluid, -1] / self.l0).astype(int)
            for k in np.unique(layer):
                sel = layer == k
                acc = self.hydro_sum.setdefault(int(k), [0.0, 0.0, 0])
                acc[0] += float(state.prs[fluid][sel].sum())
                acc[1] += float(state.pos[fluid, -1][sel].sum())
                acc[2] += int(sel.sum())
            self.hydro_n += 1
        return s

    def finish(self) -> None:
        """Filtered sensor series (needs the samples after each output time)."""
        if self._finished or not self.meas.sensors:
            return
        self._finished = True
        ma = self.meas.moving_average(self.series["t"])
        for name, v in ma.items():
            self.series[f"sensor_{name}_ma"] = v

    def summary(self) -> dict:
        self.finish()
        s = self.series
        out = {"outputs": len(s["step"])}
        if s["step"]:
            out.update({"final_n_fluid": s["n_fluid"][-1], "final_n_ghost": s["n_ghost"][-1],
                        "final_ke": s["ke"][-1], "max_u": max(s["u_max"]),
                        "max_p": max(s["p_max"]), "max_Cu": max(s["Cu"])})
        if "front" in self.wanted and s.get("front_Z"):
            out["final_front_Z"] = s["front_Z"][-1]
            out["front_L"] = self.front_L
            out["front_Zmax"] = self.front_Zmax
        if "hydrostatic" in self.wanted:
            out["hydrostatic"] = self.hydrostatic_profile()
        if self.meas.gauges or self.meas.colh or self.meas.sensors:
            out["measurements"] = self.meas.describe()
        return out

    def hydrostatic_profile(self) -> dict:
        """Time- and layer-averaged fluid pressure against depth below the surface."""
        if not self.hydro_sum:
            return {}
        layers = sorted(self.hydro_sum)
        z = [self.hydro_sum[k][1] / self.hydro_sum[k][2] for k in layers]
        p = [self.hydro_sum[k][0] / self.hydro_sum[k][2] for k in layers]
        return {"z": z, "p": p, "samples": self.hydro_n}
