"""Experiment-like measurements on a particle state: water-height gauges, the
residual column height at the back wall, and wall pressure sensors. Computed
by the harness from a State (the same for every implementation), defined as
the experiments and peer particle codes define them.

Frame: horizontal coordinates are those of the case's geometry (the lattice
frame: the tank's inner wall faces lie half a spacing outside the outermost
inner sites, e.g. at x = -l0/2); heights are measured from the floor's inner
face z_floor = -l0/2 (spec section 3), never from the first particle row.

Kernel: the interpolation kernel is the Wendland C2 kernel (Wendland 1995) with
smoothing length h = 1.3 l0 (support R = 2h = 2.6 l0 by default,
`observables.measurement.kernel_support`), normalised in the continuum, with
particle volume l0^d; on a full lattice sum_j l0^d W(x - x_j) = 1 to within
about 1 %. (The EMPS weight re/r - 1 is singular at r = 0 and is not used for
interpolation at arbitrary points.)

Gauge (vertical line at a horizontal position): the fluid fraction
phi(z) = sum_j l0^d W(|x - x_j|) over the fluid particles and the floor's wall
particles (those below the floor face; they fill the half-space under the
water so that phi is continuous from the floor up; side-wall and obstacle
particles do not count, so a gauge should stand at least R from them; one
closer is computed and flagged in the record's warnings). The
water height is the first height above the floor face, scanning upwards, where
phi falls below one half (linear interpolation between samples l0/4 apart).
A half-space of particles gives phi = 1/2 exactly at its face, so a still
layer reads its depth; a single droplet gives phi <= W(0) l0^d (0.33 in 2D,
0.19 in 3D) < 1/2 and a splash above the first crossing is never reached, so
splash does not count. `method = "highest_particle"` keeps the older
definition (highest fluid particle within 1.5 l0 horizontally, + l0/2, now
floor-referenced) as an option.

Column height at the back wall: the same gauge on the vertical line on the back
wall's inner face, with the fluid and floor particles mirrored across that face
(the standard mirror treatment of a plane wall), so the support is complete on
the face itself.

Pressure sensor (a point on a wall or obstacle face with a unit normal into
the fluid): the point is first snapped along its normal onto the model's wall
face (outermost wall particle along the normal + l0/2; the lattice face may
differ from the nominal one by up to l0/2); its pressure is the Shepard
(kernel-weighted) average sum_j W_j p_j / sum_j W_j over the particles the
sensor's `source` names within R of that face point: "fluid" (the default), "fluid_and_walls"
(or include_walls = true), or "wall_face" (the wall particles of the face layer, the layer
within l0 behind the face: their pressure is the one the scheme's pressure gradient applies
between wall and fluid, so it is the scheme's wall load); 0 when no fluid is within R (a dry
sensor). A sensor of another source is also read on the wall face, recorded beside it as
sensor_<name>_wall (a diagnostic; the scores use the sensor's own source). Sampled every `sample_every` steps
when the run asks for it (`emps validate` does; a benchmark run samples at its
outputs only, so its timing is not disturbed, and records that in
`sampled_every_steps`); the record keeps the value at each output step (raw)
and a centred moving average over `filter_window` seconds of the samples
(filtered).
"""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np

from emps_bench.harness.case.case import Case
from emps_bench.impls.base import FLUID, WALL, State

MEAS_DEFAULTS = {"sample_every": 1, "filter_window": 0.01, "kernel_support": 2.6,
                 "sample_in_runs": False}


def sampling_of_runs(case: Case):
    """How `emps run` and `emps bench` sample the case's pressure sensors: "pass" (every
    `sample_every` steps, in an untimed measurement pass before the timed repeats) where the
    case asks (observables.measurement.sample_in_runs) and has sensors, else False (at the
    outputs only). `emps validate` always samples at the case's rate."""
    has_sensors = bool((case.data.get("observables") or {}).get("sensors"))
    return "pass" if has_sensors and measurement_config(case)["sample_in_runs"] else False


