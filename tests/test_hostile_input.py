"""Hostile input through the real command line, in a subprocess each: every row must end in
a clean error (exit 2, the field named, no traceback, no record, no file outside its folder);
the crash rows must end in an `error` record naming the signal. A seeded fuzz over case
fields asserts "clean error or clean run" for a few hundred random cases.

The table's tally (tried / clean errors / tracebacks / crashes / records lost) is printed
at the end of test_table_tally (pytest -s shows it)."""

from __future__ import annotations

import concurrent.futures
import json
import math
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

# one worker runs the module: the table_results fixture (every row, two subprocesses at a
# time) once
pytestmark = pytest.mark.xdist_group("hostile_input")

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent

R2 = ["run", "dam_break_2d", "--impl", "cpp", "--steps", "1"]
M3 = ["run", "marin_obstacle_3d", "--impl", "cpp", "--steps", "1"]
SW = ["sweep", "dam_break_2d", "--impl", "cpp", "--steps", "1"]
BENCH1 = ["bench", "default", "--profile", "quick", "--impls", "cpp", "--threads", "1",
          "--case", "dam_break_2d", "--steps", "1"]


def S(*kv):
    out = []
    for x in kv:
        out += ["--set", x]
    return out


# the column thrown upwards out of an open domain ending at its top (every fluid particle gone)
DESTROYED = S("physics.gravity=[0.0,1000.0]", "geometry.domain.pad_max=[3.0,0.0]",
              "geometry.domain.max=[1.0,0.5]")


