"""Implementations from outside the tree: installed plugins and external programs.

An installed distribution registers implementations through the entry-point group
`emps_bench.implementations`: each entry point names an `ImplSpec` (its `module` the
plugin's loader module), a list of them, or a callable returning either. External programs
(impls/external/PROTOCOL.md) are declared by spec files; EMPS_EXTERNAL_IMPLS names them
(files or folders of `*.toml`, separated by the path separator), and a plugin may return
their specs too (`impls.external.spec_from_file`).

Nothing here raises: an entry point that fails to load, a spec that does not fit the
registry's rules and a name already taken are all registered *refused* (ImplSpec.error),
so `emps list` shows the row with the reason instead of a traceback or a missing row. A
name taken by two origins is refused with both origins named; the built-in (or the first
registered) keeps the name, the refused one is listed as NAME@ORIGIN.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import os
import re
from importlib import metadata
from pathlib import Path
from typing import Iterable, Optional

from . import ROLES, ImplSpec
from .options import Opt

GROUP = "emps_bench.implementations"
ENV_EXTERNAL = "EMPS_EXTERNAL_IMPLS"
NAME_RE = re.compile(r"[a-z0-9][a-z0-9._+-]{0,47}")
SOLE_ROLES = ("reference", "baseline")      # one implementation each: the built-ins'
_SRC_EXT = (".py", ".toml", ".json", ".cfg", ".txt", ".cpp", ".hpp", ".h", ".c", ".cu", ".pyi")


def label(spec: ImplSpec) -> str:
    """Where an implementation comes from, in words."""
    o = spec.origin
    if not o:
        return "emps-bench (built in)"
    if o.get("distribution"):
        return f"{o['distribution']} {o.get('version', '?')} (entry point {o.get('entry_point', '?')})"
    return f"external program spec {o.get('spec_file', '?')}"


def _short(spec: ImplSpec) -> str:
    o = spec.origin or {}
    if o.get("distribution"):
        return o["distribution"]
    if o.get("spec_file"):
        return Path(o["spec_file"]).stem
    return "emps-bench"


def refused(name: str, origin: dict, reason: str, description: str = "") -> ImplSpec:
    """A registry row that cannot run, with its reason."""
    return ImplSpec(name, "plugin", description or f"refused: {reason}", origin=origin,
                    error=" ".join(reason.split()))


def validate(spec: ImplSpec, registry: dict) -> Optional[str]:
    """What makes a plugin's spec unfit for the registry, or None."""
    if not isinstance(spec.name, str) or not NAME_RE.fullmatch(spec.name):
        return f"invalid name {spec.name!r} (lower-case letters, digits, . _ + -; at most 48)"
    if not spec.dims or not set(spec.dims) <= {2, 3}:
        return f"{spec.name}: dims {spec.dims!r}: allowed 2, 3"
    if not spec.precisions or not set(spec.precisions) <= {"f64", "f32"}:
        return f"{spec.name}: precisions {spec.precisions!r}: allowed f64, f32"
    if spec.device not in ("cpu", "gpu"):
        return f"{spec.name}: device {spec.device!r}: allowed cpu, gpu"
    bad = [r for r in spec.roles if r not in ROLES or r in SOLE_ROLES]
    if bad:
        return (f"{spec.name}: roles {bad}: a plugin may take "
                + ", ".join(r for r in ROLES if r not in SOLE_ROLES))
    if ("gpu" in spec.roles) != (spec.device == "gpu") and spec.roles:
        return f"{spec.name}: the role gpu goes with device gpu"
    if spec.twin is not None and (spec.twin not in registry or registry[spec.twin].device != spec.device):
        return f"{spec.name}: twin {spec.twin!r} is no registered {spec.device} implementation"
    if not isinstance(spec.options, dict) or not all(isinstance(o, Opt) for o in spec.options.values()):
        return f"{spec.name}: options must map names to impls.options.Opt"
    if spec.phases and "phase_timing" not in spec.options:
        return f"{spec.name}: phases = True needs the phase_timing option (impls.options.PHASE_TIMING)"
    if not spec.module or not isinstance(spec.module, str):
        return f"{spec.name}: a plugin names its loader module (ImplSpec.module)"
    return None


def _entry_points() -> list:
    eps = metadata.entry_points()
    found = eps.select(group=GROUP) if hasattr(eps, "select") else eps.get(GROUP, [])
    seen, out = set(), []
    for ep in found:        # a distribution on sys.path twice shows up twice
        dist = getattr(ep, "dist", None)
        key = (dist.metadata["Name"] if dist else None, ep.name, ep.value)
        if key not in seen:
            seen.add(key)
            out.append(ep)
    return sorted(out, key=lambda e: (e.dist.metadata["Name"] if e.dist else "", e.name))


