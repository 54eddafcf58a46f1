"""Plans on a Dask cluster (harness.plan.distributed): the same records as in-process, lost
workers retried then recorded, no duplicate or torn record, resume, resources for timed
and GPU runs, one-line errors. Loopback only; skipped only where Dask is not installed."""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip(
    "distributed", reason="Dask distributed is not installed (the [distributed] extra)")

import dask  # noqa: E402

# one worker runs the module: its LocalCluster fixture is started once, and its clusters'
# worker processes never share the 2 cores with another module's
pytestmark = pytest.mark.xdist_group("dask")

from emps_bench import impls  # noqa: E402
from emps_bench.harness.cli import main  # noqa: E402
from emps_bench.harness.plan import distributed as hd  # noqa: E402
from emps_bench.harness.plan import plan  # noqa: E402
from emps_bench.harness.store import keys  # noqa: E402
from emps_bench.harness.store.results import read_records, results_dir  # noqa: E402
from emps_bench.harness.studies.sweep import Sweep, parse_vary, run_sweep  # noqa: E402

TESTS = Path(__file__).resolve().parent
TINY = {"run.end_time": 0.01, "geometry.spacing": 0.02}


def _sweep(name: str, base=TINY, impl="cpp") -> Sweep:
    return Sweep("dam_break_2d", impl, [parse_vary("run.dt=1e-4,2e-4"),
                                        parse_vary("physics.sound_speed=11,22")],
                 dict(base), name=name)


def _local(n=2, **kw):
    with dask.config.set({"distributed.scheduler.allowed-failures": kw.pop("failures", 2)}):
        return distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        resources=hd.worker_resources(1), dashboard_address=None,
                                        host="127.0.0.1", silence_logs=50, **kw)


@pytest.fixture(scope="module")
def cluster():
    c = _local()
    yield c
    c.close()


def _records():
    rs = read_records(warn=False)
    return rs.records, rs


def _by_key(recs):
    return {keys.record_key(r): r for r in recs}


def test_local_cluster_sweep_equals_in_process(cluster, monkeypatch, tmp_path):
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(tmp_path / "here"))
    res = run_sweep(_sweep("dask_eq"))
    assert res.ran == 4
    here = _by_key(_records()[0])
    monkeypatch.setenv("EMPS_RESULTS_DIR", str(tmp_path / "cluster"))
    with hd.using(scheduler=cluster.scheduler_address, log=lambda s: None) as ex:
        res = run_sweep(_sweep("dask_eq"))
    assert res.ran == 4
    there = _by_key(_records()[0])
    assert set(there) == set(here)
    for k, r in there.items():
        for f in ("status", "steps", "steps_requested", "observables", "series", "particles"):
            assert json.dumps(r[f], sort_keys=True) == json.dumps(here[k][f], sort_keys=True), f
        assert r["tags"]["worker"] in ex.workers            # the worker that made it
        assert r["machine"] == ex.workers[r["tags"]["worker"]]["machine"]   # its machine fields


def test_interrupted_client_resumes_from_the_records(cluster, monkeypatch):
    seen = []

    def log(s):
        if " record " in s and " ok " in s:
            seen.append(s)
            raise KeyboardInterrupt

    with hd.using(scheduler=cluster.scheduler_address, log=lambda s: None):
        with pytest.raises(KeyboardInterrupt):
            run_sweep(_sweep("dask_resume"), log=log)
        first = len(_records()[0])
        assert first >= 1 and seen
        res = run_sweep(_sweep("dask_resume"))
    assert (res.ran, res.resumed) == (4 - first, first)
    recs = _records()[0]
    assert len(recs) == 4 and len(_by_key(recs)) == 4


def test_version_mismatch_is_one_error(cluster, monkeypatch, capsys):
    real = keys.impl_version
    monkeypatch.setattr(keys, "impl_version", lambda n: "0123456789ab" if n == "cpp" else real(n))
    rc = main(["sweep", "dam_break_2d", "--impl", "cpp", "--vary", "run.dt=1e-4",
               "--set", "run.end_time=0.001", "--scheduler", cluster.scheduler_address])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1].startswith("emps: error: version mismatch: worker tcp://") and "cpp" in err[-1]
    assert not _records()[0]


def _executing(dask_worker):
    return len(dask_worker.state.executing)


def _kill_when_running(client, killed: list, after: float = 0.3) -> None:
    """SIGKILL the process of the first worker seen executing a run, once, while it runs;
    killed gets (its address, the ids of the records it had written before: a fast host
    may finish a run on it before the kill lands in the next one)."""
    t_end = time.time() + 60
    while time.time() < t_end:
        busy = [a for a, n in client.run(_executing).items() if n]
        if busy:
            time.sleep(after)
            if client.run(_executing, workers=busy[:1]).get(busy[0]):
                pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
                before = {r["id"] for r in _records()[0] if r["tags"].get("worker") == busy[0]}
                os.kill(pid, 9)
                killed.append((busy[0], before))
                return
        time.sleep(0.05)


