"""Yours beside the published: after `emps bench` prints this host's table, each of its rows
against the published records (the committed `results/records/`, or any records of other
hosts) of the same machine type: the ratio of the per-step medians and both record ids, so a
user sees at once whether this host behaves like the published one of its type.

A row pairs with a record of another host of the same machine type (machine_id: CPU model,
cores, GPUs) and the same case hash, implementation, threads, precision, steps measured,
profile and solver options. Of several, the newest of this row's implementation version is
taken; failing that, the newest of any version, marked: its ratio then mixes a code change
with the machine difference, and the line says which side is older."""

from __future__ import annotations

from typing import Optional

from emps_bench.harness.core import present as fmt
from emps_bench.harness.store import keys, machine
from emps_bench.harness.store.rows import VERSION_MARK


def _key(r: dict) -> tuple:
    imp, case = r.get("impl") or {}, r.get("case") or {}
    return (case.get("hash"), imp.get("name"), imp.get("threads"), imp.get("precision"),
            r.get("steps"), (r.get("tags") or {}).get("profile"),
            keys.extra_key(imp.get("extra"), (r.get("tags") or {}).get("conditions")))


def _ms(r: dict) -> Optional[float]:
    v = ((r.get("timings") or {}).get("per_step_s") or {}).get("median")
    return v * 1e3 if isinstance(v, (int, float)) and v > 0 else None


def _version(r: dict) -> Optional[str]:
    return (r.get("tags") or {}).get("impl_version")


def pairs(mine: list[dict], records: list[dict], minfo: dict) -> tuple[list[dict], int]:
    """Each of this host's timed records with its published counterpart (or None), and the
    number of published records of this machine type."""
    others = [r for r in records if r.get("status") == "ok" and _ms(r)
              and (r.get("machine") or {}).get("machine_id") == minfo["machine_id"]
              and (r.get("machine") or {}).get("host_id") != minfo["host_id"]]
    by_key: dict = {}
    for r in others:
        by_key.setdefault(_key(r), []).append(r)
    out = []
    for r in mine:
        if not _ms(r):
            continue
        cands = sorted(by_key.get(_key(r), []), key=lambda x: x.get("date") or "")
        same = [c for c in cands if _version(c) and _version(c) == _version(r)]
        ref = (same or cands or [None])[-1]
        out.append({"mine": r, "published": ref,
                    "same_version": bool(ref is not None and same)})
    return out, len(others)


def _older(a: dict, b: dict) -> str:
    """Which side's code is older, by the dates of the records that carry it."""
    return "published older" if (b.get("date") or "") < (a.get("date") or "") else "this host older"


def print_beside(mine: list[dict], records: list[dict], out, minfo: Optional[dict] = None) -> None:
    m = minfo or machine.machine_info()
    rows_, n_pub = pairs(mine, records, m)
    if not rows_:
        return
    type_name = f"{fmt.short_machine(m.get('cpu_model') or '?')}, {m.get('logical_cores')} cores"
    if not n_pub:
        print(f"\nno published records of this machine type ({type_name}, {m['machine_id']}) to "
              "compare with: this host's are the first (README: contributing records)", file=out)
        return
    print(f"\nthis host ({machine.host_label(m)}) beside the published records of its machine "
          f"type ({type_name}, {m['machine_id']}); ratio = this host / published ms/step:", file=out)
    table, notes = [], []
    for p in rows_:
        r, ref = p["mine"], p["published"]
        imp = r["impl"]
        if ref is None:
            table.append([imp["name"], imp["threads"], imp["precision"], r["steps"],
                          f"{_ms(r):.3f}", "-", "-", r["id"], "none of this kind"])
            continue
        mark = "" if p["same_version"] else f" {VERSION_MARK}"
        table.append([imp["name"], imp["threads"], imp["precision"], r["steps"], f"{_ms(r):.3f}",
                      f"{_ms(ref):.3f}", f"{_ms(r) / _ms(ref):.2f}{mark}", r["id"],
                      f"{ref['id']} ({machine.host_label(ref.get('machine') or {})})"])
        if not p["same_version"]:
            notes.append(f"  {VERSION_MARK} {imp['name']} {imp['threads']}T: the published record "
                         f"{ref['id']} ran implementation version {_version(ref) or 'unrecorded'}, "
                         f"this host {_version(r) or 'unrecorded'} ({_older(r, ref)}): the ratio "
                         "mixes a code change with the machine difference")
    print(fmt.text_table(table, ["implementation", "threads", "prec", "steps", "ms/step here",
                                 "published", "ratio", "record here", "published record"]), file=out)
    for n in notes:
        print(n, file=out)
