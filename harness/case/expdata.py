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

from emps_bench.harness.case import datafile
from emps_bench.harness.case.datafile import KIND_OBSERVABLE, DatasetError  # noqa: F401 (callers catch it)
from emps_bench.harness.core.paths import cases_dir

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

# which observables of a case may name each built-in data set
BUILTIN_OBSERVABLES = {
    "martin_moyce_1952_n2eq2": ("front",), "martin_moyce_1952_n2eq1": ("front",),
    "martin_moyce_1952_n2eq2_height": ("column_height",),
    "martin_moyce_1952_n2eq1_height": ("column_height",),
    "marin_spheric2": ("gauges", "sensors"), "marin_kleefsman_2005": ("gauges", "sensors", "probes"),
}
FILE_SUFFIXES = (".csv", ".csv.gz")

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

    # --- a data set from a file with its own header (datafile.py) --------------------
    @property
    def from_file(self) -> bool:
        return bool(self.spec.get("from_file"))

    @property
    def time_column(self) -> str:
        return self.spec.get("t", "")

    @property
    def value_columns(self) -> list:
        return list(self.spec.get("values") or [])

    def column_def(self, col: str) -> dict:
        return (self.spec.get("columns") or {}).get(col, {})

    def scale_lengths(self, blocks: dict) -> dict:
        """scale name -> metres; blocks: fluid block name -> {'width', 'height'} in m (the
        lattice's extent of the block)."""
        out = {}
        for name, sc in (self.spec.get("scales") or {}).items():
            if "m" in sc:
                out[name] = float(sc["m"])
            else:
                b = blocks.get(sc["block"])
                if b is None:
                    raise DatasetError(f"data set {self.path}: scale {name} = {sc['text']}: the case "
                                       f"has no fluid block '{sc['block']}'; allowed: "
                                       f"{', '.join(blocks) or 'none'}")
                out[name] = float(b[sc["dim"]])
        return out

    def to_data_time(self, t_s, g: float, scales: dict) -> np.ndarray:
        """Simulated times [s] in the data set's time unit or scaling."""
        d = self.column_def(self.time_column)
        t = np.asarray(t_s, float)
        if "factor" in d:
            return t / d["factor"]
        return t * math.sqrt(d["k"] * g / scales[d["scale"]])

    def to_seconds(self, T, g: float, scales: dict) -> np.ndarray:
        d = self.column_def(self.time_column)
        T = np.asarray(T, float)
        if "factor" in d:
            return T * d["factor"]
        return T / math.sqrt(d["k"] * g / scales[d["scale"]])

    def to_data_value(self, col: str, v_si, rho: float, g: float, scales: dict) -> np.ndarray:
        """Simulated values in SI (m or Pa) in the unit or scaling of column `col`."""
        d = self.column_def(col)
        v = np.asarray(v_si, float)
        if "factor" in d:
            return v / d["factor"]
        S = scales[d["scale"]]
        return v / (rho * g * S) if d["quantity"] == "pressure" else v / S

    def unit_text(self, col: str) -> str:
        d = self.column_def(col)
        return d.get("unit") or d.get("text", "")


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


def is_file_reference(ref: str) -> bool:
    """A reference that names a file (relative to the case file) rather than a built-in."""
    return isinstance(ref, str) and ref.endswith(FILE_SUFFIXES)


def resolve_path(ref: str, case_path: str | None) -> Path:
    p = Path(ref)
    if p.is_absolute():
        return p
    base = Path(case_path).parent if case_path and case_path != "<memory>" else Path.cwd()
    return base / p


def load_file(path: Path) -> Dataset:
    """A data set from a file with its own header block (harness/case/datafile.py)."""
    path = Path(path)
    key = ("file", str(path.resolve()), path.stat().st_mtime if path.exists() else 0)
    if key in _CACHE:
        return _CACHE[key]
    text = datafile.read_text(path)
    header, body, _ = datafile.split(path, text)
    names = [c.strip() for c in next(csv.reader([body[0][1]]))]
    meta = datafile.parse_header(path, header, names)
    text_cols = [c for c in names if meta["columns"][c]["quantity"] == "text"]
    cols = datafile.columns(path, body, text_cols)
    if len(body) < 3:
        raise DatasetError(f"data set {path}: {len(body) - 1} data rows; allowed: at least 2")
    datafile.check_time(path, cols[meta["time"]], meta["time"], body)
    parts = [meta["columns"][c].get("text", "") for c in [meta["time"]] + meta["values"]]
    parts += [f"{k} = {v['text']}" for k, v in meta["scales"].items()]
    spec = {"file": str(path), "kind": meta["kind"], "t": meta["time"], "values": meta["values"],
            "columns": meta["columns"], "scales": meta["scales"], "from_file": True,
            "scaling": "; ".join(p for p in parts if p),
            "label": meta.get("label") or meta["citation"][0][:80],
            "citation": meta["citation"], "uncertainty": meta.get("uncertainty", "")}
    ds = Dataset(name=path.name, path=path, header=meta["free"], columns=cols, spec=spec,
                 all_columns=dict(cols))
    _CACHE[key] = ds
    return ds


