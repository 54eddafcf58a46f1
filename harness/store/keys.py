"""Record identity: what makes two runs the same run, for the make-like reuse of every plan.

    key = (case hash, implementation, precision, threads, steps requested, host id,
           implementation version, profile, solver options [| run conditions])

The implementation version (`impl_version`) is a fingerprint of the code that ran, so a
record made by older solver code never satisfies a plan; a record without it satisfies
none. The host id (harness.store.machine) names the computer, not its type: a record of
another host of the same type never stands in for this host's run. `RecordIndex` answers, for a list of keys, the latest record that satisfies one.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Optional

from emps_bench.harness.core.errors import BadInput
from emps_bench import impls

_SRC_EXT = (".py", ".cpp", ".hpp", ".h", ".cu", ".cuh", ".txt", ".toml")


def impl_version(name: str) -> str:
    """Fingerprint of the implementation's source folder, or of the files its registry
    entry names in `sources` (and its class's BUILD_ID/VERSION)."""
    spec = impls.get(name)
    if spec.origin:                     # a plugin or an external program: its files, not impls/
        return impls.origin_fingerprint(name)
    root = Path(impls.__file__).resolve().parent / spec.family.replace("-", "_")
    if not root.is_dir():
        root = Path(impls.__file__).resolve().parent / spec.family
    h = hashlib.sha256()
    if spec.sources:                    # implementations sharing a folder, not their files
        files = [root / f for f in sorted(spec.sources)]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise FileNotFoundError(f"impls registry: {name}.sources names missing files {missing}")
    else:
        files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix in _SRC_EXT
                       and "__pycache__" not in p.parts)
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    h.update((Path(impls.__file__).resolve().parent / "base.py").read_bytes())
    ok, _, cls = impls.availability(name)
    if ok and cls is not None:
        bid = getattr(cls, "BUILD_ID", None) or getattr(cls, "VERSION", None)
        if bid:
            h.update(str(bid).encode())
    return h.hexdigest()[:12]


def extra_key(extra: Optional[dict], conditions: Optional[dict] = None) -> str:
    """The solver options as a key, and the conditions the harness made for the run (e.g.
    {"busy_cores": 1}: a core kept busy on purpose; tags.conditions of the record) after
    them: a run under conditions never stands in for a plain one, nor the other way."""
    key = json.dumps(extra or {}, sort_keys=True, separators=(",", ":"), default=str)
    if conditions:
        key += "|" + json.dumps(conditions, sort_keys=True, separators=(",", ":"), default=str)
    return key


def run_key(case_hash: str, impl: str, precision: str, threads: int, steps: int,
            machine_id: str, version: Optional[str], profile: Optional[str],
            extra: Optional[dict], conditions: Optional[dict] = None) -> tuple:
    return (case_hash, impl, precision, int(threads), int(steps), machine_id, version, profile,
            extra_key(extra, conditions))


# a run key's fields, in order
FIELDS = ("case_hash", "impl", "precision", "threads", "steps", "host_id", "impl_version",
          "profile", "extra")
MACHINE = FIELDS.index("host_id")       # the host id's place in a run key
ANY_MACHINE = "*"               # Executor.machines: a record of any host satisfies the task


def _unplaced(key: tuple) -> tuple:
    return key[:MACHINE] + key[MACHINE + 1:]


def record_key(rec: dict) -> tuple:
    tags = rec.get("tags") or {}
    imp = rec.get("impl", {})
    cond = tags.get("conditions")
    return run_key(rec.get("case", {}).get("hash"), imp.get("name"), imp.get("precision"),
                   imp.get("threads", 1) or 1, rec.get("steps_requested", -1) or 0,
                   rec.get("machine", {}).get("host_id"), tags.get("impl_version"),
                   tags.get("profile"), imp.get("extra"),
                   cond if isinstance(cond, dict) else None)


def matches(rec: dict, key: tuple, ignore: tuple = ()) -> bool:
    """Whether the record's key equals `key` in every field but those named in `ignore`
    (FIELDS): e.g. the same run whatever its steps and code version."""
    unknown = set(ignore) - set(FIELDS)
    if unknown:
        raise BadInput(f"run key fields {sorted(unknown)}: not among {FIELDS}")
    return all(a == b for f, a, b in zip(FIELDS, record_key(rec), key) if f not in ignore)


class RecordIndex:
    """Key -> the latest record with status ok or unstable (a failed run is run again),
    and key -> every such record (repeated runs of one point are timing samples)."""

    def __init__(self, records: list[dict]):
        self.latest: dict = {}
        self.all: dict = {}
        self.machines: dict = {}        # key less its machine id -> the machine ids with a record
        for r in records:
            self.add(r)

    def add(self, rec: dict) -> None:
        if rec.get("status") not in ("ok", "unstable"):
            return
        k = record_key(rec)
        self.all.setdefault(k, []).append(rec)
        if k not in self.latest or rec.get("date", "") >= self.latest[k].get("date", ""):
            self.latest[k] = rec
        self.machines.setdefault(_unplaced(k), set()).add(k[MACHINE])

    def get(self, keys, machines=None) -> Optional[dict]:
        """The record of the first key (preferred first) that has one. `machines`: None,
        the keys as given; a set of machine ids, the keys with any of them in place of
        theirs; ANY_MACHINE, the keys on any machine (the latest record of those found)."""
        for k in keys:
            if machines is None:
                if k in self.latest:
                    return self.latest[k]
                continue
            found = self.machines.get(_unplaced(k), set())
            ids = found if machines == ANY_MACHINE else found & set(machines)
            recs = [self.latest[k[:MACHINE] + (m,) + k[MACHINE + 1:]] for m in ids]
            if recs:
                return max(recs, key=lambda r: r.get("date", ""))
        return None

    def samples(self, key: tuple) -> list:
        return self.all.get(key, [])
