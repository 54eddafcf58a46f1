"""Machine, host, software and source metadata for every result record.

Two levels name where a record was made:
- the machine *type* (`machine_id`, `machine_slug`): a hash of CPU model, logical cores and
  GPU names. Hosts of one type share it, so the report can group them;
- the *host* (`host_id`, `host_name`): this computer. Its id is generated once and kept in a
  machine file in the user's config folder (`$EMPS_MACHINE_FILE`, else
  `$XDG_CONFIG_HOME/emps-bench/machine.json`, else `~/.config/emps-bench/machine.json`,
  asv's convention), beside the facts of the type it was made on; `emps machine` shows it and
  names the host. The make-like reuse of every plan keys on the host: a record of another
  host is never up to date for this one, even of the same type. Where no machine file can be
  read or written the host id lives for this process only (said once on stderr), so every
  run is measured again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time
import uuid
from importlib import metadata
from pathlib import Path

from emps_bench.harness.core.errors import BadInput


def _run(cmd: list[str], timeout: float = 10.0) -> str:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def cpu_model_from(cpuinfo: str) -> str | None:
    """The CPU model of a /proc/cpuinfo text: its first 'model name'. A name without a
    digit names no generation (a virtual machine's 'AMD EPYC' covers Zen 2 to Zen 5), so
    the first CPU's family, model and stepping are added to it: hosts of different CPUs
    are then different machine types, and the reports tell them apart."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            break                      # the first CPU's block only
        key, sep, val = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), val.strip())
    name = fields.get("model name")
    if not name:
        return None
    if not re.search(r"[0-9]", name):
        ids = [f"{k.split()[-1]} {fields[k]}" for k in ("cpu family", "model", "stepping")
               if fields.get(k)]
        if ids:
            name = f"{name} ({' '.join(ids)})"
    return name


def _cpu_model() -> str:
    try:
        name = cpu_model_from(Path("/proc/cpuinfo").read_text()[:1 << 20])
        if name:
            return name
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _physical_cores() -> int | None:
    try:
        pairs = set()
        phys = core = None
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("physical id"):
                phys = line.split(":")[1].strip()
            elif line.startswith("core id"):
                core = line.split(":")[1].strip()
                pairs.add((phys, core))
        return len(pairs) or None
    except OSError:
        return None


def _mem_kib(key: str) -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def available_memory_bytes() -> int | None:
    kib = _mem_kib("MemAvailable")
    return kib * 1024 if kib else None


@functools.lru_cache(maxsize=1)
def gpus() -> list[dict]:
    if not shutil.which("nvidia-smi"):
        return []
    out = _run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total,memory.free",
                "--format=csv,noheader,nounits"])
    res = []
    for line in out.splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) == 4:
            res.append({"name": parts[0], "driver": parts[1], "memory_total_mib": int(float(parts[2])),
                        "memory_free_mib": int(float(parts[3]))})
    return res


@functools.lru_cache(maxsize=1)
def machine_info() -> dict:
    g = gpus()
    info = {
        "hostname": platform.node(),
        "os": f"{platform.system()} {platform.release()}",
        "arch": platform.machine(),
        "cpu_model": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "physical_cores": _physical_cores(),
        "ram_bytes": (_mem_kib("MemTotal") or 0) * 1024,
        "gpus": [{k: v for k, v in x.items() if k != "memory_free_mib"} for x in g],
    }
    key = "|".join([info["cpu_model"], str(info["logical_cores"]), ",".join(x["name"] for x in g)])
    info["machine_id"] = hashlib.sha256(key.encode()).hexdigest()[:10]
    tag = g[0]["name"].replace("NVIDIA ", "").split()[0].lower() if g else f"cpu{info['logical_cores']}"
    info["machine_slug"] = f"{re.sub(r'[^a-z0-9]+', '-', tag)}-{info['machine_id']}"
    h = host(info)
    info["host_id"], info["host_name"] = h["host_id"], h["host_name"]
    return info


# --------------------------------------------------------------------------- the host
HOST_ID_RE = re.compile(r"[0-9a-f]{12}")
HOST_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,39}")
MACHINE_FILE_MAX = 64 * 1024
TYPE_FACTS = ("cpu_model", "logical_cores", "physical_cores", "ram_bytes", "gpus", "arch", "os")


class MachineFileError(BadInput):
    """A machine file that exists but cannot be used (bad input: exit 2 where a command
    depends on it; plans measure anyway with a host id of this process)."""


