"""`cpp-classic`, `openmp-classic`, `cpp`, `openmp`: C++17 EMPS solvers in the pybind11
module `emps_cpp`.

`load(variant)` returns the Solver class of a variant, or raises ImportError (the
module is not built / installed) or Unavailable (e.g. built without OpenMP).
Scheme: docs/EMPS-SPEC.md section 2; sources and their deviations in src/.
The module is found as a top-level module (installed by the project's pip install);
for a development build, put its folder on PYTHONPATH or in EMPS_CPP_MODULE_DIR.
"""

from __future__ import annotations

import importlib
import os
import sys

from emps_bench.impls.base import Unavailable

VARIANTS = ("cpp-classic", "openmp-classic", "cpp", "openmp")


def import_module():
    extra = os.environ.get("EMPS_CPP_MODULE_DIR")
    if extra and extra not in sys.path:
        sys.path.insert(0, extra)
    return importlib.import_module("emps_bench.emps_cpp")


def load(variant: str = "cpp"):
    if variant not in VARIANTS:
        raise Unavailable(f"unknown variant '{variant}'; allowed: {', '.join(VARIANTS)}")
    mod = import_module()                       # ImportError: not built / installed
    if variant in ("openmp", "openmp-classic") and not mod.has_openmp:
        raise Unavailable(f"emps_cpp was built without OpenMP ({mod.openmp_reason})")
    from .solver import make_solver_class
    return make_solver_class(variant)
