"""The latest current record of one case on this machine type: the same case hash,
implementation and implementation version (the fingerprint of the code that ran), precision,
threads, options (normalised by the registry) and measurement definitions, run over the
case's whole length and ok. The commands that reuse runs (`emps validate`, its convergence
and pressure-factor studies) ask here."""

from __future__ import annotations

from emps_bench.harness.studies.validate import measurement_current


def current_record(case_h, impl: str, threads: int, extra: dict | None = None,
                   precision: str = "f64"):
    from emps_bench.harness.store import machine
    from emps_bench.harness.store.keys import impl_version
    from emps_bench.harness.store.results import load_records, results_dir
    slug = machine.machine_info()["machine_slug"]
    version = impl_version(impl)
    best = None
    for r in load_records(results_dir()):
        if (r.get("case", {}).get("hash") == case_h.hash and r.get("impl", {}).get("name") == impl
                and r.get("impl", {}).get("threads") == threads and r.get("status") == "ok"
                and (r.get("impl", {}).get("precision") or "f64") == precision
                and (r.get("tags") or {}).get("impl_version") == version
                and _same_options(r.get("impl", {}).get("extra") or {}, impl, extra or {})
                and r.get("machine", {}).get("machine_slug") == slug
                and r.get("steps") == r.get("steps_requested") == case_h.n_steps
                and _measurements_current(r, case_h)):
            if best is None or r.get("date", "") > best.get("date", ""):
                best = r
    return best


def _measurements_current(rec: dict, case_h) -> bool:
    """The record's measurements are the case's: the same definitions' hash, or none in
    either (a case without gauges, sensors or a column height records none)."""
    if (rec.get("observables") or {}).get("measurements") is None:
        obs = case_h.data.get("observables", {})
        return not any(obs.get(k) for k in ("gauges", "sensors", "column_height"))
    return measurement_current(rec, case_h)


def _same_options(have: dict, impl: str, want: dict) -> bool:
    """A record's implementation options equal these (both normalised by the registry)."""
    from emps_bench import impls
    try:
        spec = impls.get(impl)
        return spec.check_options(have) == spec.check_options(want)
    except (KeyError, ValueError):
        return False
