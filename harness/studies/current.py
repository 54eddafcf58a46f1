"""The latest current record of one case on this machine type: the same case hash,
implementation, threads, options (normalised by the registry) and measurement definitions,
run over the case's whole length and ok. The studies that reuse runs (the convergence and
pressure-factor studies of `emps validate`) ask here."""

from __future__ import annotations

from emps_bench.harness.studies.validate import measurement_current


def current_record(case_h, impl: str, threads: int, extra: dict | None = None):
    from emps_bench.harness.store import machine
    from emps_bench.harness.store.results import load_records, results_dir
    slug = machine.machine_info()["machine_slug"]
    best = None
    for r in load_records(results_dir()):
        if (r.get("case", {}).get("hash") == case_h.hash and r.get("impl", {}).get("name") == impl
                and r.get("impl", {}).get("threads") == threads and r.get("status") == "ok"
                and _same_options(r.get("impl", {}).get("extra") or {}, impl, extra or {})
                and r.get("machine", {}).get("machine_slug") == slug
                and r.get("steps") == r.get("steps_requested") == case_h.n_steps
                and measurement_current(r, case_h)):
            if best is None or r.get("date", "") > best.get("date", ""):
                best = r
    return best


def _same_options(have: dict, impl: str, want: dict) -> bool:
    """A record's implementation options equal these (both normalised by the registry)."""
    from emps_bench import impls
    try:
        spec = impls.get(impl)
        return spec.check_options(have) == spec.check_options(want)
    except (KeyError, ValueError):
        return False
