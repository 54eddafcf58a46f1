"""The spec file of an external program (impls/external/PROTOCOL.md, "The spec file"):
what the registry needs to know of a program run as a child process, independent of any
case: its command line, dimensions, precisions, whether it takes a thread count, its time
limit, options and place in the reports. TOML (or JSON, by the file's suffix)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from emps_bench.impls import ROLES, ImplSpec
from emps_bench.impls.options import PHASE_TIMING, Opt

PROTOCOL = 1
KEYS = {"protocol", "name", "description", "command", "program", "build", "dims", "precisions",
        "device", "threads", "threads_arg", "timeout_s", "roles", "speed_rank", "slow", "phases",
        "options", "bytes_per_particle"}
PLACEHOLDERS = ("{input}", "{output}", "{threads}", "{spec_dir}")


class SpecError(ValueError):
    """A spec file that does not describe a runnable program; the message says what."""


def read(path: Path) -> dict:
    text = path.read_text()
    if path.suffix == ".json":
        data = json.loads(text)
    else:
        try:
            import tomllib
        except ModuleNotFoundError:     # Python 3.10
            import tomli as tomllib
        data = tomllib.loads(text)
    if not isinstance(data, dict):
        raise SpecError("not a table")
    unknown = sorted(set(data) - KEYS)
    if unknown:
        raise SpecError(f"unknown key(s) {unknown}; allowed: {', '.join(sorted(KEYS))}")
    if data.get("protocol") != PROTOCOL:
        raise SpecError(f"protocol = {data.get('protocol')!r}: this harness speaks protocol {PROTOCOL}")
    for key in ("name", "command"):
        if key not in data:
            raise SpecError(f"missing key '{key}'")
    cmd = data["command"]
    if not (isinstance(cmd, list) and cmd and all(isinstance(c, str) for c in cmd)):
        raise SpecError("command: a non-empty list of strings (the program and its arguments)")
    if not any("{input}" in c for c in cmd):
        raise SpecError("command: must pass {input} (the job's manifest) to the program")
    if "threads_arg" in data and not (isinstance(data["threads_arg"], list)
                                      and all(isinstance(c, str) for c in data["threads_arg"])):
        raise SpecError("threads_arg: a list of strings, e.g. [\"--threads\", \"{threads}\"]")
    t = data.get("timeout_s", 600)
    if not isinstance(t, (int, float)) or isinstance(t, bool) or not 0 < t <= 86400:
        raise SpecError(f"timeout_s = {t!r}: seconds in (0, 86400]")
    return data


def resolve(word: str, spec_dir: Path) -> str:
    """A program path relative to the spec file's folder; a bare name is looked up on PATH."""
    if "/" in word and not Path(word).is_absolute():
        return str((spec_dir / word).resolve())
    return word


def program_path(data: dict, spec_dir: Path) -> str:
    return resolve(data.get("program") or data["command"][0], spec_dir)


def _options(raw) -> dict:
    if not isinstance(raw, dict):
        raise SpecError("options: a table of name = {kind, help, min, max, choices, pattern}")
    out = {}
    for name, o in raw.items():
        if not isinstance(o, dict) or o.get("kind") not in ("bool", "int", "float", "choice", "str"):
            raise SpecError(f"options.{name}: needs kind = bool | int | float | choice | str")
        if o["kind"] in ("int", "float") and ("min" not in o or "max" not in o):
            raise SpecError(f"options.{name}: an {o['kind']} option needs min and max")
        out[name] = Opt(o["kind"], str(o.get("help", "")), o.get("min"), o.get("max"),
                        tuple(o.get("choices", ())), o.get("pattern"))
    return out


def spec_from_file(path) -> ImplSpec:
    """The registry entry of the program a spec file describes (SpecError when it is unfit;
    the program itself is looked for only when the implementation is loaded)."""
    path = Path(path).expanduser().resolve()
    data = read(path)
    options = _options(data.get("options", {}))
    phases = bool(data.get("phases", False))
    if phases:
        options = {**options, **PHASE_TIMING}
    roles = tuple(data.get("roles", ()))
    if not set(roles) <= set(ROLES):
        raise SpecError(f"roles {list(roles)}: allowed {', '.join(ROLES)}")
    prog = program_path(data, path.parent)
    return ImplSpec(
        data["name"], "external",
        str(data.get("description", f"external program {Path(prog).name}")),
        device=data.get("device", "cpu"), dims=tuple(data.get("dims", (2, 3))),
        precisions=tuple(data.get("precisions", ("f64",))), threads=bool(data.get("threads", False)),
        slow=bool(data.get("slow", False)), module="emps_bench.impls.external", loader="load",
        loader_kwargs={"spec_file": str(path)}, roles=roles,
        speed_rank=int(data.get("speed_rank", 99)), phases=phases, options=options,
        bytes_per_particle=int(data.get("bytes_per_particle", 400)),
        origin={"kind": "external", "spec_file": str(path), "program": prog, "protocol": PROTOCOL})


def missing_program(data: dict, spec_dir: Path):
    """The reason the program cannot be started, or None."""
    prog = program_path(data, spec_dir)
    if "/" in prog:
        if not Path(prog).is_file():
            hint = f" (build it: {data['build']})" if data.get("build") else ""
            return f"program {prog} not found{hint}"
        return None
    return None if shutil.which(prog) else f"program {prog!r} not found on PATH"
