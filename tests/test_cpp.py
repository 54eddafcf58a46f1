"""cpp-specific tests of emps_cpp (cpp-classic, cpp, openmp). The generic tests of every
implementation are in test_agreement.py and test_contract.py (the contract, and what every
implementation declaring it must do: phase names, the skin, cells_per_re, option values);
here: what only the C++ family has (one source for cpp and openmp bit for bit, the cell
subdivision against the classic port, cpp's exact rebuild accounting, the classic bucket
padding check, float32, info, the solver's and the native module's own option guards) and
the long runs (the classic code's particle-count log on dam_break_3d; cpp vs openmp fronts)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import drive, require

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.impls.base import GHOST, Options
from emps_bench.impls.skin import SKIN_COST_DEFAULT

REF = impls.role_of("reference")

PUBLISHED_LOG = {1400: 19134, 1500: 19132, 1600: 19126, 1700: 19126,
                 1800: 19124, 1900: 19124, 2000: 19122, 2100: 19121}
# Ours reproduces the log exactly (cpp, cpp-classic, cpp with 2 or 3 cells per re: the
# summation-order differences between them stay far below what moves a particle across
# the domain boundary by step 2100). The count is chaotic, though: moving the initial
# fluid positions by a random 1e-12 .. 1e-4 m changed it by up to 7 particles (float32:
# up to 5). The assertion allows that spread, 8 particles (0.04 % of 19,136); the
# printed table shows how close the run came.
LOG_TOLERANCE = 8


def _solver(name, case, threads=1, precision="f64", extra=None, state=None):
    return drive(name, derive_params(case), state if state is not None
                 else build_scene(case).initial_state(), precision, threads, extra)


def _front(st, l0):
    m = (st.types == 0) & (st.pos[:, -1] < -l0 / 2 + 2 * l0)
    return float(st.pos[m, 0].max() + l0 / 2) if m.any() else float("nan")


def test_module_info():
    require("cpp")
    from emps_bench import emps_cpp
    case = load_case("dam_break_2d")
    info = _solver("cpp", case).info()
    for key in ("compiler", "flags", "variant", "precision", "threads", "openmp_version",
                "memory_bytes"):
        assert key in info, key
    assert "-O3" in info["flags"] and "fast-math" not in info["flags"]
    assert info["variant"] == "cpp" and info["threads"] == 1
    if emps_cpp.has_openmp:
        assert isinstance(emps_cpp.openmp_version, int)
    else:
        ok, reason, _ = impls.availability("openmp")
        assert not ok and "OpenMP" in reason


def test_openmp_is_cpp_bit_for_bit():
    """One source: openmp at 1 and 2 threads computes exactly what cpp computes (every
    particle's sums run in the same order whatever the thread)."""
    require("openmp")
    case = load_case("dam_break_2d")
    ref = _solver("cpp", case)
    ref.advance(200)
    a = ref.state()
    for threads, sched in ((1, "static"), (2, "static"), (2, "dynamic,16")):
        s = _solver("openmp", case, threads=threads, extra={"schedule": sched})
        s.advance(200)
        b = s.state()
        assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)
        assert np.array_equal(a.prs, b.prs) and np.array_equal(a.types, b.types)


def test_openmp_classic_is_cpp_classic_bit_for_bit():
    """The paper's OpenMP code (openmp-classic) at 1 and 2 threads is the serial classic
    port bit for bit, and it takes no tuned-solver option."""
    require("openmp-classic")
    case = load_case("dam_break_2d")
    ref = _solver("cpp-classic", case)
    ref.advance(200)
    a = ref.state()
    for threads in (1, 2):
        s = _solver("openmp-classic", case, threads=threads)
        s.advance(200)
        b = s.state()
        assert s.info()["threads"] == threads
        assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)
        assert np.array_equal(a.prs, b.prs) and np.array_equal(a.types, b.types)
    with pytest.raises(ValueError, match="openmp-classic does not take it; allowed options: phase_timing"):
        _solver("openmp-classic", case, threads=2, extra={"schedule": "static"})


