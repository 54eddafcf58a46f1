"""Which runs the validation sections score and how they are named: the cases that name
reference data sets, their current full runs, a run's label, the runs that agree (one legend
entry), and whether a record keeps the case's domain in metres (the convergence studies)."""

from __future__ import annotations

import numpy as np

from emps_bench.harness.case.case import CaseError, list_cases, load_case
from emps_bench.harness.core.present import short_machine
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store.machine import where
from emps_bench.harness.studies.references import named_references
from emps_bench.harness.studies.validate import measurement_current


def cases_with_references() -> list:
    out = []
    for name in list_cases():
        try:
            c = load_case(name)
        except CaseError:
            continue
        if named_references(c):
            out.append(c)
    return out


def full_runs(records: list, case) -> list:
    """Current full runs of the case as in its file (case hash of the unmodified case),
    newest per machine x implementation x threads x precision."""
    h = case.hash
    best: dict = {}
    for r in records:
        c = r.get("case", {})
        if (c.get("name") != case.name or c.get("hash") != h or r.get("status") != "ok"
                or r.get("steps") != case.n_steps):
            continue
        k = (where(r["machine"]), r["impl"]["name"], r["impl"]["threads"], r["impl"]["precision"])
        # prefer a record with current measurements, then the newest
        key = (measurement_current(r, case), r.get("date", ""))
        if k not in best or key > best[k][0]:
            best[k] = (key, r)
    return sorted((v[1] for v in best.values()),
                  key=lambda r: (tables.impl_rank(r["impl"]["name"]), r["impl"]["threads"]))


def run_label(r: dict) -> str:
    m = r.get("machine", {})
    where = (m.get("gpus") or [{}])[0].get("name") if r["impl"].get("device") == "gpu" else m.get("cpu_model")
    return f"{r['impl']['name']} {r['impl']['threads']}T {r['impl']['precision']} ({short_machine(where)})"


def agreeing_groups(curves: list, tol: float) -> list:
    """curves: [(label, x, y)]; groups of curves within tol of the first of the group."""
    groups: list = []
    for lab, x, y in curves:
        x, y = np.asarray(x, float), np.asarray(y, float)
        for g in groups:
            gx, gy = g["x"], g["y"]
            lo, hi = max(gx.min(), x.min()), min(gx.max(), x.max())
            if hi <= lo:
                continue
            q = np.linspace(lo, hi, 200)
            if np.nanmax(np.abs(np.interp(q, x, y) - np.interp(q, gx, gy))) <= tol:
                g["labels"].append(lab)
                break
        else:
            groups.append({"labels": [lab], "x": x, "y": y})
    return groups


def group_label(labels: list) -> str:
    """One legend entry for runs that agree: implementation names once, runs and machines
    counted, wrapped."""
    import textwrap
    if len(labels) == 1:
        return labels[0]
    names = ", ".join(dict.fromkeys(lb.split(" ")[0] for lb in labels))
    machines = len({lb.split(" (")[-1] for lb in labels})
    text = f"{names} ({len(labels)} runs on {machines} machine{'s' if machines > 1 else ''}, within l0/2)"
    return "\n".join(textwrap.wrap(text, 80))


_BASE: dict = {}


def same_domain_in_metres(c: dict) -> bool:
    """A record of the case at another spacing with the domain fixed in metres (only the
    spacing and the pads overridden), or the case as in its file."""
    ov = c.get("overrides") or {}
    if set(ov) - {"geometry.spacing", "geometry.domain.pad_min", "geometry.domain.pad_max"}:
        return False
    name = c["name"]
    if name not in _BASE:
        try:
            _BASE[name] = load_case(name)
        except CaseError:
            _BASE[name] = None
    base = _BASE[name]
    if base is None:
        return False
    try:
        other = load_case(name, ov)
    except CaseError:
        return False
    return all(np.allclose(a, b, atol=1e-9) for a, b in zip(base.domain(), other.domain()))
