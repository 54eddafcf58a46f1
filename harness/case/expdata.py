"""The one loader of experimental reference data (cases/data/*.csv, the long series gzipped).

Each file keeps its '#' citation header (the original publication and the
public source of the numbers); `load(name)` returns the header, the columns
and the data set's scaling: which quantity it is (front, column height at the
back wall, gauge/sensor time series), how lengths and times are made
dimensionless, and which column geometry it belongs to (aspect ratio n^2 =
height / width of the collapsing column). A case names the data sets it is
scored against (observables.*.reference); `harness.studies.references` refuses a case
whose geometry does not match the data set it names.

Martin & Moyce (1952) notation: a = initial column width, n^2 a = its height,
Z = z / a (front), T = n t sqrt(g / a) (front time), tau = t sqrt(g / a)
(height time, NOT multiplied by n), H = eta / (n^2 a) (residual height at the
back wall). For n^2 = 2, T = t sqrt(2 g / a); for n^2 = 1, T = t sqrt(g / a).
"""

from __future__ import annotations

import csv
import gzip
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emps_bench.harness.case.case import cases_dir

# name -> file, what it measures and how it is scaled. `time_factor` k: the data set's
# time is t sqrt(k g / a) (a = column width); `sources`: the transcriptions scored (the
# others are kept in the file and drawn, not scored).
SPECS: dict = {
    "martin_moyce_1952_n2eq2": {
        "file": "martin_moyce_1952_n2eq2_front_table.csv", "kind": "front", "aspect_ratio": 2.0,
        "x": "Z", "t": "T", "time_factor": 2.0, "sources": ("ocellaris",),
        "scaling": "Z = z / a against T = t sqrt(2 g / a) (n = sqrt 2); a = column width",
        "label": "Martin & Moyce 1952, n²=2, front",
    },
    "martin_moyce_1952_n2eq1": {
        "file": "martin_moyce_1952_n2eq1_front.csv", "kind": "front", "aspect_ratio": 1.0,
        "x": "Z", "t": "T", "time_factor": 1.0, "sources": ("jax-sph",),
        "scaling": "Z = z / a against T = t sqrt(g / a) (n = 1); a = column width = height",
        "label": "Martin & Moyce 1952, n²=1 (square), front",
    },
    "martin_moyce_1952_n2eq2_height": {
        "file": "martin_moyce_1952_n2eq2_height_table.csv", "kind": "column_height",
        "aspect_ratio": 2.0, "x": "H", "t": "tau", "time_factor": 1.0, "sources": None,
        "scaling": "H = eta / (n^2 a) against tau = t sqrt(g / a); eta = height at the back wall",
        "label": "Martin & Moyce 1952, n²=2, residual height",
    },
    "martin_moyce_1952_n2eq1_height": {
        "file": "martin_moyce_1952_n2eq1_height.csv", "kind": "column_height",
        "aspect_ratio": 1.0, "x": "H", "t": "tau", "time_factor": 1.0, "sources": ("jax-sph",),
        "scaling": "H = eta / a against tau = t sqrt(g / a); eta = height at the back wall",
        "label": "Martin & Moyce 1952, n²=1 (square), residual height",
    },
    "marin_kleefsman_2005": {
        "file": "marin_kleefsman_2005_water_height_H2_H4.csv.gz", "kind": "timeseries",
        "t": "t_s", "scaling": "SI: t [s], heights [m]", "geometry": "marin",
        "label": "MARIN (Kleefsman et al. 2005), H2/H4",
    },
    "marin_spheric2": {
        "file": "marin_spheric2_experiment_timeseries.csv.gz", "kind": "timeseries",
        "t": "t_s", "geometry": "marin", "positions": "marin_spheric2_positions",
        "scaling": "SI: t [s], heights H1-H4 [m] above the floor, pressures P1-P8 [Pa] "
                   "(zeroed before release)",
        "label": "MARIN / SPHERIC Test 2 (Kleefsman et al. 2005)",
    },
    "marin_spheric2_positions": {
        "file": "marin_spheric2_probe_positions.csv", "kind": "positions",
        "scaling": "SI: coordinates [m] in the tank frame (x from the wall opposite the "
                   "reservoir, y across, z up from the floor)",
        "label": "MARIN / SPHERIC Test 2 probe and sensor positions",
    },
}

