"""Which reference data sets a case names, and whether its geometry matches them: each case
names its data sets (observables.front.reference, observables.column_height.reference, and a
reference per gauge / sensor / the legacy probes); a case whose geometry does not match the
data set it names (column aspect ratio, column against the back wall, a tank too short for
the data's time range, another tank / column / box than MARIN's, gauge or sensor positions
away from the experiment's) is refused with a ReferenceMismatch (a CaseError: exit status 2)
before anything is scored."""

from __future__ import annotations

import math

import numpy as np

from emps_bench.harness.case import expdata
from emps_bench.harness.case.case import Case, CaseError

ASPECT_TOL = 0.05                   # relative tolerance on the column aspect ratio
MARIN_TOL = 0.02                    # m, tolerance on MARIN tank / column / box / gauge positions
SENSOR_Y_TOL = 0.035                # m, sensor y is uncertain by about +-0.03 m


class ReferenceMismatch(CaseError):
    """The case's geometry does not match the reference data set it names."""


# --------------------------------------------------------------------------- which references
def named_references(case: Case) -> dict:
    """observable kind -> data set name, for every reference the case names."""
    obs = case.data.get("observables", {})
    out = {}
    if "front" in case.observables and obs.get("front", {}).get("reference", "none") != "none":
        out["front"] = obs["front"]["reference"]
    ch = obs.get("column_height")
    if ch and ch.get("reference", "none") != "none":
        out["column_height"] = ch["reference"]
    for kind in ("gauges", "sensors"):
        refs = sorted({g["reference"] for g in obs.get(kind) or []
                       if g.get("reference", "none") != "none"})
        if refs:
            out[kind] = refs[0] if len(refs) == 1 else refs
    if "probes" in case.observables and obs.get("probe_reference", "none") != "none":
        out["probes"] = obs["probe_reference"]
    return out


def _block_geometry(case: Case, scene, block: str) -> dict:
    b = scene.blocks[block]
    l0 = case.spacing
    return {"a": b["width"], "height": b["height"], "x_index0": b["x_index"][0],
            "n2": b["height"] / b["width"], "x_wall": b["x_index"][0] * l0 - l0 / 2}


def check_references(case: Case, scene=None) -> list:
    """Raise ReferenceMismatch when the case's geometry does not match a data set it
    names; return notes (what was checked)."""
    from emps_bench.harness.run.runner import build_scene_cached
    scene = scene or build_scene_cached(case)
    refs = named_references(case)
    notes = []
    obs = case.data["observables"]
    l0 = case.spacing
    n_inner = scene.counts["lattice"]["inner"]
    for kind, name in refs.items():
        for nm in (name if isinstance(name, list) else [name]):
            ds = expdata.load(nm)
            if ds.kind in ("front", "column_height"):
                block = obs["front" if kind == "front" else "column_height"]["fluid_block"]
                geo = _block_geometry(case, scene, block)
                n2 = ds.aspect_ratio
                tol = ASPECT_TOL * n2 + n2 * (l0 / geo["a"] + l0 / geo["height"])
                if abs(geo["n2"] - n2) > tol:
                    raise ReferenceMismatch(
                        f"observables.{kind}.reference = '{nm}': that data set is for a column of "
                        f"aspect ratio n^2 = height / width = {n2:g}; the case's '{block}' block is "
                        f"{geo['height']:.4g} m x {geo['a']:.4g} m (n^2 = {geo['n2']:.3g}); allowed: a "
                        f"reference of the same aspect ratio (within {ASPECT_TOL:.0%} + one spacing), "
                        f"e.g. {', '.join(k for k, v in expdata.SPECS.items() if v.get('kind') == ds.kind and v.get('aspect_ratio') and abs(v['aspect_ratio'] - geo['n2']) <= tol) or 'none'}")
                if geo["x_index0"] != 0:
                    raise ReferenceMismatch(
                        f"observables.{kind}.reference = '{nm}': the column must stand against the "
                        f"back wall (x min = 0); '{block}' starts at x = {geo['x_index0'] * l0:.4g} m")
                if case.dim == 3 and scene.blocks[block]["sites"] != round(
                        geo["a"] / l0 * geo["height"] / l0 * n_inner[1]):
                    raise ReferenceMismatch(
                        f"observables.{kind}.reference = '{nm}': in 3D the column must span the "
                        "tank's full width (a plane collapse, as in the experiment)")
                Zfar = (n_inner[0] * l0) / geo["a"]
                if ds.kind == "column_height":
                    tau_end = float(np.max(ds.columns["tau"]))
                    Z_ritter = 1.0 + 2.0 * tau_end * math.sqrt(n2)
                    if Zfar < Z_ritter:
                        raise ReferenceMismatch(
                            f"observables.column_height.reference = '{nm}': the data run to tau = "
                            f"{tau_end:g}; an ideal (Ritter) front would be at Z = {Z_ritter:.1f} by then, "
                            f"beyond this tank's far wall (Z = {Zfar:.1f}, {n_inner[0] * l0:.3g} m), so the "
                            "reflection could reach the back wall before the data end; allowed: a tank "
                            f"at least {Z_ritter * geo['a']:.2f} m long (e.g. cases/dam_break_2d_long.toml)")
                notes.append(f"{kind}: {nm} (n^2 = {n2:g}; case n^2 = {geo['n2']:.3g}, a = "
                             f"{geo['a']:.4g} m, far wall at Z = {Zfar:.2f}); {ds.scaling}")
            elif ds.kind == "timeseries":
                _check_marin(case, scene, kind, nm)
                notes.append(f"{kind}: {nm} (MARIN geometry checked); {ds.scaling}")
    return notes


