"""The availability files of `emps bench` (results/availability/<machine_slug>/<host_id>.json):
which implementations can run on a host and why not. One reader for the bench, which updates
its host's file, and the report, which names the reason of every "not run here" row."""

from __future__ import annotations

import json
from pathlib import Path

from emps_bench.harness.core.paths import InputError, read_bounded

MAX_BYTES = 4 * 2**20


def read_availability(p: Path) -> tuple[dict | None, str | None]:
    """(the availability file's content, None) when it has the shape the report and the bench
    rely on ({machine: {...}, impls: {name: {ok: bool, reason: str | None}}}), else (None, why)."""
    try:
        d = json.loads(read_bounded(p, "availability file", MAX_BYTES).decode("utf-8"))
    except (InputError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        return None, f"not a readable JSON file ({str(exc)[:160]})"
    if not isinstance(d, dict) or not isinstance(d.get("machine"), dict) \
            or not isinstance(d.get("impls"), dict):
        return None, "not an object with a 'machine' object and an 'impls' object"
    m = d["machine"]
    for k in ("machine_id", "machine_slug", "host_id", "host_name", "cpu_model"):
        if m.get(k) is not None and not (isinstance(m[k], str) and len(m[k]) <= 4096):
            return None, f"machine.{k}: not a string"
    if not isinstance(m.get("machine_id"), str):
        return None, "machine.machine_id: missing"
    if m.get("gpus") is not None and not (isinstance(m["gpus"], list) and all(
            isinstance(g, dict) and isinstance(g.get("name"), str) for g in m["gpus"])):
        return None, "machine.gpus: not a list of objects with a name"
    for name, a in d["impls"].items():
        if not (isinstance(a, dict) and isinstance(a.get("ok"), bool)
                and (a.get("reason") is None or isinstance(a.get("reason"), str))):
            return None, f"impls.{name[:64]}: not {{ok: true|false, reason: text}}"
    return d, None