# (id, argv, text the error must contain, extra environment)
TABLE = [
    # --- non-finite and extreme numbers in case fields
    ("domain-min-nan", R2 + S("geometry.domain.min=[nan,nan]"), "geometry.domain.min", None),
    ("domain-max-1e12", R2 + S("geometry.domain.max=[1e12,1e12]"), "geometry.domain.max", None),
    ("domain-max-inf", R2 + S("geometry.domain.max=[inf,inf]"), "geometry.domain.max", None),
    ("domain-min-neginf", R2 + S("geometry.domain.min=[-inf,0.0]"), "geometry.domain.min", None),
    ("domain-max-memory", R2 + S("geometry.domain.max=[10000.0,10000.0]"), "geometry.domain", None),
    ("pad-max-1e7", R2 + S("geometry.domain.pad_max=[3.0,1e7]"), "geometry.domain.pad_max", None),
    ("pad-min-nan", R2 + S("geometry.domain.pad_min=[nan,3.0]"), "geometry.domain.pad_min", None),
    ("pad-negative", R2 + S("geometry.domain.pad_min=[-5.0,3.0]"), "geometry.domain.pad_min", None),
    ("end-time-inf", R2 + S("run.end_time=inf"), "run.end_time", None),
    ("end-time-nan", R2 + S("run.end_time=nan"), "run.end_time", None),
    ("end-time-huge", R2 + S("run.end_time=1e300"), "run.end_time", None),
    ("steps-overflow", R2 + S("run.end_time=1e6", "run.dt=1e-9"), "run.end_time", None),
    ("spacing-denormal", R2 + S("geometry.spacing=5e-324"), "geometry.spacing", None),
    ("spacing-nan", R2 + S("geometry.spacing=nan"), "geometry.spacing", None),
    ("spacing-inf", R2 + S("geometry.spacing=inf"), "geometry.spacing", None),
    ("spacing-memory", R2 + S("geometry.spacing=6e-5"), "geometry.spacing", None),
    ("spacing-bool", R2 + S("geometry.spacing=true"), "geometry.spacing", None),
    ("dt-denormal", R2 + S("run.dt=1e-320"), "run.dt", None),
    ("dt-nan", R2 + S("run.dt=nan"), "run.dt", None),
    ("dt-inf", R2 + S("run.dt=inf"), "run.dt", None),
    ("dt-string", R2 + S("run.dt='fast'"), "run.dt", None),
    ("c-1e308", R2 + S("physics.sound_speed=1e308"), "physics.sound_speed", None),
    ("c-nan", R2 + S("physics.sound_speed=nan"), "physics.sound_speed", None),
    ("c-neginf", R2 + S("physics.sound_speed=-inf"), "physics.sound_speed", None),
    ("gravity-nan", R2 + S("physics.gravity=[nan,nan]"), "physics.gravity", None),
    ("gravity-1e300", R2 + S("physics.gravity=[0.0,1e300]"), "physics.gravity", None),
    ("gravity-strings", R2 + S("physics.gravity=['a','b']"), "physics.gravity", None),
    ("rho-nan", R2 + S("physics.fluid_density=nan"), "physics.fluid_density", None),
    ("rho-wall-inf", R2 + S("physics.wall_density=inf"), "physics.wall_density", None),
    ("rho-zero", R2 + S("physics.fluid_density=0"), "physics.fluid_density", None),
    ("nu-nan", R2 + S("physics.kinematic_viscosity=nan"), "physics.kinematic_viscosity", None),
    ("nu-negative", R2 + S("physics.kinematic_viscosity=-1e-6"), "physics.kinematic_viscosity", None),
    ("re-nan", R2 + S("physics.influence_radius=nan"), "physics.influence_radius", None),
    ("re-100", R2 + S("physics.influence_radius=100"), "physics.influence_radius", None),
    ("e-nan", R2 + S("physics.restitution=nan"), "physics.restitution", None),
    ("rlim-inf", R2 + S("physics.collision_distance=inf"), "physics.collision_distance", None),
    ("dim-nan", R2 + S("physics.dimension=nan"), "physics.dimension", None),
    ("dim-2.5", R2 + S("physics.dimension=2.5"), "physics.dimension", None),
    ("dim-4", R2 + S("physics.dimension=4"), "physics.dimension", None),
    ("version-nan", R2 + S("schema_version=nan"), "schema_version", None),
    ("detector-speed-nan", R2 + S("run.stability.max_speed_over_c=nan"),
     "run.stability.max_speed_over_c", None),
    ("detector-ke-nan", R2 + S("run.stability.ke_growth_factor=nan"),
     "run.stability.ke_growth_factor", None),
    ("detector-ghost-nan", R2 + S("run.stability.max_ghost_fraction=nan"),
     "run.stability.max_ghost_fraction", None),
    ("detector-leak-inf", R2 + S("run.stability.early_leak_time=inf"),
     "run.stability.early_leak_time", None),
    ("check-every-0", R2 + S("run.stability.check_every=0"), "run.stability.check_every", None),
    ("check-every-1e300", R2 + S("run.stability.check_every=1e300"), "run.stability.check_every", None),
    ("output-every-0", R2 + S("run.output_every=0"), "run.output_every", None),
    ("output-every-2.5", R2 + S("run.output_every=2.5"), "run.output_every", None),
    ("tank-nan", R2 + S("geometry.tank_inner=[nan]"), "geometry.tank_inner", None),
    ("tank-1e300", R2 + S("geometry.tank_inner=[1e300]"), "geometry.tank_inner", None),
    ("wall-top-inf", R2 + S("geometry.wall_top=inf"), "geometry.wall_top", None),
    ("wall-layers-1000", R2 + S("geometry.wall_layers=1000"), "geometry.wall_layers", None),
    ("fluid-max-nan", R2 + S("geometry.fluid.0.max=[nan,0.5]"), "geometry.fluid.0.max", None),
    ("fluid-outside", R2 + S("geometry.fluid.0.max=[1.5,0.5]"), "outside the tank", None),
    ("fluid-min-gt-max", R2 + S("geometry.fluid.0.min=[0.3,0.0]"), "geometry.fluid.0.min", None),
    ("obstacle-min-gt-max", M3 + S("geometry.obstacles.0.min=[0.9,0.295,0.0]"),
     "geometry.obstacles.0.min", None),
    ("obstacle-outside", M3 + S("geometry.obstacles.0.max=[0.8245,0.698,50.0]"),
     "geometry.obstacles.0", None),
    ("obstacle-nan", M3 + S("geometry.obstacles.0.min=[nan,0.295,0.0]"),
     "geometry.obstacles.0.min", None),
    # --- strings in case fields
    ("name-newline", R2 + S('case.name="abc\\n"'), "case.name", None),
    ("name-300", R2 + S('case.name="' + "x" * 300 + '"'), "case.name", None),
    ("name-traversal", R2 + S('case.name="../../x"'), "case.name", None),
    ("name-empty", R2 + S('case.name=""'), "case.name", None),
    ("block-name-traversal", R2 + S('geometry.fluid.0.name="../col"'), "geometry.fluid.0.name", None),
    ("front-block-newline", R2 + S('observables.front.fluid_block="column\\n"'),
     "observables.front.fluid_block", None),
    ("description-huge", R2 + S('case.description="' + "d" * 5000 + '"'), "case.description", None),
    ("precision-f16", R2 + S("run.precision='f16'"), "run.precision", None),
    ("top-lid", R2 + S("geometry.top='lid'"), "geometry.top", None),
    ("unknown-key", R2 + S("physics.colour=1"), "colour", None),
    ("set-no-equals", R2 + S("nonsense"), "--set", None),
    ("set-no-field", R2 + S("=1"), "--set", None),
    ("set-bad-index", R2 + S("geometry.fluid.9.max=[1,1]"), "geometry.fluid.9", None),
    ("set-not-section", R2 + S("run.dt.x=1"), "run.dt", None),
    ("set-section-number", R2 + S("case=5"), "case", None),
    ("set-deep-nesting", R2 + S("run.dt=" + "[" * 2000 + "]" * 2000), "run.dt", None),
    # --- command-line numbers
    ("steps-1e10", R2[:-2] + ["--steps", "1e10"], "--steps", None),
    ("steps-10000000000", R2[:-2] + ["--steps", "10000000000"], "--steps", None),
    ("steps-negative", R2[:-2] + ["--steps", "-1"], "--steps", None),
    ("steps-nan", R2[:-2] + ["--steps", "nan"], "--steps", None),
    ("threads-10000", ["run", "dam_break_2d", "--impl", "openmp", "--steps", "1", "--threads", "10000"],
     "--threads", None),
    ("threads-0", ["run", "dam_break_2d", "--impl", "openmp", "--steps", "1", "--threads", "0"],
     "--threads", None),
    ("threads-single", R2 + ["--threads", "2"], "--threads", None),
    ("warmup-negative", R2 + ["--warmup", "-5"], "--warmup", None),
    ("repeat-0", R2 + ["--repeat", "0"], "--repeat", None),
    ("repeat-float", R2 + ["--repeat", "1e9"], "--repeat", None),
    ("check-steps-nan", ["check", "dam_break_2d", "--impls", "python,cpp", "--steps", "nan"],
     "--steps", None),
    ("check-threads-10000", ["check", "dam_break_2d", "--impls", "python,cpp", "--threads", "10000"],
     "--threads", None),
    ("check-memory", ["check", "dam_break_2d", "--impls", "python,cpp", "--set",
                      "geometry.domain.max=[10000.0,10000.0]"], "geometry.domain", None),
    ("info-nan", ["info", "dam_break_2d", "--set", "run.dt=nan"], "run.dt", None),
    ("info-memory", ["info", "dam_break_2d", "--set", "geometry.spacing=6e-5"], "geometry.spacing", None),
    ("sweep-threads-10000", SW + ["--vary", "run.dt=1e-4", "--threads", "10000"], "--threads", None),
    ("sweep-threshold-nan", SW + ["--vary", "run.dt=1e-4", "--threshold", "nan"], "--threshold", None),
    ("sweep-vary-threads", SW + ["--vary", "threads=10000"], "--threads", None),
    ("sweep-vary-dt-nan", SW + ["--vary", "run.dt=nan"], "run.dt", None),
    ("sweep-vary-c-inf", SW + ["--vary", "physics.sound_speed=22,inf"], "physics.sound_speed", None),
    ("stability-dt-text", ["stability-map", "dam_break_2d", "--impl", "cpp", "--dt", "abc"], "--dt", None),
    ("still-tank-inf", ["still-tank", "still_tank_2d", "--impl", "cpp", "--end-time", "inf"],
     "--end-time", None),
    ("bench-threads", ["bench", "default", "--threads", "10000", "--dry-run"], "--threads", None),
    ("bench-steps", ["bench", "default", "--steps", "-3", "--dry-run"], "--steps", None),
    # --- names that become paths
    ("sweep-name-traversal", SW + ["--vary", "run.dt=1e-4", "--name", "../../x"], "--name", None),
    ("sweep-name-newline", SW + ["--vary", "run.dt=1e-4", "--name", "x\n"], "--name", None),
    ("sweep-name-300", SW + ["--vary", "run.dt=1e-4", "--name", "n" * 300], "--name", None),
    ("sweep-name-absolute", SW + ["--vary", "run.dt=1e-4", "--name", "/tmp/x"], "--name", None),
    ("impl-traversal", ["run", "dam_break_2d", "--impl", "cpp/../../x", "--steps", "1"], "--impl", None),
    ("impl-snapshots", ["run", "dam_break_2d", "--impl", "../x", "--steps", "1", "--snapshots",
                        "every=1"], "--impl", None),
    ("validate-impl", ["validate", "dam_break_2d", "--impl", "../../x", "--steps", "1"], "--impl", None),
    ("check-impl", ["check", "dam_break_2d", "--impls", "python,../x"], "--impl", None),
    ("sweep-vary-impl", SW + ["--vary", "impl=../../x"], "--impl", None),
    ("unknown-case", ["info", "no_such_case"], "no_such_case", None),
    ("case-file-garbage", ["run", "{tmp}/garbage.toml", "--impl", "cpp"], "not UTF-8", None),
    ("case-file-not-toml", ["run", "{tmp}/broken.toml", "--impl", "cpp"], "not valid TOML", None),
    # --- where the record goes
    ("results-under-a-file", R2, "results folder", {"EMPS_RESULTS_DIR": "{tmp}/afile/results"}),
    ("results-in-proc", R2, "results folder", {"EMPS_RESULTS_DIR": "/proc/emps-results"}),
    ("results-dev-full", R2, "results folder", {"EMPS_RESULTS_DIR": "/dev/full/results"}),
    ("memory-limit-text", R2, "EMPS_MEMORY_LIMIT", {"EMPS_MEMORY_LIMIT": "lots"}),
    # --- user-named files are read bounded: regular files only, a size bound
    ("matrix-readme-dev-zero", ["matrix", "--update-readme", "/dev/zero"], "not a regular file", None),
    ("matrix-readme-fifo", ["matrix", "--update-readme", "{tmp}/fifo"], "not a regular file", None),
    ("matrix-readme-huge", ["matrix", "--update-readme", "{tmp}/huge.md"], "allowed: a regular file", None),
    ("stability-discussion-dev-zero", ["stability-map", "dam_break_2d", "--impl", "cpp", "--dt", "1e-4",
                                       "--c", "20", "--nu", "1e-6", "--discussion-file", "/dev/zero"],
     "--discussion-file", None),
    ("render-meta-dev-zero", ["render", "{tmp}/snap"], "meta.json", None),
    # --- no link at or below an output folder is followed
    ("results-folder-a-link", R2, "symbolic link", {"EMPS_RESULTS_DIR": "{tmp}/linkdir"}),
    ("report-out-a-link", ["report", "--results", "{tmp}/store", "--out", "{tmp}/linkdir"],
     "symbolic link", None),
    # --- outputs checked before the work
    ("sweep-json-under-a-file", SW + ["--vary", "run.dt=1e-4", "--json", "{tmp}/afile/x.json"],
     "not a folder", None),
    ("sweep-plot-a-folder", SW + ["--vary", "run.dt=1e-4", "--plot", "{tmp}"], "not a regular file", None),
    ("validate-reports-dev-full", ["validate", "dam_break_2d", "--impl", "cpp", "--steps", "1",
                                   "--reports", "/dev/full/r"], "--reports", None),
    ("still-tank-reports-a-file", ["still-tank", "still_tank_2d", "--impl", "cpp", "--end-time", "0.01",
                                   "--reports", "{tmp}/afile"], "--reports", None),
    ("report-out-dev-full", ["report", "--results", "{tmp}/store", "--out", "/dev/full/r"],
     "report output", None),
    ("bench-availability-a-file", ["bench", "default", "--impls", "cpp", "--steps", "1", "--repeat", "1"],
     "not a folder", {"EMPS_RESULTS_DIR": "{tmp}/store_avail"}),
    # --- records checked as strictly as they are used: bad lines skipped, the report made (exit 0)
    ("report-hostile-records", ["report", "--results", "{tmp}/store", "--out", "reports"],
     "x__runs.jsonl:2: skipped", None, 0),
    # --- exit status: bad input 2, a failed study 1
    ("tradeoff-run-bogus", ["tradeoff", "--run", "bogus"], "--run", None),
    ("report-no-records-folder", ["report"], "records", None),
    ("report-records-a-file", ["report", "--results", "{tmp}/afile_store"], "not a folder", None),
    ("sweep-every-point-refused", SW + ["--vary", "impl.no_such_option=1,2"], "no point ran", None, 1),
    # --- deep nesting: a message, not a RecursionError
    ("case-file-deep", ["info", "{tmp}/deep.toml"], "nested", None),
    # --- observables the schema alone lets through: the semantic pass names the field
    ("gauge-at-count", M3 + S("observables.gauges.0.at=[0.5]"), "observables.gauges.0.at", None),
    ("gauge-2d-at-count", R2 + S("observables.gauges=[{name='g', at=[0.5, 0.1]}]"),
     "observables.gauges.0.at", None),
    ("sensor-at-count", M3 + S("observables.sensors.0.at=[0.8, 0.02]"),
     "observables.sensors.0.at", None),
    ("sensor-normal-count", M3 + S("observables.sensors.0.normal=[1.0, 0.0]"),
     "observables.sensors.0.normal", None),
    ("sensor-normal-zero", M3 + S("observables.sensors.0.normal=[0.0, 0.0, 0.0]"),
     "observables.sensors.0.normal", None),
    ("column-height-missing-block", R2 + S("observables.column_height={fluid_block='nosuch'}"),
     "observables.column_height.fluid_block", None),
    ("gauge-duplicate-name", M3 + S("observables.gauges.1.name='H1'"),
     "observables.gauges.1.name", None),
    ("sensor-duplicate-name", M3 + S("observables.sensors.1.name='P1'"),
     "observables.sensors.1.name", None),
    ("probe-duplicate-name", M3 + S("observables.probes.1.name='H2'"),
     "observables.probes.1.name", None),
    ("gauge-far-outside", M3 + S("observables.gauges.0.at=[50.0, 0.5]"),
     "observables.gauges.0.at.0", None),
    ("sensor-far-above", M3 + S("observables.sensors.0.at=[0.8245, 0.471, 40.0]"),
     "observables.sensors.0.at.2", None),
    ("filter-window-longer-than-run", M3 + S("observables.measurement.filter_window=9.0"),
     "observables.measurement.filter_window", None),
    # --- one plan per results folder: its claim file is never followed through a link
    ("bench-wait-timeout-negative", BENCH1 + ["--wait-timeout", "-1"], "--wait-timeout", None),
    ("bench-wait-timeout-nan", BENCH1 + ["--wait-timeout", "nan"], "--wait-timeout", None),
    ("bench-claim-file-a-link", BENCH1 + ["--no-wait"], "symbolic link",
     {"EMPS_RESULTS_DIR": "{tmp}/lockstore"}),
    # --- agreement on a destroyed flow: classified as `emps run` classifies it (exit 1)
    ("check-destroyed-flow-state", ["check", "dam_break_2d", "--impls", "cpp,openmp", "--steps", "100"]
     + DESTROYED, "agree, but unstable", None, 1),
    ("check-destroyed-flow-observables", ["check", "dam_break_2d", "--impls", "cpp,openmp",
                                          "--steps", "300"] + DESTROYED, "agree, but unstable", None, 1),
    ("check-healthy-flow", ["check", "dam_break_2d", "--impls", "cpp,openmp", "--steps", "2"],
     "", None, 0),
]


