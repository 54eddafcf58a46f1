"""The record schema states what the code relies on (types, finite timings, bounded sizes,
dates not after now); the one reader enforces it per line: a bad line is skipped with
file:line, never a traceback in `emps report` / `emps bench`, never a winner of the reuse."""

from __future__ import annotations

import json

import pytest
from conftest import minimal_record

from emps_bench.harness.store.results import check_record, read_records

BAD = {
    "impl_version-list": lambda r: r.setdefault("tags", {}).update(impl_version=["a"]),
    "phases-string": lambda r: r["timings"].update(phases_s="slow"),
    "gpus-empty-object": lambda r: r["machine"].update(gpus=[{}]),
    "timing-nan": lambda r: r["timings"].update(per_step_s={"median": float("nan")}),
    "timing-inf": lambda r: r["timings"].update(solver_s={"median": float("inf")}),
    "date-future": lambda r: r.update(date="2999-01-01T00:00:00+00:00"),
    "date-garbage": lambda r: r.update(date="yesterday"),
    "steps-huge": lambda r: r.update(steps=10 ** 30),
    "case-name-path": lambda r: r["case"].update(name="../../etc/x"),
    "deep-extra": lambda r: r["impl"].update(extra=json.loads("[" * 60 + "]" * 60)),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_schema_refuses(name):
    rec = minimal_record("r1")
    BAD[name](rec)
    assert check_record(rec), name


def _shard(tmp_path, lines: list[str]):
    p = tmp_path / "results" / "records" / "m" / "x__runs.jsonl"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(lines) + "\n")
    return tmp_path / "results"


def test_each_bad_line_skipped_with_file_line(tmp_path):
    lines = [json.dumps(minimal_record("good"))]
    for i, name in enumerate(sorted(BAD)):
        rec = minimal_record(f"b{i}")
        BAD[name](rec)
        lines.append(json.dumps(rec, allow_nan=True))
    lines.append('{"record_version": 1, "steps": ' + "9" * 5000 + "}")     # 5000 digits
    rs = read_records(_shard(tmp_path, lines), warn=False)
    assert [r["id"] for r in rs.records] == ["good"]
    assert len(rs.skipped) == len(BAD) + 1
    assert rs.skipped[-1][0] == f"m/x__runs.jsonl:{len(lines)}"


def test_report_survives_type_confusion_and_bad_availability(tmp_path, capsys):
    pytest.importorskip("pandas")
    from emps_bench.harness.cli import main
    rec = minimal_record("ok1")
    bad = minimal_record("bad1")
    bad.setdefault("tags", {})["impl_version"] = ["x"]
    res = _shard(tmp_path, [json.dumps(rec), json.dumps(bad), '{"steps": ' + "7" * 5000 + "}"])
    av = res / "availability" / "m"
    av.mkdir(parents=True)
    (av / "aaaaaaaaaaaa.json").write_text("[1, 2]")
    (av / "bbbbbbbbbbbb.json").write_text('{"machine": {"machine_id": "m"}, "impls": {"cpp": 5}}')
    rc = main(["report", "--results", str(res), "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "Traceback" not in err
    assert "x__runs.jsonl:2: skipped" in err and "x__runs.jsonl:3: skipped" in err
    assert "aaaaaaaaaaaa.json: skipped" in err and "bbbbbbbbbbbb.json: skipped" in err


def test_bench_rewrites_a_malformed_availability_file(tmp_path, capsys):
    from emps_bench.harness.plan.bench import write_availability
    from emps_bench.harness.store import machine
    m = machine.machine_info()
    p = tmp_path / "availability" / m["machine_slug"] / f"{m['host_id']}.json"
    p.parent.mkdir(parents=True)
    p.write_text('["not", "an", "object"]')
    write_availability({"cpp": {"ok": True, "reason": None}}, tmp_path)
    assert json.loads(p.read_text())["impls"]["cpp"]["ok"] is True