def test_lazy_final_pressure_equals_eager():
    """Step 8 computed only at the end of advance() gives the same state as every step."""
    case = load_case("dam_break_2d")
    a = _solver("cpp", case)
    b = _solver("cpp", case, extra={"eager_final_pressure": True})
    for n in (1, 7, 50):
        a.advance(n)
        b.advance(n)
        sa, sb = a.state(), b.state()
        assert np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.prs, sb.prs)


@pytest.mark.parametrize("cells_per_re", ["1", "2", "3"])
def test_cell_subdivision_agrees(cells_per_re):
    case = load_case("dam_break_2d")
    ref = _solver("cpp-classic", case)
    ref.advance(100)
    s = _solver("cpp", case, extra={"cells_per_re": cells_per_re})
    s.advance(100)
    a, b = ref.state(), s.state()
    assert np.array_equal(a.types, b.types)
    assert np.abs(a.pos - b.pos).max() < 1e-9


def _same_within(a, b, tol):
    assert np.array_equal(a.types, b.types)
    live = a.types != GHOST
    assert np.abs(a.pos[live] - b.pos[live]).max() < tol


@pytest.mark.parametrize("name,threads", [("cpp", 1), ("openmp", 2)])
def test_skin0_rebuilds_once_per_position_update(name, threads):
    """cpp's rebuild accounting (the generic skin tests are in test_contract.py): at skin 0
    exactly one rebuild per position update and the first build, nothing else; on the dam
    break a wide skin rebuilds no more often than the default."""
    case = load_case("dam_break_2d")
    runs = [_solver(name, case, threads=threads, extra=e) for e in ({"skin": 0}, {}, {"skin": 1.0})]
    for s in runs:
        s.advance(100)
    assert runs[0].info()["rebuilds"] == 2 * 100 + 1
    assert runs[2].info()["rebuilds"] <= runs[1].info()["rebuilds"]