def measurement_config(case: Case) -> dict:
    obs = case.data.get("observables", {})
    m = dict(MEAS_DEFAULTS)
    m.update(obs.get("measurement") or {})
    return m


def measurement_hash(data: dict) -> str:
    """Hash of the measurement definitions (gauges, sensors, column height, sampling):
    they change what is recorded, never the flow, so they are not in the case hash; a
    record keeps this hash and a series is used only while it matches the case's."""
    from emps_bench.harness.case.schema import MEASUREMENT_KEYS
    obs = data.get("observables", {})
    d = {k: obs.get(k) for k in MEASUREMENT_KEYS if obs.get(k) is not None}
    d["spacing"] = data.get("geometry", {}).get("spacing")
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --- kernel -------------------------------------------------------------------
def wendland(r: np.ndarray, h: float, dim: int) -> np.ndarray:
    """Wendland C2 kernel, support 2h, normalised in dim dimensions."""
    q = r / h
    a = 7.0 / (4.0 * math.pi * h * h) if dim == 2 else 21.0 / (16.0 * math.pi * h ** 3)
    w = np.where(q < 2.0, (1.0 - 0.5 * q) ** 4 * (2.0 * q + 1.0), 0.0)
    return a * w


# --- gauges -------------------------------------------------------------------
def fluid_fraction_profile(pos: np.ndarray, at: list, l0: float, dim: int, support: float,
                           z_floor: float, z_top: float, dz: float | None = None):
    """phi(z) on the vertical line at horizontal position `at` from the particle
    positions `pos` (already the set that counts). Returns (z, phi)."""
    h = support * l0 / 2.0
    R = 2.0 * h
    dz = dz or l0 / 4.0
    nz = max(2, int(math.ceil((z_top - z_floor) / dz)) + 1)
    z = z_floor + dz * np.arange(nz)
    if len(pos) == 0:
        return z, np.zeros(nz)
    d2h = np.zeros(len(pos))
    for a, c in enumerate(at):
        d2h += (pos[:, a] - c) ** 2
    near = d2h < R * R
    p, d2h = pos[near], d2h[near]
    if len(p) == 0:
        return z, np.zeros(nz)
    vol = l0 ** dim
    phi = np.zeros(nz)
    pz = p[:, -1]
    # chunk over z to bound memory
    for k0 in range(0, nz, 256):
        zz = z[k0:k0 + 256, None]
        r = np.sqrt(d2h[None, :] + (zz - pz[None, :]) ** 2)
        phi[k0:k0 + 256] = vol * wendland(r, h, dim).sum(axis=1)
    return z, phi


def surface_crossing(z: np.ndarray, phi: np.ndarray, level: float = 0.5) -> float:
    """First z, scanning up, where phi falls below `level` (linear interpolation)."""
    below = np.nonzero(phi < level)[0]
    if len(below) == 0:
        return float(z[-1])
    k = int(below[0])
    if k == 0:
        return float(z[0])
    z0, z1, f0, f1 = z[k - 1], z[k], phi[k - 1], phi[k]
    return float(z0 + (f0 - level) / (f0 - f1) * (z1 - z0)) if f0 != f1 else float(z0)


