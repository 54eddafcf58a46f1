"""Result records: one JSON object per run, in JSON-lines files under
results/records/<machine>/<case>__<group>.jsonl: one folder per machine (so
records from different machines never conflict in git), one file per case and
bench / sweep group (so no file grows large). Every write is atomic: the file is rewritten to a
temporary file, fsynced and renamed over the old one under a lock, so a run
killed at any moment leaves the earlier records intact and readable.

A shard may also have a read-only archive beside it, <case>__<group>.jsonl.gz (gzip, made by
harness.store.archive from the live shard's lines); the reader reads the archive first, then
the live shard, and writers only ever append to the live shard.

Records are keyed by machine_id, commit, implementation and case_hash;
`select()` drops records whose case hash is not the current one (stale), so
old and new results are never mixed.

The reader (`read_records`) checks every line against RECORD_SCHEMA and its version: a bad
line (truncated, not JSON, not an object, wrong types, unknown record_version) is skipped with
a warning naming file:line and the reason and counted; a duplicate id counts once; temporary
files left by killed writers are removed when no writer holds the shard's lock. Every shard is
read bounded (MAX_SHARD_BYTES, an archive's decompressed bytes too) and never through a
symbolic link.
"""

from __future__ import annotations

import fcntl
import glob
import json
import math
import os
import sys
import tempfile
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

from emps_bench.harness.core.paths import (InputError, OutputError, confined, ensure_dir, open_lock,
                                          read_bounded, read_gzip_bounded, safe_name)

RECORD_VERSION = 1
SUPPORTED_VERSIONS = (1,)

_numq = {"type": ["number", "null"]}
_strq = {"type": ["string", "null"], "maxLength": 4096}
# integers the code does arithmetic on: bounded (a 5000-digit integer is not a step count)
_count = {"type": "integer", "minimum": 0, "maximum": 2**53}
# the tags the code reads (rows, keys, the plan's reuse): their types; others are free
_TAGS = {"type": ["object", "null"],
         "properties": {"impl_version": _strq, "profile": _strq, "bench": _strq, "study": _strq,
                        "group": _strq, "sweep": _strq, "snapshots": _strq, "worker": _strq,
                        "extrapolated": {"type": "boolean"}}}
_stats = {"type": "object", "additionalProperties": _numq}
_str = {"type": "string", "maxLength": 4096}

# Optional parts of `timings` (records made before them lack them and stay valid): the
# compact per-step samples of every repeat, and how quiet the machine was (harness.store.noise).
_SAMPLES = {"type": "object",
            "properties": {"per_step_s": {"type": "array", "items": {"type": "number"},
                                          "maxItems": 4096},
                           "repeat_median_s": {"type": "array", "items": {"type": "number"},
                                               "maxItems": 1000},
                           "n": {"type": "integer", "minimum": 0}}}
_NOISE = {"type": "object",
          "properties": {"load_before": _numq, "load_after": _numq, "freq_mhz_before": _numq,
                         "freq_mhz_after": _numq, "cores": {"type": ["integer", "null"]},
                         "other_cores": _numq, "steal_cores": _numq,
                         "spread_rel": _numq, "jitter_rel": _numq, "repeat_spread_rel": _numq,
                         "unstable": {"type": ["string", "null"], "maxLength": 4096}}}

