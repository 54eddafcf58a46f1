"""The implementation contract (impls/CONTRACT.md) as checks that run on any registered
implementation, built in, plugin or external program: the declared precisions run and agree
with the reference (1e-12 m after 1 step, 1e-9 m after 20 in float64; every other precision
by observables), prepare() leaves the state alone, threaded implementations give the same
flow at every thread count, phase times have the declared shape and timing them changes
nothing, options outside the schema are refused with one message, and an implementation
that cannot run here says why.

`emps check --contract NAME` prints the table of `run_contract`; tests/test_contract.py calls
the same checks, one test per check and implementation. A check returns a short detail when
it passes, raises `Failure` when it does not and `Skip` when it does not apply here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import Driver, states_at
from emps_bench.harness.run.runner import RunConfig, RunError, run_case
from emps_bench.impls.base import Unavailable

CASE = "dam_break_2d"
STEPS = 20          # short enough for python, long enough for the front to move


class Failure(AssertionError):
    """The implementation breaks the contract; the message says how."""


class Skip(Exception):
    """The check does not apply to this implementation here; the message says why."""


def expect(cond, msg: str) -> None:
    if not cond:
        raise Failure(msg)


class Context:
    """The scene, the parameters and the reference's states, computed once and shared by
    every check (and every implementation) of one session."""

    def __init__(self, case: str = CASE, steps: int = STEPS):
        self.case = load_case(case)
        self.scene = build_scene(self.case)
        self.params = derive_params(self.case)
        self.steps = steps
        self._ref: Optional[dict] = None

    def initial(self):
        return self.scene.initial_state()

    def reference(self) -> dict:
        if self._ref is None:
            self._ref, _, _ = states_at(impls.role_of("reference"), self.params, self.initial(),
                                        [1, self.steps])
        return self._ref


def require(name: str) -> None:
    ok, reason, _ = impls.availability(name)
    if not ok:
        raise Skip(f"{name} unavailable: {reason}")


def _fluid_front(st, l0):
    fl = st.types == 0
    return float(st.pos[fl, 0].max() + 0.5 * l0) if fl.any() else float("nan")


def check_precisions(name: str, ctx: Context) -> str:
    """f64: the spec's agreement with the reference; every other precision by observables."""
    require(name)
    spec = impls.get(name)
    ref = ctx.reference()
    ref1, refn = ref[1], ref[ctx.steps]
    done = []
    for prec in spec.precisions:
        states, _, _ = states_at(name, ctx.params, ctx.initial(), [1, ctx.steps], prec,
                                 2 if spec.threads else 1)
        st = states[ctx.steps]
        if prec == "f64":
            d1 = float(np.abs(states[1].pos - ref1.pos).max())
            expect(d1 < 1e-12, f"f64: max |dx| after 1 step {d1:.3e} m, allowed 1e-12")
        expect(st.pos.dtype == np.float64 and st.pos.shape == refn.pos.shape,
               f"{prec}: state() gave {st.pos.dtype} {st.pos.shape}, expected float64 {refn.pos.shape}")
        expect(np.array_equal(st.types, refn.types), f"{prec}: particle types differ after {ctx.steps} steps")
        expect(np.isfinite(st.pos).all() and np.isfinite(st.prs).all(), f"{prec}: non-finite state")
        dx = float(np.abs(st.pos - refn.pos).max())
        if prec == "f64":
            expect(dx < 1e-9, f"f64: max |dx| after {ctx.steps} steps {dx:.3e} m, allowed 1e-9")
        else:   # a separate configuration, compared by observables (spec section 5)
            expect(dx < 1e-4, f"{prec}: max |dx| {dx:.3e} m, allowed 1e-4")
            df = abs(_fluid_front(st, ctx.params.l0) - _fluid_front(refn, ctx.params.l0))
            expect(df < ctx.params.l0, f"{prec}: water front off by {df:.3e} m, allowed l0")
            p_ref, p = refn.prs.max(), st.prs.max()
            expect(abs(p - p_ref) <= 0.05 * p_ref + 1.0, f"{prec}: max pressure {p:.6g}, reference {p_ref:.6g}")
        done.append(f"{prec} |dx| {dx:.1e} m")
    return ", ".join(done)