def load_reference(ref: str, case_path: str | None) -> Dataset:
    """A case's reference: a built-in name, or a file relative to the case file."""
    if is_file_reference(ref):
        return load_file(resolve_path(ref, case_path))
    return load(ref)


def load(name: str) -> Dataset:
    if is_file_reference(name):
        return load_file(Path(name))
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


# --------------------------------------------------------------------------- the semantic pass
def _refs_of(data: dict) -> list:
    """(field, observable, reference, data column or None) for every reference of a case."""
    obs = data.get("observables") or {}
    out = []
    if "front" in obs:
        out.append(("observables.front.reference", "front", obs["front"].get("reference", "none"), None))
    if obs.get("column_height"):
        out.append(("observables.column_height.reference", "column_height",
                    obs["column_height"].get("reference", "none"), None))
    for kind in ("gauges", "sensors"):
        for i, g in enumerate(obs.get(kind) or []):
            out.append((f"observables.{kind}.{i}.reference", kind, g.get("reference", "none"),
                        g.get("column") or g["name"]))
    if "probe_reference" in obs:
        out.append(("observables.probe_reference", "probes", obs["probe_reference"], None))
    return out


def check_case_references(data: dict, case_path: str | None) -> None:
    """Every reference of a case names a data set that exists and fits its observable: a
    built-in allowed there, or a readable, well-formed file of the matching kind with the
    named column, scales the case can give, and a time range that overlaps the run's.
    Raises DatasetError naming the field (and the file and line)."""
    blocks = {b["name"]: {"width": b["max"][0] - b["min"][0], "height": b["max"][-1] - b["min"][-1]}
              for b in data["geometry"]["fluid"]}
    g = math.sqrt(sum(x * x for x in data["physics"]["gravity"]))
    end = float(data["run"]["end_time"])
    for field_, obs, ref, col in _refs_of(data):
        if ref == "none":
            continue
        if not is_file_reference(ref):
            allowed = [k for k, v in BUILTIN_OBSERVABLES.items() if obs in v]
            if ref not in allowed:
                raise DatasetError(f"{field_} = {ref!r}: allowed: {', '.join(allowed + ['none'])}, "
                                   "or a path to a .csv / .csv.gz data set relative to the case file")
            continue
        if obs == "probes":
            raise DatasetError(f"{field_} = {ref!r}: the legacy probes are scored against "
                               "marin_kleefsman_2005 only; allowed: gauges with a reference file")
        try:
            ds = load_file(resolve_path(ref, case_path))
        except DatasetError as exc:
            raise DatasetError(f"{field_} = {ref!r}: {exc}") from None
        want = [k for k, v in KIND_OBSERVABLE.items() if v == obs]
        if ds.kind not in want:
            raise DatasetError(f"{field_} = {ref!r}: data set {ds.path} is of kind '{ds.kind}' "
                               f"(header line '# kind:'); {obs} need a data set of kind {want[0]}")
        if col is not None and col not in ds.value_columns:
            raise DatasetError(f"{field_} = {ref!r}: data set {ds.path} has no value column "
                               f"'{col}' (the {obs[:-1]}'s column, default its name); columns: "
                               f"{', '.join(ds.value_columns)}")
        if col is None and len(ds.value_columns) != 1:
            raise DatasetError(f"{field_} = {ref!r}: data set {ds.path} has {len(ds.value_columns)} "
                               f"value columns ({', '.join(ds.value_columns)}); a {ds.kind} data "
                               "set has one")
        try:
            scales = ds.scale_lengths(blocks)
        except DatasetError as exc:
            raise DatasetError(f"{field_} = {ref!r}: {exc}") from None
        t = ds.to_seconds(ds.columns[ds.time_column], g, scales)
        inside = int(((t >= 0) & (t <= end + 1e-12)).sum())
        if inside < 2:
            raise DatasetError(
                f"{field_} = {ref!r}: data set {ds.path} spans t = {float(np.min(t)):.4g} to "
                f"{float(np.max(t)):.4g} s (column {ds.time_column}: {ds.unit_text(ds.time_column)}); "
                f"the run covers 0 to {end:g} s (run.end_time) and {inside} data point(s) fall "
                "inside; allowed: at least 2 (the time windows must overlap)")