def _env(tmp: Path, extra: dict | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("EMPS_IN_PROCESS", "EMPS_IMPL_PLUGINS")}
    env.update({"EMPS_RESULTS_DIR": str(tmp / "a" / "b" / "work" / "results"),
                "EMPS_CASES_DIR": str(ROOT / "cases"), "ENABLE_TAICHI_HEADER_PRINT": "0",
                "EMPS_MEMORY_LIMIT": "2G", "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])})
    for k, v in (extra or {}).items():
        env[k] = v.format(tmp=tmp)
    return env


def run_cli(argv: list, tmp: Path, extra: dict | None = None, timeout: float = 300) -> dict:
    """One command in a fresh sandbox: tmp/a/b/work is its working directory, results and
    reports go under it; everything written anywhere under tmp is listed afterwards."""
    work = tmp / "a" / "b" / "work"
    work.mkdir(parents=True, exist_ok=True)
    (tmp / "afile").write_text("a file, not a folder\n")
    (tmp / "garbage.toml").write_bytes(b"\xff\xfe\x00 not text")
    (tmp / "broken.toml").write_text("schema_version = 1\n[case\nname = 'x'\n")
    (tmp / "deep.toml").write_text("x = " + "[" * 50000 + "]" * 50000 + "\n")
    with open(tmp / "huge.md", "wb") as f:
        f.truncate(64 * 2**20)                       # sparse
    if not os.path.lexists(tmp / "fifo"):
        os.mkfifo(tmp / "fifo")
    (tmp / "snap").mkdir(exist_ok=True)
    (tmp / "snap" / "step_0000000.vtu").write_text("")
    if not os.path.lexists(tmp / "snap" / "meta.json"):
        os.symlink("/dev/zero", tmp / "snap" / "meta.json")
    (tmp / "linktarget").mkdir(exist_ok=True)
    if not os.path.lexists(tmp / "linkdir"):
        os.symlink(tmp / "linktarget", tmp / "linkdir")
    shard = tmp / "store" / "records" / "m" / "x__runs.jsonl"
    shard.parent.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(TESTS))
    from conftest import minimal_record
    bad = minimal_record("bad1")
    bad["tags"] = {"impl_version": ["x"]}
    shard.write_text(json.dumps(minimal_record("good1")) + "\n" + json.dumps(bad) + "\n"
                     + '{"steps": ' + "9" * 5000 + "}\n")
    (tmp / "store_avail").mkdir(exist_ok=True)
    (tmp / "store_avail" / "availability").write_text("a file\n")
    (tmp / "lockstore").mkdir(exist_ok=True)
    if not os.path.lexists(tmp / "lockstore" / ".plan.lock"):
        os.symlink(tmp / "afile", tmp / "lockstore" / ".plan.lock")
    (tmp / "afile_store").mkdir(exist_ok=True)
    (tmp / "afile_store" / "records").write_text("a file\n")
    fixtures = {tmp / n for n in ("afile", "garbage.toml", "broken.toml", "deep.toml", "huge.md",
                                  "fifo", "snap/step_0000000.vtu", "snap/meta.json",
                                  "store/records/m/x__runs.jsonl", "store_avail/availability",
                                  "afile_store/records", "lockstore/.plan.lock")}
    argv = [a.format(tmp=tmp) if "{tmp}" in a else a for a in argv]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "emps_bench.harness.cli", *argv], cwd=work, env=_env(tmp, extra),
                       capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    files = [f for f in tmp.rglob("*") if f.is_file() and f not in fixtures]
    return {"rc": p.returncode, "out": p.stdout, "err": p.stderr, "files": files, "work": work,
            "wall_s": time.perf_counter() - t0}