def _as_specs(obj) -> list:
    if callable(obj) and not isinstance(obj, ImplSpec):
        obj = obj()
    if isinstance(obj, ImplSpec):
        return [obj]
    items = list(obj) if isinstance(obj, (list, tuple)) else None
    if not items or not all(isinstance(s, ImplSpec) for s in items):
        raise TypeError(f"gave {type(obj).__name__}, not an ImplSpec or a list of them")
    return items


def from_entry_points() -> list[ImplSpec]:
    out = []
    for ep in _entry_points():
        dist = ep.dist
        origin = {"kind": "plugin", "distribution": dist.metadata["Name"] if dist else "?",
                  "version": dist.version if dist else "?", "entry_point": f"{ep.name} = {ep.value}"}
        try:
            specs = _as_specs(ep.load())
        except Exception as exc:      # any failure of a plugin's import is its row's reason
            out.append(refused(ep.name if NAME_RE.fullmatch(ep.name) else "plugin", origin,
                               f"plugin {origin['distribution']} {origin['version']}: entry point "
                               f"{ep.name!r} failed to load: {type(exc).__name__}: {exc}"))
            continue
        for s in specs:
            merged = {**(s.origin or {}), **origin}
            out.append(dataclasses.replace(s, origin=merged))
    return out


def from_environment() -> list[ImplSpec]:
    paths = [p for p in os.environ.get(ENV_EXTERNAL, "").split(os.pathsep) if p.strip()]
    if not paths:
        return []
    from .external.spec import spec_from_file
    out = []
    for raw in paths:
        p = Path(raw).expanduser()
        files = sorted(p.glob("*.toml")) if p.is_dir() else [p]
        for f in files:
            try:
                out.append(spec_from_file(f))
            except Exception as exc:  # a broken spec file is its row's reason
                origin = {"kind": "external", "spec_file": str(f)}
                name = f.stem if NAME_RE.fullmatch(f.stem) else "external"
                out.append(refused(name, origin, f"{ENV_EXTERNAL}: {f}: {type(exc).__name__}: {exc}"))
    return out


def discover() -> list[ImplSpec]:
    return from_entry_points() + from_environment()


def admit(found: Iterable[ImplSpec], taken: dict) -> list[ImplSpec]:
    """The rows to register: each spec as is when valid and its name free, else refused
    (a clash names both origins; the name stays with the one registered first)."""
    found = list(found)
    counts: dict = {}
    for s in found:
        counts[s.name] = counts.get(s.name, 0) + 1
    out, names = [], dict(taken)
    for s in found:
        problem = s.error or validate(s, names)
        rivals = [names[s.name]] if s.name in names else []
        if counts[s.name] > 1:
            rivals += [o for o in found if o.name == s.name and o is not s]
        if rivals:
            why = (f"name clash: '{s.name}' is claimed by {label(s)} and by "
                   + " and by ".join(label(r) for r in rivals) + "; refused (one must be renamed)" + (f"; besides: {problem}" if problem else ""))
            key = f"{s.name}@{_short(s)}"
            while key in names:
                key += "'"
            row = refused(key, s.origin or {}, why, s.description)
        elif problem:
            row = refused(s.name, s.origin or {}, problem, s.description)
        else:
            row = s
        if row.name in names:
            continue
        names[row.name] = row
        out.append(row)
    return out


def _hash_files(h, files) -> None:
    for f in files:
        try:
            data = Path(f).read_bytes()
        except OSError:
            continue
        h.update(str(Path(f).name).encode())
        h.update(data)


def fingerprint(spec: ImplSpec) -> str:
    """An implementation's version from outside the tree: its distribution (name, version, its
    source files, the loader module's folder) and, for an external program, the program file and
    its spec file."""
    o = spec.origin or {}
    h = hashlib.sha256(repr((spec.name, o.get("distribution"), o.get("version"))).encode())
    dist = None
    if o.get("distribution"):
        try:
            dist = metadata.distribution(o["distribution"])
        except metadata.PackageNotFoundError:
            dist = None
    if dist is not None and dist.files:
        _hash_files(h, sorted(str(dist.locate_file(f)) for f in dist.files
                              if str(f).endswith(_SRC_EXT) and "__pycache__" not in str(f)))
    if spec.module and not spec.module.startswith("emps_bench.impls."):
        try:
            found = importlib.util.find_spec(spec.module)
        except (ImportError, ValueError):
            found = None
        if found is not None and found.origin and found.origin not in ("built-in", "frozen"):
            where = Path(found.origin)
            files = sorted(where.parent.rglob("*")) if where.name == "__init__.py" else [where]
            _hash_files(h, [f for f in files if f.suffix in _SRC_EXT and "__pycache__" not in f.parts])
    for key in ("spec_file", "program"):
        if o.get(key):
            _hash_files(h, [o[key]])
    return h.hexdigest()[:12]
