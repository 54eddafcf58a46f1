"""Bad input is rejected before any computation, with a message naming the
field and what is allowed, a non-zero exit, and no record written."""

import os
from pathlib import Path

import pytest

from emps_bench.harness.cli import main

BAD = [
    (["--set", "physics.colour=1"], "colour"),
    (["--set", "geometry.spacing=-0.01"], "geometry.spacing"),
    (["--set", "geometry.spacing=0"], "geometry.spacing"),
    (["--set", "geometry.fluid.0.max=[1.5, 0.5]"], "outside the tank"),
    (["--set", "run.dt=0"], "run.dt"),
    (["--set", "run.dt=-1e-4"], "run.dt"),
    (["--set", "run.end_time=1e-5"], "run.end_time"),
    (["--set", "physics.dimension=4"], "physics.dimension"),
    (["--set", "run.precision='f16'"], "run.precision"),
    (["--set", "geometry.top='lid'"], "geometry.top"),
    (["--set", "nonsense"], "--set"),
]


def _records(tmp_path):
    d = Path(os.environ["EMPS_RESULTS_DIR"]) / "records"
    return list(d.rglob("*.jsonl")) if d.exists() else []


@pytest.mark.parametrize("args,needle", BAD)
def test_bad_case_fields(args, needle, capsys, tmp_path):
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "1", *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err, err
    assert "Traceback" not in err
    assert not _records(tmp_path)


def test_unknown_implementation(capsys, tmp_path):
    rc = main(["run", "dam_break_2d", "--impl", "fortran", "--steps", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "fortran" in err and "allowed" in err
    assert not _records(tmp_path)


def test_unknown_case(capsys):
    rc = main(["info", "no_such_case"])
    err = capsys.readouterr().err
    assert rc == 2 and "no_such_case" in err and "dam_break_3d" in err


def test_bad_threads_and_precision(capsys, tmp_path):
    assert main(["run", "dam_break_2d", "--impl", "python", "--threads", "2", "--steps", "1"]) == 2
    assert "--threads" in capsys.readouterr().err
    assert main(["run", "dam_break_2d", "--impl", "python", "--precision", "f32", "--steps", "1"]) == 2
    assert "--precision" in capsys.readouterr().err
    assert not _records(tmp_path)


def test_courant_warning_and_strict(capsys, tmp_path):
    # dt = 2e-3: Cc = 22 * 2e-3 / 0.02 = 2.2 > 1
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "1", "--set", "run.dt=2e-3",
               "--strict"])
    err = capsys.readouterr().err
    assert rc == 2 and "Cc" in err and "run.dt" in err
    assert not _records(tmp_path)
    rc = main(["run", "dam_break_2d", "--impl", "python", "--steps", "1", "--set", "run.dt=2e-3"])
    err = capsys.readouterr().err
    assert "warning" in err and "Cc" in err
    assert len(_records(tmp_path)) == 1


def test_memory_refusal(capsys, tmp_path):
    rc = main(["run", "marin_obstacle_3d", "--impl", "python", "--steps", "1",
               "--set", "geometry.spacing=0.001"])
    err = capsys.readouterr().err
    assert rc == 2 and "geometry.spacing" in err and "coarser" in err
    assert not _records(tmp_path)
