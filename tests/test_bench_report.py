"""emps bench (make-style, resumable) and emps report (everything from the records).

Fast: the pure-Python reference on tiny step counts (and small spacings)."""

import copy
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.cli import main
from emps_bench.harness.report.sections import SECTIONS

# one worker runs the module: the report_dir fixture (real records, then `emps report`) once
pytestmark = pytest.mark.xdist_group("bench_report")
from emps_bench.harness.run.runner import RunConfig, run_case
from emps_bench.harness.store.results import append_record, load_records

ROOT = Path(__file__).resolve().parent.parent

# every file a report section always writes (harness/report/sections/: its `writes`)
REPORT_FILES = ["README.md"] + [f for s in SECTIONS for f in s.writes]


def _csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _bench_cmd(*args):
    return [sys.executable, "-m", "emps_bench.harness.cli", "bench", *args]


def _count(res_dir: Path) -> int:
    p = res_dir / "records"
    return sum(1 for f in p.rglob("*.jsonl") for line in f.read_text().splitlines() if line.strip()) \
        if p.is_dir() else 0


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    """A small set of real records (python), then `emps report` over them."""
    res = tmp_path_factory.mktemp("results")
    out = tmp_path_factory.mktemp("reports")
    old = os.environ.get("EMPS_RESULTS_DIR")
    os.environ["EMPS_RESULTS_DIR"] = str(res)
    try:
        # Table 1 / default: dam_break_3d, 1 measured step (extrapolated to 10,000)
        assert main(["bench", "default", "--profile", "quick", "--impls", "python",
                     "--steps", "1"]) == 0
        # Figure A1 / Figure 4 style front series: 2D resolution study, 100 steps
        assert main(["bench", "resolution", "--profile", "quick", "--impls", "python",
                     "--case", "dam_break_2d", "--steps", "100"]) == 0
        # Table 2 / Figure 6 style: the MARIN case at a coarse spacing, a few steps
        case = load_case("marin_obstacle_3d", {"geometry.spacing": 0.1})
        run_case(case, RunConfig(impl="python", steps=20, warmup_steps=0, sample_sensors=False,
                                 tags={"profile": "quick", "bench": "table2", "group": "table2"}))
        # a stale record: same run, a case hash that is no longer the current one
        recs = load_records(res)
        st = copy.deepcopy(recs[0])
        st.pop("_source", None)
        st["id"] = "stale0000000"
        st["case"]["hash"] = "0" * 16
        append_record(st, next((res / "records").rglob("*.jsonl")))
        assert main(["report", "--results", str(res), "--out", str(out), "--include-quick"]) == 0
    finally:
        if old is None:
            os.environ.pop("EMPS_RESULTS_DIR", None)
        else:
            os.environ["EMPS_RESULTS_DIR"] = old
    return res, out


def test_report_writes_every_table_and_figure(report_dir):
    res, out = report_dir
    for name in REPORT_FILES:
        p = out / name
        assert p.is_file() and p.stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.stat().st_size < 400_000, png  # modest dpi: the repo stays small
    md = (out / "README.md").read_text()
    for heading in ("Table 1", "Table 2", "Figure 4", "Figure 6", "Figure 7", "Figure 8",
                    "Figure A1"):
        assert heading in md


def test_table_cells_trace_back_to_records(report_dir):
    res, out = report_dir
    recs = {r["id"]: r for r in load_records(res)}
    t1 = _csv(out / "table1.csv")
    py = [r for r in t1 if r["implementation"] == "python" and r["status"] == "run"]
    assert len(py) == 1
    rec = recs[py[0]["record_id"]]
    assert rec["case"]["name"] == "dam_break_3d" and rec["impl"]["name"] == "python"
    med = rec["timings"]["per_step_s"]["median"]
    assert float(py[0]["ms_per_step"]) == pytest.approx(med * 1e3, rel=1e-5)
    assert float(py[0]["solver_s"]) == pytest.approx(med * 10000, rel=1e-5)
    assert float(py[0]["ns_per_particle_step"]) == pytest.approx(
        rec["timings"]["ns_per_particle_step"], rel=1e-5)
    assert py[0]["extrapolated"] == "True"
    assert float(py[0]["paper_solver_s"]) == 47540.92
    assert py[0]["machine"] == rec["machine"]["cpu_model"]
    # implementations without a record here appear as "not run here: reason"
    notrun = [r for r in t1 if r["status"] == "not run"]
    assert notrun and all(r["reason"].startswith("not run here") for r in notrun)
    md = (out / "README.md").read_text()
    assert rec["id"] in md and "†" in md
    assert rec["machine"]["machine_id"] in md
    # Table 2: ours particle count, traced to its record
    t2 = _csv(out / "table2.csv")
    assert len(t2) == 1
    r2 = recs[t2[0]["serial_record"]]
    assert int(t2[0]["particles"]) == r2["particles"]["total"]
    assert float(t2[0]["spacing"]) == r2["case"]["spacing"] == 0.1
    # front RMS rows come from the resolution records
    fr = _csv(out / "front_rms.csv")
    assert {float(r["spacing"]) for r in fr if r["case"] == "dam_break_2d"} == {0.1, 0.08, 0.06, 0.05}
    for r in fr:
        assert recs[r["record_id"]]["case"]["spacing"] == float(r["spacing"])


