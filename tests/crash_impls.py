"""Test doubles that crash the process the way a broken native module does (a real
segmentation fault through ctypes, an abort), registered through EMPS_IMPL_PLUGINS so that
the child process of an isolated run sees them too. Scheme: none (they never compute)."""

import ctypes
import os

from emps_bench import impls
from emps_bench.impls.base import Solver, State


class _Crash(Solver):
    how = "segv"

    def load(self, state: State) -> None:
        self._state = state.copy()

    def advance(self, nsteps: int) -> None:
        if self.how == "segv":
            ctypes.string_at(0)          # reads address 0: SIGSEGV
        elif self.how == "abort":
            os.abort()                   # SIGABRT
        else:
            os._exit(3)                  # exits without a word

    def state(self) -> State:
        return self._state.copy()


def load(how: str):
    return type(f"Crash_{how}", (_Crash,), {"how": how})


for _how in ("segv", "abort", "exit"):
    impls.register(impls.ImplSpec(f"crash-{_how}", "test", f"test double: {_how} in advance()",
                                  module="crash_impls", loader_kwargs={"how": _how}))