def test_fast_particle_rebuilds_exactly_once():
    """cpp's rebuild accounting (the generic fast-particle test is in test_contract.py): a
    particle that moves more than the skin in one position update forces exactly one
    rebuild, so the search stays exact: one step against the python reference, 20 against
    skin=0."""
    require("python")
    case = load_case("dam_break_2d")
    st = build_scene(case).initial_state()
    p = derive_params(case)
    s = _solver("cpp", case, state=st.copy())
    s.advance(5)                                  # at rest: the first build only
    assert s.info()["rebuilds"] == 1
    fluid = np.nonzero(st.types == 0)[0]
    fast = fluid[len(fluid) // 2]
    st.vel[fast] = [0.5 * case.spacing / p.dt, 0.2 * case.spacing / p.dt]   # 0.54 l0 per step
    ref = drive(REF, p, st.copy())
    ref.advance(1)
    s = _solver("cpp", case, state=st.copy())
    s.advance(1)
    assert s.info()["rebuilds"] == 2              # load, after the predictor (a dt^2: small)
    _same_within(ref.state(), s.state(), 1e-12)
    z = _solver("cpp", case, state=st.copy(), extra={"skin": 0})
    s.advance(19)
    z.advance(20)
    _same_within(z.state(), s.state(), 1e-9)


@pytest.mark.parametrize("key,value,match", [
    ("skin", -0.1, r"option 'skin' of cpp: got -0.1; allowed: a finite number in \[0, 2\]"),
    ("skin", 5, r"option 'skin' of cpp: got 5; allowed: a finite number in \[0, 2\]"),
    ("skin", "wide", r"option 'skin' of cpp: got 'wide'; allowed: a finite number"),
    ("cells_per_re", 5, r"option 'cells_per_re' of cpp: got 5; allowed: an integer in \[1, 4\]"),
    ("cells_per_re", 1.5, r"option 'cells_per_re' of cpp: got 1.5; allowed: an integer"),
    ("list_cap", 0, r"option 'list_cap' of cpp: got 0; allowed: an integer in \[1, 4096\]"),
    ("reorder", 2, r"option 'reorder' of cpp: got 2; allowed: true or false"),
    ("parallel_sort", "maybe", r"option 'parallel_sort' of cpp: got 'maybe'; allowed: true or false"),
    ("verlet", 1, r"option 'verlet': cpp does not take it; allowed options: cells_per_re, "),
])
def test_tuned_options_refused(key, value, match):
    """A solver built directly checks its options against the registry's schema, with the
    registry's messages (the runner checks the same schema before it; through the Driver
    for every implementation in test_contract.py)."""
    # built without the Driver on purpose: the solver class's own guard is what is tested
    cls = require("cpp")
    with pytest.raises(ValueError, match=match):
        cls(derive_params(load_case("dam_break_2d")), Options(extra={key: value}))


def test_native_guard_agrees_with_the_registry():
    """emps_cpp.Sim's own range checks (for direct calls) accept every numeric option of
    the registry's schema at its bounds and refuse it just outside: one list of ranges."""
    # the native module built directly on purpose: its own range checks are what is tested
    require("cpp")
    from emps_bench import emps_cpp
    from emps_bench.impls.cpp.solver import params_dict
    p = params_dict(derive_params(load_case("dam_break_2d")))
    numeric = {k: o for k, o in impls.get("cpp").options.items() if o.kind in ("int", "float")}
    assert set(numeric) == {"skin", "cells_per_re", "list_cap", "skin_steps", "skin_cost"}
    for key, opt in numeric.items():
        step = 1 if opt.kind == "int" else 1e-9
        for v in (opt.min, opt.max):
            emps_cpp.Sim("cpp", "f64", p, 1, {key: str(int(v) if opt.kind == "int" else v)})
        for v in (opt.min - step, opt.max + step):
            with pytest.raises(ValueError, match=key):
                emps_cpp.Sim("cpp", "f64", p, 1, {key: str(int(v) if opt.kind == "int" else v)})


@pytest.mark.parametrize("extra", [{"reorder": 0}, {"parallel_sort": 0}, {"skin": 0},
                                   {"cells_per_re": 1}, {"fuse_viscosity": 0},
                                   {"fuse_collision": 0}, {"simd": 0}])
def test_openmp_is_cpp_bit_for_bit_devices_off(extra):
    """With a speed device switched off, openmp at 2 threads is still cpp bit for bit."""
    require("openmp")
    case = load_case("dam_break_2d")
    a = _solver("cpp", case, extra={k: v for k, v in extra.items() if k != "parallel_sort"})
    b = _solver("openmp", case, threads=2, extra=extra)
    a.advance(150)
    b.advance(150)
    sa, sb = a.state(), b.state()
    assert np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.vel, sb.vel)
    assert np.array_equal(sa.prs, sb.prs) and np.array_equal(sa.types, sb.types)


@pytest.mark.parametrize("name", ["cpp", "openmp"])
def test_fused_passes_are_their_own_passes_bit_for_bit(name):
    """Step 2 summed inside the list pass after the corrector, and step 4 inside the one
    after the predictor, give the bits of their own passes (3D, across rebuilds and
    advance calls, collisions included), and the info says which ran."""
    require(name)
    case = load_case("dam_break_3d")
    st = build_scene(case).initial_state()
    fluid = st.types == 0
    # random fluid velocities (1 m/s): pairs come closer than rlim within the run
    st.vel[fluid] = np.random.default_rng(5).uniform(-1, 1, size=(int(fluid.sum()), 3))
    th = 2 if name == "openmp" else 1
    a = _solver(name, case, threads=th, state=st.copy())
    b = _solver(name, case, threads=th, state=st.copy(),
                extra={"fuse_viscosity": 0, "fuse_collision": 0})
    c = _solver(name, load_case("dam_break_3d", ["physics.terms.collision=false"]), threads=th,
                state=st.copy())
    c.advance(168)
    for n in (1, 40, 7, 120):
        a.advance(n)
        b.advance(n)
        sa, sb = a.state(), b.state()
        assert np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.vel, sb.vel)
        assert np.array_equal(sa.prs, sb.prs) and np.array_equal(sa.types, sb.types)
    assert a.info()["viscosity_pass"] != b.info()["viscosity_pass"]
    assert a.info()["collision_pass"] != b.info()["collision_pass"]
    assert not np.array_equal(a.state().vel, c.state().vel)   # the collision acted
    assert a.info()["rebuilds"] > 1