def test_stale_records_are_ignored(report_dir):
    res, out = report_dir
    ids = {r["record_id"] for r in _csv(out / "records.csv")}
    assert "stale0000000" not in ids
    md = (out / "README.md").read_text()
    assert "1 stale records ignored" in md and "stale0000000" in md


def test_bench_skips_what_exists(tmp_path):
    args = ["resolution", "--profile", "quick", "--impls", "python", "--case", "dam_break_2d",
            "--steps", "10"]
    assert main(["bench", *args]) == 0
    n = len(load_records())
    assert n == 4
    assert main(["bench", *args]) == 0
    assert len(load_records()) == n           # nothing re-run
    assert main(["bench", *args, "--force"]) == 0
    assert len(load_records()) == 2 * n       # --force runs everything again
    # a different profile is a different key
    assert main(["bench", *args[:2], "full", *args[3:], "--dry-run"]) == 0


def test_interrupted_bench_runs_only_what_is_missing(tmp_path):
    res = Path(os.environ["EMPS_RESULTS_DIR"])
    env = {**os.environ, "EMPS_RESULTS_DIR": str(res), "PYTHONPATH": str(ROOT)}
    args = ["resolution", "--profile", "quick", "--impls", "python", "--case", "dam_break_2d",
            "--steps", "300"]
    proc = subprocess.Popen(_bench_cmd(*args), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    t0 = time.time()
    while _count(res) < 1 and time.time() - t0 < 120 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = _count(res)
    assert 1 <= done < 4, f"killed after {done} of 4 runs"
    out = subprocess.run(_bench_cmd(*args), cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{4 - done} run, {done} up to date, 0 failed" in out.stdout
    assert _count(res) == 4
    again = subprocess.run(_bench_cmd(*args), cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=300)
    assert "0 run, 4 up to date" in again.stdout


def test_snapshots_and_render(tmp_path, monkeypatch):
    pytest.importorskip("meshio")
    from emps_bench.harness.run.render import finish_snapshots, render, snapshot_run_dir
    case = load_case("dam_break_2d", {"geometry.spacing": 0.05})
    d = snapshot_run_dir(case.name, "python", root=tmp_path)
    res = run_case(case, RunConfig(impl="python", steps=20, warmup_steps=0, snapshot_every=10,
                                   snapshot_dir=str(d), record=False))
    finish_snapshots(d, res.record)
    vtus = sorted(d.glob("step_*.vtu"))
    assert [p.name for p in vtus] == ["step_0000000.vtu", "step_0000010.vtu", "step_0000020.vtu"]
    import meshio
    m = meshio.read(str(vtus[-1]))
    assert m.points.shape == (res.record["particles"]["total"], 3)
    assert {"velocity", "pressure", "type", "speed"} <= set(m.point_data)
    files = render(d, gif=True)
    assert len(files) == 4 and files[-1].suffix == ".gif"
    assert json.loads((d / "meta.json").read_text())["snapshots"] == 3


def test_neighbour_share_counts_an_impls_own_total_once():
    """Amdahl P from phases = 1 - neighbour-build share; a reported "total" is the denominator,
    never added to the parts (that halved the serial share in an earlier report)."""
    from emps_bench.harness.store.rows import row
    base = {"impl": {"name": "openmp", "threads": 1}, "timings": {}}
    parts = {"neighbour_build": 1.0, "pressure": 5.0, "viscosity": 4.0}
    rec = copy.deepcopy(base)
    rec["timings"]["phases_s"] = dict(parts, total=10.0)
    assert row(rec)["neighbour_share"] == pytest.approx(0.1)
    rec["timings"]["phases_s"] = dict(parts)
    assert row(rec)["neighbour_share"] == pytest.approx(0.1)


def test_impl_versions_follow_their_own_sources():
    """Every implementation has a version; implementations that share a folder but name
    their own `sources` (numba / numba-cuda) get different versions, and the files named
    exist (a registry typo raises instead of hashing nothing)."""
    from emps_bench import impls
    from emps_bench.harness.store.keys import impl_version
    vers = {n: impl_version(n) for n in impls.REGISTRY}
    assert all(len(v) == 12 for v in vers.values())
    assert vers["numba"] != vers["numba-cuda"]
    for n, spec in impls.REGISTRY.items():
        for f in spec.sources:
            assert (Path(impls.__file__).parent / spec.family / f).is_file(), (n, f)


def test_gpu_table_ratio_from_committed_gpu_records(tmp_path):
    """Table 2's GPU sub-table on the committed records: every tuned / paper-style ratio
    equals the ratio of the two records' median ms/step, read from the JSON lines
    directly, and both records come from the same card."""
    from emps_bench.harness.report.report import Report
    from emps_bench.harness.report.sections.table2_gpu import PAPER_STYLE
    from emps_bench.harness.store.machine import where
    Report(ROOT / "results", tmp_path).build()
    rows = [r for r in _csv(tmp_path / "table2_gpu.csv") if r["x_paper_style"]]
    # the committed H100 records hold taichi-gpu-tuned and taichi-gpu on all three spacings
    assert len(rows) >= 3, rows
    recs = {r["id"]: r for r in load_records(ROOT / "results")}
    for r in rows:
        a, b = recs[r["record_id"]], recs[r["paper_style_record"]]
        # the report keys a machine by type and host (store.machine.where)
        assert where(a["machine"]) == where(b["machine"]) == r["machine_id"]
        assert a["case"]["spacing"] == b["case"]["spacing"]
        ms = lambda x: x["timings"]["per_step_s"]["median"]
        assert float(r["x_paper_style"]) == pytest.approx(ms(b) / ms(a), rel=1e-6)
        assert b["impl"]["name"] == PAPER_STYLE[a["impl"]["name"]]
    text = (tmp_path / "README.md").read_text()
    assert "### Table 2, every GPU implementation" in text
    # a report states measurements (and the published reference values), never a work goal
    assert "not met" not in text.lower() and "Targets:" not in text


def test_thread_speedup_only_between_equal_horizons():
    """x 1T, parallel efficiency and openmp 1T / NT compare runs of the same step count
    only: a 500-step 2T run beside a whole-run 1T one (cheaper early steps) is no speedup."""
    from emps_bench.harness.store import rows as tables
    recs = [r for r in load_records(ROOT / "results")
            if r.get("status") == "ok" and r["impl"]["name"] == "openmp"
            and r["case"]["name"] == "dam_break_3d" and r.get("steps") == 10000
            and not (r["impl"].get("extra") or {}).get("phase_timing")]
    one = next(r for r in recs if r["impl"]["threads"] == 1)
    two = next(r for r in recs if r["impl"]["threads"] == 2
               and r["machine"]["machine_id"] == one["machine"]["machine_id"])
    cmp = tables.comparison(tables.frame([one, two]))
    row2 = cmp[cmp["threads"] == 2].iloc[0]
    ms = lambda x: x["timings"]["per_step_s"]["median"]
    assert row2["speedup_vs_1T"] == pytest.approx(ms(one) / ms(two), rel=1e-9)
    assert "openmp 1T / 2T" in tables.ratios(cmp)
    short = copy.deepcopy(two)
    short["steps"] = 500
    cmp = tables.comparison(tables.frame([one, short]))
    row2 = cmp[cmp["threads"] == 2].iloc[0]
    import pandas as pd
    assert pd.isna(row2["speedup_vs_1T"]) and pd.isna(row2["parallel_efficiency"])
    assert "openmp 1T / 2T" not in tables.ratios(cmp)


def test_cross_horizon_speedups_are_marked(tmp_path):
    """x cpp / x python between runs over different steps keep their value but carry the
    horizon mark in both tables and a flag in table1.csv; a same-horizon ratio is unmarked."""
    from emps_bench.harness.report.report import Report
    from emps_bench.harness.store import rows as tables
    recs = [r for r in load_records(ROOT / "results")
            if r.get("status") == "ok" and r["impl"]["name"] in ("cpp", "openmp")
            and r["case"]["name"] == "dam_break_3d" and r.get("steps") == 10000
            and r["impl"]["threads"] == 1 and tables.is_current(r)
            and not (r["impl"].get("extra") or {}).get("phase_timing")]
    cpp = next(r for r in recs if r["impl"]["name"] == "cpp")
    omp = next(r for r in recs if r["impl"]["name"] == "openmp"
               and r["machine"]["machine_id"] == cpp["machine"]["machine_id"])
    rows = lambda c: {r[0]: r for r in tables.comparison_rows(c)[0]}
    col = tables.comparison_rows(tables.comparison(tables.frame([cpp])))[1].index("x cpp")
    same = rows(tables.comparison(tables.frame([cpp, omp])))
    assert not same["openmp"][col].endswith(tables.HORIZON_MARK)
    short = copy.deepcopy(omp)
    short["steps"] = 500
    cmp = tables.comparison(tables.frame([cpp, short]))
    cell = rows(cmp)["openmp"][col]
    assert cell.endswith(tables.HORIZON_MARK)
    ms = lambda x: x["timings"]["per_step_s"]["median"]
    assert float(cell[:-1]) == pytest.approx(ms(cpp) / ms(short), abs=0.006)
    assert not rows(cmp)["cpp"][col].endswith(tables.HORIZON_MARK)
    # the committed records: python runs a few steps only, so its ratios are all marked
    Report(ROOT / "results", tmp_path).build()
    t1 = [r for r in _csv(tmp_path / "table1.csv") if r["status"] == "run"]
    flagged = [r for r in t1 if r["python_horizon_differs"] == "True"]
    assert flagged and all(r["implementation"] != "python" for r in flagged)
    assert tables.HORIZON_NOTE in (tmp_path / "README.md").read_text()


def test_one_horizon_for_every_thread_count(monkeypatch):
    """In the full profile the step count of an implementation's runs is chosen once, by its
    fewest-thread run: when the 1T estimate exceeds the budget, the 2T run measures the same
    short horizon even though its own estimate would fit (else its speedup is no speedup)."""
    from emps_bench.harness.plan import bench
    name = next((n for n in ("numba", "taichi-cpu-tuned", "taichi-cpu", "openmp")
                 if impls.availability(n)[0]), None)
    if name is None:
        pytest.skip("no multi-threaded implementation is available here")
    monkeypatch.setitem(bench.PROFILES["full"], "measure_steps", 10)
    monkeypatch.setitem(bench.PROFILES["full"], "warmup", 2)
    asked = []

    def estimate(job, case, precision, records, mid, profile=None):
        asked.append(job.threads)
        return (1.0 if job.threads == 1 else 1e-6), "test estimate"   # 1T: 10,000 s > 600 s

    monkeypatch.setattr(bench, "_estimate_step_s", estimate)
    args = ["bench", "table1", "--impls", name, "--case", "dam_break_2d", "--repeat", "1"]
    assert main([*args, "--threads", "1,2"]) == 0
    recs = [r for r in load_records() if r["impl"]["name"] == name]
    busy = [r for r in recs if r["tags"].get("conditions")]      # the busy-core run: 2T
    assert sorted(r["impl"]["threads"] for r in recs if r not in busy) == [1, 2]
    assert [r["impl"]["threads"] for r in busy] == [2]
    assert all(r["steps"] == 10 and r["tags"]["extrapolated"] for r in recs), \
        [(r["impl"]["threads"], r["steps"]) for r in recs]
    assert asked == [1]                      # the lead (1T) decides; no estimate for 2T
    # a new thread count follows the horizon of the existing 1T record, with no new estimate
    monkeypatch.setattr(bench, "_estimate_step_s", lambda *a, **k: pytest.fail("estimated again"))
    assert main([*args, "--threads", "1,2,3"]) == 0
    recs = [r for r in load_records() if r["impl"]["name"] == name
            and not r["tags"].get("conditions")]
    assert sorted((r["impl"]["threads"], r["steps"]) for r in recs) == [(1, 10), (2, 10), (3, 10)]


def test_superseded_version_rows_are_marked():
    """A row whose record was made with an earlier implementation version than the newest
    record of that implementation on the machine keeps its value but carries the version
    mark (tables pick a whole run of an earlier version over a short run of the newest)."""
    from emps_bench.harness.store import rows as tables
    recs = [r for r in load_records(ROOT / "results")
            if r.get("status") == "ok" and r["impl"]["name"] == "cpp"
            and r["case"]["name"] == "dam_break_3d" and r.get("steps") == 10000
            and r["impl"]["threads"] == 1 and tables.is_current(r)
            and not (r["impl"].get("extra") or {}).get("phase_timing")]
    old = recs[0]
    rows = lambda c: {r[0]: r for r in tables.comparison_rows(c)[0]}
    col = tables.comparison_rows(tables.comparison(tables.frame([old])))[1].index("ms/step (median)")
    assert not rows(tables.comparison(tables.frame([old])))["cpp"][col].endswith(tables.VERSION_MARK)
    new = copy.deepcopy(old)
    new["steps"] = 500
    new["tags"] = {**(new.get("tags") or {}), "impl_version": "0123456789ab"}
    new["date"] = "9999-01-01T00:00:00+00:00"
    new["id"] = "newer"
    cmp = tables.comparison(tables.frame([old, new]))
    assert cmp.iloc[0]["record_id"] == old["id"]           # the whole run is still the best
    assert rows(cmp)["cpp"][col].endswith(tables.VERSION_MARK)
    # the newest version's own row is unmarked
    solo = tables.comparison(tables.frame([new]))
    assert not rows(solo)["cpp"][col].endswith(tables.VERSION_MARK)


def test_quick_profile_runs_stay_out_of_the_timing_tables(tmp_path):
    """A quick-profile (smoke) run is a record but not a benchmark: Table 1 takes the
    full-profile run even when the quick one claims a faster step, and a machine with only a
    quick run gets no timed row; the report says how many were left out."""
    from emps_bench.harness.report.report import Report
    from emps_bench.harness.store import rows as tables
    full = next(r for r in load_records(ROOT / "results")
                if r.get("status") == "ok" and r["impl"]["name"] == "cpp"
                and r["case"]["name"] == "dam_break_3d" and tables.is_current(r)
                and (r.get("tags") or {}).get("profile") == "full"
                and not (r["impl"].get("extra") or {}).get("phase_timing"))
    quick = copy.deepcopy(full)
    quick["id"], quick["steps"] = "quickrun0001", 20
    quick["tags"] = {**quick["tags"], "profile": "quick"}
    quick["timings"]["per_step_s"] = {k: v / 10 for k, v in quick["timings"]["per_step_s"].items()
                                      if isinstance(v, (int, float))}
    other = copy.deepcopy(quick)
    other["id"] = "quickrun0002"
    other["machine"] = {**other["machine"], "machine_id": "quickonly00"}
    for r in (full, quick, other):
        r.pop("_source", None)
    d = tmp_path / "results" / "records" / "m"
    d.mkdir(parents=True)
    (d / "dam_break_3d__x.jsonl").write_text("".join(json.dumps(r) + "\n" for r in (full, quick, other)))
    Report(tmp_path / "results", tmp_path / "out").build()
    t1 = [r for r in _csv(tmp_path / "out" / "table1.csv") if r["status"] == "run"]
    assert [r["record_id"] for r in t1] == [full["id"]]
    assert "2 quick-profile smoke runs left out" in (tmp_path / "out" / "README.md").read_text()
    Report(tmp_path / "results", tmp_path / "out2", include_quick=True).build()
    t1q = [r for r in _csv(tmp_path / "out2" / "table1.csv") if r["status"] == "run"]
    assert {r["record_id"] for r in t1q} == {full["id"], other["id"]}   # full still preferred


def test_a_quick_record_does_not_set_a_full_runs_horizon(monkeypatch):
    """The budget rule estimates a full-profile run from earlier records of the same profile
    and solver options only: a slow-looking quick-profile or phase-timing record of the same
    case and implementation leaves the full run's horizon alone (a pilot decides instead)."""
    from emps_bench.harness.plan import bench
    from emps_bench.harness.store import machine
    from emps_bench.harness.store.results import records_file, results_dir
    from tests.conftest import minimal_record
    name = "cpp"
    if not impls.availability(name)[0]:
        pytest.skip(f"{name} unavailable: {impls.availability(name)[1]}")
    monkeypatch.setitem(bench.PROFILES["full"], "measure_steps", 10)
    monkeypatch.setitem(bench.PROFILES["full"], "warmup", 0)
    case = load_case("dam_break_2d", {})
    m = machine.machine_info()
    shard = records_file(m["machine_slug"], results_dir(), "dam_break_2d__earlier", m["host_id"])

    def earlier(rec_id, profile, extra=None):
        # 1 s per step: 10,000 steps x 1 repeat far beyond the 600 s budget
        append_record(minimal_record(
            rec_id, impl={"name": name, "precision": case.data["run"]["precision"], "threads": 1,
                          "extra": extra or {}},
            case={"name": case.name, "hash": case.hash}, steps=20, steps_requested=20,
            timings={"per_step_s": {"median": 1.0}}, machine={"machine_id": m["machine_id"], "host_id": m["host_id"]},
            tags={"profile": profile, "impl_version": "old"}), shard)

    earlier("quick0000001", "quick")
    earlier("phases000001", "full", {"phase_timing": True})
    job = bench.Job("table1", "dam_break_2d", {}, name, 1)
    recs = load_records()
    _, src = bench._estimate_step_s(job, case, case.data["run"]["precision"], recs,
                                    m["host_id"], profile="full")
    assert src.startswith("pilot")
    args = ["bench", "table1", "--impls", name, "--case", "dam_break_2d", "--threads", "1",
            "--repeat", "1"]
    assert main(args) == 0
    (full,) = [r for r in load_records() if r["tags"].get("bench") == "table1"]
    assert full["steps"] == case.n_steps and not full["tags"]["extrapolated"]
    # the same slow record in the full profile does set it
    earlier("fullslow0001", "full")
    recs = [r for r in load_records() if r["id"] != full["id"]]
    assert bench._estimate_step_s(job, case, case.data["run"]["precision"], recs,
                                  m["host_id"], profile="full")[1] == "record fullslow0001"


def test_a_busy_core_run_never_stands_for_the_plain_run(tmp_path):
    """The strong-scaling series and every 'best record' of a group whose keys leave the
    options out take the plain 2T run, even where the busy-core run of the same plan is
    newer; a series with only a busy-core 2T run has no 2T point."""
    from emps_bench.harness.report.report import Report
    from emps_bench.harness.store import rows as tables
    recs = [r for r in load_records(ROOT / "results")
            if r.get("status") == "ok" and r["impl"]["name"] == "openmp"
            and r["case"]["name"] == "dam_break_3d" and r.get("steps") == 10000
            and (r.get("tags") or {}).get("bench") == "table1" and tables.is_current(r)
            and not (r["impl"].get("extra") or {}).get("phase_timing")]
    busy = next(r for r in recs if (r["tags"].get("conditions") or {}).get("busy_cores"))
    mid = busy["machine"]["machine_id"]
    one, two = (next(r for r in recs if r["impl"]["threads"] == t and r["machine"]["machine_id"] == mid
                     and not r["tags"].get("conditions")) for t in (1, 2))
    late = copy.deepcopy(busy)
    late["date"] = "2999-01-01T00:00:00+00:00"             # the newest of its group
    late["id"] = "busy00000000"
    keys = ["machine_id", "impl", "case_hash", "threads", "precision"]
    best = tables.best(tables.frame([one, two, late]), keys)
    assert sorted(best["record_id"]) == sorted([one["id"], two["id"]])
    res = tmp_path / "results" / "records" / "m"
    res.mkdir(parents=True)
    for r in (one, two, late):
        r = {k: v for k, v in r.items() if k != "_source"}
        append_record(r, res / "dam_break_3d__table1.jsonl")
    Report(tmp_path / "results", tmp_path / "out").build()
    strong = [r for r in _csv(tmp_path / "out" / "scaling.csv") if r["kind"] == "strong"]
    assert sorted(r["record_id"] for r in strong) == sorted([one["id"], two["id"]])
    two_row = next(r for r in strong if r["threads"] == "2")
    ms = lambda x: x["timings"]["per_step_s"]["median"]
    assert float(two_row["speedup"]) == pytest.approx(ms(one) / ms(two), rel=1e-6)
    # only the busy-core run at 2T: no strong-scaling series at all (one thread count left)
    (res / "dam_break_3d__table1.jsonl").unlink()
    for r in (one, late):
        append_record({k: v for k, v in r.items() if k != "_source"}, res / "dam_break_3d__table1.jsonl")
    Report(tmp_path / "results", tmp_path / "out2").build()
    assert not [r for r in _csv(tmp_path / "out2" / "scaling.csv")
                if r["kind"] == "strong" and r["record_id"] == late["id"]]
