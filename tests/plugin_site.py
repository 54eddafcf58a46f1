"""Installed distributions for the plugin tests, made without pip or a network: a folder
laid out as site-packages (the package's files and a .dist-info with METADATA, RECORD and
entry_points.txt), put on sys.path for the duration of a test."""

from __future__ import annotations

import contextlib
import importlib
import shutil
import sys
from pathlib import Path

from emps_bench import impls
from emps_bench.harness.store import machine

GROUP = "emps_bench.implementations"


def make_dist(site: Path, dist: str, version: str, entry_points: dict, files: dict) -> Path:
    """files: relative path -> text, or a folder to copy (a package)."""
    site.mkdir(parents=True, exist_ok=True)
    written = []
    for rel, src in files.items():
        dst = site / rel
        if isinstance(src, Path):
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
            written += [p.relative_to(site) for p in dst.rglob("*") if p.is_file()]
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_text(src)
            written.append(dst.relative_to(site))
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(
        f"[{GROUP}]\n" + "".join(f"{k} = {v}\n" for k, v in entry_points.items()))
    written += [(info / n).relative_to(site) for n in ("METADATA", "entry_points.txt", "RECORD")]
    (info / "RECORD").write_text("".join(f"{p},,\n" for p in written))
    return site


@contextlib.contextmanager
def installed(*sites: Path, modules=()):
    """The distributions of `sites` importable and registered; afterwards gone again."""
    for s in sites:
        sys.path.insert(0, str(s))
    _reload()
    try:
        yield
    finally:
        for s in sites:
            while str(s) in sys.path:
                sys.path.remove(str(s))
        for m in list(sys.modules):
            if m.split(".")[0] in modules:
                del sys.modules[m]
        _reload()


def _reload() -> None:
    importlib.invalidate_caches()
    impls.reload_plugins()
    machine.versions.cache_clear()      # the versions a record carries name the plugins
