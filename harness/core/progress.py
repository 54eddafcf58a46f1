"""Progress of a plan and of its current run, drawn by rich on stderr.

Two rows: the whole plan (runs done of those to run, and an ETA from the estimated seconds of
each run: earlier records of this machine or the budget rule's pilot, corrected by how the
runs so far compared with their estimates) and the current run (steps done, its own ETA).
When stderr is not a terminal nothing is drawn: the caller's log lines are the whole output,
plain text, one per line.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Optional, TextIO

# a run with no estimate (no record here, no pilot) counts as this many seconds in the
# plan's ETA until one of the same plan has run
FALLBACK_S = 30.0


def fmt_s(s: Optional[float]) -> str:
    if s is None or not math.isfinite(s) or s < 0:
        return "?"
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class PlanProgress:
    """`with PlanProgress(estimates) as pp:` then, per run, `pp.begin(label, i)`,
    `pp.tick(done, total)` (steps) and `pp.end()`; `pp.log(line)` prints above the bars
    (or plainly to `out` when nothing is drawn). `estimates[i]`: seconds of the i-th run to
    do (None: unknown). `plan=False`: the current-run row only (one `emps run`)."""

    def __init__(self, estimates: list, *, enabled: Optional[bool] = None, plan: bool = True,
                 stream: Optional[TextIO] = None, out: Optional[TextIO] = None,
                 force_terminal: bool = False):
        self.stream = stream or sys.stderr
        self.out = out
        self.enabled = is_terminal(self.stream) if enabled is None else bool(enabled)
        known = [e for e in estimates if e is not None and e > 0]
        fill = sum(known) / len(known) if known else FALLBACK_S
        self.est = [e if e is not None and e > 0 else fill for e in estimates]
        self.total_est = sum(self.est) or 1.0
        self.n, self.i = len(estimates), None
        self.done_est = 0.0          # estimated seconds of the runs finished
        self.done_real = 0.0         # their real seconds
        self.finished = 0
        self.t_run = None
        self.show_plan = plan
        self._bar = None
        self._plan_task = self._run_task = None
        self._force = force_terminal

    # --- lifecycle ------------------------------------------------------------
    def __enter__(self) -> "PlanProgress":
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
            console = Console(file=self.stream, force_terminal=self._force or None)
            self._bar = Progress(TextColumn("{task.description}"), BarColumn(bar_width=30),
                                 TextColumn("{task.fields[count]}"), TimeElapsedColumn(),
                                 TextColumn("ETA {task.fields[eta]}"), console=console,
                                 redirect_stdout=False, redirect_stderr=False, transient=False)
            self._bar.start()
            if self.show_plan:
                self._plan_task = self._bar.add_task("plan", total=self.total_est,
                                                     count=f"0/{self.n} runs",
                                                     eta=fmt_s(self.total_est))
            self._run_task = self._bar.add_task("", total=1, count="", eta="", visible=False)
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    # --- the plan's runs ------------------------------------------------------
    def _factor(self) -> float:
        """Real over estimated seconds of the runs so far (1 before any)."""
        return self.done_real / self.done_est if self.done_est > 0 and self.done_real > 0 else 1.0

    def eta_s(self, frac: float = 0.0) -> float:
        cur = self.est[self.i] * (1.0 - frac) if self.i is not None else 0.0
        rest = sum(self.est[self.finished + (1 if self.i is not None else 0):])
        return (cur + rest) * self._factor()

    def begin(self, label: str, i: Optional[int] = None) -> None:
        self.i = self.finished if i is None else i
        self.t_run = time.perf_counter()
        if self._bar is None:
            return
        self._bar.update(self._run_task, description=label, total=1, completed=0, count="",
                         eta=fmt_s(self.est[self.i] * self._factor()), visible=True)
        self._refresh_plan(0.0)

    def revise(self, estimate_s: Optional[float]) -> None:
        """A better estimate of the current run (e.g. from the pilot its plan just ran)."""
        if self.i is None or not estimate_s or estimate_s <= 0:
            return
        self.total_est += estimate_s - self.est[self.i]
        self.est[self.i] = estimate_s
        if self._plan_task is not None:
            self._bar.update(self._plan_task, total=self.total_est)
        self._refresh_plan(0.0)

    def tick(self, done: int, total: int) -> None:
        """`done` of `total` steps of the current run (all its repeats)."""
        if self._bar is None or self.i is None or total <= 0:
            return
        frac = min(1.0, max(0.0, done / total))
        el = time.perf_counter() - (self.t_run or time.perf_counter())
        eta = el * (1 - frac) / frac if frac > 0 else self.est[self.i] * self._factor()
        self._bar.update(self._run_task, total=total, completed=done, count=f"{done}/{total} steps",
                         eta=fmt_s(eta))
        self._refresh_plan(frac)

    def end(self) -> None:
        if self.i is None:
            return
        self.done_est += self.est[self.i]
        self.done_real += time.perf_counter() - (self.t_run or time.perf_counter())
        self.finished += 1
        self.i = None
        if self._bar is not None:
            self._bar.update(self._run_task, visible=False)
            self._refresh_plan(0.0)

    def _refresh_plan(self, frac: float) -> None:
        if self._plan_task is None:
            return
        cur = self.est[self.i] * frac if self.i is not None else 0.0
        self._bar.update(self._plan_task, completed=min(self.total_est, self.done_est + cur),
                         count=f"{self.finished}/{self.n} runs", eta=fmt_s(self.eta_s(frac)))

    # --- output -----------------------------------------------------------------
    def log(self, line: str, fallback=None) -> None:
        """Above the bars when they are drawn and stdout is the same terminal; else through
        `fallback` (the caller's own printer), or plainly to `out`."""
        out = self.out or sys.stdout
        if self._bar is not None and is_terminal(out):
            self._bar.console.print(line, markup=False, highlight=False, soft_wrap=True)
        elif fallback is not None:
            fallback(line)
        else:
            print(line, file=out, flush=True)
