"""tools.gpu_check's full3d stage on the CPU: a GPU call compares its implementation
against a CPU reference run kept in a cache file (made on another machine), so the
cache must be read, keyed by the case, and able to make the check fail."""

import json

import pytest

import impls
from tools import gpu_check


def _need(*names):
    for n in names:
        ok, why, _ = impls.availability(n)
        if not ok:
            pytest.skip(f"{n} unavailable: {why}")


def _run(tmp_path, impl, cache, tag):
    out = tmp_path / tag
    rc = gpu_check.main(["--out", str(out), "--stages", "full3d", "--quick",
                         "--full3d-impl", impl, "--ref-cache", str(cache)])
    return rc, json.loads((out / "gpu_check.json").read_text())["full3d"]


def test_full3d_uses_and_trusts_the_reference_cache(tmp_path):
    _need("cpp", "openmp")
    cache = tmp_path / "ref.json"
    rc, res = _run(tmp_path, "cpp", cache, "first")
    assert rc == 0
    assert res["pass"] is True, res
    assert res["reference"].startswith("openmp threads=") and " on " in res["reference"]
    c = json.loads(cache.read_text())
    assert c["key"]["nsteps"] == 200 and c["ref"]["done"] == 200 and c["ref"]["machine"]
    # a reference whose front lies 3 l0 ahead must fail the check: the cache is what is compared
    l0 = 0.02
    c["ref"]["series"]["front_x"] = [x + 3 * l0 for x in c["ref"]["series"]["front_x"]]
    c["ref"]["machine"] = "elsewhere"
    cache.write_text(json.dumps(c))
    rc, res = _run(tmp_path, "cpp", cache, "second")
    assert res["reference"].endswith("on elsewhere")
    assert res["pass"] is False and res["max_front_dev_l0"] == pytest.approx(3.0, abs=1e-6)


def test_full3d_alone_needs_only_its_implementation(tmp_path):
    """Without the cuda module (this machine) full3d of a CPU implementation still runs;
    an unknown-to-this-machine GPU implementation is reported, not crashed on."""
    _need("cpp", "openmp")
    ok, _, _ = impls.availability("taichi-gpu-tuned")
    if ok:
        pytest.skip("a GPU is present: the unavailable path cannot be exercised")
    out = tmp_path / "gpu"
    rc = gpu_check.main(["--out", str(out), "--stages", "full3d", "--quick",
                         "--full3d-impl", "taichi-gpu-tuned", "--ref-cache", str(tmp_path / "r.json")])
    assert rc == 2
    assert "taichi-gpu-tuned unavailable" in " ".join(
        str(v) for v in json.loads((out / "gpu_check.json").read_text()).values())


def test_latency_table_per_step_by_kernel():
    from tools.gpu_check import latency_table, parse_ncu_csv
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
