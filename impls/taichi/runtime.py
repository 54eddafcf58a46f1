"""The one Taichi runtime of a process, shared by the Taichi solvers
(`taichi-cpu`, `taichi-cpu-tuned`, `taichi-gpu`, `taichi-gpu-tuned`): ti.init for an
(arch, precision, threads, fast_math) key (ti.cpu with cpu_max_num_threads, or ti.cuda;
never ti.gpu, which crashes without a GPU), re-initialised when a solver needs another
key (the live solvers keep their state on the host across the reset), the offline-cache
folder and its manifest, and the CUDA probe.

Scheme: none of its own (the solvers follow docs/EMPS-SPEC.md); no deviations.
"""

import os
import time
import weakref

import taichi as ti

from emps_bench.impls.base import Unavailable


def cache_dir() -> str:
    d = os.environ.get("EMPS_TAICHI_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "emps-bench", "taichi")
    os.makedirs(d, exist_ok=True)
    return d


def _dir_listing(d: str) -> dict:
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            try:
                out[os.path.relpath(p, d)] = os.path.getsize(p)
            except OSError:
                pass
    return out


MANIFEST = "emps-manifest.json"


def _read_manifest() -> dict:
    import json
    try:
        with open(os.path.join(cache_dir(), MANIFEST)) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _write_manifest(man: dict) -> None:
    import json
    path = os.path.join(cache_dir(), MANIFEST)
    try:
        with open(path + ".tmp", "w") as f:
            json.dump(man, f, indent=0)
        os.replace(path + ".tmp", path)
    except OSError:
        pass


def cache_verdict(sig: str, before: dict, prepare_s: float):
    """(warm, note) for a solver prepared with kernel signature sig; before: the cache
    folder's listing before the prepare. Taichi writes its offline-cache files (*.tic)
    at ti.reset()/exit, not at compile time, and its keys depend on the field shapes
    and the SNode-tree id (the order solvers are created in a process). So: warm when
    an earlier process prepared the same signature (manifest beside the cache) and its
    .tic files are still there; the prepare time is recorded too (a cold CPU compile
    takes seconds, a warm load a fraction)."""
    after = _dir_listing(cache_dir())
    man = _read_manifest()
    tics = sum(1 for f in before if f.endswith(".tic"))
    warm = bool(sig in man.get("seen", {}) and tics > 0)
    man.setdefault("seen", {})[sig] = time.strftime("%Y-%m-%dT%H:%M:%S")
    _write_manifest(man)
    note = (f"warm = same kernel signature prepared by an earlier process and "
            f"its cache present (manifest {MANIFEST}); prepare {prepare_s:.3f} s; "
            f"{tics} .tic files before, {sum(1 for f in after if f.endswith('.tic'))} now "
            f"(Taichi adds new ones at exit)")
    return warm, note


# --- the one Taichi runtime of this process ----------------------------------
class _Runtime:
    key = None            # (arch, precision, threads, fast_math) of the live ti.init
    gen = 0               # bumped at every (re-)init; solvers rebuild when it changes
    live: "weakref.WeakSet" = weakref.WeakSet()
    cuda_reason = None    # why CUDA is unavailable, once probed
    inits = 0


def _ti_init(arch: str, precision: str, threads: int, fast_math: bool) -> None:
    key = (arch, precision, int(threads) if arch == "cpu" else 0, bool(fast_math))
    if _Runtime.key == key:
        return
    if _Runtime.key is not None:
        for s in list(_Runtime.live):      # keep other solvers' state across the reset
            s._evict()
        ti.reset()
    from . import verbose
    loud = verbose()
    kw = dict(default_fp=ti.f64 if precision == "f64" else ti.f32, default_ip=ti.i32,
              fast_math=bool(fast_math), offline_cache=True,
              offline_cache_file_path=cache_dir(), log_level=ti.WARN if loud else ti.ERROR)
    # ti.init prints "[Taichi] Starting on arch=..." on stdout: kept for --verbose only
    import contextlib
    import io
    with contextlib.nullcontext() if loud else contextlib.redirect_stdout(io.StringIO()):
        if arch == "cpu":
            ti.init(arch=ti.cpu, cpu_max_num_threads=int(threads), **kw)
        else:
            ti.init(arch=ti.cuda, **kw)
    _Runtime.key = key
    _Runtime.gen += 1
    _Runtime.inits += 1
    actual = ti.lang.impl.current_cfg().arch
    if arch == "cuda" and actual != ti.cuda:
        _Runtime.key = ("fallback", str(actual))
        _Runtime.cuda_reason = f"no CUDA GPU: taichi fell back to {actual}"
        raise Unavailable(_Runtime.cuda_reason)


def probe_cuda() -> None:
    """Raise Unavailable unless ti.init(arch=ti.cuda) really gives CUDA."""
    if _Runtime.cuda_reason is not None:
        raise Unavailable(_Runtime.cuda_reason)
    if _Runtime.key is not None and _Runtime.key[0] == "cuda":
        return
    prev = _Runtime.key
    _ti_init("cuda", "f64", 0, False)      # raises Unavailable on fallback
    if prev is not None and prev[0] != "fallback":
        pass  # the next solver of another arch re-initialises on demand
