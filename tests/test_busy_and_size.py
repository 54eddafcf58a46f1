"""The busy-core variant of the side-by-side plans (a spinner on one core while a threaded
run is timed: listed, its own run key, started and stopped by the harness, said by `emps
bench`) and the size plan (`emps bench size`: the listing, the memory skip, the table)."""

from __future__ import annotations

import os

import pytest

from emps_bench import impls
from emps_bench.harness.cli import main
from emps_bench.harness.plan import busy, plan
from emps_bench.harness.plan.bench_plans import BUSY, Ctx, make_plan
from emps_bench.harness.plan.profiles import PROFILES
from emps_bench.harness.plan.size_table import linearity, size_rows
from emps_bench.harness.store import keys, noise


def _ctx(name: str, ncores: int = 2, profile: str = "default", **kw) -> Ctx:
    return Ctx(name=name, profile=profile, p=dict(PROFILES[profile]), impls=kw.pop("impls", None),
               threads=kw.pop("threads", None), force=False, case=None, steps=None,
               repeat=None, ncores=ncores, assume_available=True, **kw)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


# --- the busy-core variant ------------------------------------------------------------------

def test_side_by_side_plans_list_a_busy_core_run():
    """default: the fastest parallel implementation at its most threads with one core busy,
    beside its 1T and 2T runs; table1: every threaded implementation; none on one core."""
    jobs = make_plan(_ctx("default", impls=None))
    busy_jobs = [j for j in jobs if j.conditions]
    par = impls.by_speed(impls.with_role("parallel"))[0]
    assert [(j.impl, j.threads, j.conditions) for j in busy_jobs] == [(par, 2, BUSY)]
    plain = {(j.impl, j.threads) for j in jobs if not j.conditions and j.impl == par}
    assert plain == {(par, 1), (par, 2)}
    assert busy_jobs[0].label().endswith("2T busy_cores=1")
    assert busy_jobs[0].point()["conditions"] == BUSY
    t1 = make_plan(_ctx("table1"))
    threaded = {n for n in impls.names() if impls.get(n).threads}
    assert {j.impl for j in t1 if j.conditions} == threaded & {j.impl for j in t1}
    assert not [j for j in make_plan(_ctx("default", ncores=1)) if j.conditions]


def test_busy_core_runs_have_a_run_key_of_their_own():
    """tags.conditions is part of the run key: a busy-core record never satisfies the plain
    run, nor a plain record the busy-core one."""
    rec = {"case": {"hash": "h"}, "impl": {"name": "openmp", "precision": "f64", "threads": 2,
                                            "extra": {}},
           "steps_requested": 10, "machine": {"host_id": "m"}, "status": "ok", "date": "1",
           "tags": {"impl_version": "v", "profile": "full"}, "id": "plain"}
    busy_rec = {**rec, "id": "busy", "tags": {**rec["tags"], "conditions": dict(BUSY)}}
    plain_key = keys.run_key("h", "openmp", "f64", 2, 10, "m", "v", "full", {})
    busy_key = keys.run_key("h", "openmp", "f64", 2, 10, "m", "v", "full", {}, BUSY)
    assert plain_key != busy_key
    assert keys.record_key(rec) == plain_key and keys.record_key(busy_rec) == busy_key
    assert keys.RecordIndex([busy_rec]).get([plain_key]) is None
    assert keys.RecordIndex([rec]).get([busy_key]) is None
    assert keys.RecordIndex([rec, busy_rec]).get([busy_key])["id"] == "busy"


def test_spinner_runs_on_one_core_and_stops_even_on_failure():
    with busy.spinning(1) as info:
        (pid,) = info["pids"]
        assert _alive(pid) and info["busy_cores"] == 1
        assert busy._cpu_s(pid) > 0.0                 # it spins
        if hasattr(os, "sched_getaffinity"):
            assert os.sched_getaffinity(pid) == set(busy.spinner_cores(1))
    assert not _alive(pid) and pid not in busy.LIVE
    with pytest.raises(ZeroDivisionError):
        with busy.spinning(1) as info:
            (pid,) = info["pids"]
            1 / 0
    assert not _alive(pid) and not busy.LIVE


def test_the_executor_runs_a_task_inside_its_spinner(monkeypatch):
    """The plan engine starts the task's spinner around the run and stops it afterwards,
    also when the run fails."""
    import emps_bench.harness.run.runner as runner
    seen = []

    def failing(case, cfg):
        seen.append([p for p in busy.LIVE if _alive(p)])
        raise RuntimeError("the run failed")
    monkeypatch.setattr(runner, "produce_record", failing)
    task = plan.Task("t", None, [("k",)], lambda: (None, ""), around=lambda: busy.spinning(1))
    got = []
    plan.InProcess().submit(task, None, lambda res, exc, where: got.append(exc))
    assert len(seen) == 1 and len(seen[0]) == 1           # one spinner during the run
    assert isinstance(got[0], RuntimeError)
    assert not _alive(seen[0][0]) and not busy.LIVE


