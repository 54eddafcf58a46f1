"""Agreement between implementations (spec section 5), float64, same initial state.

Up to 100 steps: every particle's position within the tolerance of the first
implementation named (the reference): 1e-12 m after one step, 1e-9 m up to
100 steps; types identical. Beyond 100 steps the state is chaotic, so the runs
are compared by observables: water-front curve within 1 l0 at every output and
the ghost count within 1% of the particles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from emps_bench.harness.core.errors import BadInput
from emps_bench import impls
from emps_bench.harness.case.case import Case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.run.drive import Driver
from emps_bench.harness.run.runner import RunConfig, build_scene_cached, check_memory, run_case, validate_config
from emps_bench.harness.run.stability import Monitor
from emps_bench.impls.base import State

STATE_STEPS_MAX = 100


FRONT_TOL_L0 = 1.0        # water front within 1 l0 at every output ...
GHOST_TOL_PCT = 1.0       # ... and the ghost count within 1 % of the particles


def position_tolerance(steps: int) -> float:
    return 1e-12 if steps <= 1 else 1e-9


def state_agreement(ref: State, got: State, steps: int) -> dict:
    """The agreement rule on states after `steps` steps from one initial state: every
    particle's position within position_tolerance(steps) of the reference's (NaN: never),
    types identical. `dx`: each particle's largest coordinate difference."""
    dx = np.abs(got.pos - ref.pos).max(axis=1)
    dx = np.where(np.isnan(dx), np.inf, dx)
    types_equal = bool(np.array_equal(got.types, ref.types))
    mx = float(dx.max()) if dx.size else 0.0
    tol = position_tolerance(steps)
    return {"max_dx": mx, "tol": tol, "types_equal": types_equal,
            "ok": mx <= tol and types_equal, "dx": dx}


def observable_agreement(a: dict, b: dict, l0: float, n_particles: int) -> dict:
    """The agreement rule on observable series (a run's `series`) beyond the chaotic
    horizon, at the output steps both have: water front (front_x, when recorded) within
    FRONT_TOL_L0 l0, ghost count within GHOST_TOL_PCT % of the particles."""
    common = sorted(set(a["step"]) & set(b["step"]))
    ia = {st: k for k, st in enumerate(a["step"])}
    ib = {st: k for k, st in enumerate(b["step"])}

    def at(series, index, name):
        return np.array([series[name][index[st]] for st in common], float)
    if "front_x" in a and "front_x" in b:
        front = (float(np.nanmax(np.abs(at(a, ia, "front_x") - at(b, ib, "front_x"))) / l0)
                 if common else float("nan"))
    else:
        front = 0.0
    ghost = (float(np.max(np.abs(at(a, ia, "n_ghost") - at(b, ib, "n_ghost"))) / n_particles * 100)
             if common else float("nan"))
    return {"outputs_compared": len(common), "front_dev_l0": front, "ghost_dev_pct": ghost,
            "ok": bool(common) and front <= FRONT_TOL_L0 and ghost <= GHOST_TOL_PCT}


@dataclass
class CheckResult:
    ok: bool
    mode: str                     # "state" | "observables"
    steps: int
    reference: str
    rows: list = field(default_factory=list)      # per implementation summary
    worst: list = field(default_factory=list)     # largest differences
    skipped: dict = field(default_factory=dict)   # impl -> reason
    unstable: dict = field(default_factory=dict)  # impl -> (detector, detail), as `emps run` classifies it

    @property
    def verdict(self) -> str:
        """AGREE, DISAGREE, or where a run went unstable (as `emps run` would classify it)
        'agree, but unstable: <impl>: <detector>' / 'DISAGREE, and unstable: ...'."""
        if not self.unstable:
            return "AGREE" if self.ok else "DISAGREE"
        what = "; ".join(f"{n}: {d[0]}" for n, d in self.unstable.items())
        return (f"agree, but unstable: {what}" if self.ok else f"DISAGREE, and unstable: {what}")

    @property
    def exit_status(self) -> int:
        """0 only where every implementation agrees and no run went unstable."""
        return 0 if self.ok and not self.unstable else 1

    def table(self) -> str:
        lines = [f"agreement check ({self.mode}), {self.steps} steps, reference {self.reference}"]
        if self.mode == "state":
            lines.append(f"{'impl':18s} {'max |dx| [m]':>14s} {'tol [m]':>9s} {'types':>8s} {'result':>7s}")
            for r in self.rows:
                lines.append(f"{r['impl']:18s} {r['max_dx']:14.3e} {r['tol']:9.0e} "
                             f"{'same' if r['types_equal'] else 'DIFFER':>8s} {'ok' if r['ok'] else 'FAIL':>7s}")
            if self.worst:
                lines.append("largest differences:")
                lines.append(f"  {'impl':16s} {'particle':>8s} {'type':>5s} {'|dx| [m]':>11s}  position (ref)")
                for w in self.worst:
                    lines.append(f"  {w['impl']:16s} {w['particle']:8d} {w['type']:5d} {w['dx']:11.3e}  {w['ref_pos']}")
        else:
            lines.append(f"{'impl':18s} {'max |dfront| [l0]':>18s} {'max dghost [%]':>15s} {'result':>7s}")
            for r in self.rows:
                lines.append(f"{r['impl']:18s} {r['front_dev_l0']:18.3f} {r['ghost_dev_pct']:15.3f} "
                             f"{'ok' if r['ok'] else 'FAIL':>7s}")
        for name, why in self.skipped.items():
            lines.append(f"{name:18s} skipped: {why}")
        for name, (det, detail) in self.unstable.items():
            lines.append(f"{name:18s} unstable: {det}: {detail}")
        return "\n".join(lines)


