"""Taichi-specific tests (the generic contract and what every implementation declaring a
skin, phases, cells_per_re or options must do are in tests/test_contract.py): the one Taichi
runtime re-initialised for another precision / thread count without disturbing other
solvers, info(), the particle orders each variant allows, the tuned variant's list stride
growth, the solvers' own option guards (bad values refused by the solver itself), and no
misaligned f64 global temporaries in the generated kernels."""

import numpy as np
import pytest

ti = pytest.importorskip("taichi")

from emps_bench import impls  # noqa: E402
from emps_bench.harness.run.drive import Driver  # noqa: E402
from emps_bench.impls.base import Options  # noqa: E402


def _run(name, p, s, steps, threads=1, precision="f64", extra=None):
    """(driver, state) after `steps` steps; the caller closes the driver."""
    d = Driver(name, p, precision, threads, extra)
    d.load(s)
    d.prepare()
    d.advance(steps)
    return d, d.state()


def test_reinit_keeps_other_solvers(case2d, ref2d):
    """A solver of another precision / thread count resets Taichi; the first
    solver keeps its state and goes on as if uninterrupted."""
    p, s = case2d
    a, _ = _run("taichi-cpu", p, s, 10, threads=1)
    b, _ = _run("taichi-cpu-tuned", p, s, 5, threads=2, precision="f32")
    a.advance(10)                       # re-initialises f64 / 1 thread, rebuilds a's fields
    assert np.abs(a.state().pos - ref2d[20].pos).max() < 1e-10
    assert a.info()["evictions"] >= 1
    b.advance(5)                        # and back again
    ob = b.state()
    assert np.isfinite(ob.pos).all()
    assert np.abs(ob.pos - ref2d[20].pos).max() < 1e-4      # f32: observables only
    a.close()
    b.close()


def test_rebuild_count_survives_a_reinit():
    """A solver whose runtime another solver reset (another thread count) counts its
    rebuilds on from where it was: the same count and state as a run left alone."""
    from tests.skin_checks import dam_break_at_dt_5e4
    p, s = dam_break_at_dt_5e4()
    solo, so = _run("taichi-cpu-tuned", p, s, 60)
    n_solo = solo.info()["rebuilds"]
    solo.close()
    a, _ = _run("taichi-cpu-tuned", p, s, 30)
    b, _ = _run("taichi-cpu-tuned", p, s, 5, threads=2)
    a.advance(30)                       # re-initialises for 1 thread: a's fields rebuilt
    assert a.info()["evictions"] >= 1 and n_solo > 0
    assert a.info()["rebuilds"] == n_solo
    assert np.abs(a.state().pos - so.pos).max() < 1e-12
    a.close()
    b.close()


# The solvers' own guards: built without the Driver on purpose (the Driver checks the
# registry's schema first, with its own message: test_contract.py), so what is tested is
# that the solver refuses a bad value handed to it directly.

def test_particle_order_refused_where_it_does_not_apply(case2d):
    """The tuned variant keeps its particles in slot order (walls by cell, the fluid
    renumbered along the cells at every rebuild), the paper variant in the harness's
    order: a particle_order other than that one is refused naming the field."""
    p, _ = case2d
    for name, bad in (("taichi-cpu-tuned", "index"), ("taichi-cpu-tuned", "random"),
                      ("taichi-cpu", "cell")):
        with pytest.raises(ValueError, match=r"options\.extra\.particle_order: .*allows"):
            impls.solver_class(name)(p, Options(extra={"particle_order": bad}))


@pytest.mark.parametrize("key,bad", [("skin", -0.1), ("skin", 2.5), ("skin", float("nan")),
                                     ("skin", "0.1"), ("skin", True), ("cells_per_re", 0),
                                     ("cells_per_re", 1.5)])
def test_tuned_options_rejected(key, bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=rf"options\.extra\.{key} = .*allowed"):
        impls.solver_class("taichi-cpu-tuned")(p, Options(extra={key: bad}))


def test_list_stride_grows(case2d, ref2d, monkeypatch):
    """A list stride too small (2 slots) is detected after advance(), the steps are redone
    from the snapshot with a longer stride, and the result is unchanged."""
    import emps_bench.impls.taichi.solver as ts
    monkeypatch.setitem(ts.CAP0, 2, 2)
    p, s = case2d
    sv, st = _run("taichi-cpu-tuned", p, s, 20, threads=2)
    info = sv.info()
    assert info["neighbour_list_grown"] >= 1 and info["neighbour_list_stride"] > 2
    assert np.abs(st.pos - ref2d[20].pos).max() < 1e-10
    sv.close()