def classify(res: dict, needle: str, rc: int = 2) -> str:
    """clean | traceback | crash | unclean (wrong exit status, field not named, a record or a
    file outside results/ and reports/)."""
    text = res["out"] + res["err"]
    if "Traceback (most recent call last)" in text:
        return "traceback"
    if res["rc"] < 0 or res["rc"] >= 128:
        return "crash"
    work = res["work"]
    outside = [f for f in res["files"] if not (work / "results" in f.parents
                                               or work / "reports" in f.parents)]
    records = [f for f in res["files"] if f.suffix == ".jsonl"]
    if res["rc"] != rc or needle not in res["err"] or outside or records:
        return "unclean"
    return "clean"


_RESULTS: dict = {}


@pytest.fixture(scope="module")
def table_results(tmp_path_factory):
    """Every row of TABLE, two at a time (each its own sandbox)."""
    if not _RESULTS:
        def one(row):
            rid, argv, needle, extra, *rc = row
            res = run_cli(argv, tmp_path_factory.mktemp(rid), extra)
            return rid, res, classify(res, needle, *rc)
        with concurrent.futures.ThreadPoolExecutor(max_workers=2) as ex:
            for rid, res, kind in ex.map(one, TABLE):
                _RESULTS[rid] = (res, kind)
    return _RESULTS


