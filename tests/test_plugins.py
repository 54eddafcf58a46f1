"""Implementations from installed distributions (entry-point group emps_bench.implementations):
the example plugin (examples/plugin) is a registry entry like a built-in (listed, planned,
in the matrix, keeps the contract, its records name its distribution); one whose import fails,
one whose spec is invalid and names that clash are listed refused, with the reason."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from plugin_site import installed, make_dist

from emps_bench import impls
from emps_bench.harness import cli
from emps_bench.harness.case.case import load_case
from emps_bench.harness.run import contract
from emps_bench.harness.run.runner import RunConfig, run_case
from emps_bench.harness.store import machine
from emps_bench.harness.store.keys import impl_version

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "plugin" / "emps_numpy_plugin"


@pytest.fixture
def example_plugin(tmp_path):
    site = make_dist(tmp_path / "site", "emps-numpy-plugin", "0.1.0",
                     {"numpy-vec": "emps_numpy_plugin:implementations"}, {"emps_numpy_plugin": EXAMPLE})
    with installed(site, modules=("emps_numpy_plugin",)):
        yield "numpy-vec"


def _spec_module(body: str) -> str:
    return "from emps_bench.impls import ImplSpec\n" + body


def test_example_plugin_is_a_registry_entry(example_plugin, capsys):
    name = example_plugin
    spec = impls.get(name)
    assert spec.origin["distribution"] == "emps-numpy-plugin" and spec.origin["version"] == "0.1.0"
    assert impls.availability(name)[0], impls.availability(name)
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert any(line.startswith(name) and "available" in line and "emps-numpy-plugin 0.1.0" in line
               for line in out.splitlines()), out
    assert cli.main(["matrix"]) == 0 and f"`{name}`" in capsys.readouterr().out
    assert cli.main(["bench", "default", "--dry-run"]) == 0
    assert f"dam_break_3d {name} 1T" in capsys.readouterr().out
    assert "emps-numpy-plugin" in machine.versions()


def test_example_plugin_keeps_the_contract(example_plugin, capsys):
    assert cli.main(["check", "--contract", example_plugin]) == 0
    out = capsys.readouterr().out
    assert "contract kept" in out and "FAIL" not in out, out


def test_plugin_records_name_the_distribution(example_plugin):
    res = run_case(load_case("dam_break_2d"), RunConfig(impl=example_plugin, steps=3, record=True))
    rec = res.record
    assert rec["status"] == "ok"
    assert rec["impl"]["origin"]["distribution"] == "emps-numpy-plugin"
    assert rec["impl"]["origin"]["version"] == "0.1.0"
    assert rec["tags"]["impl_version"] == impl_version(example_plugin) == impls.origin_fingerprint(example_plugin)
    stored = [json.loads(line) for line in Path(res.path).read_text().splitlines()]
    assert stored[-1]["impl"]["origin"] == rec["impl"]["origin"]


def test_plugin_version_follows_its_files(tmp_path):
    versions = []
    for i, text in enumerate(("A = 1\n", "A = 2\n")):
        site = make_dist(tmp_path / f"s{i}", "emps-versioned", "1.0", {"versioned": "versioned_plugin:SPEC"},
                         {"versioned_plugin/__init__.py": _spec_module(
                             'SPEC = ImplSpec("versioned", "plugin", "d", module="versioned_plugin")\n' + text)})
        with installed(site, modules=("versioned_plugin",)):
            versions.append(impl_version("versioned"))
    assert versions[0] != versions[1]


def test_plugin_whose_import_fails_is_listed_with_the_reason(tmp_path, capsys):
    site = make_dist(tmp_path / "site", "emps-broken", "0.3", {"broken": "broken_plugin:implementations"},
                     {"broken_plugin/__init__.py": "raise ImportError('needs libfoo')\n"})
    with installed(site, modules=("broken_plugin",)):
        ok, reason, _ = impls.availability("broken")
        assert not ok and "emps-broken 0.3" in reason and "needs libfoo" in reason and "\n" not in reason
        assert cli.main(["list"]) == 0
        out = capsys.readouterr()
        assert "Traceback" not in out.out + out.err
        assert any(line.startswith("broken ") and "unavailable" in line and "needs libfoo" in line
                   for line in out.out.splitlines()), out.out
        assert cli.main(["check", "--contract", "broken"]) == 2


@pytest.mark.parametrize("body, why", [
    ('def implementations():\n    return 42\n', "not an ImplSpec"),
    ('SPEC = ImplSpec("bad-roles", "plugin", "d", module="m", roles=("reference",))\n', "roles"),
    ('SPEC = ImplSpec("bad-dims", "plugin", "d", module="m", dims=(4,))\n', "dims"),
    ('SPEC = ImplSpec("Bad Name!", "plugin", "d", module="m")\n', "invalid name"),
    ('SPEC = ImplSpec("no-module", "plugin", "d")\n', "loader module"),
])
def test_invalid_spec_is_listed_refused(tmp_path, body, why):
    attr = "implementations" if "def " in body else "SPEC"
    site = make_dist(tmp_path / "site", "emps-invalid", "1.0", {"invalid": f"invalid_plugin:{attr}"},
                     {"invalid_plugin/__init__.py": _spec_module(body)})
    with installed(site, modules=("invalid_plugin",)):
        rows = [n for n, s in impls.REGISTRY.items() if (s.origin or {}).get("distribution") == "emps-invalid"]
        assert len(rows) == 1, rows
        ok, reason, _ = impls.availability(rows[0])
        assert not ok and why in reason, reason


def test_name_clashes_are_refused_with_both_origins(tmp_path, capsys):
    builtin = impls.role_of("baseline")
    clash = make_dist(tmp_path / "a", "emps-clash-a", "1.0", {"x": "clash_a:SPECS"}, {"clash_a/__init__.py": _spec_module(
        f'SPECS = [ImplSpec("{builtin}", "plugin", "d", module="clash_a"),\n'
        '         ImplSpec("shared-name", "plugin", "d", module="clash_a")]\n')})
    other = make_dist(tmp_path / "b", "emps-clash-b", "2.0", {"y": "clash_b:SPEC"}, {"clash_b/__init__.py": _spec_module(
        'SPEC = ImplSpec("shared-name", "plugin", "d", module="clash_b")\n')})
    with installed(clash, other, modules=("clash_a", "clash_b")):
        assert impls.get(builtin).origin is None                 # the built-in keeps its name
        ok, reason, _ = impls.availability(f"{builtin}@emps-clash-a")
        assert not ok and "emps-bench (built in)" in reason and "emps-clash-a 1.0" in reason
        assert "shared-name" not in impls.REGISTRY               # neither of two plugins wins
        for key, mine, theirs in (("shared-name@emps-clash-a", "emps-clash-a", "emps-clash-b"),
                                  ("shared-name@emps-clash-b", "emps-clash-b", "emps-clash-a")):
            ok, reason, _ = impls.availability(key)
            assert not ok and "name clash" in reason and mine in reason and theirs in reason, reason
        assert cli.main(["list"]) == 0
        out = capsys.readouterr().out
        for key in (builtin, f"{builtin}@emps-clash-a", "shared-name@emps-clash-a", "shared-name@emps-clash-b"):
            assert any(line.split()[0] == key for line in out.splitlines()), (key, out)


def test_refused_rows_take_no_role():
    """Refused rows never enter the plans as candidates of a role or a study."""
    for name, spec in impls.REGISTRY.items():
        if spec.error:
            assert not spec.roles and not spec.studies, name


def test_built_ins_are_declared_in_one_place():
    """The versions a record carries and `make check`'s list come from the registry."""
    v = machine.versions()
    for pkg in impls.packages():
        if pkg in ("numba", "taichi", "pybind11"):
            try:
                from importlib import metadata
                metadata.version(pkg)
            except Exception:
                continue
            assert pkg in v, pkg
    makefile = (ROOT / "Makefile").read_text()
    check_line = next(line for line in makefile.splitlines() if "$(EMPS) check " in line)
    assert not any(f"{n}," in check_line or f",{n}" in check_line for n in impls.REGISTRY), check_line
    import tomllib
    with open(ROOT / "pyproject.toml", "rb") as f:
        py = tomllib.load(f)
    reqs = py["build-system"]["requires"] + [r for v in py["project"]["optional-dependencies"].values() for r in v]
    declared = {re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0].lower() for r in reqs}
    for name, spec in impls.REGISTRY.items():
        if not spec.origin:
            missing = [p for p in spec.packages if p.lower() not in declared]
            assert not missing, f"{name}: packages {missing} are in no pyproject.toml extra"
    cpu = impls.select("cpu")
    assert cpu[0] == impls.role_of("reference")
    assert set(cpu) == {n for n, s in impls.REGISTRY.items() if s.device == "cpu" and not s.error}
    assert impls.select("a,b".replace("a", cpu[0]).replace("b", cpu[1])) == cpu[:2]


def test_contract_table_reports_a_failure(monkeypatch):
    """run_contract turns a broken implementation into FAIL rows, never an exception."""
    from emps_bench.impls import ImplSpec
    spec = ImplSpec("bad-physics", "python", "the reference with gravity doubled",
                    module="emps_bench.impls.python")
    import emps_bench.impls.python as py

    class Heavy(py.load()):
        def __init__(self, params, options):
            import dataclasses
            super().__init__(dataclasses.replace(params, g=tuple(2 * x for x in params.g)), options)
    monkeypatch.setitem(impls.REGISTRY, spec.name, spec)
    monkeypatch.setitem(impls._AVAIL, spec.name, (True, None, Heavy))
    out = contract.run_contract(spec.name, only=("precisions", "availability"))
    assert [o.status for o in out] == ["fail", "pass"], out
    assert "1e-12" in out[0].detail
    assert "CONTRACT BROKEN" in contract.table(spec.name, out)