def test_fused_viscosity_after_a_kernel_call():
    """A kernel call overwrites the accelerations: the next step runs step 2 as a pass of
    its own, so a solver that ran kernels steps as one that did not."""
    require("cpp")
    case = load_case("dam_break_2d")
    a = _solver("cpp", case)
    b = _solver("cpp", case)
    a.advance(30)
    b.advance(30)
    b.solver.kernel("gradient", 2)
    a.advance(30)
    b.advance(30)
    sa, sb = a.state(), b.state()
    assert np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.vel, sb.vel)



@pytest.mark.parametrize("name, case_name", [("cpp", "dam_break_3d"), ("cpp", "dam_break_2d"),
                                             ("openmp", "dam_break_3d")])
def test_simd_selections_are_the_portable_loops_bit_for_bit(name, case_name):
    """The AVX2 candidate build and exact-list compaction keep the lists of the portable
    loops: the same state bit for bit across rebuilds and advance calls, with random fluid
    velocities (the lists change at every rebuild, collisions happen)."""
    require(name)
    case = load_case(case_name)
    st = build_scene(case).initial_state()
    fluid = st.types == 0
    st.vel[fluid] = np.random.default_rng(11).uniform(-1, 1, size=(int(fluid.sum()), case.dim))
    th = 2 if name == "openmp" else 1
    a = _solver(name, case, threads=th, state=st.copy())
    b = _solver(name, case, threads=th, state=st.copy(), extra={"simd": 0})
    if a.info()["list_select_isa"] != "avx2":
        pytest.skip("this CPU has no AVX2: only the portable loops can run")
    assert b.info()["list_select_isa"] == "portable"
    for n in (1, 33, 90):
        a.advance(n)
        b.advance(n)
        sa, sb = a.state(), b.state()
        assert np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.vel, sb.vel)
        assert np.array_equal(sa.prs, sb.prs) and np.array_equal(sa.types, sb.types)
    ia, ib = a.info(), b.info()
    assert ia["rebuilds"] > 3 and ia["rebuilds"] == ib["rebuilds"]
    assert ia["candidates_per_fluid"] == ib["candidates_per_fluid"]

def test_classic_padding_check_rebuilds():
    """cpp-classic builds its padded buckets once per step; a particle that moves more
    than the padding (0.1 re) forces a rebuild, so the search stays exact."""
    require("python")
    case = load_case("dam_break_2d")
    st = build_scene(case).initial_state()
    rng = np.random.default_rng(3)
    fluid = st.types == 0
    st.vel[fluid] = rng.uniform(-1, 1, size=(int(fluid.sum()), 2)) * 8.0   # 8 m/s * 1e-4 s < pad
    p = derive_params(case, dt=1e-3)                                         # 8 mm > 4.2 mm pad
    ref = drive(REF, p, st.copy())
    ref.advance(1)
    s = drive("cpp-classic", p, st.copy(), prepare=False)
    s.advance(1)
    assert s.info()["rebuilds"] > 1
    a, b = ref.state(), s.state()
    assert np.array_equal(a.types, b.types)
    assert np.abs(a.pos - b.pos).max() < 1e-12


