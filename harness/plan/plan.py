"""The one plan engine: what `emps bench`, `emps sweep` and the studies built on them share.

A plan is a list of tasks, one run each. The engine decides what is missing from the
records with one run key, executes the rest through `harness.run.runner.run_case` (one
record per run, written atomically), and resumes an interrupted plan where it stopped:

    key = (case hash, implementation, precision, threads, steps requested, machine id,
           implementation version, profile, solver options)

The implementation version is a fingerprint of the code that ran (see `impl_version`),
so a record made by older solver code never satisfies a plan; a record without it (made
before versions were recorded) satisfies none. `profile` is the bench profile (quick /
full), None for sweeps: a smoke run never stands in for a full one. Bench and sweep only
build task lists; neither has a resume loop of its own.

Where the runs execute is the executor's business, never the planner's: `InProcess` (the
default) runs each task here, in order; `harness.plan.distributed.DaskExecutor` (`--cluster`,
`--scheduler`) runs them on the workers of a Dask cluster and hands the records back, and
this loop writes them, through the one record store (runner.store_record), as they arrive.
An executor also says which hosts' records satisfy a task (`machines`): in-process, the
keys as planned (this host's id); on a cluster, a timed run (a benchmark, a timed sweep) is
satisfied by a record of any of the cluster's worker hosts, an accuracy-only run
(Task.timed False: the stability map) by a record of any host at all.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from emps_bench.harness.case.case import Case, CaseError
from emps_bench.harness.core.errors import RunFailed
from emps_bench.harness.store.keys import RecordIndex
from emps_bench.harness.store.noise import unstable_reason
from emps_bench.impls.base import Unavailable


# --- one plan per results folder ------------------------------------------------------
LOCK_NAME = ".plan.lock"
DEFAULT_WAIT_S = 6 * 3600.0      # how long a second plan waits for the folder by default
_HELD: dict = {}                 # results folder -> [descriptor, depth] held by this process


class FolderBusy(RunFailed):
    """Another plan holds the results folder (--no-wait, or the wait ran out): exit 1."""


def _holder(fd: int) -> str:
    import os
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 400).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text or "another plan"


def _open_claim(path) -> int:
    """The claim file, read-write, created if missing: never through a link, never a fifo or
    a device (OutputError)."""
    import os
    import stat
    from emps_bench.harness.core.paths import OutputError
    flags = (os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_CLOEXEC", 0))
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as exc:
        why = "a symbolic link (not followed)" if exc.errno == getattr(__import__("errno"), "ELOOP", -1) \
            else (exc.strerror or str(exc))
        raise OutputError(f"plan lock file {path}: {why}; allowed: a regular file") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OutputError(f"plan lock file {path}: not a regular file; allowed: a regular file")
    return fd


def check_claim_file() -> None:
    """Before the work: the results folder's claim file, where it exists, is a regular file
    (never a link, followed or not, a fifo or a device): OutputError otherwise. The claim
    itself opens it without following a link (claim_results)."""
    import os
    import stat
    from emps_bench.harness.core.paths import OutputError, confined
    from emps_bench.harness.store.results import results_dir
    path = confined(results_dir()) / LOCK_NAME
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"plan lock file {path}: {exc.strerror or exc}; allowed: a regular "
                          "file") from None
    if stat.S_ISLNK(st.st_mode):
        raise OutputError(f"plan lock file {path}: a symbolic link (not followed); allowed: a "
                          "regular file (remove the link)")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"plan lock file {path}: not a regular file; allowed: a regular file")


@contextlib.contextmanager
def claim_results(wait_s: Optional[float] = None, no_wait: bool = False,
                  say: Optional[Callable[[str], None]] = None, what: str = "plan"):
    """Hold the results folder for one plan at a time: an fcntl lock on results/.plan.lock
    (made under the folder without following a link, opened O_NOFOLLOW). A second plan on
    the same folder waits for it (saying so, at most `wait_s` seconds, then FolderBusy), or
    with `no_wait` gives up at once (FolderBusy: the caller says it skipped). Re-entrant in
    one process (a bench's plans share the claim); released when the plan ends, or when
    its process dies. Where the file system has no locks (ENOLCK) the plan runs unclaimed."""
    import errno
    import fcntl
    import os
    import sys
    from emps_bench.harness.core.paths import ensure_dir
    from emps_bench.harness.store.results import results_dir
    folder = ensure_dir(results_dir())
    key = str(folder)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
        return
    say = say or (lambda m: print(m, file=sys.stderr, flush=True))
    wait_s = DEFAULT_WAIT_S if wait_s is None else float(wait_s)
    fd = _open_claim(folder / LOCK_NAME)
    try:
        t0 = time.monotonic()
        told = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno == errno.ENOLCK:
                    break
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
            who = _holder(fd)
            if no_wait:
                raise FolderBusy(f"{what} skipped: the results folder {folder} is in use by "
                                 f"{who} (--no-wait); nothing was run")
            waited = time.monotonic() - t0
            if waited >= wait_s:
                raise FolderBusy(f"{what}: the results folder {folder} is still in use by {who} "
                                 f"after {waited:.0f} s (--wait-timeout {wait_s:g}); nothing "
                                 "was run")
            if not told:
                say(f"{what}: the results folder {folder} is in use by {who}; waiting for it "
                    f"(at most {wait_s:g} s, --wait-timeout; --no-wait skips)")
                told = True
            time.sleep(min(0.5, max(0.05, wait_s - waited)))
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} ({' '.join(sys.argv[:3])[:120]}), since "
                     f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode())
        _HELD[key] = [fd, 1]
        try:
            yield
        finally:
            del _HELD[key]
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
    finally:
        os.close(fd)


@dataclass
class Task:
    """One planned run. `keys`: the run keys that satisfy it, preferred first (a bench run
    may be satisfied by a whole run or by its measured horizon). `config()` returns the
    RunConfig and a note; it is called only when the task must run (e.g. after a pilot)."""
    label: str
    case: Case
    keys: list
    config: Callable
    data: dict = field(default_factory=dict)      # the planner's own (job, point, ...)
    timed: bool = True          # its timing is a result (False: an accuracy point only)
    # a context manager factory the run executes inside, in the process that starts it
    # (e.g. harness.plan.busy.spinning: a core kept busy while it runs); None: none
    around: Optional[Callable] = None


@dataclass
class Outcome:
    task: Task
    action: str                     # reused | ran | dry-run | unavailable | refused | failed
    record: Optional[dict] = None
    message: Optional[str] = None
    seconds: float = 0.0
    worker: Optional[str] = None    # the cluster worker that ran it (None: this process)
    path: Optional[str] = None      # the records file a run went to


class InProcess:
    """The default executor: each task runs here, when the loop reaches it (through
    runner.produce_record, in a child process under runner.ISOLATE)."""
    verb = "running"
    parallel = False            # True: runs submitted together execute at the same time

    def begin(self, tasks: list) -> None:
        pass

    def machines(self, task: Task):
        return None

    def submit(self, task: Task, cfg, done: Callable) -> None:
        from emps_bench.harness.run.runner import produce_record
        try:
            with (task.around() if task.around else contextlib.nullcontext()):
                res = produce_record(task.case, cfg)
        except Exception as exc:  # noqa: BLE001 - classified by the loop
            done(None, exc, None)
            return
        done(res, None, None)

    def wait(self) -> None:
        pass

    def report(self, outcomes: list, log: Callable) -> None:
        pass


_ACTIVE: list = []


@contextlib.contextmanager
def executing(executor):
    """Every plan executed inside runs through `executor` (the command line's --cluster /
    --scheduler); outside, in this process."""
    _ACTIVE.append(executor)
    try:
        yield executor
    finally:
        _ACTIVE.remove(executor)


def active_executor():
    return _ACTIVE[-1] if _ACTIVE else InProcess()


def execute(tasks: list[Task], index: RecordIndex, *, force: bool = False, dry_run: bool = False,
            log: Optional[Callable[[str], None]] = None,
            forced: Optional[set] = None, executor=None,
            estimate: Optional[Callable[[Task], Optional[float]]] = None,
            progress: Optional[bool] = None) -> list[Outcome]:
    """The resume loop (_execute) with the results folder claimed for this plan
    (claim_results; a caller that claimed it already, as `emps bench` does before it reads
    the records, shares its claim); a dry run claims nothing."""
    with (contextlib.nullcontext() if dry_run else claim_results(say=log)):
        return _execute(tasks, index, force=force, dry_run=dry_run, log=log, forced=forced,
                        executor=executor, estimate=estimate, progress=progress)


def _execute(tasks: list[Task], index: RecordIndex, *, force: bool = False, dry_run: bool = False,
             log: Optional[Callable[[str], None]] = None,
             forced: Optional[set] = None, executor=None,
             estimate: Optional[Callable[[Task], Optional[float]]] = None,
             progress: Optional[bool] = None) -> list[Outcome]:
    """The resume loop. A task with a record under one of its keys is reused (unless
    `force`; `forced` collects keys already run again in this invocation, so a point shared
    by several plans is forced once); the others go to the executor (default: the active
    one, else in this process, in order), and each record it hands back is written here, as
    it arrives, through the one record store. A refusal (bad configuration, memory,
    --strict) or an unavailable implementation is an outcome, not an exception: the plan
    goes on.

    Progress (harness.core.progress), in this process: the whole plan's position and ETA from
    `estimate(task)` (seconds, None when unknown) and the current run's steps, drawn on
    stderr when it is a terminal (`progress` None) or as asked; the log lines are printed
    above it. A parallel executor (Dask) shows its own progress instead."""
    from emps_bench.harness.core.progress import PlanProgress
    from emps_bench.harness.run.runner import RunError, store_record
    log = log or (lambda s: None)
    ex = executor if executor is not None else active_executor()
    ex.begin(tasks)

    def reused(t: Task) -> Optional[dict]:
        hit = index.get(t.keys, ex.machines(t))
        again = force and not dry_run and not (forced is not None and t.keys[0] in forced)
        return hit if hit is not None and not again else None

    todo = [] if dry_run else [t for t in tasks if reused(t) is None]
    pp = PlanProgress([estimate(t) if estimate else None for t in todo],
                      enabled=False if (dry_run or ex.parallel) else progress)

    def say(line: str) -> None:
        pp.log(line, fallback=log)
    out: list = [None] * len(tasks)
    pending: dict = {}              # first key -> slot of the run submitted for it
    followers: dict = {}            # slot -> later slots of the same key (run once)

    def finish(i: int, t: Task, cfg, t0: float, tag: str, res, exc, where,
               seconds: Optional[float] = None) -> None:
        pending.pop(t.keys[0], None)
        if not ex.parallel:
            pp.end()
        try:
            if exc is not None:
                raise exc
            res = store_record(t.case, cfg, res)
        except Unavailable as e:
            out[i] = Outcome(t, "unavailable", message=str(e))
            say(f"{tag}: unavailable: {e}")
            return
        except (CaseError, RunError) as e:
            out[i] = Outcome(t, "refused", message=str(e))
            say(f"{tag}: refused before a record: {e}")
            return
        except Exception as e:  # noqa: BLE001 - a broken configuration must not stop the plan
            out[i] = Outcome(t, "failed", message=f"{type(e).__name__}: {e}")
            say(f"{tag}: FAILED before a record: {type(e).__name__}: {e}")
            return
        rec = res.record
        index.add(rec)
        if forced is not None:
            forced.add(t.keys[0])
        ps = rec["timings"].get("per_step_s") or {}
        fail = rec.get("failure")
        o = Outcome(t, "ran", rec, worker=where, path=res.path,
                    seconds=time.perf_counter() - t0 if seconds is None else seconds)
        out[i] = o
        say(f"{tag}: {rec['status']}" + (f" ({fail['detector']} at step {fail['step']})" if fail else "")
            + f" in {o.seconds:.1f} s, {ps.get('median', float('nan')) * 1e3:.2f} ms/step, "
            f"record {rec['id']}" + (f" (on {where})" if where else ""))
        noisy = unstable_reason(rec)
        if noisy:
            say(f"{tag}: warning: unstable timing: {noisy}")

    with pp:
        for n, t in enumerate(tasks, 1):
            i = n - 1
            tag = f"[{n}/{len(tasks)}] {t.label}"
            hit = reused(t)
            if hit is not None:
                out[i] = Outcome(t, "reused", hit)
                say(f"{tag}: up to date (record {hit['id']}, {hit.get('steps')} steps)")
                continue
            if dry_run:
                out[i] = Outcome(t, "dry-run")
                say(f"{tag}: would run")
                continue
            if t.keys[0] in pending:        # the same run, already submitted in this plan
                followers.setdefault(pending[t.keys[0]], []).append(i)
                continue
            t0 = time.perf_counter()
            if not ex.parallel:
                pp.begin(t.label)
            try:
                cfg, note = t.config()
            except Exception as exc:  # noqa: BLE001 - classified as a run's refusal would be
                finish(i, t, None, t0, tag, None, exc, None)
                continue
            if estimate and not ex.parallel:        # a pilot run by config() may know it now
                pp.revise(estimate(t))
            say(f"{tag}: {ex.verb} {cfg.steps if cfg.steps is not None else t.case.n_steps} "
                f"steps{note}")
            if not ex.parallel:
                cfg.on_progress = pp.tick if pp.enabled else None
            pending[t.keys[0]] = i
            ex.submit(t, cfg, lambda res, exc, where, seconds=None, i=i, t=t, cfg=cfg, t0=t0,
                      tag=tag: finish(i, t, cfg, t0, tag, res, exc, where, seconds))
        ex.wait()
    for lead, later in followers.items():
        o = out[lead]
        for i in later:
            ok = o.record is not None and o.record.get("status") in ("ok", "unstable")
            out[i] = (Outcome(tasks[i], "reused", o.record) if ok
                      else Outcome(tasks[i], o.action, o.record, o.message))
    ex.report(out, log)
    return out
