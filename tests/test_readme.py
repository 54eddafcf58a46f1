"""The README's generated support matrix matches the registry and the cases."""

from pathlib import Path

from emps_bench.harness.report.matrix import matrix_markdown, readme_block

ROOT = Path(__file__).resolve().parent.parent


def test_support_matrix_is_current():
    assert readme_block(ROOT / "README.md") == matrix_markdown(), \
        "README support matrix is stale: run `emps matrix --update-readme README.md`"


def test_readme_first_lines_are_the_two_commands():
    lines = [ln for ln in (ROOT / "README.md").read_text().splitlines() if ln.strip()]
    assert lines[1].startswith("```")
    assert lines[2].startswith("make bench") and lines[3].startswith("make test")
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci
