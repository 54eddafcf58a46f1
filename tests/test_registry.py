"""The registry is the only list of implementations: a new entry reaches the benchmark
plans, the report and the support matrix with no other edit, no harness module names an
implementation as a literal, and options are checked against each entry's schema."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from emps_bench import impls
from emps_bench.harness import cli
from emps_bench.impls import ImplSpec

ROOT = Path(__file__).resolve().parent.parent
# package names that happen to equal implementation names (the versions block of a record)
PACKAGE_KEYS = {("machine.py", "python"), ("machine.py", "numba"), ("machine.py", "numba-cuda")}


def test_no_implementation_name_literals_in_harness():
    names = set(impls.REGISTRY)
    found = []
    for f in sorted((ROOT / "harness").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and node.value in names and (f.name, node.value) not in PACKAGE_KEYS):
                found.append(f"{f.name}:{node.lineno} {node.value!r}")
    assert not found, "implementation names hard-coded in harness/: " + ", ".join(found)


def test_no_import_from_impls_subpackages_in_harness():
    bad = []
    for f in sorted((ROOT / "harness").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("impls."):
                if node.module not in ("emps_bench.impls.base", "emps_bench.impls.options"):
                    bad.append(f"{f.name}: from {node.module}")
            if isinstance(node, ast.Import):
                bad += [f"{f.name}: import {a.name}" for a in node.names
                        if a.name.startswith("impls.") and a.name not in ("emps_bench.impls.base", "emps_bench.impls.options")]
    assert not bad, bad


def test_roles_and_twins_are_consistent():
    assert impls.role_of("reference") in impls.REGISTRY
    assert impls.role_of("baseline") in impls.REGISTRY
    for name, spec in impls.REGISTRY.items():
        assert set(spec.roles) <= set(impls.ROLES), name
        if spec.twin is not None:
            assert spec.twin in impls.REGISTRY and spec.twin != name, name
            assert impls.get(spec.twin).device == spec.device, name
        assert ("gpu" in spec.roles) == (spec.device == "gpu"), name
        if spec.phases:
            assert "phase_timing" in spec.options, name
    assert impls.with_role("parallel") and all(impls.get(n).threads for n in impls.with_role("parallel"))


@pytest.fixture
def toy(monkeypatch):
    """A throw-away implementation (the cpp solver under another name), registered last."""
    spec = ImplSpec("toy-impl", "cpp", "a throw-away entry for the registry tests",
                    precisions=("f64",), loader_kwargs={"variant": "cpp"}, phases=True,
                    options=dict(impls.get(impls.role_of("baseline")).options))
    monkeypatch.setitem(impls.REGISTRY, spec.name, spec)
    ok, reason, _ = impls.availability(spec.name)
    if not ok:
        pytest.skip(f"toy-impl (the cpp module) unavailable: {reason}")
    yield spec.name
    impls._AVAIL.pop(spec.name, None)


def test_new_entry_is_planned_reported_and_listed(toy, capsys, tmp_path):
    assert cli.main(["bench", "default", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"dam_break_3d {toy} 1T" in out

    assert cli.main(["matrix"]) == 0
    assert f"`{toy}`" in capsys.readouterr().out

    # a real (short) Table 1 run of the new entry, then the report from records alone
    assert cli.main(["bench", "table1", "--impls", toy, "--steps", "2", "--repeat", "1"]) == 0
    capsys.readouterr()
    out_dir = tmp_path / "rep"
    assert cli.main(["report", "--out", str(out_dir), "--include-quick"]) == 0
    table1 = (out_dir / "table1.csv").read_text()
    assert toy in table1
    readme = (out_dir / "README.md").read_text()
    assert f"| {toy} | 1 | f64 |" in readme


@pytest.mark.parametrize("extra, msg", [
    ({"no_such_option": 1}, "does not take it"),
    ({"cells_per_re": 9}, "allowed: an integer in [1, 4]"),
    ({"cells_per_re": 1.5}, "allowed: an integer in [1, 4]"),
    ({"schedule": "sometimes"}, "allowed: a string matching"),
    ({"phase_timing": "maybe"}, "allowed: true or false"),
])
def test_bad_option_refused_before_the_run(extra, msg):
    from emps_bench.harness.case.case import load_case
    from emps_bench.harness.run.runner import RunConfig, RunError, run_case
    with pytest.raises(RunError, match="option '") as ei:
        run_case(load_case("dam_break_2d"), RunConfig(impl=impls.role_of("baseline"), steps=1,
                                                      extra=extra, record=False))
    assert msg in str(ei.value)


def test_every_option_schema_accepts_its_own_kind():
    for name, spec in impls.REGISTRY.items():
        for key, opt in spec.options.items():
            sample = {"bool": True, "int": opt.min, "float": opt.max,
                      "choice": opt.choices[0] if opt.choices else None,
                      "str": "static"}[opt.kind]
            if opt.kind == "str" and key != "schedule":
                continue
            assert spec.check_options({key: sample}) == {key: sample}, (name, key)