class Measurer:
    """Gauges, column height and pressure sensors of one case (see module doc)."""

    def __init__(self, case: Case, scene, l0: float, dim: int):
        obs = case.data.get("observables", {})
        self.l0, self.dim = l0, dim
        self.cfg = measurement_config(case)
        self.support = float(self.cfg["kernel_support"])
        self.R = self.support * l0
        o = float(getattr(scene, "origin", 0.0))     # l0/2 on the cell-centred lattice
        self.z_floor = -l0 / 2.0 + o
        self.z_top = lattice_top(case, l0) + o
        self.gauges = list(obs.get("gauges") or [])
        self.sensors = list(obs.get("sensors") or [])
        self.colh = obs.get("column_height")
        self.sample_every = int(self.cfg["sample_every"]) if self.sensors else 0
        self.window = float(self.cfg["filter_window"])
        self.hash = measurement_hash(case.data)
        self.dt = float(case.data["run"]["dt"])
        n_inner = scene.counts["lattice"]["inner"]
        # inner faces of the side walls, per horizontal axis
        self.faces = [(-l0 / 2.0 + o, (n - 1) * l0 + l0 / 2.0 + o) for n in n_inner]
        self.obstacles = [ob for ob in case.data["geometry"].get("obstacles", [])]
        self.warnings: list = []
        for g in self.gauges:
            self._check_clear(g, "observables.gauges")
        if self.colh:
            blk = scene.blocks[self.colh["fluid_block"]]
            self.colh_x = blk["x_index"][0] * l0 - l0 / 2.0 + o
            # the line on the back wall face; in 3D at the middle of the tank's width
            self.colh_at = [self.colh_x] + [0.5 * (lo + hi) for lo, hi in self.faces[1:]]
            self.colh_a, self.colh_h = float(blk["width"]), float(blk["height"])
        self.sensor_pts: list = [None] * len(self.sensors)
        self.samples_t: list = []
        self.samples: dict = {s["name"]: [] for s in self.sensors}

    def _check_clear(self, g: dict, where: str) -> None:
        if g.get("method", "fluid_fraction") != "fluid_fraction":
            return
        for a, c in enumerate(g["at"]):
            lo, hi = self.faces[a]
            if min(c - lo, hi - c) < self.R:
                self.warnings.append(
                    f"{where} '{g['name']}': at {g['at']} m lies within the gauge kernel support "
                    f"({self.R:.4g} m = {self.support} l0) of a side wall: its fluid fraction misses "
                    "the wall's side and reads low")
        for ob in self.obstacles:
            d2 = 0.0
            for a, c in enumerate(g["at"]):
                lo, hi = ob["min"][a] - self.l0 / 2, ob["max"][a] + self.l0 / 2
                d = max(lo - c, 0.0, c - hi)
                d2 += d * d
            if math.sqrt(d2) < self.R:
                self.warnings.append(
                    f"{where} '{g['name']}': at {g['at']} m lies within the gauge kernel support "
                    f"({self.R:.4g} m) of obstacle '{ob['name']}': it reads low near the obstacle")

    # --- gauges ---------------------------------------------------------------
    def _counting(self, state: State) -> np.ndarray:
        """Fluid particles and the floor's wall particles (below the floor face)."""
        z = state.pos[:, -1]
        m = (state.types == FLUID) | ((state.types == WALL) & (z < self.z_floor))
        return state.pos[m]

    def gauge(self, state: State, g: dict, pos_count: np.ndarray | None = None) -> float:
        if g.get("method", "fluid_fraction") == "highest_particle":
            fluid = state.types == FLUID
            d2 = np.zeros(len(state.types))
            for a, c in enumerate(g["at"]):
                d2 += (state.pos[:, a] - c) ** 2
            m = fluid & (d2 <= (1.5 * self.l0) ** 2)
            if not m.any():
                return 0.0
            return float(state.pos[m, -1].max() + self.l0 / 2 - self.z_floor)
        pos = self._counting(state) if pos_count is None else pos_count
        z, phi = fluid_fraction_profile(pos, g["at"], self.l0, self.dim, self.support,
                                        self.z_floor, self.z_top)
        return max(0.0, surface_crossing(z, phi) - self.z_floor)

    def column_height(self, state: State, pos_count: np.ndarray | None = None) -> float:
        pos = self._counting(state) if pos_count is None else pos_count
        near = np.abs(pos[:, 0] - self.colh_x) < self.R
        p = pos[near]
        mir = p.copy()
        mir[:, 0] = 2.0 * self.colh_x - mir[:, 0]
        allp = np.concatenate([p, mir])
        z, phi = fluid_fraction_profile(allp, self.colh_at, self.l0, self.dim, self.support,
                                        self.z_floor, self.z_top)
        return max(0.0, surface_crossing(z, phi) - self.z_floor)

    # --- sensors --------------------------------------------------------------
    def _snap(self, state: State, k: int) -> np.ndarray:
        """The sensor point moved along its normal onto the model's wall face."""
        s = self.sensors[k]
        n = np.asarray(s["normal"], float)
        n = n / np.linalg.norm(n)
        x = np.asarray(s["at"], float).copy()
        x[-1] += self.z_floor            # heights are given above the floor face
        wall = state.types == WALL
        rel = state.pos[wall] - x
        along = rel @ n
        perp = np.linalg.norm(rel - along[:, None] * n[None, :], axis=1)
        m = (perp < 0.75 * self.l0) & (np.abs(along) < 3.0 * self.l0)
        if not m.any():
            self.warnings.append(f"observables.sensors '{s['name']}': no wall particle within 3 l0 of "
                                 f"{s['at']} along the normal {s['normal']} (a sensor sits on a wall or "
                                 "obstacle face): not measured (NaN)")
            return np.full(len(x), np.nan)
        return x + (float(along[m].max()) + self.l0 / 2.0) * n

    def sensor(self, state: State, k: int, near: tuple | None = None) -> float:
        """Sensor k's pressure; `near` = (positions, types, pressures) of a subset of the
        particles that holds every particle within R of the sensor (sample() passes the
        particles near any sensor, found in one pass), else all particles are searched."""
        if self.sensor_pts[k] is None:
            self.sensor_pts[k] = self._snap(state, k)
        x = self.sensor_pts[k]
        if not np.all(np.isfinite(x)):
            return float("nan")
        s = self.sensors[k]
        return self._read(x, s, sensor_source(s), near if near is not None else
                          (state.pos, state.types, state.prs))

    def _read(self, x: np.ndarray, s: dict, source: str, near: tuple) -> float:
        """The Shepard kernel average at the face point x over the particles `source` names:
        "fluid", "fluid_and_walls", or "wall_face" (the wall particles of the face layer, the
        layer within l0 behind the face: the pressure the scheme's gradient applies to the
        wall); 0 while no fluid particle is within R (a dry sensor)."""
        pos, types, prs = near
        d2 = np.zeros(len(types))
        for a in range(self.dim):
            d2 += (pos[:, a] - x[a]) ** 2
        inside = d2 < self.R * self.R
        if not (inside & (types == FLUID)).any():
            return 0.0
        if source == "fluid":
            m = types == FLUID
        elif source == "fluid_and_walls":
            m = (types == FLUID) | (types == WALL)
        else:
            n = np.asarray(s["normal"], float)
            along = (pos - x) @ (n / np.linalg.norm(n))
            m = (types == WALL) & (along > -self.l0) & (along < 0.0)
        m = m & inside
        if not m.any():
            return 0.0
        w = wendland(np.sqrt(d2[m]), self.R / 2.0, self.dim)
        sw = float(w.sum())
        return float((w * prs[m]).sum() / sw) if sw > 0 else 0.0

    def sensor_wall(self, state: State, k: int, near: tuple | None = None) -> float:
        """Sensor k read on the wall-face particles (source "wall_face"), whatever its source."""
        if self.sensor_pts[k] is None:
            self.sensor_pts[k] = self._snap(state, k)
        x = self.sensor_pts[k]
        if not np.all(np.isfinite(x)):
            return float("nan")
        return self._read(x, self.sensors[k], "wall_face", near if near is not None else
                          (state.pos, state.types, state.prs))

    def _near_sensors(self, state: State):
        """The particles within R of any sensor point's bounding box, in one pass over the
        state (the sensors of a case sit close together: one pass instead of one per sensor)."""
        for k in range(len(self.sensors)):
            if self.sensor_pts[k] is None:
                self.sensor_pts[k] = self._snap(state, k)
        pts = [p for p in self.sensor_pts if p is not None and np.all(np.isfinite(p))]
        if not pts:
            return None
        pts = np.asarray(pts, float)
        lo, hi = pts.min(axis=0) - self.R, pts.max(axis=0) + self.R
        m = np.ones(len(state.types), bool)
        for a in range(self.dim):
            c = state.pos[:, a]
            m &= (c > lo[a]) & (c < hi[a])
        idx = np.nonzero(m)[0]
        return state.pos[idx], state.types[idx], state.prs[idx]

    def sample(self, t: float, state: State) -> dict:
        vals = {}
        if self.sensors:
            self.samples_t.append(t)
            near = self._near_sensors(state)
            for k, s in enumerate(self.sensors):
                v = self.sensor(state, k, near) if near is not None else self.sensor(state, k)
                self.samples[s["name"]].append(v)
                vals[s["name"]] = v
                if sensor_source(s) != "wall_face":      # the wall-face read beside it
                    w = self.sensor_wall(state, k, near) if near is not None else self.sensor_wall(state, k)
                    self.samples.setdefault(s["name"] + WALL_SUFFIX, []).append(w)
                    vals[s["name"] + WALL_SUFFIX] = w
        return vals

    def last_sample(self) -> dict:
        """The values of the latest sample (as sample() returned them)."""
        return {k: v[-1] for k, v in self.samples.items() if v}

    def sampled_every(self):
        """Steps between the sensor samples actually taken (the runner samples between
        outputs only when asked, as `emps validate` does; otherwise at the outputs)."""
        if not self.sensors or len(self.samples_t) < 2:
            return None
        d = np.diff(np.asarray(self.samples_t, float))
        return int(round(float(np.median(d)) / self.dt)) if self.dt else None

    def moving_average(self, t_out: list) -> dict:
        """Centred moving average over `filter_window` s of the samples, at the output times."""
        ts = np.asarray(self.samples_t, float)
        out = {}
        for name, v in self.samples.items():
            if len(v) != len(ts):
                continue
            out[name] = centred_moving_average(ts, np.asarray(v, float), np.asarray(t_out, float),
                                               self.window)
        return out

    def describe(self) -> dict:
        out = {"hash": self.hash, "kernel": f"Wendland C2, support {self.support} l0",
               "warnings": list(self.warnings), "sampled_every_steps": self.sampled_every(),
                "sample_every": self.sample_every, "filter_window_s": self.window,
                "sensor_points": {s["name"]: (None if p is None else [float(c) for c in p])
                                  for s, p in zip(self.sensors, self.sensor_pts)}}
        if self.colh:
            out["column"] = {"a": self.colh_a, "height": self.colh_h, "x_wall": self.colh_x}
        return out