def check_prepare(name: str, ctx: Context) -> str:
    require(name)
    st0 = ctx.initial()
    with Driver(name, ctx.params) as d:
        d.load(st0)
        before = d.state()
        d.prepare()
        d.prepare()                      # twice: idempotent
        after = d.state()
        for what, a, b in (("pos before prepare", before.pos, st0.pos), ("pos", after.pos, st0.pos),
                           ("vel before prepare", before.vel, st0.vel), ("vel", after.vel, st0.vel),
                           ("types", after.types, st0.types)):
            expect(np.array_equal(a, b), f"prepare() changed the state ({what})")
        d.advance(1)
        expect(d.step == 1 and not np.array_equal(d.state().pos, st0.pos), "advance(1) moved nothing")
    return "state unchanged by prepare() twice; advance(1) moves it"


def check_threads(name: str, ctx: Context) -> str:
    if not impls.get(name).threads:
        raise Skip(f"{name} is single-threaded")
    require(name)
    st1, _, _ = states_at(name, ctx.params, ctx.initial(), [ctx.steps], "f64", 1)
    st2, _, _ = states_at(name, ctx.params, ctx.initial(), [ctx.steps], "f64", 2)
    a, b = st1[ctx.steps], st2[ctx.steps]
    expect(np.array_equal(a.types, b.types), "1 and 2 threads: particle types differ")
    dx = float(np.abs(a.pos - b.pos).max())
    expect(dx < 1e-12, f"1 and 2 threads: max |dx| {dx:.3e} m, allowed 1e-12")
    return f"1 vs 2 threads |dx| {dx:.1e} m"


def check_phase_times(name: str, ctx: Context) -> str:
    require(name)
    spec = impls.get(name)
    extra = {"phase_timing": True} if spec.phases else {}
    with Driver(name, ctx.params, extra=extra) as d:
        d.load(ctx.initial())
        d.prepare()
        d.advance(3)
        pt = d.phase_times()
    expect(isinstance(pt, dict), f"phase_times() gave {type(pt).__name__}, not a dict")
    if spec.phases:
        expect(pt, f"{name} declares phases but reports none")
        expect(all(isinstance(v, float) and v >= 0.0 for v in pt.values()),
               f"phase times must be seconds >= 0: {pt}")
        return ", ".join(sorted(pt))
    expect(pt == {}, f"{name} declares no phases but reports {sorted(pt)}")
    return "none declared, none reported"


def check_phase_timing_neutral(name: str, ctx: Context) -> str:
    """Timing each phase separately computes the same flow (to rounding)."""
    if not impls.get(name).phases:
        raise Skip(f"{name} declares no phase times")
    require(name)
    plain, _, _ = states_at(name, ctx.params, ctx.initial(), [ctx.steps])
    timed, _, _ = states_at(name, ctx.params, ctx.initial(), [ctx.steps], extra={"phase_timing": True})
    expect(np.array_equal(plain[ctx.steps].types, timed[ctx.steps].types), "phase timing changed the types")
    dx = float(np.abs(plain[ctx.steps].pos - timed[ctx.steps].pos).max())
    expect(dx < 1e-12, f"phase timing changed positions by {dx:.3e} m")
    return f"|dx| {dx:.1e} m"


def out_of_range(opt):
    """A value each option kind must refuse."""
    if opt.kind in ("int", "float"):
        return opt.max + 1
    if opt.kind == "choice":
        return "no-such-choice"
    if opt.kind == "bool":
        return "maybe"
    return "\n" * 100


