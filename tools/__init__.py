"""Measurement and device tools built on the harness (GPU checks, micro-benchmarks,
the GPU entry point). Not part of the installed product: run from a checkout
(`python -m tools.gpu_check`, `python -m tools.cpu_bench`, `python -m tools.cpp_bench`)."""
