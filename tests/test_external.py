"""External programs (impls/external, PROTOCOL.md): the example C++ program, built here
with the system compiler, is a registry entry that keeps the contract and writes records
carrying its program's hash, its own solver time and the launch wall time; programs that
crash, are killed, hang or write garbage give classified failure records."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from emps_bench import impls
from emps_bench.harness import cli
from emps_bench.harness.case.case import load_case
from emps_bench.harness.run.runner import RunConfig, run_case

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "external"
NAME = "cpp-serial-ext"


@pytest.fixture(scope="module")
def cpp_example(tmp_path_factory):
    """The example's spec file and source in a temporary folder, the program built there."""
    cxx = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if not cxx:
        pytest.skip("no C++ compiler (g++ / c++ / $CXX) on this machine: the example program is not built")
    d = tmp_path_factory.mktemp("external")
    for f in ("emps_serial.cpp", "emps-serial-cpp.toml"):
        shutil.copy(EXAMPLE / f, d / f)
    (d / "build").mkdir()
    subprocess.run([cxx, "-O2", "-std=c++17", "-o", str(d / "build" / "emps_serial"), str(d / "emps_serial.cpp")],
                   check=True, capture_output=True)
    return d / "emps-serial-cpp.toml"


@pytest.fixture
def external(monkeypatch):
    """register(*spec_files): the programs of these spec files in the registry, for one test."""
    def register(*files):
        monkeypatch.setenv("EMPS_EXTERNAL_IMPLS", os.pathsep.join(str(f) for f in files))
        impls.reload_plugins()
    yield register
    monkeypatch.delenv("EMPS_EXTERNAL_IMPLS", raising=False)
    impls.reload_plugins()


def double(folder: Path, name: str, script: str, **spec) -> Path:
    """A misbehaving program: a shell script behind a spec file."""
    (folder / f"{name}.sh").write_text("#!/bin/sh\n" + textwrap.dedent(script))
    extra = "".join(f"{k} = {v}\n" for k, v in spec.items())
    f = folder / f"{name}.toml"
    f.write_text(f'protocol = 1\nname = "{name}"\ncommand = ["sh", "{name}.sh", "{{input}}", "{{output}}"]\n'
                 f'program = "./{name}.sh"\ndims = [2, 3]\n' + extra)
    return f


def test_example_program_keeps_the_contract(cpp_example, external, capsys):
    external(cpp_example)
    assert impls.availability(NAME)[0], impls.availability(NAME)
    assert cli.main(["check", "--contract", NAME]) == 0
    out = capsys.readouterr().out
    assert "contract kept" in out and "FAIL" not in out, out


def test_example_program_record(cpp_example, external):
    external(cpp_example)
    rec = run_case(load_case("dam_break_2d"), RunConfig(impl=NAME, steps=10, warmup_steps=0)).record
    assert rec["status"] == "ok", rec["failure"]
    info = rec["impl"]["info"]
    prog = cpp_example.parent / "build" / "emps_serial"
    assert info["program_sha256"] == hashlib.sha256(prog.read_bytes()).hexdigest()
    assert rec["impl"]["origin"]["spec_file"] == str(cpp_example)
    assert info["protocol"] == 1 and info["launches"] >= 1
    # the solver time is the program's own; the wall time (start-up, I/O) is kept apart
    assert 0 < rec["timings"]["solver_s"]["median"] <= info["wall_s"]
    assert abs(rec["timings"]["solver_s"]["median"] - info["solver_s_reported"]) < 1e-6
    assert rec["tags"]["impl_version"] == impls.origin_fingerprint(NAME)


def test_program_version_follows_the_program(cpp_example, external, tmp_path):
    external(cpp_example)
    before = impls.origin_fingerprint(NAME)
    prog = cpp_example.parent / "build" / "emps_serial"
    saved = prog.read_bytes()
    try:
        prog.write_bytes(saved + b"\0")
        assert impls.origin_fingerprint(NAME) != before
    finally:
        prog.write_bytes(saved)


@pytest.mark.parametrize("name, script, spec, detector, words", [
    ("crashes", "echo 'solver blew up' >&2\nexit 3\n", {}, "exit", ["status 3", "solver blew up"]),
    ("aborts", "kill -ABRT $$\n", {}, "signal", ["SIGABRT"]),
    ("hangs", "sleep 30\n", {"timeout_s": 1}, "timeout", ["timeout_s = 1"]),
    ("garbage", "echo '{not json' > \"$2/result.json\"\n", {}, "malformed-output", ["result.json"]),
    ("no-state", "printf '{\"protocol\": 1, \"steps\": [1], \"solver_s\": 0.1}' > \"$2/result.json\"\n", {},
     "malformed-output", ["pos_1.npy"]),
])
def test_misbehaving_programs_give_classified_failures(tmp_path, external, name, script, spec, detector, words):
    external(double(tmp_path, name, script, **spec))
    assert impls.availability(name)[0], impls.availability(name)
    rec = run_case(load_case("dam_break_2d"), RunConfig(impl=name, steps=1, warmup_steps=0)).record
    assert rec["status"] == "error"
    assert rec["failure"]["detector"] == detector, rec["failure"]
    assert all(w in rec["failure"]["detail"] for w in words), rec["failure"]["detail"]


def test_a_hang_is_a_timeout_through_the_command_line(tmp_path, external):
    """The command line's own path: the run isolated in a child process, exit status 1."""
    spec = double(tmp_path, "hangs", "sleep 30\n", timeout_s=1)
    env = {**os.environ, "EMPS_EXTERNAL_IMPLS": str(spec), "EMPS_IN_PROCESS": "0"}
    p = subprocess.run([sys.executable, "-m", "emps_bench.harness.cli", "run", "dam_break_2d", "--impl", "hangs",
                        "--steps", "2", "--warmup", "0"], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "status error (timeout" in p.stdout, p.stdout


def test_contract_of_a_crashing_program_fails(tmp_path, external, capsys):
    external(double(tmp_path, "crashes", "exit 3\n"))
    assert cli.main(["check", "--contract", "crashes"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "[exit]" in out and "CONTRACT BROKEN" in out, out


@pytest.mark.parametrize("text, why", [
    ('protocol = 2\nname = "p2"\ncommand = ["x", "{input}"]\n', "protocol"),
    ('protocol = 1\nname = "typo"\ncommand = ["x", "{input}"]\ndimz = [2]\n', "unknown key"),
    ('protocol = 1\nname = "noinput"\ncommand = ["x"]\n', "{input}"),
    ('protocol = 1\nname = "missing"\ncommand = ["build/nothing", "{input}"]\nbuild = "make it"\n', "make it"),
])
def test_bad_spec_files_are_listed_with_the_reason(tmp_path, external, capsys, text, why):
    f = tmp_path / "spec.toml"
    f.write_text(text)
    external(f)
    rows = [n for n, s in impls.REGISTRY.items() if (s.origin or {}).get("spec_file") == str(f.resolve())]
    assert len(rows) == 1, rows
    ok, reason, _ = impls.availability(rows[0])
    assert not ok and why in reason, reason
    assert cli.main(["list"]) == 0 and "Traceback" not in capsys.readouterr().err
