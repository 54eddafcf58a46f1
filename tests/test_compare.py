"""emps compare: synthetic records with known per-step samples, then two real small runs."""

import json

import numpy as np
import pytest

from emps_bench.harness.cli import main
from emps_bench.harness.store import compare as cmp
from emps_bench.harness.store.results import append_record, check_record, read_records, records_file, results_dir
from tests.conftest import minimal_record

A_COMMIT = "a" * 40
B_COMMIT = "b" * 40


def _rec(rec_id, commit, samples=None, median=None, steps=1000, impl="cpp", threads=1,
         machine="m1", unstable=None):
    samples = None if samples is None else [float(x) for x in samples]
    med = float(np.median(samples)) if samples else median
    timings = {"per_step_s": {"median": med, "p25": med, "p75": med, "n": 10}}
    if samples is not None:
        timings["samples"] = {"per_step_s": samples, "repeat_median_s": [med], "n": len(samples)}
        timings["noise"] = {"load_before": 0.1, "load_after": 0.1, "unstable": unstable}
    return minimal_record(rec_id, impl={"name": impl, "precision": "f64", "threads": threads},
                          steps=steps, steps_requested=steps, timings=timings,
                          machine={"machine_id": machine, "machine_slug": f"cpu2-{machine}"},
                          source={"commit": commit, "dirty": False},
                          tags={"impl_version": "v1"})


def _write(*recs):
    path = records_file("cpu2-m1", results_dir(), "dam_break_2d__runs")
    for r in recs:
        assert check_record(r) is None, check_record(r)
        append_record(r, path)


def _tight(center, n=60, seed=0, rel=0.01):
    return center * (1.0 + rel * np.random.default_rng(seed).standard_normal(n))


def _run_json(capsys, *args):
    code = main(["compare", *args, "--json"])
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_a_tight_20_percent_slowdown_is_flagged_slower_and_exits_1(capsys):
    _write(_rec("a00000000001", A_COMMIT, _tight(1e-3, seed=1)),
           _rec("b00000000001", B_COMMIT, _tight(1.2e-3, seed=2)))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    assert code == 1
    (row,) = res["rows"]
    assert row["verdict"] == "slower"
    assert 1.17 < row["ratio"] < 1.23 and 1.0 < row["ci_low"] < row["ratio"] < row["ci_high"]
    assert res["counts"]["slower"] == 1 and res["exit_status"] == 1
    # the other way round it is faster, and nothing got slower: exit 0
    assert main(["compare", "bbbb", "aaaa"]) == 0
    out = capsys.readouterr().out
    assert "faster" in out and "0 slower, 1 faster" in out


def test_identical_distributions_are_not_significant(capsys):
    _write(_rec("a00000000002", A_COMMIT, _tight(1e-3, seed=3, rel=0.05)),
           _rec("b00000000002", B_COMMIT, _tight(1e-3, seed=4, rel=0.05)))
    code, res = _run_json(capsys, "commit:" + A_COMMIT[:8], "commit:" + B_COMMIT[:8])
    assert code == 0
    assert res["rows"][0]["verdict"] == "not significant"
    assert res["rows"][0]["ci_low"] < 1.0 < res["rows"][0]["ci_high"]


def test_a_noisy_small_change_is_not_significant(capsys):
    """A 3 % change under 30 % noise: not significant (seeded draws), and over many draws
    flagged seldom (a false alarm now and then is what a 95 % interval allows)."""
    _write(_rec("a00000000003", A_COMMIT, _tight(1e-3, n=20, seed=100, rel=0.3)),
           _rec("b00000000003", B_COMMIT, _tight(1.03e-3, n=20, seed=101, rel=0.3)))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    assert code == 0 and res["rows"][0]["verdict"] == "not significant"
    flagged = 0
    for k in range(60):
        r = cmp.bootstrap_ratio(_tight(1e-3, n=20, seed=1000 + 2 * k, rel=0.3),
                                _tight(1.03e-3, n=20, seed=1001 + 2 * k, rel=0.3), resamples=500)
        flagged += cmp.verdict(*r, threshold=0.05) != "not significant"
    assert flagged <= 6


def test_a_real_change_below_the_threshold_is_not_flagged(capsys):
    _write(_rec("a00000000004", A_COMMIT, _tight(1e-3, seed=7, rel=0.002)),
           _rec("b00000000004", B_COMMIT, _tight(1.03e-3, seed=8, rel=0.002)))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    row = res["rows"][0]
    assert code == 0 and row["verdict"] == "not significant" and row["ci_low"] > 1.0
    assert any("within the 5% threshold" in n for n in row["notes"])
    code, res = _run_json(capsys, "aaaa", "bbbb", "--threshold", "0.01")
    assert code == 1 and res["rows"][0]["verdict"] == "slower"


