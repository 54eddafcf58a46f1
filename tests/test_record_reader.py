"""The record reader trusts no line: every line is checked against the record schema and its
version; a bad line is skipped with a warning naming file:line and the reason, counted in
the report's header; duplicate ids count once; stale temporary files are removed."""

from __future__ import annotations

import copy
import fcntl
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import minimal_record

from emps_bench.harness.case.case import load_case
from emps_bench.harness.run.runner import RunConfig, run_case
from emps_bench.harness.store.results import append_record, read_records

ROOT = Path(__file__).resolve().parent.parent


def _real_record() -> dict:
    res = run_case(load_case("dam_break_2d"), RunConfig(impl="python", steps=2, record=False))
    return json.loads(json.dumps(res.record))


def _bad_lines(good: dict) -> list:
    """(name, line bytes, words the warning must contain)."""
    def mutate(f):
        r = copy.deepcopy(good)
        r["id"] = f"bad{len(out):04d}"
        f(r)
        return json.dumps(r).encode()
    out: list = []
    rows = [
        ("array", lambda: b"[1, 2, 3]", "not a JSON object"),
        ("null", lambda: b"null", "not a JSON object"),
        ("number", lambda: b"42", "not a JSON object"),
        ("case-null", lambda: mutate(lambda r: r.update(case=None)), "case"),
        ("steps-string", lambda: mutate(lambda r: r.update(steps="many")), "steps"),
        ("median-string", lambda: mutate(lambda r: r["timings"]["per_step_s"].update(median="x")),
         "timings.per_step_s.median"),
        ("particles-string", lambda: mutate(lambda r: r["particles"].update(total="704")),
         "particles.total"),
        ("threads-negative", lambda: mutate(lambda r: r["impl"].update(threads=-1)), "impl.threads"),
        ("status-unknown", lambda: mutate(lambda r: r.update(status="exploded")), "status"),
        ("failure-string", lambda: mutate(lambda r: r.update(failure="boom")), "failure"),
        ("gpus-not-list", lambda: mutate(lambda r: r["machine"].update(gpus="H100")), "machine.gpus"),
        ("series-string", lambda: mutate(lambda r: r["series"].update(ke=["a", "b"])), "series.ke"),
        ("dim-7", lambda: mutate(lambda r: r["case"].update(dim=7)), "case.dim"),
        ("id-missing", lambda: mutate(lambda r: r.pop("id")), "'id' is a required property"),
        ("id-path", lambda: mutate(lambda r: r.update(id="../x")), "id"),
        ("version-99", lambda: mutate(lambda r: r.update(record_version=99)),
         "record_version 99 is not supported"),
        ("version-string", lambda: mutate(lambda r: r.update(record_version="1")), "record_version"),
        ("garbage-bytes", lambda: b"\xff\xfe\x00garbage\x80", "not UTF-8"),
        ("not-json", lambda: b"{this is not json", "not JSON"),
        ("deep-nesting", lambda: b"[" * 100000 + b"]" * 100000, "not"),
    ]
    for name, make, words in rows:
        out.append((name, make(), words))
    return out


def _write_store(root: Path) -> dict:
    good = _real_record()
    shard = root / "records" / "m1" / "dam_break_2d__runs.jsonl"
    shard.parent.mkdir(parents=True)
    bad = _bad_lines(good)
    lines = [json.dumps(good).encode()] + [b for _, b, _ in bad] + [json.dumps(good).encode()]
    minimal = minimal_record("minimal0001")
    lines.append(json.dumps(minimal).encode())
    truncated = json.dumps({**good, "id": "trunc0001"}).encode()[:500]
    shard.write_bytes(b"\n".join(lines) + b"\n" + truncated)          # a killed hand edit
    (root / "records" / "m1" / "adir.jsonl").mkdir()                   # a folder named *.jsonl
    (root / "records" / "m1" / "empty.jsonl").write_bytes(b"")
    stale = shard.parent / (shard.name + ".abc123.tmp")
    stale.write_bytes(b"x" * 1000)
    return {"good": good, "bad": bad, "shard": shard, "stale": stale, "n_lines": len(lines) + 1}


def test_reader_skips_every_bad_line_and_says_why(tmp_path, capsys):
    st = _write_store(tmp_path)
    rs = read_records(tmp_path)
    err = capsys.readouterr().err
    ids = [r["id"] for r in rs.records]
    assert ids == [st["good"]["id"], "minimal0001"]          # the duplicate counted once
    assert rs.duplicates == 1
    where = {w: why for w, why in rs.skipped}
    for n, (name, _, words) in enumerate(st["bad"], 2):
        key = f"m1/dam_break_2d__runs.jsonl:{n}"
        assert key in where, (name, where)
        assert words in where[key], (name, where[key])
        assert f"{key}: skipped:" in err
    last = f"m1/dam_break_2d__runs.jsonl:{st['n_lines']}"
    assert "truncated" in where[last]
    assert "not a regular file" in where["m1/adir.jsonl"]
    assert rs.n_skipped == len(st["bad"]) + 2
    assert not st["stale"].exists() and rs.stale_tmp_removed == 1
    assert "Traceback" not in err


def test_stale_tmp_of_a_live_writer_is_kept(tmp_path):
    shard = tmp_path / "records" / "m" / "c__runs.jsonl"
    append_record(minimal_record("aaa111"), shard)
    tmp = shard.parent / (shard.name + ".live.tmp")
    tmp.write_bytes(b"in progress")
    with open(shard.with_suffix(".jsonl.lock"), "a") as lock:    # a writer at work
        fcntl.flock(lock, fcntl.LOCK_EX)
        rs = read_records(tmp_path, warn=False)
        assert tmp.exists() and rs.stale_tmp_removed == 0
        fcntl.flock(lock, fcntl.LOCK_UN)
    append_record(minimal_record("bbb222"), shard)               # the next writer cleans it
    assert not tmp.exists()
    assert [r["id"] for r in read_records(tmp_path, warn=False).records] == ["aaa111", "bbb222"]


def test_every_written_record_passes_the_schema():
    from emps_bench.harness.store.results import check_record
    assert check_record(_real_record()) is None
    rs = read_records(ROOT / "results", warn=False)
    assert rs.records and rs.n_skipped == 0, rs.skipped[:5]


@pytest.mark.slow
def test_report_survives_a_corrupted_store(tmp_path):
    pytest.importorskip("pandas")
    pytest.importorskip("matplotlib")
    res = tmp_path / "results"
    st = _write_store(res)
    out = tmp_path / "reports"
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0", "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "emps_bench.harness.cli", "report", "--results", str(res),
                        "--out", str(out)], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "Traceback" not in p.stderr
    n_bad = len(st["bad"]) + 2
    for n in range(2, 2 + len(st["bad"])):
        assert f"m1/dam_break_2d__runs.jsonl:{n}: skipped:" in p.stderr
    assert f"{n_bad} bad lines skipped, 1 duplicates counted once" in p.stdout
    md = (out / "README.md").read_text()
    assert f"{n_bad} unreadable or invalid lines skipped" in md
    assert "1 duplicate record ids counted once" in md
