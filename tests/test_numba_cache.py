"""numba's on-disk cache follows every source file of the package (impls/numba/cache.py):
a kernel that inlines a helper of another file must not keep stale machine code."""

from __future__ import annotations

import os

import pytest

from emps_bench.impls.numba import cache


def _fill(folder, names=("kernels.rebuild-1.py311.nbi", "kernels.rebuild-1.py311.1.nbc",
                         "lists.adapt_skin-2.py311.nbi")):
    os.makedirs(folder, exist_ok=True)
    for n in names:
        with open(os.path.join(folder, n), "wb") as f:
            f.write(b"x")


def test_changed_sources_clear_the_cached_kernels(tmp_path, monkeypatch):
    folder = cache.cache_folder(str(tmp_path), cache.__file__)
    _fill(folder)
    open(os.path.join(folder, "other.txt"), "w").close()
    assert cache.fresh_cache(str(tmp_path)) == 3            # no stamp yet: cleared, stamped
    assert sorted(os.listdir(folder)) == [cache.STAMP, "other.txt"]
    _fill(folder)
    assert cache.fresh_cache(str(tmp_path)) == 0            # same sources: kept
    assert len([n for n in os.listdir(folder) if n.endswith((".nbi", ".nbc"))]) == 3
    monkeypatch.setattr(cache, "sources_digest", lambda folder=None: "0" * 64)
    assert cache.fresh_cache(str(tmp_path)) == 3            # a source changed: cleared
    with open(os.path.join(folder, cache.STAMP)) as f:
        assert f.read().strip() == "0" * 64


def test_digest_covers_every_source_file(tmp_path):
    for n in ("a.py", "b.py"):
        (tmp_path / n).write_text("x = 1\n")
    d0 = cache.sources_digest(str(tmp_path))
    (tmp_path / "b.py").write_text("x = 2\n")
    assert cache.sources_digest(str(tmp_path)) != d0
    (tmp_path / "b.py").write_text("x = 1\n")
    assert cache.sources_digest(str(tmp_path)) == d0


def test_cache_folder_is_numbas():
    caching = pytest.importorskip("numba.core.caching")
    sub = caching._CacheLocator.get_suitable_cache_subpath(cache.__file__)
    assert cache.cache_folder("/c", cache.__file__) == os.path.join("/c", sub)


def test_unwritable_cache_is_left_alone(tmp_path):
    target = tmp_path / "file"
    target.write_text("")
    assert cache.fresh_cache(str(target)) == 0              # a file where the folder should be
