"""Shared pieces of the report sections: the implementations the tables are relative to,
figure helpers, the availability files."""

from __future__ import annotations

import sys
from pathlib import Path

from emps_bench import impls
from emps_bench.harness.store.availability import read_availability
from emps_bench.harness.store.machine import where

BASE, REF = impls.role_of("baseline"), impls.role_of("reference")
# Table 2's serial row on a machine: the baseline, its paper-style twin, then the other
# serial / parallel CPU implementations (at 1 thread), fastest first
SERIAL_PREF = list(dict.fromkeys(
    [BASE, impls.get(BASE).twin] + impls.by_speed(impls.with_role("parallel") + impls.with_role("serial"))))

DPI = 90
DAGGER = "†"


def load_availability(root: Path) -> dict:
    """where (machine type, and host where named) -> {impl: {'ok', 'reason'}} from
    results/availability/ (<machine_slug>.json, and <machine_slug>/<host_id>.json per host)."""
    out = {}
    for p in sorted((root / "availability").glob("*.json")) + sorted((root / "availability").glob("*/*.json")):
        d, why = read_availability(p)
        if why:
            print(f"emps: warning: {p}: skipped: {why}", file=sys.stderr)
            continue
        mid = where(d["machine"])
        if mid:
            out.setdefault(mid, {}).update(d["impls"])
    return out
