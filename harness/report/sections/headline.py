"""The report's headline: per machine, the fastest CPU and GPU implementation with its time for
the paper's 1 s dam break (Table 1), its speed-up over the paper's figure for the same row,
whether the implementations agree, and the water front's error against the experiment; then
why the others did not run, short (from the same per-machine data as Table 1)."""

from __future__ import annotations

import numpy as np

from emps_bench import impls
from emps_bench.harness.core import present as fmt
from emps_bench.harness.core import reasons
from emps_bench.harness.core.present import short_machine
from emps_bench.harness.report.common import BASE, DAGGER
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.store import rows as tables

AGREE_STEPS_MIN = 100       # a run with fewer steps has no front curve to compare


def front_agreement(rows, by_id: dict) -> tuple:
    """(ok, text): every run's water front (front_x, m) within 1 l0 of the baseline's at every
    common output (EMPS-SPEC section 5, observables mode); None when fewer than two runs
    have a front curve."""
    curves = []
    for _, r in rows.iterrows():
        rec = by_id.get(r["record_id"])
        s = (rec or {}).get("series") or {}
        if rec is None or r["steps"] < AGREE_STEPS_MIN or len(s.get("front_x") or []) < 2:
            continue
        curves.append((r, np.asarray(s["step"], float), np.asarray(s["front_x"], float)))
    if len(curves) < 2:
        return None, "-"
    ref = next((c for c in curves if c[0]["impl"] == BASE and c[0]["threads"] == 1), None)
    ref = ref or max(curves, key=lambda c: c[0]["steps"])
    tol = float(ref[0]["spacing"])
    bad, n, horizon = [], 0, None
    for r, st, fx in curves:
        if r["record_id"] == ref[0]["record_id"]:
            continue
        hi = min(st.max(), ref[1].max())
        q = ref[1][ref[1] <= hi]
        if len(q) < 2:
            continue
        n += 1
        horizon = hi if horizon is None else min(horizon, hi)
        err = float(np.nanmax(np.abs(np.interp(q, st, fx) - np.interp(q, ref[1], ref[2]))))
        if not err <= tol:
            bad.append(f"{r['impl']} {int(r['threads'])}T ({err:.3g} m)")
    if not n:
        return None, "-"
    span = f"{horizon * float(by_id[ref[0]['record_id']]['case']['dt']):.2g} s"
    who = f"{ref[0]['impl']} {int(ref[0]['threads'])}T"
    if bad:
        return False, f"FAIL: {', '.join(bad)} beyond 1 l0 of {who} (first {span})"
    return True, f"pass: {n} run{'s' if n > 1 else ''} within 1 l0 of {who} (first {span})"