def test_bad_selector_exits_2_with_one_line_naming_it(capsys):
    _write(_rec("a00000000005", A_COMMIT, _tight(1e-3)))
    assert main(["compare", "aaaa", "nosuchthing"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'nosuchthing'" in err[0] and "no record id, machine or commit" in err[0]
    assert "commits aaaaaaaaaa" in err[0] and "cpu2-m1" in err[0]
    # a selector that matches, but nothing of the asked case
    assert main(["compare", "aaaa", "aaaa", "--case", "marin_obstacle_3d"]) == 2
    err = capsys.readouterr().err
    assert "none of case marin_obstacle_3d" in err


def test_records_without_samples_compare_medians_only(capsys):
    _write(_rec("a00000000006", A_COMMIT, median=1e-3), _rec("b00000000006", B_COMMIT, median=1.5e-3))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    row = res["rows"][0]
    assert code == 0 and row["verdict"] == "unknown" and row["ci_low"] is None
    assert abs(row["ratio"] - 1.5) < 1e-9
    assert "no samples: significance unknown" in row["notes"]
    main(["compare", "aaaa", "bbbb"])
    assert "no samples: significance unknown" in capsys.readouterr().out


def test_only_like_is_compared_with_like(capsys):
    """Different steps or threads never pair; what could not be paired is said, with why."""
    _write(_rec("a00000000007", A_COMMIT, _tight(1e-3), steps=1000),
           _rec("b00000000007", B_COMMIT, _tight(2e-3), steps=500),
           _rec("a00000000008", A_COMMIT, _tight(1e-3), threads=2, impl="openmp"),
           _rec("b00000000008", B_COMMIT, _tight(1e-3), threads=2, impl="openmp"))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    assert code == 0
    assert [(r["impl"], r["threads"]) for r in res["rows"]] == [("openmp", 2)]
    un = {(u["side"], u["steps"]): u["reason"] for u in res["unpaired"]}
    assert "steps 1000 vs 500" in un[("A", 1000)] and "steps 500 vs 1000" in un[("B", 500)]


def test_commits_pair_only_on_one_machine(capsys):
    _write(_rec("a00000000009", A_COMMIT, _tight(1e-3), machine="m1"),
           _rec("b00000000009", B_COMMIT, _tight(1.5e-3), machine="m2"))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    assert code == 0 and not res["rows"] and len(res["unpaired"]) == 2
    assert "machine m1 vs m2" in res["unpaired"][0]["reason"]
    # machines against each other pair across machines (and here B is slower)
    code, res = _run_json(capsys, "machine:m1", "cpu2-m2")
    assert code == 1 and res["rows"][0]["verdict"] == "slower"


def test_several_runs_of_a_side_bring_the_run_to_run_spread_in():
    """Two runs per side, far apart, each tight: pooled naively the interval would be narrow;
    resampling the runs first keeps it wide."""
    a = [_tight(1.0e-3, seed=11), _tight(1.4e-3, seed=12)]
    b = [_tight(1.0e-3, seed=13), _tight(1.4e-3, seed=14)]
    ratio, lo, hi = cmp.bootstrap_ratio(a, b)
    assert lo < 0.85 and hi > 1.15
    # seeded: the same samples give the same interval
    assert cmp.bootstrap_ratio(a, b) == (ratio, lo, hi)


def test_unstable_runs_are_named_in_the_notes(capsys):
    _write(_rec("a00000000010", A_COMMIT, _tight(1e-3), unstable="load 6.8 on 2 cores"),
           _rec("b00000000010", B_COMMIT, _tight(1e-3)))
    code, res = _run_json(capsys, "aaaa", "bbbb")
    assert any("A unstable: load 6.8 on 2 cores" in n for n in res["rows"][0]["notes"])


def test_two_real_runs_compared_by_record_id(capsys):
    """Two small real runs (dam_break_2d, cpp): records with samples and noise fields the
    reader accepts, compared by their ids."""
    from emps_bench import impls
    if not impls.availability("cpp")[0]:
        pytest.skip("cpp unavailable: " + str(impls.availability("cpp")[1]))
    for _ in range(2):
        assert main(["run", "dam_break_2d", "--impl", "cpp", "--steps", "300", "--repeat", "2",
                     "--warmup", "5", "--no-progress"]) == 0
    capsys.readouterr()
    rs = read_records(warn=False)
    assert rs.n_skipped == 0 and len(rs.records) == 2
    for r in rs.records:
        s, n = r["timings"]["samples"], r["timings"]["noise"]
        assert len(s["per_step_s"]) == s["n"] >= 20 and len(s["repeat_median_s"]) == 2
        assert set(n) >= {"load_before", "load_after", "freq_mhz_before", "freq_mhz_after",
                          "spread_rel", "unstable"}
    a, b = (r["id"] for r in rs.records)
    code = main(["compare", a, b])
    out = capsys.readouterr().out
    assert code in (0, 1) and "dam_break_2d" in out and "cpp" in out
    assert f"A = record {a}" in out and "one run of A and B" in out
