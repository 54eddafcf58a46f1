"""emps-bench: the reference benchmark and cross-implementation harness for explicit MPS.

Everything installed lives under this one import name: `emps_bench.harness` (the harness and
the `emps` command), `emps_bench.impls` (the implementations and their registry), the native
modules `emps_bench.emps_cpp`, `emps_bench.emps_cuda` and `emps_bench.emps_cuda_host`, and the
built-in cases and data sets as package data (`emps_bench/cases/`). In a source checkout the
folders `harness/`, `impls/` and `cases/` sit at the repository's top level; this package's
path then includes the checkout, so the same names resolve to them.
"""

import os as _os

_checkout = _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__)))
if (_os.path.isfile(_os.path.join(_checkout, "pyproject.toml"))
        and _os.path.isfile(_os.path.join(_checkout, "harness", "__init__.py"))
        and _checkout not in __path__):
    __path__.append(_checkout)

# A checkout imported from its own root (the working directory first on sys.path) while the
# project is also installed there, not as editable: the compiled modules live only in the
# installed copy, so every `emps_bench` folder on sys.path is searched after the checkout.
import pkgutil as _pkgutil

__path__ = _pkgutil.extend_path(__path__, __name__)

# Caches go under the user's cache folder, never into the source tree or the installed package:
# Numba's cache (@njit(cache=True)) is written beside the source files unless NUMBA_CACHE_DIR
# names a folder, so it is set here, before anything can import numba (a value the user set
# is kept). README, "Where files go".
_cache = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
_os.environ.setdefault("NUMBA_CACHE_DIR", _os.path.join(_cache, "emps-bench", "numba"))
