"""Case files: load, apply overrides, fill defaults, validate, hash.

A case is a TOML file in `cases/` with sections physics, geometry, run and
observables (see harness/case/schema.py for every field, unit and allowed value).
`load_case(name_or_path, overrides)` returns a fully resolved `Case`; a bad
case raises CaseError naming the field and what is allowed, before any
particle is generated.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

import jsonschema

from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core.nesting import nesting_depth
from emps_bench.harness.core.paths import InputError, read_bounded
from emps_bench.harness.core.paths import cases_dir, repo_root  # noqa: F401 (the case folder)
from emps_bench.harness.case.observer_checks import check_observables
from emps_bench.harness.case.schema import (
    CASE_SCHEMA,
    INT_MAX_STEPS,
    NAME_PATTERN,
    OPTION_LIMITS,
    PROBE_NAME_PATTERN,
    range_text,
)

# Defaults filled in before validation, so the hash covers the values used.
DEFAULTS: dict = {
    "physics": {
        "fluid_density": 1000.0,
        "wall_density": 1000.0,
        "kinematic_viscosity": 1.0e-6,
        "influence_radius": 2.1,
        "restitution": 0.2,
        "collision_distance": 0.9,
        "terms": {"viscosity": True, "gravity": True, "collision": True},
    },
    "geometry": {"wall_layers": 3, "top": "open", "obstacles": []},
    "run": {
        "output_every": 100,
        "precision": "f64",
        "stability": {"check_every": 100, "early_leak_time": 0.05,
                      "max_speed_over_c": 2.0, "ke_growth_factor": 10.0,
                      "max_ghost_fraction": 0.5},
    },
    "observables": {"record": [], "probes": []},
}

# Tolerance for lattice-site membership, in spacings (spec section 3).
SITE_TOL = 1e-9


class CaseError(BadInput):
    """A case (or an override) is invalid. The message names the field."""


def list_cases() -> list[str]:
    return sorted(p.stem for p in cases_dir().glob("*.toml"))


def user_case_dirs() -> list[Path]:
    """The folders of $EMPS_CASE_PATH (os.pathsep-separated; empty entries ignored)."""
    return [Path(p) for p in os.environ.get("EMPS_CASE_PATH", "").split(os.pathsep) if p.strip()]


def find_case_file(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    cand = cases_dir() / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    if re.fullmatch(NAME_PATTERN, name_or_path):
        # a user's case folders ($EMPS_CASE_PATH, os.pathsep-separated), then the example cases
        # (examples/*/NAME.toml): a record of such a case is current wherever its name resolves
        for d in user_case_dirs():
            cand = d / f"{name_or_path}.toml"
            if cand.is_file():
                return cand
        found = sorted((repo_root() / "examples").glob(f"*/{name_or_path}.toml"))
        if found:
            return found[0]
    raise CaseError(f"case: unknown case '{name_or_path}'; allowed: {', '.join(list_cases())} "
                    f"or a path to a .toml file")


def _merge_defaults(data: dict, defaults: dict) -> None:
    for k, v in defaults.items():
        if k not in data:
            data[k] = copy.deepcopy(v)
        elif isinstance(v, dict) and isinstance(data[k], dict):
            _merge_defaults(data[k], v)


def parse_override(text: str) -> tuple[str, Any]:
    """'run.dt=5e-4' -> ('run.dt', 0.0005). Values are parsed as TOML values
    (numbers, booleans, arrays, quoted strings); anything else is a string."""
    if "=" not in text:
        raise CaseError(f"--set: '{text}' is not of the form section.field=value")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key:
        raise CaseError(f"--set: '{text}' has no field name")
    if len(text) > 10_000:
        raise CaseError(f"--set {key[:60]}: the value is {len(text):,} characters long; allowed: "
                        "at most 10,000")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError, KeyError):
        value = raw
    return key, value


def apply_override(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        where = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise CaseError(f"--set {key}: '{where}' is not an index of a list of {len(node)}")
            node = node[int(part)]
        elif isinstance(node, dict):
            if part not in node:
                node[part] = {}
            node = node[part]
        else:
            raise CaseError(f"--set {key}: '{where}' is not a section")
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise CaseError(f"--set {key}: '{last}' is not an index of a list of {len(node)}")
        node[int(last)] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise CaseError(f"--set {key}: parent is not a section")


def _schema_error_message(err: jsonschema.ValidationError) -> str:
    path = ".".join(str(p) for p in err.absolute_path) or "(top level)"
    desc = err.schema.get("description") if isinstance(err.schema, dict) else None
    if err.validator == "additionalProperties":
        parent = path if path != "(top level)" else "top level"
        allowed = ", ".join(sorted(err.schema.get("properties", {})))
        return f"{err.message} in {parent}; allowed keys: {allowed}"
    if err.validator == "required":
        return f"{path}: {err.message}"
    text = err.message if len(err.message) <= 200 else err.message[:200] + "..."
    msg = f"{path}: {text}"
    if desc:
        msg += f" (allowed: {desc})"
    return msg


@dataclass
class Case:
    """A fully resolved, validated case. `data` is the resolved dict."""
    name: str
    path: str
    data: dict
    overrides: dict = field(default_factory=dict)

    # convenience accessors
    @property
    def dim(self) -> int:
        return int(self.data["physics"]["dimension"])

    @property
    def spacing(self) -> float:
        return float(self.data["geometry"]["spacing"])

    @property
    def dt(self) -> float:
        return float(self.data["run"]["dt"])

    @property
    def n_steps(self) -> int:
        """round(end_time / dt) steps (spec section 2)."""
        return int(round(self.data["run"]["end_time"] / self.data["run"]["dt"]))

    @property
    def output_every(self) -> int:
        return int(self.data["run"]["output_every"])

    @property
    def observables(self) -> list[str]:
        return list(self.data["observables"]["record"])

    @property
    def hash(self) -> str:
        return case_hash(self.data)

    def domain(self) -> tuple[list[float], list[float]]:
        d = self.data["geometry"]["domain"]
        l0 = self.spacing
        lo = [m - p * l0 for m, p in zip(d["min"], d.get("pad_min", [0.0] * self.dim))]
        hi = [m + p * l0 for m, p in zip(d["max"], d.get("pad_max", [0.0] * self.dim))]
        return lo, hi


def case_hash(data: dict) -> str:
    """Hash of the resolved case (everything that can change a result)."""
    from emps_bench.harness.case.schema import MEASUREMENT_KEYS
    d = copy.deepcopy(data)
    d.get("case", {}).pop("description", None)
    d.get("case", {}).pop("source", None)
    for k in MEASUREMENT_KEYS:   # measurement definitions: their own hash (harness.run.measure)
        d.get("observables", {}).pop(k, None)
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def schema_node(parts: list) -> dict | None:
    """The CASE_SCHEMA node of a field path (['geometry', 'fluid', 0, 'min', 1])."""
    node: Any = CASE_SCHEMA
    for part in parts:
        if not isinstance(node, dict):
            return None
        if node.get("type") == "array" or "items" in node:
            node = node.get("items")
        elif "properties" in node and str(part) in node["properties"]:
            node = node["properties"][str(part)]
        else:
            return None
    return node if isinstance(node, dict) else None


def _allowed(parts: list) -> str:
    node = schema_node(parts)
    desc = node.get("description") if node else None
    return desc or "a finite number"


def _check_finite(node: Any, parts: list) -> None:
    """Every number of the case is finite (NaN passes every JSON Schema bound)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _check_finite(v, parts + [k])
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _check_finite(v, parts + [i])
    elif isinstance(node, float) and not math.isfinite(node):
        path = ".".join(str(p) for p in parts)
        raise CaseError(f"{path} = {node}: not a finite number; allowed: {_allowed(parts)}")


