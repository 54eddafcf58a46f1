"""The Verlet candidate lists of the list-building CPU solvers (`numba`, `taichi-cpu-tuned`)
against a brute-force O(N^2) oracle: after a few steps on a random dense scene, each live
fluid slot's list holds exactly the walls, then the other fluid slots, closer than the list
radius to its position at the build (r^2 summed as the solvers sum it), in ascending slot
order. The builds walk only the cells within reach of each position; this is the check that
they miss no candidate and add none, at the default skin and at a wide one, in 2D and 3D."""

import numpy as np
import pytest
from conftest import require
from oracle import jittered_state

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.drive import Driver


def _scene(dim: int, seed: int):
    case = load_case(f"dam_break_{dim}d", [f"geometry.spacing={0.02 if dim == 2 else 0.03}"])
    return derive_params(case), jittered_state(build_scene(case), seed)


def _numba_lists(solver):
    from emps_bench.impls.numba.lists import F_RL2
    ws = solver.ws
    return (np.asarray(ws["X"]), np.asarray(ws["Xb"]), int(ws["nw"]), int(ws["nf"]),
            np.asarray(ws["L"]), np.asarray(ws["lw"]), np.asarray(ws["lm"]), int(ws["cap"]),
            float(ws["cf"][F_RL2]))


def _taichi_lists(solver):
    from emps_bench.impls.taichi.slots import F_RL2, I_CAP, I_NW, S_NLIVE
    k = solver._k
    ci, st = k.ci.to_numpy(), k.st.to_numpy()
    return (k.X.to_numpy(), k.Xb.to_numpy(), int(ci[I_NW]), int(st[S_NLIVE]), k.L.to_numpy(),
            k.lw.to_numpy(), k.lm.to_numpy(), int(ci[I_CAP]), float(k.cf.to_numpy()[F_RL2]))


LISTS = {"numba": _numba_lists, "taichi-cpu-tuned": _taichi_lists}


def _sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a_j - b|^2 for every row j of a, summed as the solvers sum it."""
    d = a - b
    return d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]


@pytest.mark.parametrize("name", sorted(LISTS))
@pytest.mark.parametrize("dim,seed,skin", [(2, 0, None), (3, 1, None), (3, 2, 0.6)])
def test_candidate_lists_equal_brute_force(name, dim, seed, skin):
    require(name)
    p, st = _scene(dim, seed)
    extra = {} if skin is None else {"skin": skin, "skin_steps": 0}
    with Driver(name, p, "f64", 1, extra) as d:
        d.load(st)
        d.prepare()
        d.advance(3)
        X, Xb, nw, nf, L, lw, lm, cap, rl2 = LISTS[name](d.solver)
    assert nf > 100 and nw > 100
    walls, fluid = X[:nw], Xb[nw:nw + nf]
    total = 0
    for k in range(nf):
        xi = fluid[k]
        want_w = np.nonzero(_sq(walls, xi) < rl2)[0]
        near = _sq(fluid, xi) < rl2
        near[k] = False
        want_f = nw + np.nonzero(near)[0]
        got = L[k * cap:k * cap + lm[k]]
        assert lw[k] == len(want_w), f"{name}: slot {nw + k}: {lw[k]} wall candidates, " \
                                     f"brute force {len(want_w)}"
        assert np.array_equal(got[:lw[k]], want_w), f"{name}: slot {nw + k}: wall candidates"
        assert np.array_equal(got[lw[k]:], want_f), f"{name}: slot {nw + k}: fluid candidates"
        total += lm[k]
    assert total > 10 * nf                    # dense lists, not a trivial scene