# The MARIN geometry the time series belong to (positions file header), in metres.
MARIN_GEOMETRY = {"tank_inner": (3.22, 1.0), "column_min": (1.992, 0.0, 0.0),
                  "column_max": (3.22, 1.0, 0.55), "box_min": (0.6635, 0.295, 0.0),
                  "box_max": (0.8245, 0.698, 0.161)}

DATASETS = {k: v["file"] for k, v in SPECS.items()}
# kept for callers that ask which transcription is scored
PRIMARY_SOURCE = {k: v["sources"][0] for k, v in SPECS.items() if v.get("sources")}


@dataclass
class Dataset:
    name: str
    path: Path
    header: list
    columns: dict
    spec: dict = field(default_factory=dict)
    all_columns: dict = field(default_factory=dict)   # every row, all transcriptions

    @property
    def citation(self) -> str:
        return "\n".join(self.header)

    @property
    def kind(self) -> str:
        return self.spec.get("kind", "")

    @property
    def scaling(self) -> str:
        return self.spec.get("scaling", "")

    @property
    def aspect_ratio(self):
        return self.spec.get("aspect_ratio")

    @property
    def time_factor(self) -> float:
        return float(self.spec.get("time_factor", 1.0))

    @property
    def label(self) -> str:
        return self.spec.get("label", self.name)

    def time_scale(self, g: float, a: float) -> float:
        """Multiply a time in s by this to get the data set's dimensionless time."""
        return math.sqrt(self.time_factor * g / a)


def _read(path: Path) -> tuple[list, dict]:
    header, body = [], []
    opener = gzip.open if path.suffix == ".gz" else open     # the large series, compressed
    with opener(path, "rt") as f:
        for ln in f:
            if ln.startswith("#"):
                header.append(ln[1:].strip())
            elif ln.strip():
                body.append(ln)
    reader = csv.DictReader(body)
    rows = list(reader)
    cols = {}
    for key in reader.fieldnames or []:
        vals = [r[key] for r in rows]
        try:
            cols[key] = np.array([float(v) if v != "" else math.nan for v in vals])
        except ValueError:
            cols[key] = np.array(vals)
    return header, cols


_CACHE: dict = {}


def load(name: str) -> Dataset:
    if name not in SPECS:
        raise KeyError(f"unknown dataset '{name}'; allowed: {', '.join(SPECS)}")
    spec = SPECS[name]
    path = cases_dir() / "data" / spec["file"]
    key = (str(path), path.stat().st_mtime if path.exists() else 0)
    if key not in _CACHE:
        _CACHE[key] = _read(path)
    header, cols = _CACHE[key]
    all_cols = dict(cols)
    src = spec.get("sources")
    if src and "source" in cols:
        keep = np.isin(cols["source"], list(src))
        cols = {k: v[keep] for k, v in cols.items()}
    return Dataset(name=name, path=path, header=header, columns=cols, spec=spec,
                   all_columns=all_cols)


def positions(name: str = "marin_spheric2_positions") -> dict:
    """name -> {'kind', 'x', 'y', 'z'} of the probe / sensor positions file."""
    ds = load(name)
    c = ds.columns
    return {str(n): {"kind": str(k), "x": float(x), "y": float(y), "z": float(z)}
            for n, k, x, y, z in zip(c["name"], c["kind"], c["x_m"], c["y_m"], c["z_m"])}


def series_column(ds: Dataset, name: str) -> str:
    """The column of a MARIN time series for a gauge (H1..H4) or sensor (P1..P8) name."""
    for col in ds.columns:
        if col == name or col.startswith(f"{name}_"):
            return col
    raise KeyError(f"{ds.name}: no column for '{name}'; columns: {', '.join(ds.columns)}")