# What a record of version 1 is; the reader checks every line against it (a line that does
# not match is skipped with a warning naming file:line and the reason).
RECORD_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "EMPS result record",
    "type": "object",
    "required": ["record_version", "id", "date", "status", "impl", "case", "particles", "steps",
                 "steps_requested", "timings", "machine"],
    "properties": {
        "record_version": {"type": "integer"},
        "id": {"type": "string", "pattern": "^[A-Za-z0-9_.-]{1,64}$"},
        "date": {"type": "string", "maxLength": 64,
                 "pattern": r"^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}"},
        "status": {"enum": ["ok", "unstable", "error"]},
        "failure": {"type": ["object", "null"],
                    "properties": {"detector": _str, "detail": {"type": ["string", "null"]},
                                   "step": {"type": ["integer", "null"], "maximum": 2**53},
                                   "t": _numq}},
        "impl": {"type": "object", "required": ["name", "precision", "threads"],
                 "properties": {"name": _str, "family": _str, "device": {"enum": ["cpu", "gpu"]},
                                "precision": _str, "threads": {**_count, "maximum": 1 << 20},
                                "extra": {"type": ["object", "null"]},
                                "info": {"type": ["object", "null"]},
                                "oversubscribed": {"type": "boolean"}}},
        "case": {"type": "object", "required": ["name", "hash"],
                 "properties": {"name": {"type": "string",
                                         "pattern": r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$"},
                                "hash": _str,
                                "overrides": {"type": ["object", "null"]},
                                "dim": {"enum": [2, 3]}, "spacing": {"type": "number"},
                                "dt": {"type": "number"}, "steps_full": _count,
                                "Cc": _numq, "Cu_est": _numq,
                                "observables": {"type": "array", "items": _str}}},
        "particles": {"type": "object", "additionalProperties": _count},
        "steps": _count,
        "steps_requested": _count,
        "repeat": _count,
        "timings": {"type": "object",
                    "properties": {"solver_s": _stats, "per_step_s": _stats,
                                   "phases_s": {"type": ["object", "null"],
                                                "additionalProperties": _numq},
                                   "full_run_extrapolated": {"type": "boolean"},
                                   "samples": _SAMPLES, "noise": _NOISE},
                    "additionalProperties": {"type": ["number", "boolean", "object", "null"]}},
        "observables": {"type": ["object", "null"]},
        "series": {"type": ["object", "null"],
                   "additionalProperties": {"type": "array", "items": _numq}},
        "machine": {"type": "object", "required": ["machine_id"],
                    "properties": {"machine_id": _str, "cpu_model": _str,
                                   "host_id": {"type": ["string", "null"], "pattern": "^[0-9a-f]{12}$"},
                                   "host_name": {"type": ["string", "null"], "maxLength": 40},
                                   "logical_cores": {"type": ["integer", "null"]},
                                   "gpus": {"type": ["array", "null"],
                                            "items": {"type": "object",
                                                      "required": ["name"],
                                   "properties": {"name": _str, "driver": _strq}}}}},
        "versions": {"type": ["object", "null"]},
        "source": {"type": ["object", "null"]},
        "tags": _TAGS,
        "warnings": {"type": "array", "items": _str},
    },
}


def results_dir() -> Path:
    env = os.environ.get("EMPS_RESULTS_DIR")
    if env:
        return Path(env)
    return Path.cwd() / "results"


def records_file(machine_slug: str, root: Path | None = None, case_name: str = "misc",
                 host_id: str | None = None) -> Path:
    """results/records/<machine type>/<host>/<case>__<group>.jsonl (a host's own shards;
    without a host, the type's folder itself, where records made before hosts were recorded
    are), names checked, path confined."""
    root = root or results_dir()
    safe_name("machine slug", machine_slug)
    safe_name("record shard", case_name, r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,159}")
    parts = (machine_slug, f"{case_name}.jsonl") if host_id is None else \
        (machine_slug, safe_name("host id", host_id, r"[0-9a-f]{12}"), f"{case_name}.jsonl")
    try:
        return confined(root, "records", *parts)
    except OutputError as exc:
        raise OutputError(f"results folder {root}: {exc} (EMPS_RESULTS_DIR)") from None


def _clean_stale_tmp(path: Path) -> int:
    """Remove <shard>.*.tmp left by killed writers; call with the shard's lock held (a live
    writer holds it for as long as its temporary file exists, so any seen now is stale)."""
    n = 0
    for tmp in path.parent.glob(glob.escape(path.name) + ".*.tmp"):
        try:
            tmp.unlink()
            n += 1
        except FileNotFoundError:
            pass
        except OSError as exc:
            warnings.warn(f"{tmp}: stale temporary file not removed: {exc}", stacklevel=2)
    return n


def _folder_under(path: Path, root: Path | None) -> tuple:
    """(base, *parts) of a shard's folder: under root, else under the results folder that
    holds its records/ folder, else the folder itself."""
    path = Path(os.path.abspath(path))
    if root is None:
        root = next((p.parent for p in path.parents if p.name == "records"), path.parent)
    root = Path(os.path.abspath(root))
    try:
        return (root, *path.parent.relative_to(root).parts)
    except ValueError:
        return (path.parent,)