def test_bench_runs_and_says_a_busy_core_run(capsys):
    """A real (short) plan: the busy-core run's record carries its conditions, `emps bench`
    shows it beside the plain 2T run and says a core was taken on purpose; the spinner is
    gone afterwards."""
    name = impls.by_speed(impls.with_role("parallel"))[0]
    if not impls.availability(name)[0] or (os.cpu_count() or 1) < 2:
        pytest.skip(f"{name} unavailable or one core")
    rc = main(["bench", "default", "--impls", name, "--threads", "1,2", "--case",
               "dam_break_2d", "--steps", "20"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "default-busy: dam_break_2d" in out and "busy_cores=1" in out
    assert "measured with a core taken: 1 of" in out and "on purpose" in out
    assert "its 1T run's speed" in out
    from emps_bench.harness.store.results import load_records
    recs = [r for r in load_records() if (r["tags"].get("conditions") or {}) == BUSY]
    assert len(recs) == 1 and recs[0]["impl"]["threads"] == 2
    assert recs[0]["tags"]["busy"]["cores"] == busy.spinner_cores(1)
    assert not busy.LIVE


def test_core_taken_says_by_what():
    base = {"impl": {"threads": 2}, "timings": {"noise": {"other_cores": 1.05, "cores": 2,
                                                          "load_before": 1.0}}}
    assert "other work kept 1.1 of 2 cores busy" in noise.core_taken(base)
    mine = {**base, "tags": {"conditions": {"busy_cores": 1}}}
    assert "kept busy on purpose" in noise.core_taken(mine)
    # the spinner is not other work: its run is not unstable for it
    assert noise.unstable_reason(mine) is None
    quiet = {"impl": {"threads": 2}, "timings": {"noise": {"other_cores": 0.1, "cores": 2}}}
    assert noise.core_taken(quiet) is None
    assert noise.core_taken({**base, "impl": {"threads": 1}}) is None


# --- the size plan --------------------------------------------------------------------------

def test_size_plan_lists_cpp_and_openmp_over_the_sizes():
    ctx = _ctx("size", profile="full")
    jobs = make_plan(ctx)
    pts = PROFILES["full"]["size_points"]
    assert [(j.case, j.overrides) for j in jobs[::2]] == [(c, dict(o)) for c, o in pts]
    assert {(j.impl, j.threads) for j in jobs} == {("cpp", 1), ("openmp", 2)}
    assert {j.steps for j in jobs} == {PROFILES["full"]["size_steps"]}
    assert not ctx.skipped
    assert 0.01 in [dict(o).get("geometry.spacing") for _, o in pts]


def test_size_plan_skips_what_the_memory_cannot_hold(monkeypatch, capsys):
    monkeypatch.setenv("EMPS_MEMORY_LIMIT", "1G")
    assert main(["bench", "size", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "marin_obstacle_3d at spacing 0.01 m: about" in out and "skipped" in out
    assert "EMPS_MEMORY_LIMIT" in out
    assert "size: marin_obstacle_3d[spacing=0.02] openmp 2T: would run" in out \
        or (os.cpu_count() or 1) < 2
    assert "[spacing=0.01" not in out


def test_size_rows_and_linearity():
    def rec(i, n, nf, ms, impl="cpp", thr=1):
        return {"id": f"r{i}", "status": "ok", "date": str(i), "tags": {"group": "size"},
                "impl": {"name": impl, "threads": thr}, "machine": {"host_id": "h"},
                "case": {"name": "c", "hash": f"h{n}", "spacing": 0.1},
                "particles": {"total": n, "fluid": nf}, "steps": 100,
                "timings": {"per_step_s": {"median": ms / 1e3}, "noise": {"load_before": 0.5}}}
    rows = size_rows([rec(1, 1000, 500, 0.1), rec(2, 100000, 60000, 12.0),
                      {**rec(3, 1000, 500, 9.9), "tags": {"group": "default"}}])
    assert [r["particles"] for r in rows] == [1000, 100000]
    assert rows[0]["ns_per_particle_step"] == pytest.approx(100.0)
    assert rows[0]["ns_per_fluid_particle_step"] == pytest.approx(200.0)
    assert linearity(rows)[("h", "cpp", 1)] == pytest.approx(1.2)
