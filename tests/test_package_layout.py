"""The one import name `emps_bench` from a checkout that is also installed (not editable): the
checkout's Python code comes first, and the compiled modules, which only the installed copy
holds, are still found."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_checkout_first_then_installed_copy(tmp_path):
    checkout = tmp_path / "checkout"
    (checkout / "emps_bench").mkdir(parents=True)
    (checkout / "harness").mkdir()
    shutil.copy(ROOT / "emps_bench" / "__init__.py", checkout / "emps_bench" / "__init__.py")
    (checkout / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (checkout / "harness" / "__init__.py").write_text("WHERE = 'checkout'\n")
    site = tmp_path / "site" / "emps_bench"
    site.mkdir(parents=True)
    (site / "__init__.py").write_text("")
    (site / "native_stub.py").write_text("WHERE = 'installed'\n")
    (site / "harness").mkdir()
    (site / "harness" / "__init__.py").write_text("WHERE = 'installed'\n")
    code = ("import emps_bench.harness as h, emps_bench.native_stub as n; "
            "print(h.WHERE, n.WHERE)")
    out = subprocess.run([sys.executable, "-S", "-c", code], cwd=checkout, check=True,
                         capture_output=True, text=True,
                         env={"PYTHONPATH": f"{checkout}:{tmp_path / 'site'}", "HOME": str(tmp_path)})
    assert out.stdout.split() == ["checkout", "installed"]
