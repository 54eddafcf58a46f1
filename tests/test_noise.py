"""Noise of a timed run (harness.store.noise): load, CPU frequency, spread, the compact samples,
and the flag that records, `emps run` and `emps bench` show."""

import os

import pytest

from emps_bench import impls
from emps_bench.harness.cli import main
from emps_bench.harness.store import noise
from emps_bench.harness.store.results import check_record, load_records
from tests.conftest import minimal_record


def test_a_busy_machine_is_flagged_with_the_load_and_core_count():
    why = noise.classify({"load_before": 6.8, "load_after": 7.0}, cores=2, threads=2)
    assert why == "load 7.0 on 2 cores (2 threads of its own)"
    # the run's own threads in the load after it are not other work
    assert noise.classify({"load_before": 0.2, "load_after": 2.1}, cores=2, threads=2) is None
    # one other busy process beside a 2-thread run on 2 cores is contention
    assert "load 3.1 on 2 cores" in noise.classify({"load_before": 1.2, "load_after": 3.1},
                                                   cores=2, threads=2)
    assert noise.classify({"load_before": 0.3, "load_after": 1.2}, cores=8, threads=1) is None


def test_spread_jitter_and_frequency_reasons():
    assert "repeats differ by 50%" in noise.classify({"repeat_spread_rel": 0.5}, 2)
    assert "jitter 40%" in noise.classify({"jitter_rel": 0.4}, 2)
    assert "fell from 3000 to 2000 MHz" in noise.classify(
        {"freq_mhz_before": 3000.0, "freq_mhz_after": 2000.0}, 2)
    assert noise.classify({"repeat_spread_rel": 0.05, "jitter_rel": 0.02}, 2) is None


def test_jitter_ignores_the_flows_slow_trend():
    trend = [1e-3 * (1 + i / 100) for i in range(100)]      # cost per step doubling smoothly
    assert noise.spread_rel(trend) > 0.5
    assert noise.jitter_rel([trend]) < 0.02


def test_missing_load_and_frequency_are_none(monkeypatch):
    def no_load():
        raise OSError("no load average")
    monkeypatch.setattr(noise.os, "getloadavg", no_load)
    monkeypatch.setattr(noise.glob, "glob", lambda pattern: [])
    monkeypatch.setattr(noise.Path, "read_text", lambda self, *a, **k: (_ for _ in ()).throw(OSError()))
    monkeypatch.setattr(noise, "cpu_times", lambda: None)
    assert noise.probe() == {"load": None, "freq_mhz": None, "cpu": None}
    n = noise.summarize(noise.probe(), noise.probe(), [[1e-3, 1.1e-3]], [0.1], threads=1)
    assert n["load_before"] is None and n["freq_mhz_after"] is None and n["unstable"] is None


def test_compact_samples_are_small_and_cover_every_repeat():
    reps = [[1e-3 + 1e-7 * i + r * 1e-4 for i in range(100)] for r in range(3)]
    s = noise.compact_samples(reps)
    assert s["n"] == 300 and len(s["per_step_s"]) == noise.SAMPLE_MAX
    assert len(s["repeat_median_s"]) == 3
    assert s["per_step_s"][0] == pytest.approx(1e-3) and s["per_step_s"][-1] > 1.19e-3
    assert all(len(f"{x:.10g}".replace("0.", "").lstrip("0")) <= 6 for x in s["per_step_s"])


def test_the_reader_checks_the_new_fields():
    good = minimal_record("r1", timings={"samples": {"per_step_s": [1e-3], "n": 1},
                                         "noise": {"load_before": None, "unstable": None}})
    assert check_record(good) is None
    bad = minimal_record("r2", timings={"samples": {"per_step_s": "1e-3"}})
    assert "samples.per_step_s" in check_record(bad)
    bad = minimal_record("r3", timings={"noise": {"unstable": 3}})
    assert "noise.unstable" in check_record(bad)


