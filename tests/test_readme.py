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


def test_make_test_runs_every_test():
    """CI's `make test` selects nothing away (the slow-marked tests included) and keeps -ra:
    only the number of processes differs from a plain `python -m pytest`."""
    import tomllib
    mk = (ROOT / "Makefile").read_text()
    recipe = mk.split("\ntest: setup\n", 1)[1].split("\n", 1)[0].replace("-m pytest", "")
    par = mk.split("\nPYTEST_PAR :=", 1)[1].split("\n", 1)[0]
    for flag in (" -m ", " -k ", "--deselect", "--ignore", "-x"):
        assert flag not in f" {recipe} " and flag not in f" {par} ", flag
    assert "$(PYTEST_PAR)" in recipe and "--dist loadgroup" in par
    opts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert "-ra" in opts["addopts"].split() and " -m " not in f" {opts['addopts']} "