def check_number(field: str, value: Any, lo: float, hi: float, integer: bool = False,
                 lo_excl: bool = False) -> Any:
    """A command-line (or any other) number: finite, of the right kind, in [lo, hi].
    Returns it (int for integer fields); raises CaseError naming the field, the value and
    the allowed range."""
    kind = "an integer" if integer else "a number"
    rng = range_text(lo, hi, lo_excl)
    if isinstance(value, str):
        text = value.strip()
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise CaseError(f"{field} = {value[:60]!r}: not {kind}; allowed: {kind} in {rng}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CaseError(f"{field} = {value!r}: not {kind}; allowed: {kind} in {rng}")
    if isinstance(value, float) and not math.isfinite(value):
        raise CaseError(f"{field} = {value}: not a finite number; allowed: {kind} in {rng}")
    if integer and isinstance(value, float):
        if value != int(value):
            raise CaseError(f"{field} = {value}: not {kind}; allowed: {kind} in {rng}")
        value = int(value)
    if value < lo or value > hi or (lo_excl and value == lo):
        raise CaseError(f"{field} = {value}: out of range; allowed: {kind} in {rng}")
    return value


def check_option(name: str, value: Any) -> Any:
    """A command-line number by its option name (schema.OPTION_LIMITS); None passes."""
    if value is None:
        return None
    lo, hi, integer = OPTION_LIMITS[name]
    return check_number(name, value, lo, hi, integer)


def option_type(name: str):
    """argparse type= for a bounded command-line number: a bad value is a usage error
    (exit 2) naming the option, the value and the range."""
    import argparse

    def parse(text: str):
        try:
            return check_option(name, text)
        except CaseError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = name.lstrip("-")
    return parse


def _full_match(path: str, value: str, pattern: str) -> None:
    if not re.fullmatch(pattern, value):
        raise CaseError(f"{path} = {value[:80]!r}: allowed: a full match of {pattern}")


INTEGER_FIELDS = (("schema_version",), ("physics", "dimension"), ("geometry", "wall_layers"),
                  ("run", "output_every"), ("run", "stability", "check_every"))


def _normalise_integers(data: dict) -> None:
    """2.0 for an integer field passes JSON Schema; it becomes 2 so that range(dim) works."""
    for parts in INTEGER_FIELDS:
        node: Any = data
        for p in parts[:-1]:
            node = node.get(p, {}) if isinstance(node, dict) else {}
        v = node.get(parts[-1]) if isinstance(node, dict) else None
        if isinstance(v, float) and v.is_integer():
            node[parts[-1]] = int(v)


def _check_names(data: dict) -> None:
    geo, obs = data["geometry"], data["observables"]
    _full_match("case.name", data["case"]["name"], NAME_PATTERN)
    for b, blk in enumerate(geo["fluid"]):
        _full_match(f"geometry.fluid.{b}.name", blk["name"], NAME_PATTERN)
    for o, ob in enumerate(geo["obstacles"]):
        _full_match(f"geometry.obstacles.{o}.name", ob["name"], NAME_PATTERN)
    for p, pr in enumerate(obs.get("probes", [])):
        _full_match(f"observables.probes.{p}.name", pr["name"], PROBE_NAME_PATTERN)
        if "reference_column" in pr:
            _full_match(f"observables.probes.{p}.reference_column", pr["reference_column"],
                        PROBE_NAME_PATTERN)
    if "front" in obs:
        _full_match("observables.front.fluid_block", obs["front"]["fluid_block"], NAME_PATTERN)


def _check_semantics(data: dict) -> None:
    ph, geo, run, obs = data["physics"], data["geometry"], data["run"], data["observables"]
    _check_names(data)
    dim = ph["dimension"]

    def need_len(path: str, vec: list, n: int, what: str) -> None:
        if len(vec) != n:
            raise CaseError(f"{path}: has {len(vec)} components; a {dim}D case needs {n} ({what})")

    need_len("physics.gravity", ph["gravity"], dim, "vertical last")
    need_len("geometry.tank_inner", geo["tank_inner"], dim - 1, "horizontal inner lengths")
    for t, v in enumerate(geo["tank_inner"]):
        if v <= 0:
            raise CaseError(f"geometry.tank_inner.{t} = {v}: must be > 0 m")
    for key in ("min", "max", "pad_min", "pad_max"):
        if key in geo["domain"]:
            need_len(f"geometry.domain.{key}", geo["domain"][key], dim, "one per dimension")
    l0 = geo["spacing"]
    tol = SITE_TOL * l0
    inner_hi = list(geo["tank_inner"]) + [geo["wall_top"]]
    for b, blk in enumerate(geo["fluid"]):
        need_len(f"geometry.fluid.{b}.min", blk["min"], dim, "one per dimension")
        need_len(f"geometry.fluid.{b}.max", blk["max"], dim, "one per dimension")
        for a in range(dim):
            lo, hi = blk["min"][a], blk["max"][a]
            if lo > hi:
                raise CaseError(f"geometry.fluid.{b}.min.{a} = {lo} > max.{a} = {hi}")
            if lo < -tol or hi > inner_hi[a] + tol:
                raise CaseError(
                    f"geometry.fluid.{b} ('{blk['name']}'): axis {a} range [{lo}, {hi}] m lies outside "
                    f"the tank's inner extent [0, {inner_hi[a]}] m (water outside the tank)")
    names = [b["name"] for b in geo["fluid"]]
    if len(set(names)) != len(names):
        raise CaseError(f"geometry.fluid: block names must be unique, got {names}")
    for o, ob in enumerate(geo["obstacles"]):
        need_len(f"geometry.obstacles.{o}.min", ob["min"], dim, "one per dimension")
        need_len(f"geometry.obstacles.{o}.max", ob["max"], dim, "one per dimension")
        for a in range(dim):
            lo, hi = ob["min"][a], ob["max"][a]
            if lo > hi:
                raise CaseError(f"geometry.obstacles.{o}.min.{a} = {lo} > max.{a} = {hi}; "
                                f"allowed: min <= max")
            if lo < -tol or hi > inner_hi[a] + tol:
                raise CaseError(
                    f"geometry.obstacles.{o} ('{ob['name']}'): axis {a} range [{lo}, {hi}] m lies "
                    f"outside the tank's inner extent [0, {inner_hi[a]}] m; allowed: inside the tank")
    dlo = [m - p * l0 for m, p in zip(geo["domain"]["min"], geo["domain"].get("pad_min", [0] * dim))]
    dhi = [m + p * l0 for m, p in zip(geo["domain"]["max"], geo["domain"].get("pad_max", [0] * dim))]
    for a in range(dim):
        if dlo[a] >= dhi[a]:
            raise CaseError(f"geometry.domain: axis {a} is empty ([{dlo[a]}, {dhi[a]}] m)")
    if run["end_time"] < run["dt"]:
        raise CaseError(f"run.end_time = {run['end_time']} s is shorter than run.dt = {run['dt']} s; "
                        f"allowed: end_time >= dt")
    steps = run["end_time"] / run["dt"]
    if steps > INT_MAX_STEPS:
        raise CaseError(f"run.end_time = {run['end_time']} s / run.dt = {run['dt']} s gives {steps:.3g} "
                        f"steps; allowed: at most {INT_MAX_STEPS:,} steps")
    if "front" in obs["record"]:
        if "front" not in obs:
            raise CaseError("observables.front: 'front' is recorded but [observables.front] is missing")
        if obs["front"]["fluid_block"] not in names:
            raise CaseError(f"observables.front.fluid_block = '{obs['front']['fluid_block']}': "
                            f"allowed: {names}")
    if "probes" in obs["record"] and not obs["probes"]:
        raise CaseError("observables.probes: 'probes' is recorded but no probe is defined")
    check_observables(data, names, need_len, CaseError)


def validate_data(data: dict) -> None:
    """The one validation of a case: every number finite, then the schema (types, ranges,
    names), then the semantic pass (lengths per dimension, water and obstacles inside the
    tank, non-empty domain, step count). Raises CaseError naming the field."""
    if not isinstance(data, dict):
        raise CaseError("invalid case: the top level must be a table")
    _check_finite(data, [])
    validator = jsonschema.Draft202012Validator(CASE_SCHEMA)
    errors = sorted(validator.iter_errors(data), key=lambda e: (len(e.absolute_path), str(e.absolute_path)))
    if errors:
        raise CaseError("invalid case: " + "; ".join(_schema_error_message(e) for e in errors[:5]))
    _normalise_integers(data)
    _check_semantics(data)


def check_references(data: dict, path: str | None) -> None:
    """The data sets a case names exist, parse, and fit their observables (harness.case.expdata)."""
    from emps_bench.harness.case import expdata
    try:
        expdata.check_case_references(data, path)
    except expdata.DatasetError as exc:
        raise CaseError(str(exc)) from None


def load_case(name_or_path: str, overrides: list[str] | dict | None = None) -> Case:
    path = find_case_file(name_or_path)
    try:
        raw = read_bounded(path, "case file", CASE_FILE_MAX_BYTES)
    except InputError as exc:
        raise CaseError(str(exc)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaseError(f"{path}: not UTF-8 text (byte {exc.start}); allowed: a TOML case file") from None
    if nesting_depth(text) > MAX_NESTING:
        raise CaseError(f"{path}: nested deeper than {MAX_NESTING} levels of [ or {{; allowed: a "
                        "TOML case file (its arrays and tables a few levels deep)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise CaseError(f"{path}: nested too deeply for the TOML parser; allowed: a TOML case "
                        "file (its arrays and tables a few levels deep)") from None
    try:
        return resolve_case(data, str(path), overrides)
    except RecursionError:
        raise CaseError(f"{path}: nested too deeply; allowed: a case file a few levels deep") from None


# a case file is a few kB; its arrays and tables a few levels deep
CASE_FILE_MAX_BYTES = 4 * 2**20
MAX_NESTING = 32




def resolve_case(data: dict, path: str = "<memory>", overrides: list[str] | dict | None = None) -> Case:
    data = copy.deepcopy(data)
    applied: dict = {}
    if isinstance(overrides, dict):
        items = list(overrides.items())
    else:
        items = [parse_override(s) for s in (overrides or [])]
    for key, value in items:
        apply_override(data, key, value)
        applied[key] = value
    _merge_defaults(data, DEFAULTS)
    validate_data(data)
    check_references(data, path)
    name = data["case"]["name"]
    return Case(name=name, path=path, data=data, overrides=applied)
