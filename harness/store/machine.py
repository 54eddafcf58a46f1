"""Machine, software and source metadata for every result record."""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path


def _run(cmd: list[str], timeout: float = 10.0) -> str:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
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
    return info


def _first_line(cmd: list[str]) -> str | None:
    out = _run(cmd)
    return out.splitlines()[0] if out else None


@functools.lru_cache(maxsize=1)
def versions() -> dict:
    v = {"python": sys.version.split()[0], "python_impl": platform.python_implementation()}
    for pkg in ("numpy", "taichi", "numba", "numba-cuda", "pybind11", "pandas", "matplotlib",
                "emps-bench"):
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