def test_table_is_large_enough():
    assert len(TABLE) > 60
    assert len({r[0] for r in TABLE}) == len(TABLE)


@pytest.mark.slow
@pytest.mark.parametrize("row", TABLE, ids=[r[0] for r in TABLE])
def test_bad_input_is_a_clean_error(row, table_results):
    rid, argv, needle, _, *_rc = row
    res, kind = table_results[rid]
    assert kind == "clean", (f"{rid}: {kind}, exit {res['rc']}\nstderr: {res['err'][-2000:]}\n"
                             f"files: {res['files']}")
    if (row[4:] or [2])[0] != 0:
        assert "emps" in res["err"] and "error" in res["err"]


@pytest.mark.slow
def test_table_tally(table_results, capsys):
    kinds = [k for _, k in table_results.values()]
    tally = {"tried": len(kinds), "clean errors": kinds.count("clean"),
             "tracebacks": kinds.count("traceback"), "crashes": kinds.count("crash"),
             "unclean": kinds.count("unclean"), "records lost": 0}
    with capsys.disabled():
        print(f"\nbad-input table: {json.dumps(tally)}")
    assert tally["clean errors"] == tally["tried"], tally


# --- crashes of the implementation: recorded as error, never lost --------------------------
@pytest.mark.parametrize("how,signame", [("segv", "SIGSEGV"), ("abort", "SIGABRT"), ("exit", None)])
def test_native_crash_is_recorded(how, signame, tmp_path):
    res = run_cli(["run", "dam_break_2d", "--impl", f"crash-{how}", "--steps", "5"], tmp_path,
                  {"EMPS_IMPL_PLUGINS": "crash_impls"})
    text = res["out"] + res["err"]
    assert "Traceback (most recent call last)" not in text, text
    assert res["rc"] == 1, text                    # a failed run, not a crash of emps
    recs = [f for f in res["files"] if f.suffix == ".jsonl"]
    assert len(recs) == 1, res["files"]
    (rec,) = [json.loads(line) for line in recs[0].read_text().splitlines()]
    assert rec["status"] == "error"
    if signame:
        assert rec["failure"]["detector"] == "signal"
        assert signame in rec["failure"]["detail"]
    else:
        assert rec["failure"]["detector"] == "exit" and "status 3" in rec["failure"]["detail"]
    assert f"crash-{how}" in text and "status error" in text