def machine_file() -> Path:
    env = os.environ.get("EMPS_MACHINE_FILE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "emps-bench" / "machine.json"


def read_machine_file(path: Path) -> dict | None:
    """The machine file's content, checked (None where there is none)."""
    if not os.path.lexists(path):
        return None
    if path.is_symlink() or not path.is_file():
        raise MachineFileError(f"machine file {path}: not a regular file")
    if path.stat().st_size > MACHINE_FILE_MAX:
        raise MachineFileError(f"machine file {path}: larger than {MACHINE_FILE_MAX} bytes")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise MachineFileError(f"machine file {path}: not JSON ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise MachineFileError(f"machine file {path}: not a JSON object")
    hid = data.get("host_id")
    if not isinstance(hid, str) or not HOST_ID_RE.fullmatch(hid):
        raise MachineFileError(f"machine file {path}: host_id must be 12 lowercase hex digits, "
                               f"got {hid!r}")
    name = data.get("host_name")
    if name is not None and not (isinstance(name, str) and HOST_NAME_RE.fullmatch(name)):
        raise MachineFileError(f"machine file {path}: host_name must match {HOST_NAME_RE.pattern}, "
                               f"got {name!r}")
    return data


def write_machine_file(path: Path, data: dict) -> None:
    """Atomically (a temporary file beside it, then a rename); never through a link."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_symlink():
        raise OSError(f"{path} is a symbolic link")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


_EPHEMERAL: dict = {}


def host(info: dict | None = None) -> dict:
    """This host: {host_id, host_name, machine_file, persistent, note}. The machine file is
    made on first use with a generated id and the type's facts; a file of another machine
    type (a home folder shared between computers) is left alone and a host id of this
    process is used."""
    path = machine_file()
    note = None
    try:
        data = read_machine_file(path)
        if data is not None and info is not None and data.get("machine_id") not in (None, info["machine_id"]):
            note = (f"machine file {path} belongs to another machine type "
                    f"({data.get('machine_id')}, this one is {info['machine_id']})")
            data = None
        elif data is None:
            data = {"host_id": uuid.uuid4().hex[:12], "host_name": None,
                    "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            if info is not None:
                data["machine_id"] = info["machine_id"]
                data["facts"] = {k: info.get(k) for k in TYPE_FACTS}
            write_machine_file(path, data)
        if data is not None:
            return {"host_id": data["host_id"], "host_name": data.get("host_name"),
                    "machine_file": str(path), "persistent": True, "note": None}
    except (OSError, MachineFileError) as exc:
        note = f"machine file {path} cannot be used ({exc})"
    if "id" not in _EPHEMERAL:
        _EPHEMERAL["id"] = uuid.uuid4().hex[:12]
        print(f"emps: warning: {note}; this host's id {_EPHEMERAL['id']} lasts for this process "
              "only, so earlier records are not reused (every run is measured)", file=sys.stderr)
    return {"host_id": _EPHEMERAL["id"], "host_name": None, "machine_file": str(path),
            "persistent": False, "note": note}


def name_host(name: str) -> dict:
    """Give this host a name (kept in its machine file)."""
    if not HOST_NAME_RE.fullmatch(name or ""):
        raise MachineFileError(f"--name: must match {HOST_NAME_RE.pattern} (letters, digits, "
                               f"'_', '.', '-'; at most 40), got {name!r}")
    info = machine_info()
    path = machine_file()
    data = read_machine_file(path)
    if data is None or data.get("host_id") != info["host_id"]:
        raise MachineFileError(f"machine file {path}: this host has no machine file to name "
                               "(it could not be written)")
    data["host_name"] = name
    write_machine_file(path, data)
    machine_info.cache_clear()
    return machine_info()


def host_label(m: dict) -> str:
    """How a record's host is named: its name, else its id, else 'unknown host' (records made
    before hosts were recorded)."""
    return m.get("host_name") or (f"host {m['host_id']}" if m.get("host_id") else "unknown host")


def where(m: dict) -> str | None:
    """The key the report groups a record's measurements by: the machine type, and the host
    where the record names one ('<machine_id>/<host_id>'; records made before hosts were
    recorded: the type alone). Hosts of one type sort together and are never merged."""
    mid = m.get("machine_id")
    return f"{mid}/{m['host_id']}" if mid and m.get("host_id") else mid


def host_slug(m: dict) -> str:
    """The records folder of a host: <machine_slug>/<host_id> (a host's own shards; records
    made before hosts were recorded sit in <machine_slug>/ itself)."""
    return f"{m['machine_slug']}/{m['host_id']}" if m.get("host_id") else m["machine_slug"]


def _first_line(cmd: list[str]) -> str | None:
    out = _run(cmd)
    return out.splitlines()[0] if out else None


@functools.lru_cache(maxsize=1)
def versions() -> dict:
    v = {"python": sys.version.split()[0], "python_impl": platform.python_implementation()}
    from emps_bench import impls
    for pkg in dict.fromkeys(["numpy", "pandas", "matplotlib", "emps-bench"] + impls.packages()):
        try:
            v[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    v["gcc"] = _first_line(["g++", "--version"])
    nv = _run(["nvcc", "--version"])
    m = re.search(r"release ([0-9.]+)", nv)
    v["nvcc"] = m.group(1) if m else None
    return v


# Tracked paths the harness itself writes (run records, availability, reports):
# a change there is output, not source, so it does not make a run "dirty". Without this,
# every run of `make bench` after its first record was flagged dirty by that record.
OUTPUT_PATHS = ("results", "reports")


def git_source(root: Path) -> dict:
    """Commit of the checkout at `root` and whether its tracked source differs from it
    (changes under OUTPUT_PATHS ignored); None, None where `root` is no git checkout."""
    commit = _run(["git", "-C", str(root), "rev-parse", "HEAD"])
    if not commit:
        return {"commit": None, "dirty": None}
    status = _run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no",
                   "--", "."] + [f":(exclude){p}" for p in OUTPUT_PATHS])
    return {"commit": commit, "dirty": bool(status)}


@functools.lru_cache(maxsize=1)
def source_info() -> dict:
    """Git commit and dirty flag; EMPS_GIT_COMMIT / EMPS_GIT_DIRTY override
    (a copy of the tree without .git, e.g. on a GPU machine)."""
    env_commit = os.environ.get("EMPS_GIT_COMMIT")
    if env_commit:
        return {"commit": env_commit, "dirty": os.environ.get("EMPS_GIT_DIRTY", "0") not in ("0", "")}
    return git_source(Path(__file__).resolve().parents[2])


def machine_line() -> str:
    """One line naming this machine: CPU model, cores, memory, machine id."""
    m = machine_info()
    return (f"{m['cpu_model']}, {m['logical_cores']} logical cores, "
            f"{m['ram_bytes'] / 2**30:.0f} GiB (machine_id {m['machine_id']})")
