"""The first result a new user sees: `emps bench default` (the default profile), the plan's
progress, quiet start-up, machine-readable output, and the report's headline and order."""

from __future__ import annotations

import copy
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from emps_bench import impls
from emps_bench.harness.cli import main
from emps_bench.harness.core.progress import PlanProgress
from emps_bench.harness.plan import bench, bench_table
from emps_bench.harness.plan.profiles import PROFILES, default_profile
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store.results import load_records, results_dir

ROOT = Path(__file__).resolve().parent.parent
SHORT_2D = ["--set", "run.end_time=0.002", "--set", "run.output_every=1"]


def _ctx(name="default", profile="default", **kw) -> bench.Ctx:
    return bench.Ctx(name=name, profile=profile, p=dict(PROFILES[profile]), impls=None,
                     threads=None, force=False, case=None, steps=None, repeat=None, ncores=2, **kw)


def test_default_profile_plans_equal_steps_for_every_implementation():
    assert default_profile("default") == "default"
    assert default_profile("table1") == "full"
    ctx = _ctx()
    jobs = bench.make_plan(ctx)
    p = ctx.p
    available = [n for n in impls.names() if impls.availability(n)[0]]
    assert {j.impl for j in jobs} == set(available)
    # the quick first result: no speed-device or phase runs; one busy-core run (the fastest
    # parallel implementation at its most threads, a core kept busy) beside the plain runs
    assert {j.group for j in jobs} <= {"default", "default-busy"}
    busy = [j for j in jobs if j.group == "default-busy"]
    assert len(busy) <= 1 and all(j.conditions and j.threads > 1 for j in busy)
    assert any(j.impl == b.impl and j.threads == b.threads and j.group == "default" for b in busy
               for j in jobs)
    assert all(not j.extra for j in jobs)
    from emps_bench.harness.case.case import load_case
    full = load_case("dam_break_3d").n_steps
    for j in jobs:
        spec = impls.get(j.impl)
        steps = bench._step_options(j, spec, full, p)
        assert steps == [p["slow_steps"] if spec.slow else p["steps"]], j.impl
    # the full profile still plans today's whole-run plan (device-off and phase runs)
    groups = {j.group for j in bench.make_plan(_ctx(profile="full"))}
    assert {"default", "default-devices", "default-phases"} <= groups


def test_the_slow_reference_is_marked_under_the_table():
    ctx = _ctx()
    ctx.notrun = {"cuda": "no CUDA device: cudaGetDeviceCount: cudaErrorInsufficientDriver: "
                          "CUDA driver version is insufficient for CUDA runtime version"}
    recs = [{"impl": {"name": impls.role_of("reference")}, "steps": 3},
            {"impl": {"name": impls.role_of("baseline")}, "steps": 500}]
    out = io.StringIO()
    bench_table._notes(ctx, recs, out)
    text = out.getvalue()
    assert f"{tables.HORIZON_MARK} {impls.role_of('reference')}: 3 steps only" in text
    assert "of 500 steps" in text
    # the reason, short and once
    assert "not run here: cuda: no usable CUDA GPU or driver" in text
    assert "insufficient" not in text


def test_progress_writes_nothing_to_a_stream_that_is_not_a_terminal():
    err, out = io.StringIO(), io.StringIO()
    with PlanProgress([1.0, None, 2.0], stream=err, out=out) as pp:
        assert not pp.enabled
        for i in range(3):
            pp.begin(f"run {i}")
            pp.tick(5, 10)
            pp.log(f"line {i}")
            pp.end()
    assert err.getvalue() == ""
    assert out.getvalue() == "line 0\nline 1\nline 2\n"


def test_bench_output_is_plain_lines_when_not_a_terminal(capsys):
    rc = main(["bench", "default", "--impls", impls.role_of("baseline"), "--steps", "3",
               "--threads", "1", "--case", "dam_break_2d"])
    cap = capsys.readouterr()
    assert rc == 0
    for text in (cap.out, cap.err):
        assert "\r" not in text and "\x1b" not in text
    assert "records written to:" in cap.out
    assert "dam_break_2d__default.jsonl" in cap.out


def test_plan_eta_comes_from_the_estimates_and_corrects_itself():
    pp = PlanProgress([10.0, 20.0, None], enabled=False)
    assert pp.est == [10.0, 20.0, 15.0]           # unknown: the mean of the known ones
    pp.begin("a")
    assert pp.eta_s() == pytest.approx(45.0)
    pp.end()
    pp.done_real = 20.0                           # the first run took twice its estimate
    assert pp.eta_s() == pytest.approx(70.0)
    pp.begin("b")
    pp.revise(40.0)                               # a pilot knows better
    assert pp.est[1] == 40.0 and pp.total_est == pytest.approx(65.0)
    assert pp.eta_s() == pytest.approx(110.0)


