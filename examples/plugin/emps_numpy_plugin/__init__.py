"""emps-numpy-plugin: an example of an implementation that lives outside emps-bench and is
registered by installing it (entry point `emps_bench.implementations`, see pyproject.toml).

This module is what the registry imports to list the implementation, so it stays cheap:
it declares the spec; the solver (solver.py) is imported only when it runs."""

from emps_bench.impls import ImplSpec


def implementations():
    return [ImplSpec(
        "numpy-vec", "plugin",
        "example plugin: vectorised NumPy EMPS, cell-sorted pair lists rebuilt at every position update",
        dims=(2, 3), precisions=("f64",), threads=False, device="cpu",
        module="emps_numpy_plugin.solver", loader="load", roles=("serial",), speed_rank=50,
        packages=("numpy",), bytes_per_particle=2000)]