@pytest.mark.parametrize("name", ["cpp-classic", "cpp"])
def test_float32_observables(name):
    """float32 is a separate configuration: compared through observables only."""
    case = load_case("dam_break_2d")
    l0 = case.spacing
    a = _solver(name, case)
    b = _solver(name, case, precision="f32")
    for _ in range(3):
        a.advance(500)
        b.advance(500)
        sa, sb = a.state(), b.state()
        assert sb.pos.dtype == np.float64
        assert abs(_front(sa, l0) - _front(sb, l0)) < 1.0 * l0
        assert abs(int((sa.types == GHOST).sum()) - int((sb.types == GHOST).sum())) <= 7


@pytest.mark.slow
def test_cpp_openmp_fronts_dam_break_2d():
    """cpp vs openmp (2 threads) over the whole dam_break_2d: fronts within 1 l0."""
    require("openmp")
    case = load_case("dam_break_2d")
    l0, every = case.spacing, case.output_every
    a = _solver("cpp", case)
    b = _solver("openmp", case, threads=2)
    worst = 0.0
    for _ in range(case.n_steps // every):
        a.advance(every)
        b.advance(every)
        sa, sb = a.state(), b.state()
        worst = max(worst, abs(_front(sa, l0) - _front(sb, l0)))
        assert abs(int((sa.types == GHOST).sum()) - int((sb.types == GHOST).sum())) <= 0.01 * len(sa.types)
    print(f"cpp vs openmp(2): largest front difference {worst / l0:.3f} l0")
    assert worst <= l0


@pytest.mark.slow
def test_particle_count_log_dam_break_3d():
    """cpp over dam_break_3d at dt = 5e-4 (2,100 steps): non-ghost particles at steps
    1400 .. 2100 against the classic explicit-MPS code's published log."""
    case = load_case("dam_break_3d", ["run.dt=5e-4", "run.end_time=1.05"])
    assert case.n_steps == 2100
    s = _solver("cpp", case)
    done, rows = 0, []
    for k in sorted(PUBLISHED_LOG):
        s.advance(k - done)
        done = k
        live = int((s.state().types != GHOST).sum())
        rows.append((k, live, PUBLISHED_LOG[k]))
    print("step  ours  published  diff")
    for k, ours, pub in rows:
        print(f"{k:5d} {ours:6d} {pub:9d} {ours - pub:+5d}")
    for k, ours, pub in rows:
        assert abs(ours - pub) <= LOG_TOLERANCE, (k, ours, pub)


def _sim_run(variant, case, threads, opts, steps):
    """emps_cpp.Sim built directly (options the registry does not list: the guard's
    threshold), advanced `steps` steps; (state arrays, info)."""
    from emps_bench import emps_cpp
    from emps_bench.impls.cpp.solver import native_options, params_dict
    st = build_scene(case).initial_state()
    o = {**native_options(variant, {}), **opts}
    sim = emps_cpp.Sim(variant, "f64", params_dict(derive_params(case)), threads, o)
    sim.load(st.pos, st.vel, st.prs, st.types.astype(np.int8))
    sim.advance(steps)
    return sim.state(), sim.info()


def test_thread_guard_falls_back_and_probes_bit_for_bit():
    """The busy-core guard changes the team size only: with a threshold no step can meet
    (every 2-thread step counts as one with a core taken) openmp drops to 1 thread, probes
    2 threads again after its hold, and still gives cpp's state bit for bit; the info says
    how many steps ran at each thread count. With the guard off every step runs 2 threads."""
    require("openmp")
    case = load_case("dam_break_2d")
    ref, _ = _sim_run("cpp", case, 1, {}, 400)
    got, info = _sim_run("openmp", case, 2, {"thread_guard_min_busy": "2"}, 400)
    for a, b in zip(ref, got):
        assert np.array_equal(a, b)
    assert int(info["thread_guard_drops"]) >= 2          # the first step and a probe
    summary = info["thread_guard_steps"]
    assert "steps at 1 thread" in summary and "steps at 2 threads" in summary, summary
    n1 = int(summary.split(" steps at 1 thread")[0].split(",")[-1])
    assert n1 >= 400 - 10, summary
    _, off = _sim_run("openmp", case, 2, {"thread_guard": "0", "thread_guard_min_busy": "2"}, 50)
    assert off["thread_guard"] == "off" and off["thread_guard_steps"] == "50 steps at 2 threads"


@pytest.mark.parametrize("strikes", [1, 2, 5])
def test_thread_guard_needs_bad_steps_in_a_row(strikes):
    """A single slow step (a hiccup of the host) does not send the run to 1 thread: the guard
    drops the team only after `strikes` full-team steps in a row fail its test (threshold 2:
    every step fails), so the first `strikes` steps run 2 threads and the rest 1."""
    require("openmp")
    case = load_case("dam_break_2d")
    _, info = _sim_run("openmp", case, 2, {"thread_guard_min_busy": "2",
                                            "thread_guard_strikes": str(strikes)}, 12)
    assert info["thread_guard_steps"] == (f"{12 - strikes} steps at 1 thread, "
                                          f"{strikes} steps at 2 threads"), info
    assert info["thread_guard_drops"] == "1"



@pytest.mark.parametrize("probation", [0, 8])
def test_thread_guard_trial_after_a_good_probe(probation):
    """After a good probe the next steps run the full team on trial: a bad one drops the
    team at once, so each probe costs one full-team step instead of `strikes` (probes
    forced good with a probe threshold of 0, steps forced bad with a step threshold of 2;
    holds of 32, 64, 128 steps, so 3 probes in 230 steps)."""
    require("openmp")
    case = load_case("dam_break_2d")
    _, info = _sim_run("openmp", case, 2, {"thread_guard_min_busy": "2",
                                            "thread_guard_probe_busy": "0",
                                            "thread_guard_probation": str(probation)}, 230)
    per_probe = 1 if probation else 2
    n2 = 2 + 3 * per_probe
    assert info["thread_guard_steps"] == (f"{230 - n2} steps at 1 thread, "
                                          f"{n2} steps at 2 threads"), info
    assert info["thread_guard_drops"] == "4"

@pytest.mark.parametrize("dt", [1e-4, 5e-4])
def test_adaptive_skin_follows_the_displacement_rate(dt):
    """skin_steps = N with skin_cost = 0 re-chooses the skin at each rebuild as N x (d1 + d2)
    per step; with skin_cost = b > 0 (the default) as the balanced skin, which grows with b.
    On the 2D dam break a larger N (b) gives a larger skin and fewer rebuilds, the skin stays
    within [0.05, 1] l0, and skin_steps = 0 keeps the initial skin; all give the same flow
    (types; positions to 1e-9 m)."""
    case = load_case("dam_break_2d", [f"run.dt={dt}"])
    extras = {"fixed": {"skin_steps": 0}, "n2": {"skin_steps": 2, "skin_cost": 0},
              "n16": {"skin_steps": 16, "skin_cost": 0}, "b2": {"skin_cost": 2},
              "b30": {"skin_cost": 30}, "default": {}}
    runs = {k: _solver("cpp", case, extra=e) for k, e in extras.items()}
    for s in runs.values():
        s.advance(300)
    info = {k: s.info() for k, s in runs.items()}
    assert float(info["fixed"]["skin_l0"]) == 0.15 and info["fixed"]["skin_rule"] == "fixed"
    assert info["n16"]["skin_steps"] == "16" and "skin_steps x" in info["n16"]["skin_rule"]
    assert "least modelled cost" in info["default"]["skin_rule"]
    assert float(info["default"]["skin_cost"]) == SKIN_COST_DEFAULT
    for k in ("n2", "n16", "b2", "b30", "default"):
        assert 0.05 <= float(info[k]["skin_l0"]) <= 1.0, k
    for small, big in (("n2", "n16"), ("b2", "b30")):
        assert float(info[small]["skin_l0"]) < float(info[big]["skin_l0"]), (small, big)
        assert info[big]["rebuilds"] < info[small]["rebuilds"], (small, big)
    for k in extras:
        _same_within(runs["fixed"].state(), runs[k].state(), 1e-9)
