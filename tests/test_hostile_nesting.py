"""Deeply nested input is refused with a message, never a RecursionError: a case file, an
override, a record's overrides as the report re-derives its case hash."""

from __future__ import annotations

import json

import pytest

from emps_bench.harness.case.case import CaseError, load_case
from emps_bench.harness.cli import main


@pytest.mark.parametrize("depth", [40, 5000, 100000])
def test_deep_case_file(tmp_path, depth):
    p = tmp_path / "deep.toml"
    p.write_text("schema_version = 1\nx = " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(CaseError, match="nested"):
        load_case(str(p))


def test_deep_inline_tables(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n")
    with pytest.raises(CaseError, match="nested"):
        load_case(str(p))


def test_shallow_case_still_loads():
    assert load_case("dam_break_2d").name == "dam_break_2d"


def test_report_with_a_record_naming_a_deep_case(tmp_path, capsys):
    pytest.importorskip("pandas")
    from conftest import minimal_record
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 20000 + "]" * 20000 + "\n")
    rec = minimal_record("r1")
    rec["case"]["name"] = str(deep)
    rec2 = minimal_record("r2")
    rec2["case"]["overrides"] = {"run.dt": json.loads("[" * 20 + "]" * 20)}
    p = tmp_path / "results" / "records" / "m" / "x__runs.jsonl"
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps(rec) + "\n" + json.dumps(rec2) + "\n")
    rc = main(["report", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "Traceback" not in err and "RecursionError" not in err