class Headline:
    order = 10
    writes = ()

    def _fastest(self, sub, device: str):
        """The fastest plain float64 run of `device`, like for like: among the runs over the
        horizon (steps) that most implementations of the machine were measured over (ties:
        the longer), the lowest ms/step; the slow reference, measured over a few steps only,
        is not a candidate. None without such a run."""
        if sub is None or sub.empty:
            return None
        d = sub[(sub["device"] == device) & sub["run_s"].notna() & ~sub["phase_timing"]
                & (sub["options"].fillna("") == "") & (sub["precision"] == "f64")]
        d = d[~d["impl"].map(lambda n: n in impls.REGISTRY and impls.get(n).slow)]
        if d.empty:
            return None
        counts = d.groupby("steps")["impl"].nunique()
        steps = max(counts.index, key=lambda st: (counts[st], st))
        d = d[d["steps"] == steps]
        return d.sort_values(["ms_per_step", "record_id"], kind="stable").iloc[0]

    def _fast_cell(self, r) -> str:
        if r is None:
            return "-"
        return (f"`{r['impl']}` {int(r['threads'])}T: {fmt.fsec(r['run_s'])} s"
                f"{DAGGER if r['extrapolated'] else ''} ({int(r['steps']):,} steps measured, "
                f"`{r['record_id']}`)")

    @staticmethod
    def paper_best(device: str) -> tuple:
        """(label, seconds) of the paper's fastest Table 1 figure on `device` (its rows that
        the registry's implementations of that device stand beside)."""
        labels = {lab for s in impls.REGISTRY.values() if s.device == device
                  for lab in s.paper if lab in tables.PAPER_TABLE1}
        if device == "cpu":      # a CPU row no GPU implementation claims
            labels -= {lab for s in impls.REGISTRY.values() if s.device == "gpu" for lab in s.paper}
        if not labels:
            return None, None
        lab = min(sorted(labels), key=lambda x: tables.PAPER_TABLE1[x])
        return lab, tables.PAPER_TABLE1[lab]

    def _paper_cell(self, r, device: str) -> str:
        lab, ps = self.paper_best(device)
        if r is None or not ps or not r["run_s"]:
            return "-"
        return f"{ps / r['run_s']:.2f}x (paper's fastest {device.upper()}: {lab}, {ps:,.2f} s)"

    def _front_cell(self, ctx: Context, sub) -> str:
        """The front error against Martin & Moyce of this machine's longest current run."""
        if sub is None or sub.empty:
            return "-"
        d = sub[~sub["phase_timing"]].sort_values(["steps", "record_id"], ascending=[False, True])
        for _, r in d.iterrows():
            rec = ctx.by_id.get(r["record_id"])
            if rec is None or r["steps"] < AGREE_STEPS_MIN or not (rec.get("series") or {}).get("front_T"):
                continue
            e = ctx.front_rms(rec, r)
            if not e["n_points"]:
                return f"- (longest run {e['t_end_s']:.2g} s: before the first experimental point)"
            return (f"RMS {e['rms_Z']:.3f} in Z over {e['t_end_s']:.2g} s ({r['impl']}, "
                    f"`{r['record_id']}`)")
        return "-"

    def build(self, ctx: Context) -> Part:
        return Part(self.markdown(ctx))

    def markdown(self, ctx: Context) -> list[str]:
        rows = []
        notes = []
        t1 = ctx.dam3d_by_machine()
        for mid in sorted(ctx.machines):
            cmp, sub, notrun = t1.get(mid, (None, None, []))
            if sub is None or sub.empty:
                continue            # no dam_break_3d run on this machine: nothing to headline
            cpu, gpu = self._fastest(sub, "cpu"), self._fastest(sub, "gpu")
            ok, agree = front_agreement(cmp, ctx.by_id) if cmp is not None and not cmp.empty \
                else (None, "-")
            m = ctx.machines[mid]
            name = short_machine(tables.with_cores(m.get("cpu_model", "?"), m))
            if m.get("gpus"):
                name += f"; {short_machine(m['gpus'][0].get('name', 'GPU'))}"
            if gpu is None:
                gpu_why = [why for why, names in reasons.grouped(dict(notrun))
                           if any(self._is_gpu(n) for n in names)]
                gpu_cell = f"not run ({gpu_why[0]})" if gpu_why else "-"
            else:
                gpu_cell = self._fast_cell(gpu)
            rows.append([f"{name} (`{mid}`)", self._fast_cell(cpu), self._paper_cell(cpu, "cpu"),
                         gpu_cell, self._paper_cell(gpu, "gpu"), agree, self._front_cell(ctx, sub)])
            for line in reasons.lines(dict(notrun), prefix="not run"):
                notes.append(f"- `{mid}`: {line}")
        if not rows:
            return ["## Headline", "", "_no current dam_break_3d records_", ""]
        return ["## Headline", "",
                "dam_break_3d, the paper's 1 s run (Table 1), per machine: the fastest CPU and GPU "
                "implementation (like for like: among the runs over the horizon most "
                "implementations of that machine were measured over), its speed-up over the "
                f"paper's fastest figure of that kind ({tables.PAPER_MACHINE}; > 1: faster than the "
                "paper), whether the implementations agree (water front within "
                f"one particle spacing of `{BASE}`'s) and the front's error against Martin & "
                "Moyce. Details in the tables below.", "",
                fmt.md_table(rows, ["machine", "fastest CPU (1 s run)", "x paper",
                                       "fastest GPU (1 s run)", "x paper", "agreement",
                                       "front error"]), "",
                f"{DAGGER} extrapolated from the measured steps (the cost per step grows as the "
                "column collapses, so a short horizon underestimates the whole run).", ""] \
            + (["Not run:", ""] + notes + [""] if notes else [])

    @staticmethod
    def _is_gpu(name: str) -> bool:
        return name in impls.REGISTRY and impls.get(name).device == "gpu"