def _run_state(case: Case, name: str, steps: int, threads: int, state0: State):
    """(state after `steps` steps, None or (detector, detail)): the run watched as `emps run`
    watches it (harness.run.stability.Monitor at every run.stability.check_every steps and
    at the last); an unstable run stops where its detector fired."""
    validate_config(case, RunConfig(impl=name, threads=threads, precision="f64"))
    params = derive_params(case)
    monitor = Monitor(case, params, state0)
    every = int(case.data["run"]["stability"]["check_every"])
    checks = sorted(set(range(every, steps, every)) | {steps})
    with Driver(name, params, "f64", threads) as d:
        d.load(state0)
        d.prepare()
        st, bad = state0, None
        for k in checks:
            d.advance_to(k)
            st = d.state()
            bad = monitor.check(k, st)
            if bad:
                return st, (bad[0], f"{bad[1]} (step {k})")
        return st, None


def check(case: Case, names: list[str], steps: int, threads: int = 1,
          worst_n: int = 8, skip_unavailable: bool = False) -> CheckResult:
    for n in names:
        impls.get(n)  # unknown names fail before anything runs
    skipped = {}
    run_names = []
    for n in names:
        ok, reason, _ = impls.availability(n)
        if ok:
            run_names.append(n)
        elif skip_unavailable:
            skipped[n] = reason
        else:
            raise impls.Unavailable(f"{n} is not available here: {reason}")
    if len(run_names) < 2:
        raise BadInput(f"--impls: need at least two available implementations, got {run_names}")
    for n in run_names:       # bounded options and the whole run's memory, before any allocation
        spec, _ = validate_config(case, RunConfig(impl=n, steps=steps,
                                                  threads=impls.get(n).clamp_threads(threads),
                                                  precision="f64"))
        check_memory(case, spec, "f64", steps)
    if steps <= STATE_STEPS_MAX:
        return _check_state(case, run_names, steps, threads, worst_n, skipped)
    return _check_observables(case, run_names, steps, threads, skipped)


def _check_state(case, names, steps, threads, worst_n, skipped) -> CheckResult:
    scene = build_scene_cached(case)
    state0 = scene.initial_state()
    states, unstable = {}, {}
    for n in names:
        states[n], bad = _run_state(case, n, steps, impls.get(n).clamp_threads(threads), state0)
        if bad:
            unstable[n] = bad
    ref = names[0]
    rs = states[ref]
    res = CheckResult(ok=True, mode="state", steps=steps, reference=ref, skipped=skipped,
                      unstable=unstable)
    worst = []
    for n in names[1:]:
        agree = state_agreement(rs, states[n], steps)
        dx = agree.pop("dx")
        res.ok &= agree["ok"]
        res.rows.append({"impl": n, **agree})
        for i in np.argsort(dx)[::-1][:worst_n]:
            worst.append({"impl": n, "particle": int(i), "type": int(rs.types[i]), "dx": float(dx[i]),
                          "ref_pos": np.array2string(rs.pos[i], precision=6)})
    res.worst = sorted(worst, key=lambda w: -w["dx"])[:worst_n]
    return res


def _check_observables(case, names, steps, threads, skipped) -> CheckResult:
    series, unstable = {}, {}
    for n in names:
        cfg = RunConfig(impl=n, steps=steps, threads=impls.get(n).clamp_threads(threads),
                        precision="f64", record=False, warmup_steps=0)
        rec = run_case(case, cfg)
        series[n] = rec.series
        if rec.record.get("status") != "ok":
            fail = rec.record.get("failure") or {}
            unstable[n] = (fail.get("detector") or rec.record.get("status"),
                           f"{fail.get('detail', '')} (step {fail.get('step')})")
    ref = names[0]
    l0 = case.spacing
    n_part = build_scene_cached(case).n
    res = CheckResult(ok=True, mode="observables", steps=steps, reference=ref, skipped=skipped,
                      unstable=unstable)
    for n in names[1:]:
        a, b = series[ref], series[n]
        agree = observable_agreement(a, b, l0, n_part)
        ok = agree["ok"] and len(a["step"]) == len(b["step"])
        res.ok &= ok
        res.rows.append({"impl": n, "front_dev_l0": agree["front_dev_l0"],
                         "ghost_dev_pct": agree["ghost_dev_pct"], "ok": ok})
    return res