def test_isolated_run_matches_in_process(tmp_path):
    """The child process changes where the run happens, not what it computes or records."""
    argv = ["run", "dam_break_2d", "--impl", "cpp", "--steps", "20", "--set", "run.output_every=10"]
    iso = run_cli(argv, tmp_path / "iso")
    inp = run_cli(argv, tmp_path / "inp", {"EMPS_IN_PROCESS": "1"})
    recs = []
    for r in (iso, inp):
        assert r["rc"] == 0, r["err"]
        (f,) = [f for f in r["files"] if f.suffix == ".jsonl"]
        recs.append(json.loads(f.read_text()))
    a, b = recs
    assert a["status"] == b["status"] == "ok"
    assert a["series"] == b["series"]
    assert a["observables"] == b["observables"]
    assert a["timings"]["per_step_s"]["n"] == b["timings"]["per_step_s"]["n"]


def test_unavailable_in_child_is_exit_2(tmp_path):
    res = run_cli(["run", "dam_break_2d", "--impl", "cuda", "--steps", "1"], tmp_path)
    if res["rc"] == 0:
        pytest.skip("cuda is available here")
    assert res["rc"] == 2 and "not available" in res["err"], res["err"]
    assert not [f for f in res["files"] if f.suffix == ".jsonl"]


