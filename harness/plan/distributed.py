"""Plans on many machines: the Dask executor of the plan engine.

`--cluster local[:N]` (a LocalCluster of N worker processes on this machine; `local`: one
per core) or `--scheduler tcp://HOST:PORT` (the scheduler of an existing Dask cluster) on
`emps sweep`, `emps tradeoff`, `emps stability-map` and `emps bench` run the plan's missing
runs on the workers of the cluster. The plan engine (harness.plan.plan.execute) still decides
what is missing and writes every record; Dask only executes:

- one Dask task per run, executed in the worker's process (runner.produce_record, not in
  a further child: the worker process is the isolation). The worker builds the record (its
  own machine fields, its address in tags.worker) and returns it; the client appends it
  to its record store, under the worker's machine folder, as it arrives. Workers never
  write the client's results/.
- timing integrity, through Dask resources. Every worker declares THREADS (the cores it
  may use), TIMED=1 and, with a GPU, GPU=1 (`worker_resources`). A timed run asks for
  THREADS = its threads and TIMED = 1, so a worker never runs two timed runs at once and
  never more threads than it has; an accuracy-only run asks for THREADS only (several
  share a worker that has the threads); a run of a GPU implementation asks for GPU = 1
  and goes only to workers that declare one. A run no worker can take is refused (one
  outcome, no record) rather than left waiting.
- faults. A worker process that dies mid-run (a crash, SIGKILL, the OOM killer) loses its
  run; the scheduler gives it to another worker, up to its `allowed-failures` times (a
  LocalCluster: ALLOWED_FAILURES; an external scheduler: its own configuration,
  distributed.scheduler.allowed-failures), then the run is recorded as status `error`,
  detector `worker-lost`, with the scheduler's reason. A client interrupted and started
  again resumes from the records: each was written when it came back.
- which records satisfy a plan on a cluster: harness.plan.plan (`machines`): a timed run, a
  record of any machine id among the workers'; an accuracy-only run, of any machine.
- what stays on the client: planning, the record store, and a bench plan's budget pilot
  (the short unrecorded run that chooses a long run's horizon, harness.plan.bench).

Errors (Dask missing, a bad or unreachable address, mismatched versions between client
and workers, no worker able to run) are DistributedError: one line, exit status 2.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import sys
import time
import uuid
from typing import Callable, Optional

from emps_bench.harness.core.errors import BadInput
from emps_bench import impls
from emps_bench.harness.plan import plan
from emps_bench.harness.store import keys

EXTRA_HINT = "pip install 'emps-bench[distributed]'"
ALLOWED_FAILURES = 2            # a LocalCluster's retries of a run whose worker died
CONNECT_TIMEOUT_S = 10
SCHEMES = ("tcp://", "tls://", "ucx://", "inproc://", "ws://", "wss://")


class DistributedError(BadInput):
    """A cluster that cannot be used: the message is the whole story (one line)."""


def _dask():
    try:
        import distributed
    except ImportError:
        raise DistributedError(
            "--cluster / --scheduler: Dask distributed is not installed; it is the optional "
            f"extra [distributed] ({EXTRA_HINT})") from None
    return distributed


# --------------------------------------------------------------------------- options
def add_cluster_args(p) -> None:
    g = p.add_argument_group("many machines (Dask distributed, the [distributed] extra)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--cluster", default=None, metavar="local[:N]",
                   help="run the plan on a local Dask cluster of N worker processes "
                        "(local: one per core)")
    x.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the plan on the workers of this Dask scheduler "
                        "(started with `dask scheduler` / `dask worker`)")


def parse_cluster(text: str) -> int:
    """'local' -> one worker per core; 'local:N' or 'N' -> N workers."""
    t = text.strip()
    n = t[len("local"):].lstrip(":") if t.startswith("local") else t
    if n == "":
        return max(1, os.cpu_count() or 1)
    if not n.isdigit() or not 1 <= int(n) <= 1024:
        raise DistributedError(f"--cluster: '{text[:60]}' is not local or local:N with N in 1..1024")
    return int(n)


def check_address(address: str) -> str:
    a = address.strip()
    if not a.startswith(SCHEMES) or ":" not in a.split("://", 1)[1]:
        raise DistributedError(f"--scheduler: '{address[:80]}' is not an address of the form "
                               "tcp://HOST:PORT")
    return a


# --------------------------------------------------------------------------- resources
def worker_resources(threads: int, gpus: int = 0) -> dict:
    """What a worker declares (`dask worker --resources "THREADS=8,TIMED=1,GPU=1"`)."""
    return {"THREADS": threads, "TIMED": 1, **({"GPU": gpus} if gpus else {})}


def task_resources(impl: str, threads: int, timed: bool) -> dict:
    """What one run asks for: its threads, the worker's timed slot when its timing is a
    result, a GPU for a GPU implementation."""
    r = {"THREADS": int(threads)}
    if timed:
        r["TIMED"] = 1
    if impls.get(impl).device == "gpu":
        r["GPU"] = 1
    return r


# --------------------------------------------------------------------------- on a worker
def _worker_address() -> Optional[str]:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return None


def run_on_worker(case, cfg, version: Optional[str]) -> dict:
    """One run, on a worker: the record, built here and written nowhere, and when it ran."""
    from emps_bench.harness.run.record import version_or_none
    from emps_bench.harness.run.runner import RunError, produce_record
    start = time.time()
    here = version_or_none(cfg.impl)
    if version is not None and here != version:
        raise RunError(f"{cfg.impl}: this worker ({_worker_address()}) runs other code "
                       f"(implementation version {here}, the client's {version})")
    cfg.isolate = False                 # the worker process is the run's isolation
    res = produce_record(case, cfg, check_store=False)
    addr = _worker_address()
    res.record["tags"]["worker"] = addr
    return {"result": res, "worker": addr, "start": start, "end": time.time(), "pid": os.getpid()}


def _survey(names: list) -> dict:
    from emps_bench.harness.store import machine
    return {"machine": machine.machine_info(), "pid": os.getpid(),
            "versions": {n: keys.impl_version(n) for n in names}}


# --------------------------------------------------------------------------- executor
class DaskExecutor:
    """emps_bench.harness.plan.plan's executor on a Dask cluster (see the module's docstring)."""
    verb = "submitted,"
    parallel = True

    def __init__(self, client, cluster=None, log: Optional[Callable[[str], None]] = None):
        self.client, self.cluster = client, cluster
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.workers: dict = {}
        self.futures: list = []
        self.timeline: list = []        # per run: submitted, start, end, received, worker

    # the survey of the workers, at the start of every plan
    def begin(self, tasks: list) -> None:
        names = sorted({_impl_of(t) for t in tasks} - {None})
        info = _workers(self.client)
        if not info:
            raise DistributedError(f"scheduler {self.client.scheduler.address}: no worker "
                                   "connected (start some with `dask worker ADDRESS`)")
        try:
            survey = self.client.run(_survey, names)
        except Exception as exc:  # noqa: BLE001 - a worker that cannot import the harness
            raise DistributedError(f"the workers cannot run the harness: {type(exc).__name__}: "
                                   f"{_line(exc)}") from None
        mine = {n: keys.impl_version(n) for n in names}
        for addr, s in survey.items():
            for n in names:
                if s["versions"].get(n) != mine[n]:
                    raise DistributedError(
                        f"version mismatch: worker {addr} runs other code for {n} (implementation "
                        f"version {s['versions'].get(n)}, this client's {mine[n]}); give every "
                        "machine the same checkout")
        self.versions = mine
        self.workers = {a: {"resources": dict(w.get("resources") or {}),
                            "machine": survey.get(a, {}).get("machine")} for a, w in info.items()}
        if not any("THREADS" in w["resources"] for w in self.workers.values()):
            raise DistributedError(
                "no worker declares the THREADS resource: start workers with --resources "
                "\"THREADS=<cores>,TIMED=1\" (and GPU=1 on a GPU machine)")
        self.futures, self.pending = [], {}

    def machines(self, task):
        if not task.timed:
            return keys.ANY_MACHINE
        return {w["machine"].get("host_id") for w in self.workers.values() if w["machine"]}

    def _fits(self, need: dict) -> bool:
        return any(all(w["resources"].get(k, 0) >= v for k, v in need.items())
                   for w in self.workers.values())

    def submit(self, task, cfg, done: Callable) -> None:
        from emps_bench.harness.run.runner import RunError, check_record_store
        from emps_bench.impls.base import Unavailable
        need = task_resources(cfg.impl, cfg.threads, task.timed)
        if task.around is not None:     # e.g. a busy core: made by the process that runs it
            done(None, RunError(f"{task.label}: runs only in this process (its run "
                                "conditions are made here), not on a cluster"), None)
            return
        if not self._fits(need):
            what = ", ".join(f"{k}={v}" for k, v in need.items())
            msg = f"{cfg.impl}: no worker of the cluster declares the resources this run needs ({what})"
            done(None, Unavailable(msg) if "GPU" in need else RunError(msg), None)
            return
        try:
            if cfg.record:
                check_record_store(task.case, cfg)
        except Exception as exc:  # noqa: BLE001 - classified by the loop
            done(None, exc, None)
            return
        key = f"emps-{cfg.impl}-{uuid.uuid4().hex[:10]}"
        fut = self.client.submit(run_on_worker, task.case, cfg, self.versions.get(cfg.impl),
                                 key=key, resources=need, pure=False)
        self.pending[fut.key] = (fut, task, cfg, done, time.time())
        self.futures.append(fut)

    def wait(self) -> None:
        if not self.futures:
            return
        distributed = _dask()
        bar = _progress_bar(self.futures, self.client.scheduler.address)
        try:
            for fut in distributed.as_completed(self.futures, loop=self.client.loop):
                _, task, cfg, done, submitted = self.pending.pop(fut.key)
                try:
                    payload = fut.result()
                except distributed.KilledWorker as exc:
                    done(self._lost(task, cfg, exc), None, _addr(exc))
                    continue
                except Exception as exc:  # noqa: BLE001 - the run's own exception, classified
                    done(None, exc, None)
                    continue
                self.timeline.append({"submitted": submitted, "start": payload["start"],
                                      "end": payload["end"], "received": time.time(),
                                      "worker": payload["worker"]})
                done(payload["result"], None, payload["worker"],
                     payload["end"] - payload["start"])        # the run's own time, not its wait
        except BaseException:
            self.client.cancel([f for f, *_ in self.pending.values()])
            self.pending.clear()
            raise
        finally:
            self.futures = []
            if bar is not None:
                bar.join(1)

    def _lost(self, task, cfg, exc):
        """The record of a run whose workers all died under it: error, worker-lost."""
        from emps_bench.harness.run.record import build_record, failure_result
        from emps_bench.harness.run.runner import RunResult
        case = task.case
        addr = _addr(exc)
        minfo = (self.workers.get(addr) or {}).get("machine")
        out = failure_result(case, "worker-lost", _line(exc), 0, worker=addr)
        rec = build_record(case, cfg, out, precision=cfg.precision or case.data["run"]["precision"],
                           n_steps=case.n_steps if cfg.steps is None else cfg.steps, minfo=minfo)
        rec["tags"]["worker"] = addr
        return RunResult(record=rec, series=out["series"])

    def report(self, outcomes: list, log: Callable) -> None:
        ran = [o for o in outcomes if o.action == "ran"]
        failed = [o for o in outcomes if o.action in ("failed", "refused", "unavailable")
                  or (o.action == "ran" and o.record.get("status") == "error")]
        per: dict = {}
        for o in ran:
            per[o.worker] = per.get(o.worker, 0) + 1
        reused = sum(o.action == "reused" for o in outcomes)
        log(f"dask: {len(ran)} ran ("
            + (", ".join(f"{self._name(w)}: {n}" for w, n in sorted(per.items(), key=str)) or "-")
            + f"), {reused} reused, {len(failed)} failed" + self.overhead_line())

    def _name(self, addr: Optional[str]) -> str:
        m = (self.workers.get(addr) or {}).get("machine") or {}
        return f"{m['hostname']} {addr}" if m.get("hostname") else str(addr)

    def overhead(self) -> dict:
        """Scheduling overhead from the runs' own timestamps: per worker, the idle gap from
        a run's end to its next run's start while runs were queued (median over gaps), and
        the first run's latency from its submission."""
        tl = sorted(self.timeline, key=lambda e: e["start"])
        gaps = []
        by: dict = {}
        for e in tl:
            by.setdefault(e["worker"], []).append(e)
        for es in by.values():
            gaps += [b["start"] - a["end"] for a, b in zip(es, es[1:]) if b["submitted"] <= a["end"]]
        return {"gap_median_s": statistics.median(gaps) if gaps else None, "n_gaps": len(gaps),
                "first_latency_s": (tl[0]["start"] - min(e["submitted"] for e in tl)) if tl else None,
                "return_median_s": statistics.median(e["received"] - e["end"] for e in tl) if tl else None}

    def overhead_line(self) -> str:
        o = self.overhead()
        if o["gap_median_s"] is None:
            return ""
        return (f"; scheduling overhead per run {o['gap_median_s'] * 1e3:.0f} ms (median of "
                f"{o['n_gaps']} gaps between runs on a worker), result back "
                f"{o['return_median_s'] * 1e3:.0f} ms")

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()