def test_killed_worker_mid_sweep_loses_nothing_and_duplicates_nothing():
    c = _local()
    try:
        client = distributed.Client(c, set_as_default=False)
        killed: list = []
        # runs of about a second each, so the kill lands inside one
        sw = _sweep("dask_kill", {"run.end_time": 0.4, "geometry.spacing": 0.02})
        t = threading.Thread(target=_kill_when_running, args=(client, killed), daemon=True)
        with hd.using(scheduler=c.scheduler_address, log=lambda s: None):
            t.start()
            res = run_sweep(sw)
            t.join(5)
            assert killed, "no worker was killed: the test did not test anything"
            recs, rs = _records()
            assert rs.n_skipped == 0                                 # none torn
            assert len(recs) == 4 and len({r["id"] for r in recs}) == 4
            assert len(_by_key(recs)) == 4                           # none duplicated
            assert all(r["status"] == "ok" for r in recs), [r.get("failure") for r in recs]
            assert res.ran == 4
            addr, before = killed[0]            # nothing of it after the kill: its run ran elsewhere
            assert {r["id"] for r in recs if r["tags"]["worker"] == addr} == before
            assert len(before) < 4
            again = run_sweep(sw)
        assert (again.ran, again.resumed) == (0, 4)
        assert len(_records()[0]) == 4
        client.close()
    finally:
        c.close()


def test_a_run_that_kills_every_worker_is_recorded_as_worker_lost(monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS)] + sys.path))
    monkeypatch.setenv("EMPS_IMPL_PLUGINS", "crash_impls")
    monkeypatch.syspath_prepend(str(TESTS))
    import crash_impls  # noqa: F401 - registers crash-exit here too
    doubles = {n: s for n, s in impls.REGISTRY.items() if s.module == "crash_impls"}
    for n, spec in doubles.items():     # registered for this test only
        del impls.REGISTRY[n]
        monkeypatch.setitem(impls.REGISTRY, n, spec)
    c = _local(failures=1)
    try:
        sw = Sweep("dam_break_2d", "crash-exit", [parse_vary("run.dt=1e-4")], dict(TINY),
                   name="dask_lost")
        with hd.using(scheduler=c.scheduler_address, log=lambda s: None):
            res = run_sweep(sw)
        (rec,) = _records()[0]
        assert rec["status"] == "error"
        assert rec["failure"]["detector"] == "worker-lost"
        assert "2 different workers" in rec["failure"]["detail"]
        assert res.entries[0].metrics["class"] == "error"
    finally:
        c.close()


def _spec_cluster(workers: dict):
    from distributed import Scheduler, SpecCluster, Worker
    spec = {name: {"cls": Worker, "options": {"nthreads": n, "resources": r}}
            for name, (n, r) in workers.items()}
    return SpecCluster(workers=spec, scheduler={"cls": Scheduler,
                                                "options": {"dashboard_address": ":0"}},
                       silence_logs=50)


def _where():
    return distributed.get_worker().name


def test_gpu_runs_go_only_to_gpu_workers_and_none_waits_for_one():
    c = _spec_cluster({"gpu": (1, hd.worker_resources(1, gpus=1)),
                       "cpu": (2, hd.worker_resources(2))})
    try:
        client = distributed.Client(c, set_as_default=False)
        need = hd.task_resources("cuda", 1, timed=False)
        assert need == {"THREADS": 1, "GPU": 1}
        futs = [client.submit(_where, resources=need, pure=False) for _ in range(6)]
        assert set(client.gather(futs)) == {"gpu"}
        cpu = [client.submit(_where, resources=hd.task_resources("cpp", 2, True), pure=False)
               for _ in range(3)]
        assert set(client.gather(cpu)) == {"cpu"}              # 2 threads: only it has them
        client.close()
    finally:
        c.close()
    c = _spec_cluster({"cpu": (1, hd.worker_resources(1))})
    try:
        with hd.using(scheduler=c.scheduler_address, log=lambda s: None):
            t0 = time.time()
            res = run_sweep(Sweep("dam_break_2d", "cuda", [parse_vary("run.dt=1e-4")], dict(TINY),
                                  name="dask_gpu"))
        assert time.time() - t0 < 30
        (e,) = res.entries
        assert e.action == "unavailable" and "GPU=1" in e.message
        assert not _records()[0]
    finally:
        c.close()


def _nap():
    t0 = time.time()
    time.sleep(0.4)
    return t0, time.time()


