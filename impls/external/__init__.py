"""`external`: implementations that are programs in any language, run as child processes
through the file protocol of PROTOCOL.md, each declared by a spec file (spec.py) that
EMPS_EXTERNAL_IMPLS or an installed plugin names."""

from __future__ import annotations

from pathlib import Path

from emps_bench.impls.base import Unavailable

from .solver import ExternalFailure, ExternalSolver  # noqa: F401
from .spec import PROTOCOL, SpecError, missing_program, read, spec_from_file  # noqa: F401


def load(spec_file: str):
    """The Solver class of the program a spec file describes, or Unavailable (why)."""
    path = Path(spec_file)
    try:
        data = read(path)
    except (OSError, ValueError) as exc:
        raise Unavailable(f"spec file {path}: {exc}") from None
    why = missing_program(data, path.parent)
    if why:
        raise Unavailable(why)
    return type(f"External_{data['name']}", (ExternalSolver,),
                {"SPEC": data, "SPEC_DIR": str(path.parent), "NAME": data["name"]})
