"""One run in a spawned child process (the command line's default): the implementation is
timed there exactly as in-process (harness.run.timed); its progress and its result come
back through a pipe. A child killed by a signal (segfault, abort, OOM killer) or exiting
without a result becomes an `error` result naming the signal or the exit status, never a
lost run; a refusal in the child (bad options, unavailable, bad case) is raised here."""

from __future__ import annotations

import os
import signal

from emps_bench import impls
from emps_bench.harness.case.case import CaseError
from emps_bench.harness.run.config import RunError
from emps_bench.harness.run.record import failure_result
from emps_bench.harness.run.timed import execute
from emps_bench.impls.base import Unavailable

_REFUSALS = {"CaseError": CaseError, "Unavailable": Unavailable}


PR_SET_PDEATHSIG = 1          # linux/prctl.h


def _parent_gone() -> None:
    """The parent is gone: end now, quietly (nobody is left to read a result or a trace)."""
    os._exit(0)


def _bind_to_parent(parent_pid: int, lifeline, main_thread: bool) -> None:
    """End this child with the process that spawned it. On Linux the kernel kills it
    (prctl PR_SET_PDEATHSIG, SIGKILL) the moment its parent dies; the death signal follows
    the spawning thread, so it is asked only where the parent spawned from its main thread.
    Everywhere a watchdog thread reads the lifeline pipe (whose only writer the parent
    holds): end of file means the parent is gone. A parent already gone before either was
    set (the child reparented) ends the child at once."""
    import sys
    import threading
    if sys.platform.startswith("linux") and main_thread:
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass                         # the watchdog below still watches
    if os.getppid() != parent_pid:
        _parent_gone()

    def watch() -> None:
        try:
            while True:
                lifeline.recv()
        except (EOFError, OSError):
            _parent_gone()
    threading.Thread(target=watch, name="emps-parent-watchdog", daemon=True).start()


def _child(conn, job: dict, parent_pid: int | None = None, lifeline=None,
           main_thread: bool = True) -> None:
    """Entry point of the child process: availability, then execute; the result goes back
    through conn. A signal that kills it leaves the parent to record the failure; the
    parent's death ends it (quietly, _bind_to_parent)."""
    if parent_pid is not None:
        _bind_to_parent(parent_pid, lifeline, main_thread)

    def say(msg) -> None:
        try:
            conn.send(msg)
        except (BrokenPipeError, EOFError, ConnectionError):
            _parent_gone()
    try:
        ok, reason, _ = impls.availability(job["cfg"].impl)
        if not ok:
            say(("unavailable", reason))
            return
        say(("started", os.getpid()))
        out = execute(job, report=lambda step: say(("step", step)),
                      tick=lambda done, total: say(("tick", (done, total))))
        say(("done", out))
    except (Unavailable, RunError, CaseError) as exc:
        say(("refused", (type(exc).__name__, str(exc))))
    except KeyboardInterrupt:
        pass
    except Exception as exc:       # outside the solver's run (scene, observers): still classified
        say(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        try:
            conn.close()
        except OSError:
            pass


def signal_name(code: int) -> str:
    try:
        return signal.Signals(code).name
    except ValueError:
        return f"signal {code}"


class _Listener:
    """The parent's side of the pipe: what the child said so far."""

    def __init__(self, job: dict, tick):
        self.job, self.tick = job, tick
        self.result, self.step, self.started, self.crash = None, 0, False, None

    def handle(self, kind: str, payload) -> bool:
        """One message; True when it ends the run (a result or a crash report)."""
        if kind == "step":
            self.step = payload
        elif kind == "tick":
            if self.tick is not None:
                self.tick(*payload)
        elif kind == "started":
            self.started = True
        elif kind == "done":
            self.result = payload
            return True
        elif kind == "unavailable":
            raise Unavailable(f"{self.job['cfg'].impl} is not available here: {payload}")
        elif kind == "error":
            self.crash = payload
            return True
        elif kind == "refused":
            raise _REFUSALS.get(payload[0], RunError)(payload[1])
        return False

    def listen(self, parent, proc) -> None:
        """Messages until the run ends or the child is gone with nothing left to read."""
        while True:
            try:
                if parent.poll(0.2):
                    if self.handle(*parent.recv()):
                        return
                elif not proc.is_alive():
                    if not parent.poll(0):
                        return
            except (EOFError, OSError):
                return


def _stop(proc) -> None:
    if proc.is_alive():
        proc.terminate()
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join()


def execute_isolated(job: dict, tick=None) -> dict:
    """emps_bench.harness.run.timed.execute in a spawned child process; the child's progress is passed to
    tick(done, total)."""
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    import threading
    parent, child = ctx.Pipe(duplex=False)
    life_r, life_w = ctx.Pipe(duplex=False)     # the child's watchdog: EOF when we are gone
    proc = ctx.Process(target=_child, name=f"emps-{job['cfg'].impl}",
                       args=(child, job, os.getpid(), life_r,
                             threading.current_thread() is threading.main_thread()))
    proc.start()
    child.close()
    life_r.close()
    heard = _Listener(job, tick)
    try:
        heard.listen(parent, proc)
        proc.join()
    except BaseException:
        _stop(proc)
        raise
    finally:
        parent.close()
        life_w.close()
    if heard.result is not None:
        return heard.result
    return _lost(job, heard, proc.exitcode)


def _lost(job: dict, heard: _Listener, code) -> dict:
    """The failure result of a child that ended without a result."""
    if heard.crash is not None:
        detector, detail = "exception", heard.crash
    elif code is not None and code < 0:
        detector, detail = "signal", (f"the implementation's process was killed by "
                                      f"{signal_name(-code)} (signal {-code})")
    else:
        detector, detail = "exit", f"the implementation's process exited with status {code}"
    if not heard.started and heard.crash is None:
        detail += " before the run started"
    return failure_result(job["case"], detector, detail, heard.step)