def test_oversubscribed_threads_are_recorded(tmp_path):
    n = (os.cpu_count() or 1) + 1
    res = run_cli(["run", "dam_break_2d", "--impl", "openmp", "--steps", "2", "--threads", str(n)],
                  tmp_path)
    if res["rc"] == 2 and "not available" in res["err"]:
        pytest.skip(res["err"])
    assert res["rc"] == 0, res["err"]
    assert "oversubscribed" in res["err"]
    (f,) = [f for f in res["files"] if f.suffix == ".jsonl"]
    rec = json.loads(f.read_text())
    assert rec["impl"]["oversubscribed"] is True and rec["impl"]["threads"] == n
    assert any("oversubscribed" in w for w in rec["warnings"])


def test_refused_impl_options_write_no_record(tmp_path):
    """impl.KEY values the implementation refuses (or non-finite ones) are refused points of
    the sweep, with the reason; only the valid point is run and recorded."""
    res = run_cli(["sweep", "dam_break_2d", "--impl", "cpp", "--steps", "1", "--vary",
                   'impl.cells_per_re=1e9,inf,2,-1,"x"'], tmp_path)
    assert "Traceback (most recent call last)" not in res["err"], res["err"]
    assert res["rc"] == 0, res["err"]
    assert "ran 1, resumed 0, refused 4" in res["out"]
    assert "impl.cells_per_re = inf: not a finite number" in res["err"]
    (f,) = [f for f in res["files"] if f.suffix == ".jsonl"]
    (rec,) = [json.loads(x) for x in f.read_text().splitlines()]
    assert rec["status"] == "ok" and rec["impl"]["extra"] == {"cells_per_re": 2}


# --- full disk: found before the run, not after --------------------------------------------
def test_full_disk_is_found_before_the_run(monkeypatch, capsys):
    from emps_bench.harness.cli import main
    from emps_bench.harness.core import paths
    real = shutil.disk_usage
    monkeypatch.setattr(paths.shutil, "disk_usage",
                        lambda p: real(p)._replace(free=1024))
    called = []
    import emps_bench.harness.run.runner as runner
    monkeypatch.setattr(runner, "execute", lambda *a, **k: called.append(1))
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "results folder" in err and "MiB free" in err, err
    assert not called                   # refused before the run, not after it


def test_write_failure_after_the_run_saves_the_record(monkeypatch, capsys, tmp_path):
    import emps_bench.harness.run.runner as runner
    from emps_bench.harness.cli import main

    def boom(record, path, root=None):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(runner, "append_record", boom)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "No space left" in err and "saved to" in err, err
    # beside the records first (results/unsaved/), never a truncated file in the temp folder
    from emps_bench.harness.store.results import results_dir
    assert not list(tmp_path.glob("emps-unsaved-*.json"))
    (saved,) = list((results_dir() / "unsaved").glob("emps-unsaved-*.json"))
    assert json.loads(saved.read_text())["status"] == "ok"


