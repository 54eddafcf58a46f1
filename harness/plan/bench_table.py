"""The side-by-side table `emps bench` prints after its plan: per case, this host's runs
in report order (ms/step, spread, ns/particle-step, the ratios), then the notes under it: the
slow reference's shorter horizon and why the others did not run, short."""

from __future__ import annotations

import sys

import impls
from harness.core import present as fmt
from harness.core import reasons
from harness.store import machine
from harness.store import rows as tables
from harness.store.noise import unstable_reason


def _plain_comparison(recs: list[dict], out) -> None:
    """The side-by-side table without pandas: per case, the runs of this machine in report
    order, ms/step median (p25-p75), ns/particle-step and the speed-up over the baseline
    where both ran the same steps."""
    hid = machine.machine_info()["host_id"]
    base = impls.role_of("baseline")
    by_case: dict = {}
    for r in recs:
        if r.get("machine", {}).get("host_id") == hid and r.get("timings", {}).get("per_step_s"):
            by_case.setdefault((r["case"]["name"], r["case"]["hash"]), []).append(r)
    for (case, _), rs in sorted(by_case.items()):
        rs.sort(key=lambda r: (impls.rank(r["impl"]["name"]), r["impl"]["threads"], r["impl"]["precision"]))
        ref = next((r for r in rs if r["impl"]["name"] == base and r["impl"]["threads"] == 1
                    and r["impl"]["precision"] == "f64"), None)
        rows = []
        for r in rs:
            ps = r["timings"]["per_step_s"]
            x = (f"{ref['timings']['per_step_s']['median'] / ps['median']:.2f}"
                 if ref is not None and ref["steps"] == r["steps"] else "-")
            rows.append([r["impl"]["name"], r["impl"]["threads"], r["impl"]["precision"],
                         f"{r['steps']}/{r['case']['steps_full']}", f"{ps['median'] * 1e3:.2f}",
                         f"{ps['p25'] * 1e3:.2f}-{ps['p75'] * 1e3:.2f}",
                         f"{r['timings'].get('ns_per_particle_step', float('nan')):.0f}", x,
                         r["id"] + (f" {tables.UNSTABLE_MARK}" if unstable_reason(r) else "")])
        print(f"\n{case} ({rs[0]['particles'].get('total', 0):,} particles):", file=out)
        print(fmt.text_table(rows, ["implementation", "threads", "prec", "steps", "ms/step",
                                       "p25-p75", "ns/particle-step", f"x {base}", "record"]), file=out)
        _unstable_lines(rs, out)


def _unstable_lines(recs: list[dict], out) -> None:
    """One line per row of a printed table whose timing was unstable, with the reason."""
    for r in recs:
        why = unstable_reason(r)
        if why:
            print(f"  {tables.UNSTABLE_MARK} {r['impl']['name']} {r['impl']['threads']}T "
                  f"(record {r['id']}): unstable timing: {why}", file=out)


def print_comparison(ctx, recs: list[dict], out=None) -> None:
    """The side-by-side table of the bench's case on this machine (the full table needs
    pandas, the report extra; without it a plain one)."""
    out = out or sys.stdout
    if not recs:
        return
    import importlib.util
    if importlib.util.find_spec("pandas") is None:
        _plain_comparison(recs, out)
        _notes(ctx, recs, out)
        return
    df = tables.frame(recs)
    df = df[df["host_id"] == machine.machine_info()["host_id"]]
    for case in sorted(set(df["case"])):
        sub = df[(df["case"] == case) & (df["spacing"].notna())]
        for h in sorted(set(sub["case_hash"])):
            d = sub[sub["case_hash"] == h]
            cmp = tables.comparison(d)
            if cmp.empty:
                continue
            rows, headers = tables.comparison_rows(cmp)
            sp = d["spacing"].iloc[0]
            print(f"\n{case} (spacing {sp} m, {int(d['particles'].iloc[0]):,} particles) on "
                  f"{d['machine'].iloc[0]}:", file=out)
            print(fmt.text_table(rows, headers), file=out)
            _unstable_lines([r for r in recs if r.get("id") in set(cmp["record_id"])], out)
            for k, v in tables.ratios(cmp).items():
                print(f"  {k}: {v:.2f}" if "efficiency" not in k else f"  {k}: {v:.0%}", file=out)
            for _, r in tables.devices(d, cmp).iterrows():
                print(f"  {r['impl']} {r['threads']}T with {r['options']}: "
                      f"{fmt.fnum(r['ms_per_step'], '{:.2f}')} ms/step, "
                      f"{fmt.fnum(r['slowdown'], '{:.2f}')}x the plain run's time", file=out)
    _notes(ctx, recs, out)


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
