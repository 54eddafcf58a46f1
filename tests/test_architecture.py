"""The layout is the architecture: `harness/` is a stack of subpackages, each importing only
those below it (or itself), with no import circle and no private name crossing a module; no
module outgrows one job (Python 500 lines, native 700). The import graph counts
function-level imports too, so no arrow hides from this test."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "harness"
# bottom to top; a module may import its own layer and the layers below it
LAYERS = ["core", "case", "store", "run", "plan", "studies", "report", "cli"]
PY_MAX, NATIVE_MAX = 500, 700
NATIVE_EXT = (".cpp", ".hpp", ".h", ".cu", ".cuh")


def _modules() -> dict:
    out = {}
    for f in sorted(HARNESS.rglob("*.py")):
        parts = f.relative_to(ROOT).with_suffix("").parts
        pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if pkg else parts)] = (f, pkg)
    return out


MODULES = _modules()


def _target(mod: str, pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.split(".") if pkg else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph() -> tuple[dict, list]:
    """module -> the harness modules it imports (anywhere in the file); and every
    (module, source, name) that imports a private name from another module."""
    graph, private = {}, []
    for mod, (f, pkg) in MODULES.items():
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                src = _target(mod, pkg, node)
                if not (src == "harness" or src.startswith("harness.")):
                    continue
                for a in node.names:
                    full = f"{src}.{a.name}"
                    if full in MODULES:
                        deps.add(full)
                    else:
                        deps.add(src)
                        if a.name.startswith("_") and src != mod:
                            private.append((mod, src, a.name))
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("harness.")}
        graph[mod] = deps - {mod}
    return graph, private


def layer(mod: str) -> int:
    parts = mod.split(".")
    if len(parts) == 1:
        return -1                       # the harness package itself
    return LAYERS.index(parts[1])


def test_every_module_has_a_layer():
    for mod in MODULES:
        parts = mod.split(".")
        assert len(parts) == 1 or parts[1] in LAYERS, f"{mod}: not in a layer of {LAYERS}"


def test_no_upward_import():
    graph, _ = import_graph()
    up = [(m, d) for m, ds in graph.items() for d in ds
          if d in MODULES and layer(d) > layer(m)]
    assert not up, "upward imports (layers " + " < ".join(LAYERS) + "): " + ", ".join(f"{m} -> {d}" for m, d in up)


def test_no_import_circle():
    graph, _ = import_graph()
    state: dict = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if d not in MODULES:
                continue
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(MODULES):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_private_name_crosses_a_module():
    _, private = import_graph()
    assert not private, ", ".join(f"{m} imports {s}.{n}" for m, s, n in private)


def _sized(paths, limit):
    return [f"{p.relative_to(ROOT)} ({n} lines)" for p in paths
            if (n := len(p.read_text().splitlines())) > limit]


def test_python_modules_do_one_job():
    files = [p for d in ("harness", "impls", "tools") for p in (ROOT / d).rglob("*.py")]
    assert not _sized(files, PY_MAX), f"over {PY_MAX} lines: {_sized(files, PY_MAX)}"


def test_native_files_do_one_job():
    files = [p for p in (ROOT / "impls").rglob("*") if p.suffix in NATIVE_EXT]
    assert files
    assert not _sized(files, NATIVE_MAX), f"over {NATIVE_MAX} lines: {_sized(files, NATIVE_MAX)}"


@pytest.mark.parametrize("bad, expect", [
    ("from emps_bench.harness.report import report\n", "upward"),
    ("from emps_bench.harness.store.results import _validator\n", "private"),
])
def test_the_checks_can_fail(tmp_path, monkeypatch, bad, expect):
    """A planted upward import and a planted private import are found."""
    f = HARNESS / "core" / "__init__.py"
    text = f.read_text()
    monkeypatch.setitem(MODULES, "emps_bench.harness.core.planted", (tmp_path / "planted.py", False))
    (tmp_path / "planted.py").write_text(bad)
    graph, private = import_graph()
    if expect == "upward":
        assert any(layer(d) > layer("emps_bench.harness.core.planted") for d in graph["emps_bench.harness.core.planted"])
    else:
        assert ("emps_bench.harness.core.planted", "emps_bench.harness.store.results", "_validator") in private
    assert f.read_text() == text


def test_every_report_section_and_command_is_listed():
    """A report section is one module of harness/report/sections/ in its SECTIONS list (each
    with its own place); a subcommand module (a top-level add_parser) is in cli's COMMANDS."""
    import pkgutil

    from emps_bench.harness import cli
    from emps_bench.harness.report import sections
    mods = {m.name for m in pkgutil.iter_modules(sections.__path__)}
    assert {s.__module__.rsplit(".", 1)[1] for s in sections.SECTIONS} == mods
    orders = [s.order for s in sections.SECTIONS]
    assert len(set(orders)) == len(orders), orders
    declares = {mod for mod, (f, _) in MODULES.items() if mod != "emps_bench.harness.cli" and any(
        isinstance(n, ast.FunctionDef) and n.name == "add_parser" for n in ast.parse(f.read_text()).body)}
    assert declares == {m.__name__ for m in cli.COMMANDS}
