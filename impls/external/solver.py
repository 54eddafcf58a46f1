"""`external`: a program in any language, run as a child process through the file protocol
of impls/external/PROTOCOL.md (version 1): the scene's state and the parameters go in as
`.npy` files and a JSON manifest, the state at the requested steps and the program's own
solver time come out the same way. The scheme is the program's (docs/EMPS-SPEC.md); this
class only moves state and classifies failures.

Each advance(n) is one launch of the program, from the current state, for n steps (the
scheme's state is positions, velocities and types, so a restart continues the same flow).
The solver time of a run is what the program reports for its stepping; the wall time of
every launch (start-up, the harness's and the program's file I/O included) is kept apart
and reported in info(). A launch that exits non-zero, is killed, outlives the spec's
timeout_s or writes output that does not follow the protocol raises ExternalFailure, whose
`detector` (exit, signal, timeout, malformed-output) the runner's failure record carries.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import numpy as np

from emps_bench.impls.base import Options, Params, Solver, State

from .spec import PROTOCOL, resolve

ARRAYS = ("pos", "vel", "prs", "types")
TAIL = 600          # characters of the program's stderr a failure quotes


class ExternalFailure(RuntimeError):
    """A launch that did not produce a protocol result; `detector` classifies it."""

    def __init__(self, detector: str, detail: str):
        super().__init__(detail)
        self.detector = detector


def sha256_of(path: str) -> Optional[str]:
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return None


def params_json(p: Params) -> dict:
    d = asdict(p)
    for k in ("g", "domain_min", "domain_max"):
        d[k] = [float(v) for v in d[k]]
    return d


def _tail(text: str) -> str:
    text = " ".join(text.split())
    return ("..." + text[-TAIL:]) if len(text) > TAIL else text


class ExternalSolver(Solver):
    SPEC: dict = {}             # the parsed spec file (set by impls.external.load)
    SPEC_DIR: str = "."
    NAME: str = "external"

    def __init__(self, params: Params, options: Options):
        super().__init__(params, options)
        self._state: Optional[State] = None
        self._work = tempfile.mkdtemp(prefix=f"emps-{self.NAME}-")
        self._launches = 0
        self._last: Optional[float] = None
        self._reported = 0.0
        self._wall = 0.0
        self._io = 0.0
        self._phases: dict = {}
        self._prog_info: dict = {}
        self.program = resolve(self.SPEC.get("program") or self.SPEC["command"][0], Path(self.SPEC_DIR))

    # --- the Solver interface ------------------------------------------------
    def load(self, state: State) -> None:
        self._state = State(np.array(state.pos, dtype=np.float64), np.array(state.vel, dtype=np.float64),
                            np.array(state.prs, dtype=np.float64), np.array(state.types, dtype=np.int8))
        self._phases = {}

    def advance(self, nsteps: int) -> None:
        states = self._launch([int(nsteps)])
        self._state = states[int(nsteps)]

    def solver_seconds(self) -> Optional[float]:
        return self._last

    def state(self) -> State:
        return self._state.copy()

    def phase_times(self) -> dict:
        return dict(self._phases) if self.SPEC.get("phases") else {}

    def info(self) -> dict:
        return {"protocol": PROTOCOL, "program": self.program, "program_sha256": sha256_of(self.program),
                "launches": self._launches, "solver_s_reported": self._reported,
                "wall_s": self._wall, "harness_io_s": self._io, "program_info": self._prog_info}

    def close(self) -> None:
        shutil.rmtree(self._work, ignore_errors=True)

    # --- one launch ------------------------------------------------------------
    def _command(self, manifest: Path, out: Path) -> list:
        threads = int(self.options.threads)
        words = list(self.SPEC["command"])
        if self.SPEC.get("threads") and self.SPEC.get("threads_arg"):
            words += list(self.SPEC["threads_arg"])
        subst = {"{input}": str(manifest), "{output}": str(out), "{threads}": str(threads),
                 "{spec_dir}": str(self.SPEC_DIR)}
        cmd = []
        for i, w in enumerate(words):
            for k, v in subst.items():
                w = w.replace(k, v)
            cmd.append(resolve(w, Path(self.SPEC_DIR)) if i == 0 else w)
        return cmd

    def _write_job(self, job: Path, steps: list) -> Path:
        inp, out = job / "in", job / "out"
        inp.mkdir(parents=True)
        out.mkdir()
        st = self._state
        for name in ARRAYS:
            np.save(inp / f"{name}.npy", np.ascontiguousarray(getattr(st, name)))
        manifest = {"protocol": PROTOCOL, "params": params_json(self.params),
                    "precision": self.options.precision, "threads": int(self.options.threads),
                    "options": dict(self.options.extra or {}), "n_particles": int(st.pos.shape[0]),
                    "steps": steps, "arrays": {n: f"{n}.npy" for n in ARRAYS},
                    "input_dir": str(inp), "output_dir": str(out)}
        path = inp / "manifest.json"
        path.write_text(json.dumps(manifest, indent=1))
        return path

    def _launch(self, steps: list) -> dict:
        self._launches += 1
        job = Path(self._work) / f"launch-{self._launches}"
        t0 = time.perf_counter()
        manifest = self._write_job(job, steps)
        out = job / "out"
        cmd = self._command(manifest, out)
        env = dict(os.environ, OMP_NUM_THREADS=str(int(self.options.threads)))
        limit = float(self.SPEC.get("timeout_s", 600))
        io = time.perf_counter() - t0
        try:
            proc = subprocess.Popen(cmd, cwd=self.SPEC_DIR, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, env=env, start_new_session=True, text=True,
                                    errors="replace")
        except OSError as exc:
            raise ExternalFailure("exit", f"{self.NAME}: could not start {cmd[0]}: {exc}") from None
        try:
            _, err = proc.communicate(timeout=limit)
        except subprocess.TimeoutExpired:
            self._kill(proc)
            raise ExternalFailure("timeout", f"{self.NAME}: {steps[-1]} steps did not finish within "
                                             f"timeout_s = {limit:g} s; the program was killed") from None
        except BaseException:
            self._kill(proc)
            raise
        if proc.returncode < 0:
            sig = -proc.returncode
            try:
                sname = signal.Signals(sig).name
            except ValueError:
                sname = f"signal {sig}"
            raise ExternalFailure("signal", f"{self.NAME}: the program was killed by {sname} "
                                            f"(signal {sig}); stderr: {_tail(err)}")
        if proc.returncode != 0:
            raise ExternalFailure("exit", f"{self.NAME}: the program exited with status "
                                          f"{proc.returncode}; stderr: {_tail(err)}")
        t1 = time.perf_counter()
        states, reported = self._read(out, steps)
        t2 = time.perf_counter()
        self._io += io + (t2 - t1)
        self._wall += t2 - t0
        self._last = reported
        self._reported += reported
        shutil.rmtree(job, ignore_errors=True)
        return states

    @staticmethod
    def _kill(proc) -> None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        proc.communicate()

    # --- reading the result ------------------------------------------------------
    def _bad(self, what: str) -> ExternalFailure:
        return ExternalFailure("malformed-output", f"{self.NAME}: {what} (impls/external/PROTOCOL.md)")

    def _read(self, out: Path, steps: list) -> tuple:
        try:
            res = json.loads((out / "result.json").read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise self._bad(f"result.json unreadable: {type(exc).__name__}: {exc}") from None
        if not isinstance(res, dict):
            raise self._bad("result.json is not an object")
        if res.get("protocol") != PROTOCOL:
            raise self._bad(f"result.json: protocol {res.get('protocol')!r}, expected {PROTOCOL}")
        if res.get("steps") != steps:
            raise self._bad(f"result.json: steps {res.get('steps')!r}, expected {steps}")
        rep = res.get("solver_s")
        if not isinstance(rep, (int, float)) or isinstance(rep, bool) or not math.isfinite(rep) or rep < 0:
            raise self._bad(f"result.json: solver_s {rep!r} is not a finite number >= 0")
        ph = res.get("phases_s", {})
        if not isinstance(ph, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               and math.isfinite(v) and v >= 0 for v in ph.values()):
            raise self._bad(f"result.json: phases_s {ph!r} is not an object of seconds")
        for k, v in ph.items():
            self._phases[str(k)] = self._phases.get(str(k), 0.0) + float(v)
        info = res.get("info", {})
        self._prog_info = info if isinstance(info, dict) else {"info": str(info)}
        return {k: self._read_state(out, k) for k in steps}, float(rep)

    def _read_state(self, out: Path, step: int) -> State:
        n, dim = self._state.pos.shape
        arrays = {}
        for name in ARRAYS:
            f = out / f"{name}_{step}.npy"
            try:
                a = np.load(f, allow_pickle=False)
            except (OSError, ValueError, EOFError) as exc:
                raise self._bad(f"{f.name}: {type(exc).__name__}: {exc}") from None
            shape = (n, dim) if name in ("pos", "vel") else (n,)
            if a.shape != shape:
                raise self._bad(f"{f.name}: shape {a.shape}, expected {shape}")
            if name == "types":
                if a.dtype.kind not in "iu" or not np.isin(a, (-1, 0, 1)).all():
                    raise self._bad(f"{f.name}: dtype {a.dtype}, values must be integers -1, 0, 1")
                a = a.astype(np.int8)
            else:
                if a.dtype.kind != "f":
                    raise self._bad(f"{f.name}: dtype {a.dtype}, expected float64 (or float32)")
                a = a.astype(np.float64)
            arrays[name] = a
        return State(**arrays)