@contextmanager
def locked_shard(path: Path, root: Path | None = None) -> Iterator[Path]:
    """A live shard's lock held for the block: the shard's folders made without following links
    (under root, the results folder, when given), its lock file (<shard>.lock) opened with
    O_NOFOLLOW and locked, stale temporary files of killed writers removed; yields the folder."""
    folder = ensure_dir(*_folder_under(path, root))
    with os.fdopen(open_lock(path.with_suffix(path.suffix + ".lock")), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            _clean_stale_tmp(path)
            yield folder
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def replace_file(path: Path, *parts: bytes) -> None:
    """path rewritten atomically (call with its shard's lock held): parts written to a temporary
    file <path>.*.tmp in its folder, fsynced and renamed over it (a link there is replaced,
    never written through), the folder fsynced."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as f:
            for part in parts:
                f.write(part)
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


def append_record(record: dict, path: Path, root: Path | None = None) -> None:
    """Append one record to its live shard (never to an archive): the folders made without
    following links (under root, the results folder, when given), the shard's lock opened with
    O_NOFOLLOW, the shard rewritten to a temporary file in its folder and renamed over it (a
    link is never followed)."""
    line = json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=True) + "\n"
    with locked_shard(path, root):
        if path.is_symlink():
            raise OutputError(f"record shard {path} is a symbolic link (not followed); "
                              "allowed: a regular file")
        old = path.read_bytes() if path.exists() else b""
        if old and not old.endswith(b"\n"):
            old += b"\n"
        replace_file(path, old, line.encode())


@dataclass
class RecordSet:
    """What the reader found: the valid records, and every line it skipped and why."""
    records: list = field(default_factory=list)
    skipped: list = field(default_factory=list)       # (file:line, reason)
    duplicates: int = 0
    stale_tmp_removed: int = 0

    @property
    def n_skipped(self) -> int:
        return len(self.skipped)


_VALIDATOR = None


def _validator():
    global _VALIDATOR
    if _VALIDATOR is None:
        import jsonschema
        _VALIDATOR = jsonschema.Draft202012Validator(RECORD_SCHEMA)
    return _VALIDATOR


def check_record(rec) -> str | None:
    """None when rec is a valid record of a supported version, else the reason."""
    if not isinstance(rec, dict):
        return f"not a JSON object but a {type(rec).__name__}"
    v = rec.get("record_version")
    if isinstance(v, bool) or not isinstance(v, int):
        return f"record_version = {v!r}: not an integer"
    if v not in SUPPORTED_VERSIONS:
        return (f"record_version {v} is not supported (this harness reads "
                f"{', '.join(map(str, SUPPORTED_VERSIONS))}); refused")
    shape = _shape(rec)
    if shape:
        return shape
    err = next(iter(sorted(_validator().iter_errors(rec), key=lambda e: len(e.absolute_path))), None)
    if err is not None:
        where = ".".join(str(p) for p in err.absolute_path) or "(top level)"
        msg = err.message if len(err.message) <= 160 else err.message[:160] + "..."
        return f"{where}: {msg}"
    return _beyond_schema(rec)


# what JSON Schema cannot say but the code relies on: nesting depth, integer size, finite
# timings, a date that is not in the future (it would win every "newest record" choice)
MAX_DEPTH = 24
MAX_LINE_BYTES = 32 * 2**20
MAX_SHARD_BYTES = 2**30
MAX_INT = 2**63
DATE_SLACK_S = 300


def _shape(rec: dict) -> str | None:
    """Nesting depth and integer sizes over the whole record (iterative: no recursion)."""
    stack = [(rec, 1, "")]
    while stack:
        x, d, where = stack.pop()
        if d > MAX_DEPTH:
            return f"{where or '(top level)'}: nested deeper than {MAX_DEPTH} levels"
        if isinstance(x, dict):
            stack.extend((v, d + 1, f"{where}.{k}" if where else str(k)) for k, v in x.items())
        elif isinstance(x, list):
            stack.extend((v, d + 1, f"{where}.{i}") for i, v in enumerate(x))
        elif isinstance(x, int) and not isinstance(x, bool) and abs(x) > MAX_INT:
            return f"{where}: integer beyond +-2**63"
    return None


def _beyond_schema(rec: dict) -> str | None:
    stack = [(rec["timings"], "timings")]
    while stack:
        x, where = stack.pop()
        if isinstance(x, dict):
            stack.extend((v, f"{where}.{k}") for k, v in x.items())
        elif isinstance(x, list):
            stack.extend((v, f"{where}.{i}") for i, v in enumerate(x))
        elif isinstance(x, float) and not math.isfinite(x):
            return f"{where}: {x} is not a finite number"
    import datetime as dt
    try:
        when = dt.datetime.fromisoformat(rec["date"])
    except ValueError:
        return f"date: {rec['date'][:40]!r} is not an ISO date"
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.timezone.utc)
    now = dt.datetime.now(dt.timezone.utc)
    if when > now + dt.timedelta(seconds=DATE_SLACK_S):
        return f"date: {rec['date']} is in the future (now {now.isoformat(timespec='seconds')})"
    return None


def _try_clean(path: Path) -> int:
    """Stale temporary files of one shard, if its lock is free right now (never waits)."""
    lock_path = path.with_suffix(path.suffix + ".lock")
    if not any(path.parent.glob(glob.escape(path.name) + ".*.tmp")):
        return 0
    try:
        with os.fdopen(open_lock(lock_path), "a") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return 0                  # a writer is at work: its temporary file is live
            try:
                return _clean_stale_tmp(path)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    except (OSError, OutputError) as exc:    # read-only results, a linked lock: say so, keep reading
        warnings.warn(f"{path}: stale temporary files not removed: {exc}", stacklevel=2)
        return 0


def archive_of(shard: Path) -> Path:
    """The read-only archive beside a live shard: <case>__<group>.jsonl.gz (gzip)."""
    return shard.with_name(shard.name + ".gz")


def live_of(shard: Path) -> Path:
    """The live shard of an archive (itself for a live shard)."""
    return shard.with_name(shard.name[:-3]) if shard.name.endswith(".jsonl.gz") else shard


def _shard_order(path: Path) -> tuple:
    """Shards in path order, a shard's archive just before its live shard."""
    return (live_of(path), live_of(path) == path)


def read_records(root: Path | None = None, warn: bool = True) -> RecordSet:
    """Every record under root/records: the live shards (*.jsonl) and their archives
    (*.jsonl.gz, read first), each line checked against RECORD_SCHEMA; a bad line is skipped
    (with a warning naming file:line and the reason, when warn), never fatal, and so is a
    whole shard that cannot be read (a symbolic link, not a regular file, too large, an
    archive that is corrupt, truncated or inflates past MAX_SHARD_BYTES); a record id seen
    twice counts once (the first); stale temporary files of killed writers are removed."""
    root = Path(root or results_dir())
    base = root / "records"
    out = RecordSet()
    seen: set = set()

    def skip(where: str, reason: str) -> None:
        out.skipped.append((where, reason))
        if warn:
            print(f"emps: warning: {where}: skipped: {reason}", file=sys.stderr)

    if not base.is_dir():
        return out
    for path in sorted([*base.rglob("*.jsonl"), *base.rglob("*.jsonl.gz")], key=_shard_order):
        rel = str(path.relative_to(base))
        if path.is_symlink():
            skip(rel, "a symbolic link (not followed); allowed: a regular file")
            continue
        if not path.is_file():
            skip(rel, "not a regular file")
            continue
        live = live_of(path)
        out.stale_tmp_removed += _try_clean(live)
        try:
            read = read_bounded if live == path else read_gzip_bounded
            data = read(path, "record shard" if live == path else "record archive",
                        MAX_SHARD_BYTES, follow=False)
        except InputError as exc:
            skip(rel, str(exc))
            continue
        _read_lines(data, rel, out, seen, skip, warn)
    return out


def _read_lines(data: bytes, rel: str, out: RecordSet, seen: set, skip, warn: bool) -> None:
    """The records of one shard's bytes into out: each line checked, a bad one skipped."""
    lines = data.split(b"\n")
    for n, raw in enumerate(lines, 1):
        where = f"{rel}:{n}"
        if not raw.strip():
            continue
        if len(raw) > MAX_LINE_BYTES:
            skip(where, f"{len(raw):,} bytes; allowed: a record of at most {MAX_LINE_BYTES:,}")
            continue
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            skip(where, "not UTF-8 text")
            continue
        try:
            rec = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as exc:
            why = "truncated line" if n == len(lines) and not data.endswith(b"\n") else "not JSON"
            skip(where, f"{why} ({getattr(exc, 'msg', type(exc).__name__)})")
            continue
        except ValueError as exc:    # e.g. an integer of more digits than Python converts
            skip(where, f"not usable JSON ({str(exc)[:120]})")
            continue
        reason = check_record(rec)
        if reason:
            skip(where, reason)
            continue
        if rec["id"] in seen:
            out.duplicates += 1
            if warn:
                print(f"emps: warning: {where}: duplicate record id {rec['id']}: counted once",
                      file=sys.stderr)
            continue
        seen.add(rec["id"])
        rec.setdefault("_source", where)
        out.records.append(rec)


def records_folder_problem(root: Path) -> str | None:
    """Why root/records cannot be read as a record store (missing, not a folder, a link that
    loops or dangles), or None."""
    base = Path(root) / "records"
    try:
        base.stat()
    except FileNotFoundError:
        if os.path.islink(base):
            return f"{base} is a symbolic link to nothing"
        return f"{base}: no such folder"
    except OSError as exc:
        return f"{base}: {exc.strerror or exc} (a link loop?)"
    if not base.is_dir():
        return f"{base}: not a folder"
    return None


def load_records(root: Path | None = None, warn: bool = True) -> list[dict]:
    """The valid records (read_records(...).records)."""
    return read_records(root, warn=warn).records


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
