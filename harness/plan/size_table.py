"""Cost against size, from the records of `emps bench size`: per machine, implementation and
thread count, the cost per step at each size (case and spacing) in ns per particle-step
(over all particles, walls included: the unit `emps bench` prints) and ns per fluid
particle-step, against the particle count, and whether it stays linear (the largest size's
cost per particle-step over the smallest's). `emps bench size` prints it; the report's
size section (harness.report.sections.size) writes it as a table and a log-log figure."""

from __future__ import annotations

import sys
from typing import Optional

from emps_bench import impls
from emps_bench.harness.core import present as fmt

GROUP = "size"          # the records' tags.group


def _ms(r: dict) -> Optional[float]:
    v = ((r.get("timings") or {}).get("per_step_s") or {}).get("median")
    return float(v) * 1e3 if isinstance(v, (int, float)) and v > 0 else None


def size_rows(records: list[dict]) -> list[dict]:
    """One row per machine x implementation x threads x case hash: the latest record of the
    size plan, by particle count within each implementation."""
    best: dict = {}
    for r in records:
        tags = r.get("tags") or {}
        if tags.get("group") != GROUP or r.get("status") not in ("ok", "unstable"):
            continue
        imp, case = r.get("impl") or {}, r.get("case") or {}
        k = ((r.get("machine") or {}).get("host_id"), imp.get("name"), imp.get("threads"),
             case.get("hash"))
        if k not in best or (r.get("date") or "") >= (best[k].get("date") or ""):
            best[k] = r
    out = []
    for (host, name, thr, _), r in best.items():
        ms = _ms(r)
        parts = r.get("particles") or {}
        n, nf = parts.get("total") or 0, parts.get("fluid") or 0
        noise = (r.get("timings") or {}).get("noise") or {}
        out.append({
            "host_id": host, "machine": (r.get("machine") or {}).get("cpu_model"),
            "impl": name, "threads": int(thr or 1), "case": (r.get("case") or {}).get("name"),
            "spacing": (r.get("case") or {}).get("spacing"), "particles": int(n),
            "fluid": int(nf), "steps": r.get("steps"), "ms_per_step": ms,
            "ns_per_particle_step": ms * 1e6 / n if ms and n else None,
            "ns_per_fluid_particle_step": ms * 1e6 / nf if ms and nf else None,
            "load": noise.get("load_before"), "other_cores": noise.get("other_cores"),
            "record_id": r.get("id")})
    return sorted(out, key=lambda x: (str(x["host_id"]), impls.rank(x["impl"]), x["threads"],
                                      x["particles"]))


def linearity(rows: list[dict]) -> dict:
    """(host, impl, threads) -> the largest size's ns per particle-step over the smallest's
    (1.0: linear cost; only where there are two sizes or more)."""
    out: dict = {}
    groups: dict = {}
    for r in rows:
        if r["ns_per_particle_step"]:
            groups.setdefault((r["host_id"], r["impl"], r["threads"]), []).append(r)
    for k, g in groups.items():
        g = sorted(g, key=lambda r: r["particles"])
        if len(g) > 1:
            out[k] = g[-1]["ns_per_particle_step"] / g[0]["ns_per_particle_step"]
    return out


HEADERS = ["impl", "threads", "case", "spacing [m]", "particles", "fluid", "steps", "ms/step",
           "ns/particle-step", "ns/fluid particle-step", "load", "record"]


def table_rows(rows: list[dict]) -> list[list]:
    return [[r["impl"], r["threads"], r["case"], r["spacing"], f"{r['particles']:,}",
             f"{r['fluid']:,}", r["steps"], fmt.fnum(r["ms_per_step"], "{:.2f}"),
             fmt.fnum(r["ns_per_particle_step"], "{:.1f}"),
             fmt.fnum(r["ns_per_fluid_particle_step"], "{:.1f}"),
             fmt.fnum(r["load"], "{:.2f}"), r["record_id"]] for r in rows]


def print_size(recs: list[dict], out=None) -> None:
    """The size table of the bench's records, then each implementation's linearity."""
    out = out or sys.stdout
    rows = size_rows(recs)
    if not rows:
        return
    print("\ncost against size (ns per particle-step: all particles; per fluid particle-step: "
          "the fluid only):", file=out)
    print(fmt.text_table(table_rows(rows), HEADERS), file=out)
    for (_, name, thr), v in linearity(rows).items():
        print(f"  {name} {thr}T: largest / smallest size, ns per particle-step: {v:.2f}",
              file=out)
