"""The CUDA kernels' logic on the CPU: emps_cuda_host (impls/cuda/src/host_engine.cpp) runs
the per-particle bodies the device kernels call (cuda_bodies.hpp) in C++ loops, in the
engines' stage order, with a particle's TPP lanes reduced in the device's shuffle order.
It is built by the C++ compiler with or without nvcc, so these tests run in CI (no GPU):
agreement with the python reference at the spec's tolerances (1e-12 m after 1 step, 1e-9 m
after 20) in 2D and 3D for `cuda` (its options, Verlet skin lists among them) and
`cuda-classic`, and the lazy rebuild rules (padded cells; skin lists): the neighbour sets
the kernels find on a structure kept across steps equal those of a fresh build, of a
rebuild at every position update and of a brute-force r < re search at every step checked;
a fast particle forces a rebuild; a list over its capacity falls back to the cell walk."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.run.drive import states_at
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene

CASE_3D = ["geometry.spacing=0.06"]

# one worker runs the module: the reference's states (ref2d, ref3d) computed once
pytestmark = pytest.mark.xdist_group("cuda_host")


def _host():
    if importlib.util.find_spec("emps_bench.emps_cuda_host") is None:
        if importlib.util.find_spec("emps_bench.emps_cpp") is not None:
            pytest.fail("emps_cpp is built but emps_cuda_host is not: the C++ compiler that "
                        "built one builds the other (see the CMake output)")
        pytest.skip("no native modules built here (no C++ compiler at install time)")
    from emps_bench import emps_cuda_host
    return emps_cuda_host


def _pd(p):
    return {"dim": p.dim, "l0": p.l0, "re": p.re, "n0": p.n0, "A1": p.A1, "A2": p.A2, "A3": p.A3,
            "rho_fluid": p.rho_fluid, "rho_wall": p.rho_wall, "dt": p.dt,
            "restitution": p.restitution, "rlim": p.rlim, "viscosity": bool(p.viscosity),
            "collision": bool(p.collision), "g": list(p.g), "domain_min": list(p.domain_min),
            "domain_max": list(p.domain_max)}


# emps_cuda_host is not a registered implementation but the kernels' logic behind one, so
# its Engine is built directly (no Driver): its neighbour sets, rebuild counts and option
# guard are the internals under test.
def _engine(p, state, **opts):
    e = _host().Engine(_pd(p), {"variant": "cuda", **opts})
    e.load(state.pos, state.vel, state.prs, state.types)
    return e


def _scene(name, overrides=()):
    case = load_case(name, list(overrides))
    return derive_params(case), build_scene(case).initial_state()


@pytest.fixture(scope="module")
def ref2d():
    p, st = _scene("dam_break_2d")
    out, _, _ = states_at(impls.role_of("reference"), p, st, [1, 20])
    return p, st, out


@pytest.fixture(scope="module")
def ref3d():
    p, st = _scene("dam_break_3d", CASE_3D)
    out, _, _ = states_at(impls.role_of("reference"), p, st, [1, 20])
    return p, st, out


def _agrees(p, st0, ref, opts):
    e = _engine(p, st0, **opts)
    done = 0
    for steps, tol in ((1, 1e-12), (20, 1e-9)):
        e.advance(steps - done)
        done = steps
        pos, vel, prs, types = e.state()
        assert np.array_equal(types, ref[steps].types), (opts, steps)
        d = float(np.abs(pos - ref[steps].pos).max())
        assert d < tol, (opts, steps, d)
        assert np.isfinite(prs).all()
    return e


TUNED = [{}, {"tpp": 1}, {"tpp": 4, "cell_div": 2}, {"tpp": 32}, {"deterministic": False},
         {"pad": 0.02}, {"fluid_launch": False}]
# Verlet skin lists: several skins (in l0; small ones rebuild often), both list layouts
# (tpp 1: column-major), two cells per radius, no fluid list, and capacity overflow
SKIN = [{"skin": 0.05}, {"skin": 0.15}, {"skin": 0.3, "tpp": 1}, {"skin": 1.0},
        {"skin": 0.15, "tpp": 4, "cell_div": 2}, {"skin": 0.15, "fluid_launch": False},
        {"skin": 0.15, "deterministic": False}, {"skin": 0.15, "list_cap": 8}]


@pytest.mark.parametrize("opts", TUNED + SKIN + [{"variant": "cuda-classic"}], ids=str)
def test_host_launcher_agrees_with_python_2d(ref2d, opts):
    p, st, ref = ref2d
    info = _agrees(p, st, ref, opts).info()
    assert info["launch"].startswith("host launcher")
    assert info["variant"] == opts.get("variant", "cuda") and info["precision"] == "f64"


@pytest.mark.parametrize("opts", [{}, {"tpp": 1, "cell_div": 2}, {"skin": 0.15}, {"skin": 0.3, "tpp": 1},
                                  {"skin": 0.15, "cell_div": 2}, {"variant": "cuda-classic"}], ids=str)
def test_host_launcher_agrees_with_python_3d(ref3d, opts):
    p, st, ref = ref3d
    _agrees(p, st, ref, opts)


@pytest.mark.parametrize("opts", [{}, {"skin": 0.05}, {"skin": 0.3}, {"skin": 0.3, "tpp": 1}], ids=str)
def test_host_launcher_float32_observables(ref2d, opts):
    p, st, ref = ref2d
    e = _engine(p, st, precision="f32", **opts)
    e.advance(20)
    pos, _, prs, types = e.state()
    assert e.info()["precision"] == "f32"
    assert np.array_equal(types, ref[20].types)
    assert float(np.abs(pos - ref[20].pos).max()) < 1e-4
    assert np.isfinite(prs).all()


def test_skin_lists_in_info(ref2d):
    """info() names the search, the skin, the rule, the lists' capacity and what a walk visits:
    the lists hold far fewer candidates than the cell walk."""
    p, st, _ = ref2d
    cells, lists = _engine(p, st).info(), _engine(p, st, skin=0.15).info()
    assert cells["skin_l0"].startswith("0.0") and cells["list_cap"] == "0"
    assert lists["search"].startswith("Verlet lists") and float(lists["skin_m"]) == pytest.approx(0.15 * p.l0, rel=1e-5)
    assert "skin / 2" in lists["rebuild_rule"] and int(lists["list_overflow"]) == 0
    assert int(lists["candidates_max"]) <= int(lists["list_cap"])
    assert float(lists["candidates_fluid_mean"]) < 0.5 * float(cells["candidates_fluid_mean"])
    assert int(lists["fluid_list"]) == int((st.types == 0).sum())
    small = _engine(p, st, skin=0.15, list_cap=8).info()
    assert int(small["list_overflow"]) > 0 and small["list_cap"] == "8"


def _brute_force(pos, types, re):
    """Every non-ghost j != i with r < re (r^2 summed over the axes in order)."""
    live = types != -1
    d = pos[None, :, :] - pos[:, None, :]
    r2 = d[..., 0] * d[..., 0]
    for a in range(1, pos.shape[1]):
        r2 = r2 + d[..., a] * d[..., a]
    ok = (r2 < re * re) & live[None, :] & live[:, None]
    np.fill_diagonal(ok, False)
    return [np.nonzero(row)[0] for row in ok]


def _sets(offsets_ids):
    off, ids = offsets_ids
    return [ids[off[i]:off[i + 1]] for i in range(len(off) - 1)]


def _stirred(p, st, speed):
    """The fluid with random velocities of up to `speed` re per step in each component."""
    st = st.copy()
    fluid = st.types == 0
    rng = np.random.default_rng(7)
    st.vel[fluid] += rng.uniform(-1, 1, (int(fluid.sum()), st.vel.shape[1])) * speed * p.re / p.dt
    return st


KEPT = {"cuda": {"dam": {"pad": 0.02}, "stirred": {}},
        "cuda-skin": {"dam": {"skin": 0.05}, "stirred": {"skin": 0.6}},
        "cuda-skin-tpp1": {"dam": {"skin": 0.05, "tpp": 1}, "stirred": {"skin": 0.6, "tpp": 1}},
        "cuda-classic": {"dam": {"pad": 0.02}, "stirred": {}}}


@pytest.mark.parametrize("variant", list(KEPT))
@pytest.mark.parametrize("flow", ["dam", "stirred"])
def test_kept_structure_finds_every_neighbour(variant, flow):
    """A cell structure or Verlet lists kept across steps give every particle the neighbour
    set of a fresh build at the same positions, of a twin that rebuilds at every position
    update, and of a brute-force r < re search, at every step checked: the dam break with
    a narrow padding or skin (rebuilt now and then, from step 150 on), and a stirred fluid
    (random velocities, rebuilt every few steps)."""
    p, st = _scene("dam_break_2d")
    opts = {"variant": variant.split("-skin")[0], **KEPT[variant][flow]}
    skip, steps = (150, 80) if flow == "dam" else (0, 40)
    if flow == "stirred":
        st = _stirred(p, st, 0.05)
    e = _engine(p, st, **opts)
    every = _engine(p, st, rebuild_every_step=True, **opts)
    e.advance(skip)
    every.advance(skip)
    before = int(e.info()["rebuilds"])
    assert before <= 6
    for _ in range(steps):
        e.advance(1)
        every.advance(1)
        pos, vel, prs, types = e.state()
        lazy = _sets(e.neighbours())
        fresh = _engine(p, type(st)(pos=pos, vel=vel, prs=prs, types=types), **opts)
        brute = _brute_force(pos, types, p.re)
        for i, (a, b, c, d) in enumerate(zip(lazy, _sets(fresh.neighbours()), brute,
                                             _sets(every.neighbours()))):
            assert np.array_equal(a, b) and np.array_equal(a, c), (variant, flow, i)
            assert np.array_equal(a, d), (variant, flow, i)
    reb = int(e.info()["rebuilds"]) - before
    assert 3 <= reb < 2 * steps // 2, reb     # rebuilt now and then, far from every update


@pytest.mark.parametrize("variant,opts", [("cuda", {"pad": 0.02}), ("cuda", {"skin": 0.1}),
                                          ("cuda-classic", {"pad": 0.02})], ids=str)
def test_rebuild_every_step_matches_the_lazy_rule(variant, opts):
    p, st = _scene("dam_break_2d")
    lazy = _engine(p, st, variant=variant, **opts)
    every = _engine(p, st, variant=variant, rebuild_every_step=True, **opts)
    lazy.advance(250)
    every.advance(250)
    assert int(every.info()["rebuilds"]) == 2 * 250
    assert int(lazy.info()["rebuilds"]) < 250 // 4
    a, b = lazy.state(), every.state()
    assert np.array_equal(a[3], b[3])
    assert float(np.abs(a[0] - b[0]).max()) < 1e-9
    for x, y in zip(_sets(lazy.neighbours()), _sets(every.neighbours())):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("opts,speed", [({}, 0.5), ({"skin": 0.15}, 0.12), ({"skin": 0.15, "tpp": 1}, 0.12),
                                        ({"skin": 1.0}, 0.7)], ids=str)
def test_fast_particle_triggers_a_rebuild(ref2d, opts, speed):
    """A particle that moves past the padding (skin lists: half the skin, here less than the
    padding) in one position update latches a rebuild (and only then), so the search stays
    exact: one step against the python reference."""
    p, st0, _ = ref2d
    st = st0.copy()
    e = _engine(p, st, **opts)
    e.advance(5)
    assert int(e.info()["rebuilds"]) == 0          # at rest: the load's sort only
    fluid = np.nonzero(st.types == 0)[0]
    st.vel[fluid[len(fluid) // 2]] = [speed * p.l0 / p.dt, 0.4 * speed * p.l0 / p.dt]
    ref, _, _ = states_at(impls.role_of("reference"), p, st.copy(), [1])
    e = _engine(p, st, **opts)
    e.advance(1)
    assert int(e.info()["rebuilds"]) == 1          # after the predictor
    slow = _engine(p, st0.copy(), **opts)
    slow.advance(1)
    assert int(slow.info()["rebuilds"]) == 0
    pos, _, _, types = e.state()
    assert np.array_equal(types, ref[1].types)
    assert float(np.abs(pos - ref[1].pos).max()) < 1e-12


def test_bad_options_are_refused():
    p, st = _scene("dam_break_2d")
    for bad in ({"tpp": 3}, {"cell_div": 7}, {"chunk": 0}, {"pad": 0.0}, {"variant": "cuda-x"},
                {"block": 100}, {"skin": -0.1}, {"skin": 2.5}, {"list_cap": -1}, {"list_cap": 5000}):
        with pytest.raises(ValueError):
            _host().Engine(_pd(p), {"variant": "cuda", **bad})
    spec = impls.get("cuda")
    assert spec.check_options({"skin": 0.3, "list_cap": 64, "fluid_launch": False})
    for bad in ({"skin": 3.0}, {"list_cap": -2}, {"fluid_launch": 3}):
        with pytest.raises(ValueError):
            spec.check_options(bad)


@pytest.mark.parametrize("opts", [{}, {"skin": 0.15}, {"skin": 0.15, "tpp": 1}, {"fluid_launch": False},
                                  {"rebuild_every_step": True}, {"skin": 0.15, "rebuild_every_step": True}],
                         ids=str)
def test_particle_leaving_the_domain(ref2d, opts):
    """A fluid particle shot out of the domain turns ghost in the predictor (velocity zeroed);
    both position buffers keep it a ghost while K1 and K3 run over the fluid list (a ghost
    forces no rebuild), and a rebuild drops it from that list: three steps against the
    python reference."""
    p, st0, _ = ref2d
    st = st0.copy()
    fluid = np.nonzero(st.types == 0)[0]
    st.vel[fluid[len(fluid) // 3]] = [0.0, 200.0 * p.l0 / p.dt]
    ref, _, _ = states_at(impls.role_of("reference"), p, st.copy(), [1, 3])
    e = _engine(p, st, **opts)
    done = 0
    for steps in (1, 3):
        e.advance(steps - done)
        done = steps
        pos, vel, _, types = e.state()
        assert int((types == -1).sum()) == 1
        assert np.array_equal(types, ref[steps].types), (opts, steps)
        live = types != -1
        assert float(np.abs(pos[live] - ref[steps].pos[live]).max()) < 1e-12, (opts, steps)
        assert not np.any(vel[~live])
    info = e.info()
    if info["fluid_launch"] == "0":
        assert int(info["fluid_list"]) == len(st.types)
    elif int(info["rebuilds"]) == 0:
        assert int(info["fluid_list"]) == len(fluid)
    else:
        assert int(info["fluid_list"]) == len(fluid) - 1