def _impl_of(task) -> Optional[str]:
    return task.keys[0][1] if task.keys and len(task.keys[0]) > 1 else None


def _workers(client) -> dict:
    """Every worker the scheduler knows (newer clients list 5 unless asked for all)."""
    import inspect
    if "n_workers" in inspect.signature(client.scheduler_info).parameters:
        return client.scheduler_info(n_workers=-1)["workers"]
    return client.scheduler_info()["workers"]


def _addr(exc) -> Optional[str]:
    w = getattr(exc, "last_worker", None)
    return getattr(w, "address", None) or (w if isinstance(w, str) else None)


def _line(exc) -> str:
    return " ".join(str(exc).split())[:400]


class _StderrBar:
    def __init__(self, futures, address: str):
        import threading

        from distributed.diagnostics.progressbar import TextProgressBar

        class Bar(TextProgressBar):
            def _draw_bar(self, remaining, all, **kwargs):
                frac = (1 - remaining / all) if all else 1.0
                sys.stderr.write(f"\r[{'#' * int(40 * frac):<40}] {int(100 * frac)}% of the "
                                 "plan's runs done")
                sys.stderr.flush()
        self.thread = threading.Thread(target=lambda: Bar(futures, scheduler=address), daemon=True)
        self.thread.start()

    def join(self, timeout: float) -> None:
        self.thread.join(timeout)
        sys.stderr.write("\n")


