"""Record archives: a live shard merged into its read-only .jsonl.gz archive reads back as the
same records in the same order; writers append to the live shard only; the archive's bytes
depend on its lines alone; an archive is read as strictly as a live shard (a gzip bomb, a
corrupt or truncated stream, a link: skipped with the reason, never a traceback)."""

from __future__ import annotations

import gzip
import json
import os
import time
import tracemalloc
from pathlib import Path

import pytest
from conftest import minimal_record

from emps_bench.harness.cli import main
from emps_bench.harness.core.paths import OutputError
from emps_bench.harness.store import results
from emps_bench.harness.store.archive import archive_shard
from emps_bench.harness.store.results import append_record, read_records


def _store(root: Path, n: int = 6) -> tuple[Path, Path]:
    """Two shards of one machine folder: a (n records, one a duplicate id) and b (2 records)."""
    a = root / "records" / "m" / "dam_break_2d__runs.jsonl"
    b = root / "records" / "m" / "dam_break_3d__runs.jsonl"
    for i in range(n):
        append_record(minimal_record(f"a{i:03d}"), a, root)
    append_record(minimal_record("a000"), a, root)                 # a duplicate id
    for i in range(2):
        append_record(minimal_record(f"b{i:03d}"), b, root)
    return a, b


def _ids(rs) -> list:
    return [r["id"] for r in rs.records]


def test_archive_round_trip_keeps_records_and_order(tmp_path):
    a, b = _store(tmp_path)
    before = read_records(tmp_path, warn=False)
    gz = archive_shard(a, tmp_path)
    assert gz == a.with_name(a.name + ".gz") and gz.is_file() and not a.exists()
    assert gzip.decompress(gz.read_bytes()).count(b"\n") == 7
    after = read_records(tmp_path, warn=False)
    assert _ids(after) == _ids(before) == [f"a{i:03d}" for i in range(6)] + ["b000", "b001"]
    assert after.duplicates == before.duplicates == 1 and after.n_skipped == 0
    strip = lambda rs: [{k: v for k, v in r.items() if k != "_source"} for r in rs.records]
    assert strip(after) == strip(before)
    assert [r["_source"] for r in after.records][:2] == ["m/dam_break_2d__runs.jsonl.gz:1",
                                                        "m/dam_break_2d__runs.jsonl.gz:2"]
    assert after.records[-1]["_source"] == "m/dam_break_3d__runs.jsonl:2"
    assert archive_shard(a, tmp_path) is None                      # no live shard: nothing to do


def test_append_after_archiving_goes_to_the_live_shard(tmp_path):
    a, _ = _store(tmp_path, n=2)
    gz = archive_shard(a, tmp_path)
    packed = gz.read_bytes()
    append_record(minimal_record("late1"), a, root=tmp_path)
    assert gz.read_bytes() == packed                                # the archive is read-only
    assert [json.loads(ln)["id"] for ln in a.read_text().splitlines()] == ["late1"]
    rs = read_records(tmp_path, warn=False)
    assert _ids(rs) == ["a000", "a001", "late1", "b000", "b001"]   # the archive first
    assert rs.records[2]["_source"] == "m/dam_break_2d__runs.jsonl:1"
    # archiving again merges the live lines after the archive's
    archive_shard(a, tmp_path)
    assert _ids(read_records(tmp_path, warn=False)) == ["a000", "a001", "late1", "b000", "b001"]
    assert not a.exists()
    assert json.loads(gzip.decompress(gz.read_bytes()).splitlines()[-1])["id"] == "late1"


def test_an_interrupted_archive_adds_no_line_twice(tmp_path):
    a, _ = _store(tmp_path, n=2)
    live = a.read_bytes()
    archive_shard(a, tmp_path)
    a.write_bytes(live)                        # killed after the archive, before the removal
    rs = read_records(tmp_path, warn=False)
    assert _ids(rs) == ["a000", "a001", "b000", "b001"] and rs.duplicates == 4
    archive_shard(a, tmp_path)
    assert gzip.decompress(a.with_name(a.name + ".gz").read_bytes()) == live


def test_archive_bytes_depend_on_the_lines_alone(tmp_path, monkeypatch):
    made = []
    for k, now in enumerate((1.0e9, 2.0e9)):          # another clock, another folder and name
        monkeypatch.setattr(time, "time", lambda now=now: now)
        root = tmp_path / f"r{k}"
        shard = root / "records" / f"m{k}" / f"case{k}__runs.jsonl"
        for i in range(20):
            append_record(minimal_record(f"id{i:03d}"), shard, root)
        made.append(archive_shard(shard, root).read_bytes())
    assert made[0] == made[1]
    head = made[0][:10]
    assert head[:3] == b"\x1f\x8b\x08" and head[3] == 0           # no file name, no flags
    assert head[4:8] == b"\0\0\0\0"                                # no time stamp


