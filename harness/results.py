"""Result records: one JSON object per run, in JSON-lines files under
results/records/<machine>/<case>__<group>.jsonl: one folder per machine (so
records from different machines never conflict in git), one file per case and
bench / sweep group (so no file grows large). Every write is atomic: the file is rewritten to a
temporary file, fsynced and renamed over the old one under a lock, so a run
killed at any moment leaves the earlier records intact and readable.

Records are keyed by machine_id, commit, implementation and case_hash;
`select()` drops records whose case hash is not the current one (stale), so
old and new results are never mixed.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from pathlib import Path
from typing import Iterable

RECORD_VERSION = 1


def results_dir() -> Path:
    env = os.environ.get("EMPS_RESULTS_DIR")
    if env:
        return Path(env)
    return Path.cwd() / "results"


def records_file(machine_slug: str, root: Path | None = None, case_name: str = "misc") -> Path:
    return (root or results_dir()) / "records" / machine_slug / f"{case_name}.jsonl"


def append_record(record: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    line = json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=True) + "\n"
    lock_path = path.with_suffix(path.suffix + ".lock")
    with open(lock_path, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            old = path.read_bytes() if path.exists() else b""
            if old and not old.endswith(b"\n"):
                old += b"\n"
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
            try:
                os.fchmod(fd, 0o644)
                with os.fdopen(fd, "wb") as f:
                    f.write(old)
                    f.write(line.encode())
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, path)
            except BaseException:
                if os.path.exists(tmp):
                    os.unlink(tmp)
                raise
            dfd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def load_records(root: Path | None = None) -> list[dict]:
    root = root or results_dir()
    out = []
    base = root / "records"
    for path in sorted(base.rglob("*.jsonl")):
        with open(path) as f:
            for n, line in enumerate(f, 1):
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # cannot happen with atomic writes; tolerated for hand edits
                rec.setdefault("_source", f"{path.relative_to(base)}:{n}")
                out.append(rec)
    return out


def select(records: Iterable[dict], *, case_hash: str | None = None, impl: str | None = None,
           machine_id: str | None = None, status: str | None = None) -> list[dict]:
    res = []
    for r in records:
        if case_hash is not None and r.get("case", {}).get("hash") != case_hash:
            continue
        if impl is not None and r.get("impl", {}).get("name") != impl:
            continue
        if machine_id is not None and r.get("machine", {}).get("machine_id") != machine_id:
            continue
        if status is not None and r.get("status") != status:
            continue
        res.append(r)
    return res