def _progress_bar(futures, address: str):
    if not sys.stderr.isatty():
        return None
    try:
        return _StderrBar(futures, address)
    except Exception:  # noqa: BLE001 - progress is a convenience
        return None


# --------------------------------------------------------------------------- opening
def connect(cluster: Optional[str] = None, scheduler: Optional[str] = None,
            log: Optional[Callable[[str], None]] = None) -> DaskExecutor:
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    distributed = _dask()
    import dask
    if scheduler is not None:
        address = check_address(scheduler)
        try:
            client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError ...
            raise DistributedError(f"--scheduler {address}: cannot reach the scheduler "
                                   f"({type(exc).__name__}: {_line(exc)})") from None
        made = None
    else:
        n = parse_cluster(cluster)
        cores = os.cpu_count() or 1
        threads = max(1, cores // n)
        with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
            try:
                made = distributed.LocalCluster(
                    n_workers=n, threads_per_worker=threads, processes=True,
                    resources=worker_resources(threads), dashboard_address=":0",
                    host="127.0.0.1", silence_logs=50)
            except Exception as exc:  # noqa: BLE001
                raise DistributedError(f"--cluster {cluster}: could not start a local cluster "
                                       f"({type(exc).__name__}: {_line(exc)})") from None
        client = distributed.Client(made, set_as_default=False)
    try:
        client.get_versions(check=True)
    except Exception as exc:  # noqa: BLE001 - mismatched Python / Dask between the machines
        client.close()
        if made is not None:
            made.close()
        raise DistributedError(f"version mismatch between this client and the cluster: "
                               f"{_line(exc)}") from None
    n_workers = len(_workers(client))
    link = getattr(client, "dashboard_link", None)
    log(f"dask: scheduler {client.scheduler.address}, {n_workers} workers"
        + (f", dashboard {link}" if link and (made is None or _has_bokeh()) else ""))
    return DaskExecutor(client, made, log)


def _has_bokeh() -> bool:
    import importlib.util
    return importlib.util.find_spec("bokeh") is not None


@contextlib.contextmanager
def using(cluster: Optional[str] = None, scheduler: Optional[str] = None,
          log: Optional[Callable[[str], None]] = None):
    """Every plan executed inside runs on the cluster (harness.plan.plan.executing)."""
    ex = connect(cluster, scheduler, log)
    try:
        with plan.executing(ex):
            yield ex
    finally:
        ex.close()