WALL_SUFFIX = "_wall"      # series sensor_<name>_wall: the sensor read on the wall-face particles
SOURCES = ("fluid", "fluid_and_walls", "wall_face")


def sensor_source(s: dict) -> str:
    """Which particles a sensor averages: its `source`, else "fluid_and_walls" for the older
    include_walls = true, else "fluid"."""
    return s.get("source") or ("fluid_and_walls" if s.get("include_walls", False) else "fluid")


def centred_moving_average(ts: np.ndarray, v: np.ndarray, t_at: np.ndarray, window: float) -> list:
    """Mean of the samples v(ts) with |ts - t| <= window / 2, at each t of t_at (a box filter;
    NaN where no sample falls in the window)."""
    if len(ts) == 0:
        return [float("nan")] * len(t_at)
    c = np.concatenate([[0.0], np.cumsum(v)])
    lo = np.searchsorted(ts, t_at - window / 2 - 1e-12, side="left")
    hi = np.searchsorted(ts, t_at + window / 2 + 1e-12, side="right")
    n = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(n > 0, (c[hi] - c[lo]) / np.maximum(n, 1), np.nan)
    return [float(x) for x in m]


def lattice_top(case: Case, l0: float) -> float:
    """Top of the scan for gauges: the side walls' top row + l0/2 (in index units: add the
    scene's origin for positions)."""
    from emps_bench.harness.case.scene import cell_centred, lattice_count
    k = lattice_count(case.data["geometry"]["wall_top"], l0) - (1 if cell_centred(case) else 0)
    return k * l0 + l0 / 2.0
