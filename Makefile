# emps-bench: make-style entry points. Everything runs inside .venv, which
# `make setup` creates and fills from pyproject.toml (native modules included).
PY      ?= python3
VENV    ?= .venv
VPY     := $(VENV)/bin/python
EMPS    := $(VENV)/bin/emps
STAMP   := $(VENV)/.installed
# the profile of `make bench` is `default` (a first result in minutes), of the other plans
# `full` (the paper's lengths); PROFILE=... sets it for all of them
PROFILE ?=
NATIVE_SRC := $(wildcard CMakeLists.txt impls/*/src/CMakeLists.txt impls/*/src/*.cpp impls/*/src/*.hpp impls/*/src/*.h impls/*/src/*.cu impls/*/src/*.cuh)

.PHONY: setup bench test test-fast kernel-bench check gpu-check table1 table2 scaling report matrix clean

setup: $(STAMP)

$(STAMP): pyproject.toml $(NATIVE_SRC)
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q "scikit-build-core>=0.10" "pybind11>=2.12"
	$(VPY) -m pip install -q --no-build-isolation -e ".[all,test]"
	touch $(STAMP)

## the main job: every implementation this machine can run on dam_break_3d over one short,
## equal horizon, and the side-by-side table (PROFILE=full: the whole-run plan of Table 1)
bench: setup
	$(EMPS) bench default --profile $(or $(PROFILE),default)

## the test suite (what CI runs): every test, the slow ones included, in PYTEST_WORKERS
## processes (pytest-xdist; tests that must share a process, a module's expensive fixture or
## a Dask cluster, carry one xdist_group). `.venv/bin/python -m pytest` alone runs serially.
PYTEST_WORKERS ?= 2
PYTEST_PAR := -n $(PYTEST_WORKERS) --dist loadgroup
test: setup
	$(VPY) -m pytest $(PYTEST_PAR)

## the same without the slow-marked runs (minutes each)
test-fast: setup
	$(VPY) -m pytest $(PYTEST_PAR) -m "not slow"

kernel-bench: setup
	$(VPY) -m pytest tests/bench --benchmark-only -p no:randomly -m kernel_bench

check: setup
	$(EMPS) check dam_break_2d --impls cpu --steps 100 --skip-unavailable

## on a machine with an NVIDIA GPU
gpu-check: setup
	$(VPY) -m tools.gpu_check --out results/gpu-check

table1: setup
	$(EMPS) bench table1 --profile $(or $(PROFILE),full)
table2: setup
	$(EMPS) bench table2 --profile $(or $(PROFILE),full)
scaling: setup
	$(EMPS) bench scaling --profile $(or $(PROFILE),full)
report: setup
	$(EMPS) report

matrix: setup
	$(EMPS) matrix --update-readme README.md

clean:
	rm -rf build $(VENV) .pytest_cache
