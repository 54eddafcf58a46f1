"""Runs, records, classified failures and the atomicity of the record store."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import minimal_record

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.cli import main
from emps_bench.harness.run.runner import RunConfig, run_case
from emps_bench.harness.store.results import append_record, load_records, select

ROOT = Path(__file__).resolve().parent.parent


def test_run_writes_a_complete_record(capsys):
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "20", "--no-progress"])
    assert rc == 0
    recs = load_records()
    assert len(recs) == 1
    r = recs[0]
    assert r["status"] == "ok" and r["steps"] == 20
    assert r["impl"]["name"] == "python" and r["case"]["name"] == "dam_break_2d"
    assert r["case"]["hash"] == load_case("dam_break_2d").hash
    assert r["particles"]["total"] == 704
    for key in ("machine_id", "cpu_model", "logical_cores", "ram_bytes", "gpus"):
        assert key in r["machine"]
    for key in ("python", "numpy"):
        assert key in r["versions"]
    assert "commit" in r["source"] and "dirty" in r["source"]
    t = r["timings"]
    assert t["per_step_s"]["median"] > 0 and t["per_step_s"]["n"] >= 1
    assert "compile_s" in t and "setup_s" in t and "output_s" in t
    assert r["series"]["step"] == [0, 20]


def test_unstable_run_is_classified_not_a_crash(capsys):
    # dt far beyond the limits: everything blows up within a few steps
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "200", "--no-progress",
               "--set", "run.dt=0.02", "--set", "run.stability.check_every=5"])
    out = capsys.readouterr()
    assert rc == 1
    assert "unstable" in out.out
    (r,) = load_records()
    assert r["status"] == "unstable"
    assert r["failure"]["detector"] in {"early_leak", "nonfinite", "speed_above_sound",
                                        "energy_blowup", "mass_leak"}
    assert 0 < r["failure"]["step"] <= 200


def test_stale_records_are_not_mixed():
    case_a = load_case("dam_break_2d")
    case_b = load_case("dam_break_2d", ["physics.sound_speed=20.0"])
    assert case_a.hash != case_b.hash
    run_case(case_a, RunConfig(impl="python", steps=2))
    run_case(case_b, RunConfig(impl="python", steps=2))
    recs = load_records()
    assert len(select(recs, case_hash=case_a.hash)) == 1
    assert len(select(recs, case_hash=case_b.hash)) == 1


def test_sigkill_leaves_earlier_records_intact(tmp_path):
    rdir = Path(os.environ["EMPS_RESULTS_DIR"])
    path = rdir / "records" / "m.jsonl"
    for i in range(3):
        append_record(minimal_record(f"early{i}", payload="x" * 1000), path)
    before = path.read_bytes()
    writer = (
        "import sys; sys.path.insert(0, %r)\n"
        "from pathlib import Path\n"
        "from emps_bench.harness.store.results import append_record\n"
        "i = 0\n"
        "while True:\n"
        "    append_record({**%r, 'id': f'late{i}', 'payload': 'y' * 200000}, Path(%r)); i += 1\n"
    ) % (str(ROOT), minimal_record("late"), str(path))
    for delay in (0.05, 0.13, 0.31):
        proc = subprocess.Popen([sys.executable, "-c", writer])
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        data = path.read_bytes()
        assert data.startswith(before)
        lines = data.decode().splitlines()
        for line in lines:
            json.loads(line)           # every line is a whole record
    # an emps run killed midway: earlier records still intact and readable
    proc = subprocess.Popen([sys.executable, "-m", "emps_bench.harness.cli", "run", "dam_break_2d", "--impl",
                             "python", "--no-progress"], cwd=ROOT, env=dict(os.environ))
    time.sleep(2.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert path.read_bytes().startswith(before)
    ids = [r["id"] for r in load_records()]
    assert ids[:3] == ["early0", "early1", "early2"]


def test_info_prints_counts(capsys):
    assert main(["info", "dam_break_3d"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["particles"]["total"] == 19136
    assert info["steps"] == 10000
    assert abs(info["n0"] - 14.41858) < 1e-5
    assert abs(info["Cc"] - 0.11) < 1e-12


def test_list_names_every_implementation(capsys):
    assert main(["list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    from emps_bench import impls
    assert [r["name"] for r in rows] == list(impls.REGISTRY)
    assert rows[0]["name"] == "python" and rows[0]["available"]
    for r in rows:
        assert r["available"] or r["reason"]


def test_validate_prints_front_error(capsys, tmp_path):
    """What validate prints and plots does not depend on the implementation: the fastest
    one here runs the 1,000 steps (cpp in seconds; the python reference where cpp is not
    built)."""
    name = "cpp" if impls.availability("cpp")[0] else "python"
    rc = main(["validate", "dam_break_2d", "--impl", name, "--set", "run.end_time=0.1",
               "--reports", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "RMS" in out
    assert (tmp_path / "validation" / f"dam_break_2d__{name}__front.png").exists()


def test_dirty_flag_ignores_harness_output_but_not_source(tmp_path):
    """A record written by the harness (results/, reports/) must not flag the next run of
    the same checkout dirty; a changed source file must."""
    from emps_bench.harness.store.machine import git_source

    def git(*a):
        subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)

    for d in ("results", "reports", "harness"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "f.txt").write_text("0\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "init")
    src = git_source(tmp_path)
    assert len(src["commit"]) == 40 and src["dirty"] is False
    (tmp_path / "results" / "f.txt").write_text("1\n")
    (tmp_path / "reports" / "f.txt").write_text("1\n")
    assert git_source(tmp_path)["dirty"] is False
    (tmp_path / "harness" / "f.txt").write_text("1\n")
    assert git_source(tmp_path)["dirty"] is True


def test_validate_reuses_a_current_record_and_force_runs_again(capsys, tmp_path):
    """`emps validate` with a current record of the same run on this machine scores that
    record instead of running again; --force runs again; a record of other code (another
    implementation version) is not current."""
    from emps_bench.harness.store.results import load_records
    name = "cpp" if impls.availability("cpp")[0] else "python"
    args = ["validate", "dam_break_2d", "--impl", name, "--set", "run.end_time=0.02",
            "--reports", str(tmp_path)]
    assert main(args) == 0
    first = load_records()
    assert len(first) == 1
    capsys.readouterr()
    assert main(args) == 0
    out = capsys.readouterr().out
    assert f"current record {first[0]['id']}" in out and "RMS" in out
    assert len(load_records()) == 1
    assert main(args + ["--force"]) == 0
    assert len(load_records()) == 2
    import emps_bench.harness.store.keys as keys
    real = keys.impl_version
    try:
        keys.impl_version = lambda n: "0" * 12          # the code changed since
        assert main(args) == 0
    finally:
        keys.impl_version = real
    assert len(load_records()) == 3
