"""Every path the harness writes, made from user strings, is checked here.

`safe_name` validates a name that becomes part of a file name (full match, length limit);
`confined` resolves a path and refuses one outside its folder (results/, reports/, a
sweep's folder); `check_output` proves, before a run, that the folder of its record is
writable and has room for it, so that a run never finishes only to lose its result.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

# a name inside a file name: letters, digits, _ . -, not starting with a dot or a dash
NAME_RE = r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}"
NAME_MAX = 64
# head room kept free on the results file system besides the record itself
FREE_MARGIN_BYTES = 16 * 2**20


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def cases_dir() -> Path:
    """The case folder: $EMPS_CASES_DIR, else ./cases, else the repository's cases/."""
    env = os.environ.get("EMPS_CASES_DIR")
    if env:
        return Path(env)
    local = Path.cwd() / "cases"
    if local.is_dir():
        return local
    return repo_root() / "cases"


class OutputError(ValueError):
    """The harness cannot write where it must (exit 2, nothing run)."""


def safe_name(field: str, value: object, pattern: str = NAME_RE) -> str:
    if not isinstance(value, str) or not re.fullmatch(pattern, value):
        shown = value[:80] if isinstance(value, str) else value
        raise OutputError(f"{field} = {shown!r}: allowed: a full match of {pattern} "
                          f"(at most {NAME_MAX} characters, no path separator)")
    return value


def confined(root: Path | str, *parts: str) -> Path:
    """root / parts, resolved; OutputError if it is not inside root (.., links, absolute parts)."""
    base = Path(root).resolve()
    p = base.joinpath(*parts).resolve()
    if p != base and base not in p.parents:
        raise OutputError(f"output path {Path(root).joinpath(*parts)} resolves to {p}, outside "
                          f"{base}; allowed: a path inside {base}")
    return p


def check_output(path: Path, need_bytes: int) -> None:
    """The folder of `path` exists (or can be made), is writable and has room for
    need_bytes more (the shard is rewritten whole, so its current size counts twice)."""
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"results folder {folder}: cannot be created ({exc.strerror or exc}); "
                          f"allowed: a writable folder (EMPS_RESULTS_DIR)") from None
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".emps-write-check.", suffix=".tmp")
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"results folder {folder}: not writable ({exc.strerror or exc}); "
                          f"allowed: a writable folder (EMPS_RESULTS_DIR)") from None
    try:
        old = path.stat().st_size if path.exists() else 0
    except OSError:
        old = 0
    need = old + need_bytes + FREE_MARGIN_BYTES
    free = shutil.disk_usage(folder).free
    if free < need:
        raise OutputError(f"results folder {folder}: {free / 2**20:.1f} MiB free, the record needs "
                          f"about {need / 2**20:.1f} MiB (shard rewrite and margin); allowed: a "
                          f"file system with room (EMPS_RESULTS_DIR)")