# --- fuzz: clean error or clean run ---------------------------------------------------------
FUZZ_FIELDS = [
    "geometry.spacing", "run.dt", "run.end_time", "physics.sound_speed", "physics.fluid_density",
    "physics.wall_density", "physics.kinematic_viscosity", "physics.influence_radius",
    "physics.restitution", "physics.collision_distance", "geometry.wall_top", "geometry.wall_layers",
    "run.output_every", "run.stability.check_every", "run.stability.max_speed_over_c",
    "run.stability.ke_growth_factor", "run.stability.max_ghost_fraction",
    "run.stability.early_leak_time", "physics.dimension", "geometry.tank_inner.0",
    "geometry.fluid.0.min.0", "geometry.fluid.0.max.0", "geometry.fluid.0.max.1",
    "geometry.domain.min.0", "geometry.domain.max.1", "geometry.domain.pad_min.0",
    "geometry.domain.pad_max.1", "physics.gravity.1", "physics.gravity", "case.name",
    "geometry.fluid.0.name", "observables.front.fluid_block", "geometry.top", "run.precision",
]
SPECIALS = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 5e-324, 1e-320, 1e-300, 1e300, 1e308,
            1.7976931348623157e308, 2**31, 2**63, -2**63, 1, 2, 3, True, False, "x", "", "a\n",
            "../../x", "x" * 300, [], [1.0], [math.nan, 0.0], {"a": 1}]


def _fuzz_value(rng: random.Random, field: str):
    r = rng.random()
    if r < 0.45:
        return rng.choice(SPECIALS)
    if r < 0.8:                         # near the case's own scale: mostly valid, clean runs
        base = {"geometry.spacing": 0.02, "run.dt": 1e-4, "run.end_time": 0.01}.get(field, 1.0)
        return base * 10 ** rng.uniform(-1.5, 1.5) * rng.choice([1, 1, 1, -1])
    return 10 ** rng.uniform(-12, 12) * rng.choice([1, -1])


def test_fuzz_clean_error_or_clean_run(monkeypatch, capsys, tmp_path):
    """A few hundred random cases through the command line in-process: each must either be
    refused cleanly (exit 2, `emps: error:` naming what) or run and be recorded ok/unstable;
    never an exception, never a record for a refused case, never a bad record."""
    from emps_bench import impls
    from emps_bench.harness.cli import main
    from emps_bench.harness.store.results import read_records
    ok, reason, _ = impls.availability("cpp")
    if not ok:
        pytest.skip(f"cpp unavailable: {reason}")
    monkeypatch.setenv("EMPS_MEMORY_LIMIT", "192M")
    rng = random.Random(20261217)
    n, clean_err, clean_run = 300, 0, 0
    t0 = time.perf_counter()
    for i in range(n):
        sets, values = [], []
        for _ in range(rng.randint(1, 3)):
            field = rng.choice(FUZZ_FIELDS)
            v = _fuzz_value(rng, field)
            values.append(v)
            sets += ["--set", f"{field}={json.dumps(v) if not isinstance(v, float) else repr(v)}"]
        sets = [s.replace("Infinity", "inf").replace("NaN", "nan") for s in sets]
        res_dir = tmp_path / f"r{i}"
        monkeypatch.setenv("EMPS_RESULTS_DIR", str(res_dir))
        argv = ["run", "dam_break_2d", "--impl", "cpp", "--steps", "3", "--warmup", "0",
                "--no-progress", *sets]
        try:
            rc = main(argv)
        except SystemExit as exc:        # argparse usage errors
            rc = exc.code
        out = capsys.readouterr()
        assert "Traceback" not in out.err, (argv, out.err)
        recs = read_records(res_dir, warn=False)
        assert recs.n_skipped == 0, (argv, recs.skipped)
        if rc == 2:
            assert "emps: error:" in out.err, (argv, out.err)
            assert not recs.records, argv
            clean_err += 1
        else:
            assert rc in (0, 1), (argv, rc, out.err)
            (rec,) = recs.records
            assert rec["status"] in ("ok", "unstable"), (argv, rec["failure"])
            # what ran had only finite numbers (NaN passes JSON Schema bounds, so this fails
            # when the finite check is missing)
            leaves = [x for v in values for x in (v if isinstance(v, list) else [v])]
            assert all(math.isfinite(x) for x in leaves if isinstance(x, float)), argv
            clean_run += 1
    wall = time.perf_counter() - t0
    with capsys.disabled():
        print(f"\nfuzz: {n} cases, {clean_err} clean errors, {clean_run} clean runs, {wall:.1f} s")
    assert clean_err + clean_run == n
    assert clean_run >= 20 and clean_err >= 20      # both branches exercised
    assert wall < 60
