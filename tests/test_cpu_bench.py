"""tools.cpu_bench: the --impls entries with solver options."""
import pytest

from tools.cpu_bench import parse_entry


def test_parse_entry_options():
    assert parse_entry("openmp") == ("openmp", {})
    assert parse_entry(" taichi-cpu-tuned[particle_order=cell] ") == (
        "taichi-cpu-tuned", {"particle_order": "cell"})
    assert parse_entry("taichi-cpu[phase_timing=true;fast_math=False]") == (
        "taichi-cpu", {"phase_timing": True, "fast_math": False})
    assert parse_entry("numba[cells_per_re=2]") == ("numba", {"cells_per_re": 2})
    for bad in ("taichi-cpu[particle_order=cell", "taichi-cpu[cell]"):
        with pytest.raises(SystemExit, match="--impls"):
            parse_entry(bad)
