"""The implementation contract (impls/CONTRACT.md), written once in harness/run/contract.py
(what `emps check --contract NAME` runs) and run here for every registered implementation,
one test per check: the declared precisions run and agree by observables, prepare() leaves
the state alone, threaded implementations give the same flow at every thread count, phase
times have the declared shape, options outside the schema are refused, and an
implementation that cannot run here says why. Backend files keep only what is specific."""

from __future__ import annotations

import pytest
from conftest import ALL_IMPLS

from emps_bench import impls
from emps_bench.harness.run import contract


@pytest.fixture(scope="module")
def ctx():
    return contract.Context()


def _check(key: str, name: str, ctx) -> None:
    try:
        contract.CHECKS[key](name, ctx)
    except contract.Skip as exc:
        pytest.skip(str(exc))
    except contract.Failure as exc:
        pytest.fail(f"{name}: {key}: {exc}", pytrace=False)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_declared_precisions_run_and_agree(name, ctx):
    _check("precisions", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_prepare_leaves_the_state_alone(name, ctx):
    _check("prepare", name, ctx)


@pytest.mark.parametrize("name", [n for n in ALL_IMPLS if impls.get(n).threads])
def test_thread_count_gives_the_same_flow(name, ctx):
    _check("threads", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_phase_times_have_the_declared_shape(name, ctx):
    _check("phase-times", name, ctx)


@pytest.mark.parametrize("name", [n for n in ALL_IMPLS if impls.get(n).phases])
def test_phase_timing_changes_nothing(name, ctx):
    _check("phase-timing", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_out_of_range_option_refused_with_a_clear_error(name, ctx):
    _check("option-range", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_unknown_option_refused_with_a_clear_error(name, ctx):
    _check("unknown-option", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_available_or_says_why(name, ctx):
    _check("availability", name, ctx)


def test_every_contract_check_has_a_test():
    """The command and this file run one contract: no check of harness/run/contract.py
    without its test here."""
    src = open(__file__).read()
    assert all(f'_check("{k}"' in src for k in contract.CHECKS), sorted(contract.CHECKS)