def test_version_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert re.match(r"emps-bench \d+\.\d+", capsys.readouterr().out)


def test_impl_help_names_every_implementation(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "2000")          # no line breaks inside a name
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in impls.names():
        assert name in text


def test_validate_json_is_pure_json_and_no_record_prints_no_id(capsys):
    rc = main(["validate", "dam_break_2d", "--impl", impls.role_of("baseline"), "--json",
               "--no-record", "--reports", str(results_dir().parent / "reports"), *SHORT_2D])
    cap = capsys.readouterr()
    assert rc in (0, 1)
    data = json.loads(cap.out)                    # the whole stdout
    assert data["record"] is None
    assert not (results_dir() / "records").exists() or not list((results_dir() / "records").rglob("*.jsonl"))


def test_run_no_record_writes_and_prints_no_record_id(capsys):
    rc = main(["run", "dam_break_2d", "--impl", impls.role_of("baseline"), "--no-record",
               *SHORT_2D])
    out = capsys.readouterr().out
    assert rc == 0
    assert "record" not in out
    assert not re.search(r"\b[0-9a-f]{12}\b", out)
    assert load_records(results_dir()) == []


def test_taichi_start_up_output_is_silenced_unless_verbose():
    if not impls.availability("taichi-cpu")[0]:
        pytest.skip(f"taichi-cpu unavailable: {impls.availability('taichi-cpu')[1]}")
    env = {k: v for k, v in os.environ.items()
           if k not in ("EMPS_VERBOSE", "TI_LOG_LEVEL", "ENABLE_TAICHI_HEADER_PRINT", "TI_ENABLE_PYBUF")}
    cmd = [sys.executable, "-m", "emps_bench.harness.cli", "list"]
    quiet = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert quiet.returncode == 0
    for noise in ("[Taichi]", "libcuda", "Graphical python shell", "falling back"):
        assert noise not in quiet.stdout and noise not in quiet.stderr, noise
    loud = subprocess.run([sys.executable, "-m", "emps_bench.harness.cli", "--verbose", "list"], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=300)
    assert "[Taichi]" in loud.stdout + loud.stderr


# --- the report -------------------------------------------------------------------

def _synthetic_results(tmp: Path) -> Path:
    """Three dam_break_3d records of one machine, copies of a committed one: the baseline,
    a faster parallel one and the reference."""
    base = next(r for r in load_records(ROOT / "results")
                if r.get("status") == "ok" and r["impl"]["name"] == impls.role_of("baseline")
                and r["case"]["name"] == "dam_break_3d" and tables.is_current(r)
                and r["steps"] >= 100 and not (r["impl"].get("extra") or {}))
    fast_name = impls.by_speed(impls.with_role("parallel"))[0]
    recs = []
    for rid, name, thr, scale in (("base00000001", impls.role_of("baseline"), 1, 1.0),
                                  ("fast00000002", fast_name, 2, 0.25),
                                  ("refe00000003", impls.role_of("reference"), 1, 300.0)):
        r = copy.deepcopy(base)
        r.pop("_source", None)
        r["id"] = rid
        r["impl"] = {**r["impl"], "name": name, "threads": thr,
                     "device": impls.get(name).device, "extra": {}}
        r["machine"] = {**r["machine"], "machine_id": "synthetic01", "gpus": []}
        r["tags"] = {**r["tags"], "profile": "default"}
        for key in ("per_step_s", "solver_s"):
            r["timings"][key] = {k: (v * scale if k != "n" else v)
                                 for k, v in r["timings"][key].items()}
        recs.append(r)
    d = tmp / "results" / "records" / "synthetic"
    d.mkdir(parents=True)
    (d / "dam_break_3d__default.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return tmp / "results"


def test_report_headline_names_the_fastest_cpu_implementation(tmp_path):
    pytest.importorskip("pandas")
    from emps_bench.harness.report.report import Report
    res = _synthetic_results(tmp_path)
    Report(res, tmp_path / "out").build()
    md = (tmp_path / "out" / "README.md").read_text()
    assert "## Headline" in md
    head = md.split("## Headline", 1)[1].split("\n## ", 1)[0]
    assert md.index("## Headline") < md.index("## Table 1")
    row = next(ln for ln in head.splitlines() if "synthetic01" in ln)
    fast = impls.by_speed(impls.with_role("parallel"))[0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1].startswith(f"`{fast}` 2T")
    assert "pass" in cells[5]
    # not-run reasons: collected under the machine, short
    assert "not run" in head


def test_report_is_identical_across_regenerations(tmp_path):
    pytest.importorskip("pandas")
    from emps_bench.harness.report.report import Report
    res = _synthetic_results(tmp_path)
    Report(res, tmp_path / "a").build()
    Report(res, tmp_path / "b").build()
    for name in ("README.md", "table1.csv", "comparison.csv", "front_rms.csv", "records.csv"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text(), name
