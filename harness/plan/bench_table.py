"""The side-by-side table `emps bench` prints after its plan: per case, this host's runs
in report order (the one table of harness.store.side_by_side: ms/step, spread,
ns/particle-step, the ratios), then the notes under it: the slow reference's shorter
horizon and why the others did not run, short."""

from __future__ import annotations

import sys

from emps_bench import impls
from emps_bench.harness.core import present as fmt
from emps_bench.harness.core import reasons
from emps_bench.harness.store import machine
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store import side_by_side
from emps_bench.harness.store.noise import busy_cores, core_taken, unstable_reason


def _unstable_lines(recs: list[dict], out) -> None:
    """One line per row of a printed table whose timing was unstable, with the reason."""
    for r in recs:
        why = unstable_reason(r)
        if why:
            print(f"  {tables.UNSTABLE_MARK} {r['impl']['name']} {r['impl']['threads']}T "
                  f"(record {r['id']}): unstable timing: {why}", file=out)


def core_lines(recs: list[dict]) -> list[str]:
    """One line per threaded run measured with a core taken: by the harness's own spinner
    (a busy-core run) or by other work (harness.store.noise.core_taken)."""
    out = []
    for r in recs:
        why = core_taken(r)
        if why:
            out.append(f"  {tables.UNSTABLE_MARK if not busy_cores(r) else '*'} "
                       f"{r['impl']['name']} {r['impl']['threads']}T (record {r['id']}): "
                       f"measured with a core taken: {why}")
    return out


def print_comparison(ctx, recs: list[dict], out=None) -> None:
    """The side-by-side table of the bench's cases on this host (harness.store.side_by_side,
    from rows: no pandas needed), its headline ratios, the runs with a speed device off, then
    the notes under it."""
    out = out or sys.stdout
    if not recs:
        return
    hid = machine.machine_info()["host_id"]
    rows = [r for r in tables.rows_of(recs) if r["host_id"] == hid]
    for case in sorted({r["case"] for r in rows}):
        sub = [r for r in rows if r["case"] == case and r["spacing"] is not None]
        for h in sorted({r["case_hash"] for r in sub}):
            _print_case(case, [r for r in sub if r["case_hash"] == h], recs, out)
    for line in core_lines(recs):
        print(line, file=out)
    _notes(ctx, recs, out)


def _print_case(case: str, d: list[dict], recs: list[dict], out) -> None:
    cmp = side_by_side.comparison_of(d)
    if not cmp:
        return
    rows, headers = tables.comparison_rows(cmp)
    print(f"\n{case} (spacing {d[0]['spacing']} m, {int(d[0]['particles'] or 0):,} particles) on "
          f"{d[0]['machine']}:", file=out)
    print(fmt.text_table(rows, headers), file=out)
    ids = {r["record_id"] for r in cmp}
    _unstable_lines([r for r in recs if r.get("id") in ids], out)
    for k, v in side_by_side.ratios(cmp).items():
        print(f"  {k}: {v:.2f}" if "efficiency" not in k else f"  {k}: {v:.0%}", file=out)
    for r in side_by_side.devices_of(d, cmp):
        busy = "busy_cores=" in (r["options"] or "")
        one = next((x for x in cmp if x["impl"] == r["impl"] and x["threads"] == 1
                    and x["precision"] == r["precision"] and x["steps"] == r["steps"]), None)
        vs1 = (f", {one['ms_per_step'] / r['ms_per_step']:.2f}x its 1T run's speed"
               if busy and one and r["ms_per_step"] else "")
        print(f"  {r['impl']} {r['threads']}T with {r['options']}"
              f"{' (a core kept busy on purpose)' if busy else ''}: "
              f"{fmt.fnum(r['ms_per_step'], '{:.2f}')} ms/step, "
              f"{fmt.fnum(r['slowdown'], '{:.2f}')}x the plain run's time{vs1}", file=out)


def _notes(ctx, recs: list[dict], out) -> None:
    """Under the table: the slow implementations' shorter horizon, then why the others did
    not run (short, once per reason)."""
    slow = sorted({(r["impl"]["name"], r["steps"]) for r in recs
                   if impls.get(r["impl"]["name"]).slow} if recs else set())
    common = sorted({r["steps"] for r in recs if r["impl"]["name"] in impls.REGISTRY
                     and not impls.get(r["impl"]["name"]).slow})
    for name, steps in slow:
        if common == [steps]:
            continue
        print(f"  {tables.HORIZON_MARK} {name}: {steps} steps only (too slow for the common "
              f"horizon{' of ' + str(common[0]) + ' steps' if len(common) == 1 else ''}); its "
              f"ratios compare different steps", file=out)
    for line in reasons.lines(ctx.notrun):
        print(f"  {line}", file=out)