def test_a_worker_never_runs_two_timed_runs_at_once():
    c = _spec_cluster({"w": (2, hd.worker_resources(2))})
    try:
        client = distributed.Client(c, set_as_default=False)

        def spans(timed):
            r = hd.task_resources("cpp", 1, timed)
            return sorted(client.gather([client.submit(_nap, resources=r, pure=False)
                                         for _ in range(2)]))
        (a0, a1), (b0, b1) = spans(True)
        assert b0 >= a1 - 1e-3                    # one after the other
        (a0, a1), (b0, b1) = spans(False)
        assert b0 < a1                            # accuracy points share the worker
        client.close()
    finally:
        c.close()


def test_machine_policy_of_a_distributed_plan():
    rec = {"case": {"hash": "h"}, "impl": {"name": "cpp", "precision": "f64", "threads": 1},
           "steps_requested": 10, "machine": {"machine_id": "m", "host_id": "other"}, "status": "ok",
           "tags": {"impl_version": "v"}, "date": "1", "id": "r1"}
    idx = keys.RecordIndex([rec])
    key = keys.run_key("h", "cpp", "f64", 1, 10, "client", "v", None, None)
    assert idx.get([key]) is None                                  # in-process: this host
    assert idx.get([key], {"client", "w1"}) is None                # timed: the cluster's hosts
    assert idx.get([key], {"other"})["id"] == "r1"
    assert idx.get([key], keys.ANY_MACHINE)["id"] == "r1"          # accuracy: any host
    ex = hd.DaskExecutor(client=None)
    ex.workers = {"tcp://a:1": {"resources": {}, "machine": {"machine_id": "m", "host_id": "other"}}}
    timed = plan.Task("t", None, [key], lambda: None)
    acc = plan.Task("a", None, [key], lambda: None, timed=False)
    assert ex.machines(timed) == {"other"} and ex.machines(acc) == keys.ANY_MACHINE


@pytest.mark.parametrize("opts,says", [
    (["--scheduler", "localhost"], "not an address of the form tcp://HOST:PORT"),
    (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the scheduler"),
    (["--cluster", "local:zero"], "is not local or local:N"),
])
def test_bad_cluster_options_are_one_line_exit_2(opts, says, capsys, monkeypatch):
    monkeypatch.setattr(hd, "CONNECT_TIMEOUT_S", 2)
    rc = main(["sweep", "dam_break_2d", "--impl", "cpp", "--vary", "run.dt=1e-4"] + opts)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and says in err[0], err
    assert not (results_dir() / "records").exists()


def test_without_dask_the_options_name_the_extra(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    rc = main(["stability-map", "--cluster", "local:2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "[distributed]" in err[0], err


class _Queued(plan.InProcess):
    """A parallel executor that runs here: what a plan hands a cluster, observed."""
    verb, parallel = "queued,", True

    def __init__(self):
        self.plans, self.ran = [], []

    def begin(self, tasks):
        self.plans.append(len(tasks))

    def submit(self, task, cfg, done):
        self.ran.append(task.label)
        super().submit(task, cfg, done)


def test_tradeoff_on_a_cluster_queues_every_sweep_at_once(tmp_path, capsys):
    ex = _Queued()
    with plan.executing(ex):
        rc = main(["tradeoff", "--run", "tradeoff", "--only", "dt,precision", "--impl", "cpp",
                   "--compare-impls", "", "--fast-math-impl", "", "--impl3d", "",
                   "--reports", str(tmp_path)])
    assert rc == 0
    # one plan of both sweeps' 5 + 2 points (one of them the same run), then one per sweep
    assert ex.plans[0] == 7 and len(ex.ran) == 6, (ex.plans, ex.ran)
    assert sorted(set(ex.ran)) == sorted(ex.ran)
    assert len(read_records(warn=False).records) == 6


class _Deferred(_Queued):
    """Runs nothing until wait(), as a cluster does."""

    def submit(self, task, cfg, done):
        self.ran.append(task.label)
        self.later = getattr(self, "later", []) + [(task, cfg, done)]

    def wait(self):
        for task, cfg, done in getattr(self, "later", []):
            plan.InProcess.submit(self, task, cfg, done)
        self.later = []


def test_the_same_run_twice_in_one_distributed_plan_runs_once():
    from emps_bench.harness.studies.sweep import sweep_tasks
    tasks = sweep_tasks(_sweep("dask_dup"))
    ex = _Deferred()
    out = plan.execute(tasks + tasks[:2], keys.RecordIndex([]), executor=ex)
    assert len(ex.ran) == 4
    assert [o.action for o in out] == ["ran"] * 4 + ["reused"] * 2
    assert out[4].record["id"] == out[0].record["id"]
    assert len(read_records(warn=False).records) == 4