def _close(a, b, tol) -> bool:
    return all(abs(float(x) - float(y)) <= tol for x, y in zip(a, b))


def _check_marin(case: Case, scene, kind: str, nm: str) -> None:
    geo = case.data["geometry"]
    G = expdata.MARIN_GEOMETRY
    tol = max(MARIN_TOL, case.spacing)
    where = f"observables.{kind} reference '{nm}'"
    if case.dim != 3:
        raise ReferenceMismatch(f"{where}: the MARIN record is of a 3D tank; this case is {case.dim}D")
    if not _close(geo["tank_inner"], G["tank_inner"], tol):
        raise ReferenceMismatch(f"{where}: the MARIN tank is {G['tank_inner']} m; the case's is "
                                f"{geo['tank_inner']} m")
    cols = [b for b in geo["fluid"] if _close(b["min"], G["column_min"], tol)
            and _close(b["max"], G["column_max"], tol)]
    if len(geo["fluid"]) != 1 or not cols:
        raise ReferenceMismatch(f"{where}: the MARIN water column is {G['column_min']} - "
                                f"{G['column_max']} m; the case's fluid is "
                                f"{[(b['min'], b['max']) for b in geo['fluid']]}")
    box = [o for o in geo.get("obstacles", []) if _close(o["min"], G["box_min"], tol)
           and _close(o["max"], G["box_max"], tol)]
    if not box:
        raise ReferenceMismatch(f"{where}: the MARIN box is {G['box_min']} - {G['box_max']} m; "
                                "the case has no such obstacle")
    pos = expdata.positions()
    obs = case.data["observables"]
    ds = expdata.load(nm)
    items = []
    if kind == "gauges":
        items = [(g["name"], g.get("column") or g["name"], g["at"], None) for g in obs["gauges"]
                 if g.get("reference") == nm]
    elif kind == "sensors":
        items = [(s["name"], s.get("column") or s["name"], s["at"], s["normal"]) for s in obs["sensors"]
                 if s.get("reference") == nm]
    elif kind == "probes":
        items = [(p["name"], p.get("reference_column") or p["name"], p["at"], None)
                 for p in obs["probes"] if p.get("reference_column")]
    for name, col, at, _normal in items:
        base = col.split("_")[0]
        try:
            expdata.series_column(ds, col if col in ds.columns else base)
        except KeyError as exc:
            raise ReferenceMismatch(f"{where}: {exc}") from None
        ref = pos.get(base)
        if ref is None:
            raise ReferenceMismatch(f"{where}: '{name}' has no position in the positions file")
        want = [ref["x"], ref["y"]] + ([ref["z"]] if len(at) == 3 else [])
        tols = [tol, SENSOR_Y_TOL if len(at) == 3 else tol, tol]
        for a, (c, w) in enumerate(zip(at, want)):
            if abs(c - w) > tols[a]:
                raise ReferenceMismatch(
                    f"{where}: '{name}' at {at} m is not where the experiment's {base} is "
                    f"({want} m, tolerance {tols[a]} m on axis {a})")
