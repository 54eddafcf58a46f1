"""tools.gpu_check on the CPU: full3d compares two records (the checked implementation's
whole run and a CPU reference run, found in the records or made once) by observables,
and can fail; an implementation this machine cannot run is reported, not crashed on;
the latency stage's kernel table from Nsight Compute's CSV."""

import copy
import json

import pytest

from emps_bench import impls
from emps_bench.harness.store.results import read_records
from tools import gpu_check


def _need(*names):
    for n in names:
        ok, why, _ = impls.availability(n)
        if not ok:
            pytest.skip(f"{n} unavailable: {why}")


def _full3d(tmp_path, impl, tag):
    out = tmp_path / tag
    rc = gpu_check.main(["--out", str(out), "--stages", "full3d", "--quick", "--full3d-impl", impl])
    return rc, json.loads((out / "gpu_check.json").read_text())


def test_full3d_compares_two_records(tmp_path, monkeypatch):
    _need("cpp", "openmp")
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(tmp_path / "results"))
    rc, res = _full3d(tmp_path, "cpp", "first")
    f3 = res["full3d"]
    assert rc == 0 and f3["pass"] is True, f3
    assert f3["reference"].startswith(f"{impls.by_speed(impls.with_role('parallel'))[0]} threads=")
    recs = {r["id"]: r for r in read_records(tmp_path / "results").records}
    assert set(recs) == {f3["record"], f3["reference_record"]}
    assert recs[f3["record"]]["steps"] == f3["steps"] == 200
    assert recs[f3["record"]]["tags"]["study"] == "gpu-full3d"
    # again: the reference is found in the records, not run a second time
    rc, res2 = _full3d(tmp_path, "cpp", "second")
    assert rc == 0 and res2["full3d"]["reference_record"] == f3["reference_record"]
    assert len(read_records(tmp_path / "results").records) == 3


def test_observable_agreement_can_fail():
    series = {"step": [0, 100, 200], "front_x": [0.2, 0.25, 0.31], "n_ghost": [0, 3, 9]}
    rec = {"series": series}
    ok = gpu_check.observable_agreement(rec, copy.deepcopy(rec), 0.02, 1000)
    assert ok["pass"] is True and ok["max_front_dev_l0"] == 0 and ok["outputs_compared"] == 3
    ahead = copy.deepcopy(rec)
    ahead["series"]["front_x"] = [x + 3 * 0.02 for x in series["front_x"]]
    bad = gpu_check.observable_agreement(rec, ahead, 0.02, 1000)
    assert bad["pass"] is False and bad["max_front_dev_l0"] == pytest.approx(3.0)
    ghosts = copy.deepcopy(rec)
    ghosts["series"]["n_ghost"] = [0, 3, 30]
    assert gpu_check.observable_agreement(rec, ghosts, 0.02, 1000)["pass"] is False


def test_full3d_of_an_unavailable_implementation_is_reported(tmp_path):
    ok, _, _ = impls.availability("taichi-gpu-tuned")
    if ok:
        pytest.skip("a GPU is present: the unavailable path cannot be exercised")
    rc, res = _full3d(tmp_path, "taichi-gpu-tuned", "gpu")
    assert rc == 2 and "taichi-gpu-tuned unavailable" in res["error"]


def test_latency_table_per_step_by_kernel():
    from tools.gpu_profile import latency_table, parse_ncu_csv
    head = '"ID","Kernel Name","Metric Name","Metric Unit","Metric Value"\n'
    rows = []
    for i, (k, t) in enumerate([("void emps::k_visc_pred<double, 16>(emps::DP<double>)", "10,000"),
                                ("k_latch(int *)", "1,500"),
                                ("void emps::k_visc_pred<double, 16>(emps::DP<double>)", "12,000"),
                                ("k_latch(int *)", "2,500")]):
        rows.append(f'"{i}","{k}","gpu__time_duration.sum","nsecond","{t}"')
        rows.append(f'"{i}","{k}","sm__warps_active.avg.pct_of_peak_sustained_active","%","{30 + i}"')
    tab = latency_table(parse_ncu_csv(head + "\n".join(rows)), steps=2)
    assert list(tab) == ["emps::k_visc_pred", "k_latch"]          # longest first
    assert tab["emps::k_visc_pred"]["us_per_step"] == pytest.approx(11.0)
    assert tab["emps::k_visc_pred"]["launches_per_step"] == 1.0
    assert tab["emps::k_visc_pred"]["occupancy_pct"] == pytest.approx(31.0)
    assert tab["k_latch"]["us_per_step"] == pytest.approx(2.0)
    assert tab["k_latch"]["l1_pct"] is None
