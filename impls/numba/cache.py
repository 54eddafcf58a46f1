"""Numba's on-disk cache kept in step with this package's sources (support code of `numba`).

@njit(cache=True) checks only the file of the function it compiles: a kernel in kernels.py
that inlines a function of lists.py keeps its cached machine code after lists.py changes.
fresh_cache() stamps the cache folder of this package with a digest of every source file
of the package; when the digest differs, the package's cached kernels are removed first, so
a changed helper recompiles its callers. Scheme: none (no numerics here). Deviations: none.
"""

from __future__ import annotations

import glob
import hashlib
import os

STAMP = "emps-sources.sha256"


def sources_digest(folder: str | None = None) -> str:
    """sha256 over the names and bytes of the package's .py files, in name order."""
    folder = folder or os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for path in sorted(glob.glob(os.path.join(folder, "*.py"))):
        h.update(os.path.basename(path).encode() + b"\0")
        with open(path, "rb") as f:
            h.update(f.read())
        h.update(b"\0")
    return h.hexdigest()


def cache_folder(cache_dir: str, source_file: str) -> str:
    """The folder numba's user-wide cache uses for functions of source_file: <cache_dir>/
    <parent folder>_<sha1 of the folder path> (numba's _CacheLocator naming)."""
    sub = os.path.dirname(os.path.abspath(source_file))
    name = os.path.split(sub)[-1] + "_" + hashlib.sha1(sub.encode()).hexdigest()
    return os.path.join(os.path.abspath(cache_dir), name)


def fresh_cache(cache_dir: str | None = None) -> int:
    """Remove this package's cached kernels when its sources changed since they were
    stamped; stamp the folder. cache_dir: numba's user-wide cache (default $NUMBA_CACHE_DIR,
    which emps_bench sets; without one numba caches in __pycache__ beside the sources).
    Returns the number of files removed. A cache folder that cannot be written is left as
    it is (numba then compiles without caching). Runs when the package is imported, before
    any kernel is compiled or loaded (that happens at a kernel's first call)."""
    if cache_dir is None:
        cache_dir = os.environ.get("NUMBA_CACHE_DIR", "")
    if cache_dir:
        folder = cache_folder(cache_dir, __file__)
    else:
        folder = os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")
    digest = sources_digest()
    stamp = os.path.join(folder, STAMP)
    try:
        with open(stamp) as f:
            if f.read().strip() == digest:
                return 0
    except OSError:
        pass
    removed = 0
    try:
        os.makedirs(folder, exist_ok=True)
        for path in glob.glob(os.path.join(folder, "*.nb[ic]")):
            os.unlink(path)
            removed += 1
        tmp = f"{stamp}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            f.write(digest + "\n")
        os.replace(tmp, stamp)
    except OSError:
        pass
    return removed