def test_info_fields(case2d):
    p, s = case2d
    sv, _ = _run("taichi-cpu-tuned", p, s, 1, extra={"fast_math": True})
    info = sv.info()
    for k in ("variant", "taichi", "arch", "precision", "threads", "fast_math", "cache_warm",
              "prepare_s", "offline_cache"):
        assert k in info
    assert info["fast_math"] is True and info["variant"] == "tuned"
    assert isinstance(info["cache_warm"], bool)
    sv.close()


def test_cpu_loops_serial_at_one_thread_and_the_same_flow(case2d):
    """At one thread every loop of the tuned CPU kernels runs in the launching thread, at two
    only the short ones do; the flow is the same bit for bit either way."""
    p, s = case2d
    states = {}
    for t, loops, every in ((1, "serial (one thread)", True),
                            (2, "thread pool; short loops serial", False)):
        d, st = _run("taichi-cpu-tuned", p, s, 30, threads=t)
        k = d.solver._k
        assert d.solver.info()["cpu_loops"] == loops
        assert (k.serial_all, k.serial_small) == (every, True)
        states[t] = st
        d.close()
    assert np.array_equal(states[1].pos, states[2].pos)
    assert np.array_equal(states[1].vel, states[2].vel)


_IR_SCRIPT = r"""
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import Driver
c = load_case("dam_break_2d"); p = derive_params(c); s = build_scene(c).initial_state()
# every kernel of both variants (the CPU's, the per-phase ones and the GPU's fused step,
# launched on the solver's own kernels: an internal, so through d.solver)
for name, extras in (("taichi-cpu", ({}, {"phase_timing": True})),
                     ("taichi-cpu-tuned", ({}, {"phase_timing": True}))):
    for extra in extras:
        with Driver(name, p, "f64", 1, extra) as d:
            d.load(s); d.prepare(); d.advance(2); d.state()
            if d.solver.TUNED:
                d.solver._k.step_fused(True); d.solver._k.step_fused(False)
"""


def test_no_misaligned_f64_global_temporaries(tmp_path):
    """Taichi 1.7.4 packs the scalars that cross from a kernel's serial part into
    its parallel loops ("global tmp var") at 4-byte offsets without aligning 8-byte
    ones; an f64 at offset 4 is tolerated by x86 but is CUDA_ERROR_MISALIGNED_ADDRESS
    on the GPU (what taichi-gpu hit on the H100/H200). The kernels read every float
    parameter inside the loops, so no f64 crosses: checked here on the CPU from the
    IR Taichi prints while compiling every kernel (a cold cache, so all compile)."""
    import os
    import re
    import subprocess
    import sys
    env = dict(os.environ, TI_PRINT_IR="1", EMPS_TAICHI_CACHE=str(tmp_path / "cache"))
    pat = re.compile(r"<\*(\w+)> \$\d+ = global tmp var \(offset = (\d+) B\)")
    seen, bad = 0, []
    proc = subprocess.Popen([sys.executable, "-c", _IR_SCRIPT], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env, text=True,
                            cwd=os.path.dirname(os.path.dirname(__file__)))
    for line in proc.stdout:
        m = pat.search(line)
        if m:
            seen += 1
            typ, off = m.group(1), int(m.group(2))
            size = int(re.sub(r"\D", "", typ) or 32) // 8
            if off % size:
                bad.append((typ, off))
    assert proc.wait() == 0
    assert seen > 100, "no global temporaries parsed: did Taichi's IR print format change?"
    assert not bad, f"8-byte global temporaries at misaligned offsets: {sorted(set(bad))}"


def test_adaptive_skin_gives_the_states_of_skin0_at_dt_5e4():
    """The tuned kernels (taichi-cpu-tuned here; taichi-gpu-tuned runs the same ones)."""
    from tests.skin_checks import check_adaptive_skin_gives_the_states_of_skin0
    check_adaptive_skin_gives_the_states_of_skin0("taichi-cpu-tuned")


def test_adaptive_skin_survives_a_list_stride_regrowth(monkeypatch):
    """A list overflow redoes the steps with a longer stride from the skin of the start of
    advance(): the same state and rebuild count as a run whose stride fitted at once."""
    import emps_bench.impls.taichi.solver as ts
    from tests.skin_checks import STEPS, dam_break_at_dt_5e4
    from emps_bench.harness.run.drive import states_at
    p, s = dam_break_at_dt_5e4()
    a, _, ia = states_at("taichi-cpu-tuned", p, s, [STEPS], "f64", 2)
    monkeypatch.setitem(ts.CAP0, 2, 2)
    b, _, ib = states_at("taichi-cpu-tuned", p, s, [STEPS], "f64", 2)
    assert ib["neighbour_list_grown"] >= 1
    assert ia["rebuilds"] == ib["rebuilds"] and ia["skin_l0"] == ib["skin_l0"]
    assert np.array_equal(a[STEPS].pos, b[STEPS].pos)
