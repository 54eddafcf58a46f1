"""A user's case enters by its file: found by name on $EMPS_CASE_PATH (its records then current,
not stale), and its side-by-side records make a table of their own in the report."""

import shutil
from pathlib import Path

import pytest

from emps_bench.harness.case.case import CaseError, find_case_file, load_case
from emps_bench.harness.core.paths import repo_root

EXAMPLE = repo_root() / "examples" / "user_case" / "dam_break_3d_dt0005.toml"


def test_case_path_finds_a_users_case_by_name(tmp_path, monkeypatch):
    text = EXAMPLE.read_text().replace('name = "dam_break_3d_dt0005"', 'name = "my_tank_dt"')
    (tmp_path / "my_tank_dt.toml").write_text(text)
    with pytest.raises(CaseError, match="unknown case 'my_tank_dt'"):
        find_case_file("my_tank_dt")
    monkeypatch.setenv("EMPS_CASE_PATH", f"{tmp_path / 'missing'}:{tmp_path}")
    assert find_case_file("my_tank_dt") == tmp_path / "my_tank_dt.toml"
    by_name, by_path = load_case("my_tank_dt"), load_case(str(tmp_path / "my_tank_dt.toml"))
    assert by_name.hash == by_path.hash and by_name.dt == 5e-4
    # a built-in name is never shadowed by a user folder
    (tmp_path / "dam_break_3d.toml").write_text(text)
    assert find_case_file("dam_break_3d").parent.name == "cases"


def test_example_user_case_records_make_their_own_side_by_side_table(tmp_path):
    # the shard's live part and its archive (.jsonl.gz), whichever the checkout holds
    src = sorted(p for p in (repo_root() / "results" / "records").glob(
        "*/*/dam_break_3d_dt0005__table1.jsonl*") if p.name.endswith((".jsonl", ".jsonl.gz")))
    if not src:
        pytest.fail("no published dam_break_3d_dt0005 side-by-side records to read")
    dst = tmp_path / "results" / "records" / src[0].parent.parent.name / src[0].parent.name
    dst.mkdir(parents=True)
    for f in src:
        if f.parent == src[0].parent:
            shutil.copy(f, dst / f.name)
    from emps_bench.harness.report.context import Context
    from emps_bench.harness.report.sections.comparison import Comparison
    ctx = Context(tmp_path / "results", tmp_path / "reports")
    assert not ctx.stale, "the example case's records read as stale"
    (tmp_path / "reports").mkdir()
    md = "\n".join(Comparison().build(ctx).markdown)
    assert "### dam_break_3d_dt0005 (side by side)" in md
    assert "cpp-classic / cpp:" in md
    assert "2100/2100" in md
    assert Path(tmp_path / "reports" / "comparison.csv").is_file()