def _refusal(name: str, ctx: Context, extra: dict) -> str:
    try:
        run_case(ctx.case, RunConfig(impl=name, steps=1, record=False, extra=extra))
    except RunError as exc:
        return str(exc)
    raise Failure(f"options {extra} were accepted")


def check_option_range(name: str, ctx: Context) -> str:
    """Every declared option, given a value outside its range, is refused before anything is
    built, naming the implementation, the option and what is allowed."""
    schema = impls.get(name).options
    if not schema:
        raise Skip(f"{name} declares no options")
    for key, opt in schema.items():
        msg = _refusal(name, ctx, {key: out_of_range(opt)})
        expect(key in msg and name in msg and "allowed" in msg,
               f"option {key}: the refusal must name {name}, {key} and what is allowed: {msg}")
    return f"{len(schema)} option(s) refused out of range"


def check_unknown_option(name: str, ctx: Context) -> str:
    """Checked before availability: the same message on every machine."""
    msg = _refusal(name, ctx, {"no_such_option": 1})
    expect("no_such_option" in msg and name in msg and "allowed options" in msg,
           f"the refusal must name {name}, the option and the allowed options: {msg}")
    return "refused by name"


def check_availability(name: str, ctx: Optional[Context] = None) -> str:
    ok, reason, cls = impls.availability(name)
    if ok:
        expect(reason is None and cls is not None, f"available with a reason {reason!r} or no class")
        return "available"
    expect(isinstance(reason, str) and reason.strip() and "\n" not in reason,
           f"unavailable without a one-line reason: {reason!r}")
    expect(cls is None, "unavailable but a class was returned")
    try:
        impls.solver_class(name)
    except Unavailable:
        return f"unavailable: {reason}"
    raise Failure("solver_class() did not raise Unavailable")


CHECKS: dict[str, Callable] = {
    "precisions": check_precisions,
    "prepare": check_prepare,
    "threads": check_threads,
    "phase-times": check_phase_times,
    "phase-timing": check_phase_timing_neutral,
    "option-range": check_option_range,
    "unknown-option": check_unknown_option,
    "availability": check_availability,
}


@dataclass
class Outcome:
    check: str
    status: str         # "pass" | "fail" | "skip"
    detail: str = ""


def run_contract(name: str, ctx: Optional[Context] = None, only=None) -> list[Outcome]:
    """Every check (or those named in `only`) on one implementation; never raises for a
    failing implementation: its exception is the check's failure, with the class's name and
    a failure detector where it has one (an external program's timeout, exit, ...)."""
    impls.get(name)
    ctx = ctx or Context()
    out = []
    for key, fn in CHECKS.items():
        if only and key not in only:
            continue
        try:
            out.append(Outcome(key, "pass", fn(name, ctx)))
        except Skip as exc:
            out.append(Outcome(key, "skip", str(exc)))
        except Failure as exc:
            out.append(Outcome(key, "fail", str(exc)))
        except Exception as exc:      # the implementation raised: a failure of this check
            det = getattr(exc, "detector", None)
            out.append(Outcome(key, "fail", (f"[{det}] " if det else "") + f"{type(exc).__name__}: {exc}"))
    return out


def table(name: str, outcomes: list[Outcome]) -> str:
    spec = impls.get(name)
    src = (spec.origin or {}).get("distribution") or (spec.origin or {}).get("spec_file") or "built in"
    lines = [f"contract of {name} ({src}), {CASE}, reference {impls.role_of('reference')}",
             f"{'check':16s} {'result':6s}  detail"]
    for o in outcomes:
        detail = " ".join(o.detail.split())
        lines.append(f"{o.check:16s} {o.status.upper() if o.status == 'fail' else o.status:6s}  {detail[:300]}")
    n_fail = sum(o.status == "fail" for o in outcomes)
    lines.append(f"{len(outcomes) - n_fail} of {len(outcomes)} checks pass or do not apply; "
                 + ("CONTRACT BROKEN" if n_fail else "contract kept"))
    return "\n".join(lines)
