"""Energy meters: RAPL counters (wrap-around), NVML energy counter and power fallback,
and the reason a meter gives when the hardware exposes nothing."""

from __future__ import annotations

import sys
import types

import pytest

from emps_bench.harness.run import energy


def _zone(root, name, uj, rng):
    z = root / name
    z.mkdir(parents=True)
    (z / "energy_uj").write_text(str(uj))
    (z / "max_energy_range_uj").write_text(str(rng))
    return z


def test_rapl_sums_packages_and_unwraps(tmp_path):
    z0 = _zone(tmp_path, "intel-rapl:0", 999_000_000, 1_000_000_000)
    z1 = _zone(tmp_path, "intel-rapl:1", 5_000_000, 1_000_000_000)
    _zone(tmp_path, "intel-rapl:0:0", 0, 1_000_000_000)          # a sub-zone: not counted
    m = energy.RaplMeter(str(tmp_path))
    assert m.available and len(m._zones) == 2
    m.begin()
    (z0 / "energy_uj").write_text("2000000")                       # wrapped: +3 J
    (z1 / "energy_uj").write_text("7000000")                       # +2 J
    m.end()
    s = m.summary(particle_steps=1000)
    assert s["available"] and s["source"] == "rapl"
    assert s["joules"] == pytest.approx(3.0 + 2.0 + 1e-6)
    assert s["nj_per_particle_step"] == pytest.approx(s["joules"] / 1000 * 1e9)
    assert s["chunks"] == 1


def test_rapl_absent_gives_reason(tmp_path):
    m = energy.RaplMeter(str(tmp_path / "none"))
    assert not m.available
    m.begin(); m.end()
    s = m.summary(10)
    assert s == {"available": False, "source": "rapl", "reason": m.reason}
    assert "RAPL" in s["reason"]


def _fake_pynvml(monkeypatch, counter=True):
    st = {"mj": 10_000, "mw": 300_000}
    mod = types.ModuleType("pynvml")
    mod.nvmlInit = lambda: None
    mod.nvmlShutdown = lambda: None
    mod.nvmlDeviceGetHandleByIndex = lambda i: "h"

    def energy_mj(h):
        if not counter:
            raise RuntimeError("not supported")
        return st["mj"]
    mod.nvmlDeviceGetTotalEnergyConsumption = energy_mj
    mod.nvmlDeviceGetPowerUsage = lambda h: st["mw"]
    monkeypatch.setitem(sys.modules, "pynvml", mod)
    return st


def test_nvml_energy_counter(monkeypatch):
    st = _fake_pynvml(monkeypatch)
    m = energy.NvmlMeter()
    assert m.available and m.source == "nvml-energy-counter"
    for _ in range(3):
        m.begin()
        st["mj"] += 1500                                           # 1.5 J per chunk
        m.end()
        st["mj"] += 99_000                                         # between chunks: not counted
    s = m.summary(particle_steps=3_000_000)
    assert s["joules"] == pytest.approx(4.5)
    assert s["chunks"] == 3
    assert s["nj_per_particle_step"] == pytest.approx(4.5 / 3_000_000 * 1e9)
    m.close()


def test_nvml_power_fallback(monkeypatch):
    _fake_pynvml(monkeypatch, counter=False)
    m = energy.NvmlMeter()
    assert m.available and m.source == "nvml-power"
    m.begin(); m.end()
    s = m.summary(1)
    assert s["joules"] == pytest.approx(300.0 * s["seconds"])


def test_nvml_missing_module(monkeypatch):
    monkeypatch.setitem(sys.modules, "pynvml", None)               # import raises ImportError
    m = energy.NvmlMeter()
    assert not m.available and "nvidia-ml-py" in m.reason


def test_switched_off(monkeypatch):
    monkeypatch.setenv("EMPS_ENERGY", "0")
    assert not energy.meter_for("cpu").available