def test_other_work_is_measured_without_the_load_average_lag():
    """other_cores: the machine's busy CPU time less this process's, per wall second; it
    decides over the load average (which lags, and counts the run's own previous work)."""
    assert noise.other_cores((10.0, 1.0, 100.0), (12.5, 1.5, 101.0)) == pytest.approx(2.0)
    assert noise.other_cores((10.0, 1.0, 100.0), (10.5, 1.5, 101.0)) == 0.0
    assert noise.other_cores((10.0, 1.0, 100.0), (11.0, 1.0, 100.1)) is None   # too short
    assert noise.other_cores(None, (1.0, 1.0, 1.0)) is None
    # quiet while timed, though the lagging load average says 3.1: not flagged
    assert noise.classify({"load_before": 3.1, "load_after": 3.1, "other_cores": 0.05},
                          cores=2, threads=2) is None
    why = noise.classify({"load_before": 0.4, "other_cores": 1.3}, cores=2, threads=2)
    assert why == "other work used 1.3 of 2 cores (2 threads of its own)"
    assert noise.classify({"other_cores": 0.9}, cores=2, threads=1) is None


def test_a_busy_process_beside_is_seen_as_other_work():
    """A real spinning process beside this (sleeping) one shows up as about one core."""
    import subprocess
    import sys
    import time
    if noise.cpu_times() is None:
        pytest.skip("no /proc/stat here")
    spin = subprocess.Popen([sys.executable, "-c", "import time\nt=time.time()\n"
                             "while time.time() - t < 3: pass"])
    try:
        time.sleep(0.3)
        a = noise.cpu_times()
        time.sleep(1.5)
        b = noise.cpu_times()
    finally:
        spin.wait()
    assert noise.other_cores(a, b) > 0.5


@pytest.fixture
def busy(monkeypatch):
    """The load average reads as ten times the cores (a very busy machine); the measured
    other work is unknown, so the load average decides."""
    cores = os.cpu_count() or 1
    monkeypatch.setattr(noise, "load_average", lambda: 10.0 * cores)
    monkeypatch.setattr(noise, "cpu_times", lambda: None)
    return cores


def test_a_real_run_on_a_busy_machine_is_recorded_and_reported_unstable(busy, capsys):
    if not impls.availability("cpp")[0]:
        pytest.skip("cpp unavailable: " + str(impls.availability("cpp")[1]))
    assert main(["run", "dam_break_2d", "--impl", "cpp", "--steps", "200", "--no-progress"]) == 0
    out = capsys.readouterr().out
    (rec,) = load_records()
    n = rec["timings"]["noise"]
    assert n["load_before"] == 10.0 * busy and n["cores"] == busy
    assert n["unstable"].startswith(f"load {10.0 * busy:.1f} on {busy} cores")
    assert f"warning: unstable timing: load {10.0 * busy:.1f} on {busy} cores" in out


def test_the_bench_warns_while_it_runs_and_marks_the_row(busy, capsys):
    if not impls.availability("cpp")[0]:
        pytest.skip("cpp unavailable: " + str(impls.availability("cpp")[1]))
    assert main(["bench", "table1", "--profile", "quick", "--impls", "cpp", "--threads", "1",
                 "--case", "dam_break_2d"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    warn = [ln for ln in lines if "warning: unstable timing:" in ln]
    assert warn and f"on {busy} cores" in warn[0] and "cpp 1T" in warn[0]
    (rec,) = load_records()
    row = next(ln for ln in lines if rec["id"] in ln and "ms" not in ln and "[" not in ln)
    assert "¶" in row
    assert any(ln.strip().startswith(f"¶ cpp 1T (record {rec['id']}): unstable timing") for ln in lines)


def test_steal_time_is_measured_and_flags_the_run(monkeypatch):
    """Steal time (the hypervisor running other guests) between two probes is reported in
    cores and marks the timing as not to be trusted beyond STEAL_MAX; it is part of the
    other work too."""
    a = (100.0, 1.0, 10.0, 5.0)
    b = (103.0, 2.0, 12.0, 5.6)                     # 0.6 s stolen in 2 s of wall time
    assert noise.steal_cores(a, b) == pytest.approx(0.3)
    assert noise.steal_cores(a[:3], b) is None      # an older probe without it
    assert noise.steal_cores(a, (100.0, 1.0, 10.1, 5.0)) is None    # too short
    n = {"load_before": 0.0, "load_after": 1.0, "cores": 2, "other_cores": 1.0,
         "steal_cores": 0.3}
    assert "hypervisor took 0.30 of 2 cores (steal time)" in noise.classify(n, 2, 1)
    n["steal_cores"] = 0.01
    assert noise.classify(n, 2, 1) is None


def test_cpu_times_reads_steal_from_proc_stat():
    t = noise.cpu_times()
    if t is None:
        pytest.skip("no /proc/stat here")
    assert len(t) == 4 and t[3] >= 0.0 and t[0] >= t[3]