def test_a_gzip_bomb_is_skipped_and_never_inflated_whole(tmp_path, monkeypatch, capsys):
    cap = 64 * 1024
    monkeypatch.setattr(results, "MAX_SHARD_BYTES", cap)
    _, b = _store(tmp_path, n=1)
    bomb = b.parent / "bomb__runs.jsonl.gz"
    line = (json.dumps(minimal_record("bomb0")) + "\n").encode()
    bomb.write_bytes(gzip.compress(line + b" " * (32 * 2**20), mtime=0))
    assert bomb.stat().st_size < 64 * 1024                          # a few KB on disk
    tracemalloc.start()
    try:
        rs = read_records(tmp_path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    where = dict(rs.skipped)
    reason = where["m/bomb__runs.jsonl.gz"]
    assert str(bomb) in reason and f"more than {cap:,} bytes" in reason, reason
    assert "bomb0" not in _ids(rs) and "b000" in _ids(rs)          # the other shards still read
    assert peak < 8 * 2**20, f"{peak:,} bytes held while reading a 32 MiB bomb"
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["truncated", "flipped", "not gzip"])
def test_a_corrupt_archive_is_skipped_with_its_reason(tmp_path, capsys, damage):
    a, _ = _store(tmp_path, n=30)
    gz = archive_shard(a, tmp_path)
    data = gz.read_bytes()
    gz.write_bytes({"truncated": data[: len(data) // 2],
                    "flipped": data[:12] + bytes(x ^ 0x5A for x in data[12:40]) + data[40:],
                    "not gzip": b"{\"id\": \"plain text\"}\n"}[damage])
    rs = read_records(tmp_path)
    err = capsys.readouterr().err
    reason = dict(rs.skipped)["m/dam_break_2d__runs.jsonl.gz"]
    assert "not a complete gzip stream" in reason and str(gz) in reason, reason
    assert _ids(rs) == ["b000", "b001"] and "Traceback" not in err
    append_record(minimal_record("new1"), a, root=tmp_path)
    with pytest.raises(OutputError, match="nothing archived"):       # never merged into damage
        archive_shard(a, tmp_path)
    assert a.is_file() and "new1" in a.read_text()


@pytest.mark.parametrize("suffix", [".jsonl.gz", ".jsonl"])
def test_a_linked_shard_or_archive_is_not_followed(tmp_path, suffix):
    _store(tmp_path, n=1)
    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / f"x{suffix}"
    line = (json.dumps(minimal_record("linked1")) + "\n").encode()
    target.write_bytes(gzip.compress(line) if suffix.endswith(".gz") else line)
    link = tmp_path / "records" / "m" / f"linked__runs{suffix}"
    os.symlink(target, link)
    rs = read_records(tmp_path, warn=False)
    assert "linked1" not in _ids(rs)
    assert "symbolic link" in dict(rs.skipped)[f"m/linked__runs{suffix}"]


def test_archiving_into_a_linked_archive_is_refused(tmp_path):
    a, _ = _store(tmp_path, n=1)
    victim = tmp_path / "victim.gz"
    victim.write_bytes(b"keep")
    os.symlink(victim, a.with_name(a.name + ".gz"))
    live = a.read_bytes()
    with pytest.raises(OutputError, match="symbolic link"):
        archive_shard(a, tmp_path)
    assert victim.read_bytes() == b"keep" and a.read_bytes() == live


def test_results_archive_command(tmp_path, capsys):
    res = tmp_path / "results"
    a, b = _store(res, n=40)
    small = b.stat().st_size
    assert a.stat().st_size > 4000 > small
    before = _ids(read_records(res, warn=False))
    assert main(["results", "archive", "--results", str(res), "--min-bytes", "4000"]) == 0
    out = capsys.readouterr().out
    assert "1 shards archived" in out and "dam_break_2d__runs.jsonl" in out
    assert not a.exists() and a.with_name(a.name + ".gz").is_file()
    assert b.is_file() and not b.with_name(b.name + ".gz").exists()
    assert _ids(read_records(res, warn=False)) == before
    assert main(["results", "archive", "--results", str(res)]) == 0          # nothing left
    for bad in ("-1", "2e9", "lots"):
        with pytest.raises(SystemExit) as exc:
            main(["results", "archive", "--results", str(res), "--min-bytes", bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--min-bytes" in err and "allowed: an integer in [0, 1e+09]" in err, err
    assert main(["results", "archive", "--results", str(tmp_path / "none")]) == 2
    assert "no such folder" in capsys.readouterr().err
