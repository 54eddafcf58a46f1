"""The validation section of `emps report`: every reference data set, the runs
scored against it (spacing, implementation, machine, RMS / max), one figure per
data set (experiment as points, runs as lines; runs that agree to within half a
spacing share one legend entry, so the legend stays readable when every
implementation overlaps), the MARIN targets, and the convergence studies
(records of `emps validate --convergence`). Regenerated from the records
alone; writes validation.csv, convergence.csv and reports/validation_*.png.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.case import expdata
from harness.case.case import CaseError, list_cases, load_case
from harness.core import present as fmt
from harness.core.present import pyplot, save_png, short_machine
from harness.store import rows as tables
from harness.studies.validate import MARKERS, STYLES, measurement_current, named_references, score

TARGETS = {"H2": 0.04, "H4": 0.03}          # m, RMS over 0-6 s
PEAK_REL, PEAK_DT = 0.30, 0.05              # P1 impact peak: within 30 %, time within 0.05 s
FRONT_3D_TODAY = 0.110


def _cases_with_references() -> list:
    out = []
    for name in list_cases():
        try:
            c = load_case(name)
        except CaseError:
            continue
        if named_references(c):
            out.append(c)
    return out


def _full_runs(records: list, case) -> list:
    """Current full runs of the case as in its file (case hash of the unmodified case),
    newest per machine x implementation x threads x precision."""
    h = case.hash
    best: dict = {}
    for r in records:
        c = r.get("case", {})
        if (c.get("name") != case.name or c.get("hash") != h or r.get("status") != "ok"
                or r.get("steps") != case.n_steps):
            continue
        k = (r["machine"].get("machine_id"), r["impl"]["name"], r["impl"]["threads"], r["impl"]["precision"])
        # prefer a record with current measurements, then the newest
        key = (measurement_current(r, case), r.get("date", ""))
        if k not in best or key > best[k][0]:
            best[k] = (key, r)
    return sorted((v[1] for v in best.values()),
                  key=lambda r: (tables.impl_rank(r["impl"]["name"]), r["impl"]["threads"]))


def _label(r: dict) -> str:
    m = r.get("machine", {})
    where = (m.get("gpus") or [{}])[0].get("name") if r["impl"].get("device") == "gpu" else m.get("cpu_model")
    return f"{r['impl']['name']} {r['impl']['threads']}T {r['impl']['precision']} ({short_machine(where)})"


def _groups(curves: list, tol: float) -> list:
    """curves: [(label, x, y)]; groups of curves within tol of the first of the group."""
    groups: list = []
    for lab, x, y in curves:
        x, y = np.asarray(x, float), np.asarray(y, float)
        for g in groups:
            gx, gy = g["x"], g["y"]
            lo, hi = max(gx.min(), x.min()), min(gx.max(), x.max())
            if hi <= lo:
                continue
            q = np.linspace(lo, hi, 200)
            if np.nanmax(np.abs(np.interp(q, x, y) - np.interp(q, gx, gy))) <= tol:
                g["labels"].append(lab)
                break
        else:
            groups.append({"labels": [lab], "x": x, "y": y})
    return groups


def _group_label(labels: list) -> str:
    """One legend entry for runs that agree: implementation names once, runs and machines
    counted, wrapped."""
    import textwrap
    if len(labels) == 1:
        return labels[0]
    names = ", ".join(dict.fromkeys(lb.split(" ")[0] for lb in labels))
    machines = len({lb.split(" (")[-1] for lb in labels})
    text = f"{names} ({len(labels)} runs on {machines} machine{'s' if machines > 1 else ''}, within l0/2)"
    return "\n".join(textwrap.wrap(text, 80))


class ValidationSection:
    def __init__(self, records: list, out: Path):
        self.records, self.out = records, Path(out)
        self.md: list = []
        self.files: list = []
        self.rows: list = []

    # ------------------------------------------------------------------ data sets
    def build(self) -> tuple:
        import pandas as pd
        cases = _cases_with_references()
        runs = {c.name: _full_runs(self.records, c) for c in cases}
        scores = {c.name: [(r, score(r, c)) for r in runs[c.name]] for c in cases}
        self.md += ["## Validation against experiments", "",
                    "Every case names its reference data sets (`observables.*.reference`); `emps validate "
                    "CASE --impl NAME` scores against exactly those and refuses (exit 2) a case whose "
                    "geometry does not match them (column aspect ratio, column against the back wall, "
                    "a tank too short for the height data, another tank / column / box / probe position "
                    "than MARIN's). Data sets (in `cases/data/`, with their citation headers, read by "
                    "`harness/case/expdata.py`):", ""]
        used = {}
        for c in cases:
            for kind, nm in named_references(c).items():
                for n in (nm if isinstance(nm, list) else [nm]):
                    used.setdefault(n, []).append(f"`{c.name}` ({kind})")
        ds_rows = []
        for n, spec in expdata.SPECS.items():
            if spec["kind"] == "positions":
                continue
            ds = expdata.load(n)
            src = ", ".join(spec["sources"]) if spec.get("sources") else "all rows"
            ds_rows.append([f"`{n}`", f"`{spec['file']}`", ds.label, ds.scaling, src,
                            ", ".join(used.get(n, [])) or "-"])
        self.md += [fmt.md_table(ds_rows, ["data set", "file", "what", "scaling", "scored rows",
                                              "cases"]), ""]
        self.md += ["Definitions (`harness/run/measure.py`): water-height gauge = height above the floor "
                    "face where the Wendland-interpolated fluid fraction on the vertical line (fluid and "
                    "floor particles, support 2.6 l0) first falls below 1/2, so splash above the surface "
                    "does not count; residual column height = the same on the back wall's face with the "
                    "fluid mirrored across it; pressure sensor = Shepard kernel average of the fluid "
                    "pressure within 2.6 l0 of the sensor point snapped onto the model's wall face along "
                    "its normal, sampled every step, recorded raw and as a centred moving average "
                    "(0.01 s for MARIN; the experiment gets the same filter after its pre-impact baseline "
                    "is removed). Front: spec section 4, in the data set's own time scaling. Best time "
                    "shift: the shift of the simulated curve that minimises the RMS (positive = the "
                    "simulation is ahead); a diagnostic, never applied to the scores.", ""]
        self._fronts(cases, scores)
        self._heights(cases, scores)
        self._marin(cases, scores)
        df = pd.DataFrame(self.rows, columns=["case", "dataset", "observable", "spacing", "impl", "threads",
                                              "precision", "machine", "rms", "max", "unit", "extra",
                                              "record_id"])
        p = self.out / "validation.csv"
        df.to_csv(p, index=False, float_format="%.6g")
        self.files.append(p)
        self._convergence()
        self.md += ["### Notes on the spec and the data", "",
                    "- EMPS-SPEC section 4 defines the probe height as the highest fluid particle within "
                    "1.5 l0 (+ l0/2 above the first row's centre): it counts splash and reads l0/2 low "
                    "(the floor face is at -l0/2). Kept as the legacy `probes` (and as `method = "
                    "\"highest_particle\"`, now floor-referenced); the gauges above replace it for "
                    "validation.",
                    "- The spec's front counts fluid within 2 l0 of the floor: a threshold that shrinks with "
                    "the spacing, so the observable itself changes under refinement "
                    "(`observables.measurement.front_height` records a fixed-height front beside it).",
                    "- Lattice geometry: obstacle and water blocks are sets of lattice sites, so the model's "
                    "faces lie up to l0/2 from the nominal ones. At 0.04 m the MARIN box spans sites "
                    "z = 0..0.16 m, i.e. 0.20 m from the floor face to its top face against 0.161 m, and "
                    "its front face is at x = 0.82 m against 0.8245 m; the water column is 0.56 m deep "
                    "(14 rows) against 0.55 m. Sensors are snapped onto the model's faces.",
                    "- MARIN sensor y (0.471 m) is uncertain by about +-0.03 m (the SPHERIC sketch allows "
                    "the mirror value 0.529 m); the source file's H1 and H3 labels are swapped (the data "
                    "here are ordered by position, as the file header explains). The pressure record is "
                    "zeroed before release while Kleefsman et al. draw a ~1000 Pa pre-impact level: the "
                    "baseline (mean over t < 0.3 s) is removed before comparing.",
                    "- Martin & Moyce times: T = n t sqrt(g/a) for the fronts (sqrt(2g/a) for n^2 = 2, "
                    "sqrt(g/a) for n^2 = 1) but tau = t sqrt(g/a) for the residual heights of both "
                    "columns. The late n^2 = 1 front points (certonomous, T > 3.9) are third-hand "
                    "digitizations and are drawn, not scored.", ""]
        return self.md, self.files

    def _row(self, c, r, dataset, observable, rms, mx, unit, extra=""):
        self.rows.append({"case": c.name, "dataset": dataset, "observable": observable,
                          "spacing": c.spacing, "impl": r["impl"]["name"], "threads": r["impl"]["threads"],
                          "precision": r["impl"]["precision"], "machine": _label(r).split("(")[-1][:-1],
                          "rms": rms, "max": mx, "unit": unit, "extra": extra, "record_id": r["id"]})

    def _md_rows(self, pred) -> list:
        return [[f"`{x['case']}`", x["observable"], x["spacing"], f"{x['impl']} {x['threads']}T {x['precision']}",
                 x["machine"], fmt.fnum(x["rms"], "{:.4g}"), fmt.fnum(x["max"], "{:.4g}"), x["unit"],
                 x["extra"], f"`{x['record_id']}`"] for x in self.rows if pred(x)]

    HEAD = ["case", "observable", "l0 [m]", "implementation", "machine", "RMS", "max", "unit", "notes", "record"]

    def _figure(self, name: str):
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(7.2, 5.2))
        return plt, fig, ax

    def _save(self, fig, name: str) -> Path:
        p = self.out / name
        fig.tight_layout()
        save_png(fig, p, dpi=90, bbox_inches="tight")
        pyplot().close(fig)
        self.files.append(p)
        return p

    def _fronts(self, cases, scores):
        by_ds: dict = {}
        for c in cases:
            ref = named_references(c).get("front")
            if ref:
                by_ds.setdefault(ref, []).append(c)
        for ref, cs in by_ds.items():
            ds = expdata.load(ref)
            plt, fig, ax = self._figure(ref)
            c_ = ds.all_columns
            srcs = list(dict.fromkeys(c_["source"])) if "source" in c_ else [None]
            for i, src in enumerate(srcs):
                m = (c_["source"] == src) if src is not None else slice(None)
                scored = src is None or src in (ds.spec.get("sources") or ())
                ax.plot(c_["T"][m], c_["Z"][m], ["o", "^", "s", "v"][i % 4], color="k" if scored else "0.45",
                        mfc="none", ms=6 if scored else 4,
                        label=f"experiment: {src or ds.label}" + ("" if scored else " (not scored)"))
            k = 0
            for c in cs:
                curves = []
                for r, sc in scores[c.name]:
                    e = sc.get("front")
                    if not e or not e.get("n_points"):
                        continue
                    ts = e.get("time_shift", {})
                    self._row(c, r, ref, "front Z", e["rms"], e["max"], "-",
                              f"{e['n_points']} pts, mean {e.get('mean', float('nan')):+.3f}, "
                              f"best shift {ts.get('shift', float('nan')):+.2f} -> RMS "
                              f"{ts.get('rms_shifted', float('nan')):.3f}")
                    s = r["series"]
                    curves.append((_label(r), np.asarray(s["front_T"], float) * math.sqrt(ds.time_factor / 2),
                                   np.asarray(s["front_Z"], float)))
                tol = 0.5 * c.spacing / max(1e-9, (r["observables"].get("front_L") or 1.0)) if curves else 0
                for g in _groups(curves, tol):
                    n = max(1, len(g["x"]) // 12)
                    ax.plot(g["x"], g["y"], STYLES[k % 4], marker=MARKERS[k % 8], markevery=(k % n, n), ms=3.5,
                            lw=1.2, label=f"{c.name}, l0={c.spacing:g}: {_group_label(g['labels'])}")
                    k += 1
            ax.set_xlim(0, 1.25 * float(np.nanmax(c_["T"])))
            ax.set_ylim(0.8, 1.3 * float(np.nanmax(c_["Z"])))
            ax.set_xlabel("T = t √(g/a)" if ds.time_factor == 1.0 else "T = t √(2g/a)")
            ax.set_ylabel("Z = z / a")
            ax.set_title(f"{ds.label}", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1, frameon=False)
            png = self._save(fig, f"validation_{ref}.png")
            self.md += [f"### {ds.label} (`{ref}`)", "", f"![]({png.name})", "",
                        fmt.md_table(self._md_rows(lambda x: x["dataset"] == ref), self.HEAD)
                        if any(x["dataset"] == ref for x in self.rows) else "_no current full run_", ""]
            r3 = [x["rms"] for x in self.rows if x["case"] == "dam_break_3d" and x["dataset"] == ref]
            if r3:
                self.md += [f"dam_break_3d front: RMS {min(r3):.4f}–{max(r3):.4f} over {len(r3)} runs "
                            f"(target: no worse than {FRONT_3D_TODAY:.3f}: "
                            f"{'met' if max(r3) <= FRONT_3D_TODAY + 5e-4 else 'not met'}).", ""]

    def _heights(self, cases, scores):
        g = 9.8
        by_ds: dict = {}
        for c in cases:
            ref = named_references(c).get("column_height")
            if ref:
                by_ds.setdefault(ref, []).append(c)
        for ref, cs in by_ds.items():
            ds = expdata.load(ref)
            plt, fig, ax = self._figure(ref)
            ax.plot(ds.columns["tau"], ds.columns["H"], "ko", mfc="none", ms=6, label="experiment")
            k = 0
            for c in cs:
                curves = []
                for r, sc in scores[c.name]:
                    e = sc.get("column_height")
                    if not e or not e.get("n_points"):
                        continue
                    ts = e.get("time_shift", {})
                    self._row(c, r, ref, "column height H", e["rms"], e["max"], "-",
                              f"{e['n_points']} pts, mean {e.get('mean', float('nan')):+.3f}, best shift "
                              f"{ts.get('shift', float('nan')):+.2f}")
                    col = r["observables"]["measurements"]["column"]
                    s = r["series"]
                    curves.append((_label(r), np.asarray(s["t"]) * ds.time_scale(g, col["a"]),
                                   np.asarray(s["colh_m"]) / col["height"]))
                h0 = max(1e-9, c.spacing * 0 + max((r["observables"]["measurements"]["column"]["height"]
                                                    for r, _ in scores[c.name]
                                                    if (r["observables"].get("measurements") or {}).get("column")),
                                                   default=1.0))
                for gr in _groups(curves, 0.5 * c.spacing / h0):
                    n = max(1, len(gr["x"]) // 12)
                    ax.plot(gr["x"], gr["y"], STYLES[k % 4], marker=MARKERS[k % 8], markevery=(k % n, n),
                            ms=3.5, lw=1.2, label=f"{c.name}, l0={c.spacing:g}: {_group_label(gr['labels'])}")
                    k += 1
            ax.set_xlim(0, 1.2 * float(np.nanmax(ds.columns["tau"])))
            ax.set_xlabel("τ = t √(g/a)")
            ax.set_ylabel("H = η / (n² a)")
            ax.set_title(ds.label, fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1, frameon=False)
            png = self._save(fig, f"validation_{ref}.png")
            self.md += [f"### {ds.label} (`{ref}`)", "", f"![]({png.name})", "",
                        fmt.md_table(self._md_rows(lambda x: x["dataset"] == ref), self.HEAD)
                        if any(x["dataset"] == ref for x in self.rows) else "_no current full run_", ""]

    def _marin(self, cases, scores):
        from harness.studies.validate import plot_marin
        for c in cases:
            refs = named_references(c)
            if "gauges" not in refs and "sensors" not in refs and "probes" not in refs:
                continue
            runs = {}
            target_rows = []
            for r, sc in scores[c.name]:
                for name, e in (sc.get("probes") or {}).items():
                    self._row(c, r, "marin_kleefsman_2005", f"{name} (highest particle, legacy)",
                              e["rms_m"], e["max_m"], "m", f"{e['n_points']} outputs, 0-{r['steps'] * c.dt:.0f} s")
                if not sc.get("measurements_current"):
                    continue
                runs[_label(r)] = r["series"]
                for name, e in (sc.get("gauges") or {}).items():
                    self._row(c, r, e["dataset"], f"{name} gauge", e["rms"], e["max"], "m",
                              f"0-6 s; max height sim {e['max_sim_m']:.3f} / exp {e['max_exp_m']:.3f} m")
                    if name in TARGETS:
                        target_rows.append([f"{name} RMS 0-6 s", f"<= {TARGETS[name]} m", f"{e['rms']:.4f} m",
                                            "met" if e["rms"] <= TARGETS[name] else "not met", _label(r)])
                for name, e in (sc.get("sensors") or {}).items():
                    self._row(c, r, e["dataset"], f"{name} sensor", e["rms"], e["max"], "Pa",
                              f"raw RMS {e['rms_raw']:.0f}; peak {e['peak_sim']:.0f} at {e['t_peak_sim']:.3f} s vs "
                              f"{e['peak_exp']:.0f} at {e['t_peak_exp']:.3f} s (x{e['peak_ratio']:.2f})")
                    if name == "P1":
                        ok1 = abs(e["peak_ratio"] - 1) <= PEAK_REL
                        ok2 = abs(e["peak_dt"]) <= PEAK_DT
                        target_rows.append(["P1 impact peak", "within 30 %",
                                            f"{e['peak_sim']:.0f} vs {e['peak_exp']:.0f} Pa ({e['peak_ratio'] - 1:+.0%})",
                                            "met" if ok1 else "not met", _label(r)])
                        target_rows.append(["P1 impact time", "within 0.05 s",
                                            f"{e['t_peak_sim']:.3f} vs {e['t_peak_exp']:.3f} s ({e['peak_dt']:+.3f} s)",
                                            "met" if ok2 else "not met", _label(r)])
            self.md += [f"### MARIN / SPHERIC Test 2: `{c.name}` (l0 = {c.spacing:g} m)", ""]
            for what in ("gauges", "sensors"):
                if what in refs and runs:
                    png = plot_marin(runs, c, self.out / f"validation_{c.name}_{what}.png", what)
                    self.files.append(png)
                    self.md += [f"![]({png.name})", ""]
            rows = self._md_rows(lambda x: x["case"] == c.name)
            self.md += [fmt.md_table(rows, self.HEAD) if rows else "_no current full run_", ""]
            if target_rows:
                self.md += ["Targets:", "", fmt.md_table(target_rows, ["target", "goal", "measured",
                                                                           "", "run"]), ""]
            if not runs:
                self.md += ["_No current full run with the gauges and sensors (run `emps validate "
                            f"{c.name} --impl openmp --threads 2`)._", ""]

    # ------------------------------------------------------------------ convergence
    def _convergence(self):
        import pandas as pd

        from harness.studies.validate_run import convergence_from_records, plot_convergence
        groups: dict = {}
        studied = {(r["case"]["name"], r["machine"].get("machine_id"), r["impl"]["name"], r["impl"]["threads"])
                   for r in self.records if (r.get("tags") or {}).get("bench") == "convergence"}
        for r in self.records:
            c = r["case"]
            k = (c["name"], r["machine"].get("machine_id"), r["impl"]["name"], r["impl"]["threads"])
            if k not in studied or r.get("status") != "ok" or r.get("steps") != c.get("steps_full"):
                continue
            if not _same_domain_in_metres(c):
                continue
            if tables.current_hash(c["name"], c.get("overrides") or {}) != c.get("hash"):
                continue
            groups.setdefault(k, {})
            sp = c["spacing"]
            old = groups[k].get(sp)
            if old is None or r.get("date", "") > old.get("date", ""):
                groups[k][sp] = r
        rows = []
        self.md += ["## Convergence studies (`emps validate CASE --convergence ...`)", "",
                    "Each case at several spacings with the domain fixed in metres (the pads converted to "
                    "spacings at each spacing). e = RMS over the common time grid of the difference to "
                    "the finest run; observed order p from e_i = C (h_i^p − h_f^p); Richardson "
                    "extrapolation from the two finest runs; the gap between the extrapolated curve and "
                    "the experiment is the model's part of the error, the finest run's distance to it the "
                    "part that resolution still removes.", ""]
        if not groups:
            self.md += ["_no convergence records_", ""]
        for (name, mid, impl, thr), by_sp in sorted(groups.items()):
            if len(by_sp) < 3:
                continue
            recs = []
            for sp, r in sorted(by_sp.items(), reverse=True):
                try:
                    recs.append((load_case(name, r["case"].get("overrides") or {}), r))
                except CaseError:
                    continue
            res = convergence_from_records(recs)
            png = plot_convergence(res, self.out / f"validation_{name}_convergence.png")
            self.files.append(png)
            machine = short_machine(recs[0][1]["machine"].get("cpu_model"))
            self.md += [f"### `{name}`, {impl} {thr}T ({machine})", "", f"![]({png.name})", ""]
            run_rows = [[f"{x['h']:g}", f"{x['particles']:,}", f"{x['fluid']:,}", x["ghosts_end"],
                         fmt.fsec(x["solver_s"]) if x["solver_s"] else "-", f"`{x['record']}`"]
                        for x in res["runs"]]
            self.md += [fmt.md_table(run_rows, ["l0 [m]", "particles", "fluid", "ghosts at the end",
                                                   "solver [s]", "record"]), ""]
            for obs, st in res["studies"].items():
                o = st["order"]
                tr = []
                for rr in st["rows"]:
                    tr.append([f"{rr['h']:g}", f"{rr['rms_vs_exp']:.4f}", f"{rr['max_vs_exp']:.4f}",
                               f"{rr['rms_vs_finest']:.4f}", f"{rr['time_shift']:+.3f}",
                               f"{rr['rms_shifted']:.4f}"])
                    rows.append({"case": name, "machine_id": mid, "impl": impl, "threads": thr,
                                 "observable": obs, "dataset": st["dataset"], "spacing": rr["h"],
                                 "rms_vs_exp": rr["rms_vs_exp"], "max_vs_exp": rr["max_vs_exp"],
                                 "rms_vs_finest": rr["rms_vs_finest"], "time_shift": rr["time_shift"],
                                 "order_p": o["p"]})
                ex = st.get("extrapolated")
                if ex:
                    tr.append([f"Richardson (p = {ex['p_used']:.2f}{', assumed' if ex['p_assumed'] else ''})", f"{ex['rms_vs_exp']:.4f}",
                               f"{ex['max_vs_exp']:.4f}", f"finest: {ex['finest_resolution_error']:.4f}",
                               f"{ex['time_shift']:+.3f}", f"{ex['rms_shifted']:.4f}"])
                    rows.append({"case": name, "machine_id": mid, "impl": impl, "threads": thr,
                                 "observable": obs, "dataset": st["dataset"], "spacing": 0.0,
                                 "rms_vs_exp": ex["rms_vs_exp"], "max_vs_exp": ex["max_vs_exp"],
                                 "rms_vs_finest": ex["finest_resolution_error"],
                                 "time_shift": ex["time_shift"], "order_p": o["p"]})
                self.md += [f"{obs} against `{st['dataset']}` ({st['scaling']}), on {st['xlabel']} in "
                            f"[{st['grid'][0]:.2f}, {st['grid'][1]:.2f}], {st['n_exp_points']} experimental "
                            "points:", "",
                            fmt.md_table(tr, ["l0 [m]", "RMS vs experiment", "max vs experiment",
                                                 "RMS vs finest", "best time shift", "RMS shifted"]), "",
                            f"Observed order p = {o['p']:.2f} (log-residual of the fit {o['fit_rms_log']:.3f}; "
                            "three-grid orders " + ", ".join("none" if not math.isfinite(t["p"]) else f"{t['p']:.2f}"
                                                for t in st["triples"]) + "); "
                            "successive differences (RMS / mean): " + "; ".join(
                                f"{d['h'][0]:g}→{d['h'][1]:g}: {d['rms_diff']:.3f} / {d['mean_diff']:+.3f}"
                                for d in st["successive"])
                            + ("" if st["asymptotic"] else ". Not in the asymptotic range (no order "
                               "in [0.25, 4] fits every run to 10 %, or a three-grid order does not "
                               "exist): the extrapolation assumes p = 1 and is indicative only")
                            + ".", ""]
                if ex:
                    self.md += [_interpret(st, ex, obs), ""]
            note = _threshold_note(res["studies"])
            if note:
                self.md += [note, ""]
            ghosts = [x for x in res["runs"] if x["ghosts_end"]]
            if ghosts:
                self.md += ["Ghosts (particles that left the fixed domain) at the end: "
                            + ", ".join(f"{x['ghosts_end']} at l0 = {x['h']:g} m" for x in ghosts)
                            + " (water overtopping the far wall in the run-up, after the scored window; "
                            "with the old pads in spacings the finer domains were smaller and lost more).", ""]
        df = pd.DataFrame(rows, columns=["case", "machine_id", "impl", "threads", "observable", "dataset",
                                         "spacing", "rms_vs_exp", "max_vs_exp", "rms_vs_finest",
                                         "time_shift", "order_p"])
        p = self.out / "convergence.csv"
        df.to_csv(p, index=False, float_format="%.6g")
        self.files.append(p)


_BASE: dict = {}


def _same_domain_in_metres(c: dict) -> bool:
    """A record of the case at another spacing with the domain fixed in metres (only the
    spacing and the pads overridden), or the case as in its file."""
    ov = c.get("overrides") or {}
    if set(ov) - {"geometry.spacing", "geometry.domain.pad_min", "geometry.domain.pad_max"}:
        return False
    name = c["name"]
    if name not in _BASE:
        try:
            _BASE[name] = load_case(name)
        except CaseError:
            _BASE[name] = None
    base = _BASE[name]
    if base is None:
        return False
    try:
        other = load_case(name, ov)
    except CaseError:
        return False
    return all(np.allclose(a, b, atol=1e-9) for a, b in zip(base.domain(), other.domain()))


def _interpret(st: dict, ex: dict, obs: str) -> str:
    """What the numbers of one convergence study say, in words."""
    rows = st["rows"]
    r = [x["rms_vs_exp"] for x in rows]
    hs = [x["h"] for x in rows]
    fin = rows[-1]
    succ = [d["rms_diff"] for d in st["successive"]]
    shrinking = all(b < a for a, b in zip(succ, succ[1:]))
    parts = []
    if all(b > a for a, b in zip(r, r[1:])):
        parts.append(f"Refinement moves this observable away from the experiment (RMS "
                     + " → ".join(f"{x:.3f}" for x in r) + f" as l0 goes {hs[0]:g} → {hs[-1]:g} m).")
    parts.append(("The runs converge: successive differences shrink (" if shrinking else
                  "Successive differences do not shrink steadily (")
                 + ", ".join(f"{d:.3f}" for d in succ) + ").")
    parts.append(f"The extrapolated (zero-spacing) curve is {ex['rms_vs_exp']:.3f} RMS from the experiment "
                 f"and the finest run {ex['finest_resolution_error']:.3f} from the extrapolated curve: of the "
                 f"finest run's {fin['rms_vs_exp']:.3f}, resolution accounts for at most "
                 f"{ex['finest_resolution_error']:.3f}; the rest is the model's.")
    if ex["rms_shifted"] < 0.5 * ex["rms_vs_exp"]:
        parts.append(f"A constant time shift of {ex['time_shift']:+.2f} brings the extrapolated curve to "
                     f"{ex['rms_shifted']:.3f} RMS: most of the model's gap is a lead in time, not a wrong "
                     "speed.")
    else:
        parts.append(f"No time shift removes the gap (best {ex['time_shift']:+.2f}, RMS "
                     f"{ex['rms_shifted']:.3f}): it is in the shape, not the timing.")
    if obs.startswith("front"):
        parts.append("Why: the scheme is inviscid at the front tip (nu = 1e-6, no turbulence or bed "
                     "friction, no air, no surface tension), so as the numerical dissipation of the coarse "
                     "runs (a thick, smeared tip) goes away it tends to the ideal dam-break front, which "
                     "runs ahead of the measured one; and the simulated column is released instantly "
                     "while the experiment's release takes a finite time (peer comparisons shift the "
                     "simulated time for this reason, e.g. lethe by 0.175). The coarse runs' better RMS "
                     "is compensation of errors, not accuracy.")
    return " ".join(parts)


def _threshold_note(studies: dict) -> str:
    a, b = studies.get("front"), studies.get("front_fixed_height")
    if not a or not b:
        return ""
    d = max(abs(x["rms_vs_exp"] - y["rms_vs_exp"]) for x, y in zip(a["rows"], b["rows"]))
    if d < 0.02:
        return (f"The spec's front counts fluid within 2 l0 of the floor, a threshold that shrinks with "
                f"l0; the front within a fixed 0.04 m gives the same RMS to within {d:.3f} at every "
                "spacing, so the drift under refinement is the flow's, not the threshold's.")
    return (f"The spec's front counts fluid within 2 l0 of the floor, a threshold that shrinks with l0; "
            f"the front within a fixed 0.04 m differs by up to {d:.3f} in RMS: part of the drift under "
            "refinement is the threshold's.")


def section(records: list, out: Path) -> tuple:
    return ValidationSection(records, out).build()
