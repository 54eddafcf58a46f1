"""The record of one run: built from a run's result (harness.run.timed, or a failure that
never reported one), rounded to 7 significant digits, with the case, the implementation,
the machine, the versions and the tags; where it goes in the record store, how large it
may grow, and where it is saved when the store cannot take it after the run."""

from __future__ import annotations

import datetime as _dt
import math
import uuid
from pathlib import Path
from typing import Optional

from emps_bench import impls
from emps_bench.harness.case.case import Case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene_cached
from emps_bench.harness.core.paths import OutputError, safe_name, save_elsewhere
from emps_bench.harness.run.observables import Observer, empty_series
from emps_bench.harness.run.stability import courant
from emps_bench.harness.store import machine
from emps_bench.harness.store.results import RECORD_VERSION, records_file, results_dir


def rounded(x, sig=7):
    """Floats (also inside lists and dicts) to `sig` significant digits."""
    if isinstance(x, float):
        if not math.isfinite(x) or x == 0.0:
            return x
        return float(f"{x:.{sig}g}")
    if isinstance(x, list):
        return [rounded(v, sig) for v in x]
    if isinstance(x, dict):
        return {k: rounded(v, sig) for k, v in x.items()}
    return x


def record_bytes_estimate(case: Case, steps: int) -> int:
    """Upper bound on one record's size on disk (metadata + series as JSON text)."""
    n_out = steps // case.output_every + 2
    cols = 12 + len(case.data["observables"].get("probes", [])) + 3
    hydro = 64 * 1024 if "hydrostatic" in case.observables else 0
    return 64 * 1024 + hydro + n_out * cols * 26


def record_path(case: Case, cfg, minfo: Optional[dict] = None) -> Path:
    """The records file of a run: the folder of the host that made it (a worker's records
    under the worker's), the case and the plan it belongs to."""
    group = cfg.tags.get("study") or cfg.tags.get("bench") or cfg.tags.get("sweep") or "runs"
    m = minfo or machine.machine_info()
    return records_file(m["machine_slug"], results_dir(), f"{case.name}__{group}", m.get("host_id"))


def version_or_none(name: str) -> Optional[str]:
    from emps_bench.harness.store.keys import impl_version
    try:
        return impl_version(name)
    except (OSError, KeyError):       # an implementation outside the registry's folders
        return None


def build_record(case: Case, cfg, out: dict, *, precision: str, n_steps: int,
                 warnings: Optional[list] = None, oversubscribed_: bool = False,
                 minfo: Optional[dict] = None) -> dict:
    """The record of one run from its result `out` (harness.run.timed.execute's dict, or a
    failure without a run: `failure_result`); the machine fields are this process's unless
    `minfo` is given."""
    spec = impls.get(cfg.impl)
    scene = build_scene_cached(case)
    limits = courant(case, scene.blocks)
    params = derive_params(case)
    timings = out["timings"]
    per_step = timings.get("per_step_s") or {}
    full = case.n_steps
    steps_done = out["steps_done"]
    if per_step:
        med = per_step["median"]
        timings["ns_per_particle_step"] = med / scene.n * 1e9
        timings["full_run_s"] = med * full
        timings["full_run_extrapolated"] = steps_done < full
    record = {
        "record_version": RECORD_VERSION,
        "id": uuid.uuid4().hex[:12],
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "status": out["status"],
        "failure": out["failure"],
        "impl": {"name": cfg.impl, "family": spec.family, "device": spec.device,
                 "precision": precision, "threads": cfg.threads, "extra": cfg.extra,
                 "info": out["info"], **({"oversubscribed": True} if oversubscribed_ else {}),
                 **({"origin": spec.origin} if spec.origin else {})},
        "case": {"name": case.name, "hash": case.hash, "overrides": case.overrides,
                 "dim": case.dim, "spacing": case.spacing, "dt": params.dt,
                 "steps_full": full, "Cc": limits.Cc, "Cu_est": limits.Cu_est,
                 "observables": case.observables},
        "particles": {k: v for k, v in scene.counts.items() if k != "lattice"},
        "steps": steps_done,
        "steps_requested": n_steps,
        "repeat": cfg.repeat,
        "timings": timings,
        "observables": out["summary"],
        "series": out["series"],
        "machine": minfo or machine.machine_info(),
        "versions": machine.versions(),
        "source": machine.source_info(),
        # every record names the version of the code that ran (the plan engine's key)
        "tags": {**cfg.tags, "impl_version": cfg.tags.get("impl_version") or version_or_none(cfg.impl)},
    }
    if warnings:
        record["warnings"] = warnings
    return rounded(record)


def failure_result(case: Case, detector: str, detail: str, step: int = 0, **more) -> dict:
    """The result of a run that died without reporting one (its process killed, its worker
    lost): status error, the classified failure, empty observables."""
    try:
        empty = Observer(case, build_scene_cached(case), derive_params(case))
        summary, series = empty.summary(), empty.series
    except Exception:  # noqa: BLE001 - the observers themselves failed: the always-on series
        summary, series = {"outputs": 0}, empty_series()
    return {"status": "error", "failure": {"detector": detector, "detail": detail, "step": step,
                                           "t": step * case.dt, **more},
            "timings": {"solver_s": {}, "per_step_s": {}, "output_s": 0.0, "phases_s": {}},
            "info": {}, "summary": summary, "series": series, "steps_done": step,
            "final_state": None}


class RecordWriteError(OutputError):
    """The record could not be written after the run (the folder was checked before it);
    the record is saved elsewhere and the message says where."""


def rescue(record: dict, path: Path, exc: Exception) -> str:
    """Save a record the store could not take: beside the records (results/unsaved/), else
    the temporary folder, else the home folder, each written whole or not at all (a temporary
    file renamed into place); the message says where it went."""
    import json
    why = getattr(exc, "strerror", None) or exc
    msg = f"record {record['id']}: could not be written to {path} ({why})"
    text = json.dumps(record, sort_keys=True, allow_nan=True) + "\n"
    name = f"emps-unsaved-{safe_name('record id', record['id'])}.json"
    p, tried = save_elsewhere(name, text, unsaved_folders())
    if p:
        return msg + f"; saved to {p} instead (append it to {path.name} once there is room)"
    return msg + "; it could not be saved anywhere (tried " + ", ".join(tried) + ")"


def unsaved_folders() -> list:
    """Where finished work goes when its own place refuses it: results/unsaved/ beside the
    records, else the temporary folder, else the home folder (README, "Where files go")."""
    import tempfile
    return [results_dir() / "unsaved", Path(tempfile.gettempdir()), Path.home()]
