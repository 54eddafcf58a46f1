"""The validation section of `emps report`: every reference data set, the runs scored against
it (spacing, implementation, machine, RMS / max), one figure per data set (experiment as
points, runs as lines; runs that agree to within half a spacing share one legend entry, so
the legend stays readable when every implementation overlaps), the MARIN gauges and
sensors; validation.csv and reports/validation_*.png. The convergence studies and the notes
on the spec follow as their own sections."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from emps_bench.harness.case import expdata
from emps_bench.harness.core import present as fmt
from emps_bench.harness.core.present import pyplot, save_png, write_csv
from emps_bench.harness.report.context import Context, Part
from emps_bench.harness.report.validation_runs import (
    agreeing_groups,
    cases_with_references,
    full_runs,
    group_label,
    run_label,
)
from emps_bench.harness.studies.impact_metrics import describe as impact_describe
from emps_bench.harness.studies.references import named_references
from emps_bench.harness.studies.validate import score
from emps_bench.harness.studies.validate_plots import MARKERS, STYLES, plot_marin


class Validation:
    order = 120
    writes = ("validation.csv",)

    def build(self, ctx: Context) -> Part:
        import pandas as pd
        self.records, self.out = ctx.records, ctx.out
        self.md: list = []
        self.files: list = []
        self.rows: list = []
        cases = cases_with_references()
        runs = {c.name: full_runs(self.records, c) for c in cases}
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
                    "is removed), and beside it the same average over the wall particles of the face "
                    "layer (the wall-face read: the pressure the scheme's gradient applies on the wall); "
                    f"sensor metrics (`harness/studies/impact_metrics.py`): {impact_describe()}, all of "
                    "the filtered series; the RMS is over 0-6 s. Front: spec section 4, in the data set's own time scaling. Best time "
                    "shift: the shift of the simulated curve that minimises the RMS (positive = the "
                    "simulation is ahead); a diagnostic, never applied to the scores.", ""]
        self._fronts(cases, scores)
        self._heights(cases, scores)
        self._marin(cases, scores)
        self._datasets(cases, runs, scores)
        df = pd.DataFrame(self.rows, columns=["case", "dataset", "observable", "spacing", "impl", "threads",
                                              "precision", "machine", "rms", "max", "unit", "extra",
                                              "record_id"])
        p = self.out / "validation.csv"
        write_csv(df, p, root=self.out, index=False, float_format="%.6g")
        self.files.append(p)
        return Part(self.md, self.files)

    def _row(self, c, r, dataset, observable, rms, mx, unit, extra=""):
        self.rows.append({"case": c.name, "dataset": dataset, "observable": observable,
                          "spacing": c.spacing, "impl": r["impl"]["name"], "threads": r["impl"]["threads"],
                          "precision": r["impl"]["precision"], "machine": run_label(r).split("(")[-1][:-1],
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
            if ref and not expdata.is_file_reference(ref):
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
                    curves.append((run_label(r), np.asarray(s["front_T"], float) * math.sqrt(ds.time_factor / 2),
                                   np.asarray(s["front_Z"], float)))
                tol = 0.5 * c.spacing / max(1e-9, (r["observables"].get("front_L") or 1.0)) if curves else 0
                for g in agreeing_groups(curves, tol):
                    n = max(1, len(g["x"]) // 12)
                    ax.plot(g["x"], g["y"], STYLES[k % 4], marker=MARKERS[k % 8], markevery=(k % n, n), ms=3.5,
                            lw=1.2, label=f"{c.name}, l0={c.spacing:g}: {group_label(g['labels'])}")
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
                self.md += [f"dam_break_3d front: RMS {min(r3):.4f}–{max(r3):.4f} over {len(r3)} runs.", ""]

    def _heights(self, cases, scores):
        g = 9.8
        by_ds: dict = {}
        for c in cases:
            ref = named_references(c).get("column_height")
            if ref and not expdata.is_file_reference(ref):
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
                    curves.append((run_label(r), np.asarray(s["t"]) * ds.time_scale(g, col["a"]),
                                   np.asarray(s["colh_m"]) / col["height"]))
                h0 = max(1e-9, c.spacing * 0 + max((r["observables"]["measurements"]["column"]["height"]
                                                    for r, _ in scores[c.name]
                                                    if (r["observables"].get("measurements") or {}).get("column")),
                                                   default=1.0))
                for gr in agreeing_groups(curves, 0.5 * c.spacing / h0):
                    n = max(1, len(gr["x"]) // 12)
                    ax.plot(gr["x"], gr["y"], STYLES[k % 4], marker=MARKERS[k % 8], markevery=(k % n, n),
                            ms=3.5, lw=1.2, label=f"{c.name}, l0={c.spacing:g}: {group_label(gr['labels'])}")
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
        for c in cases:
            refs = {k: v for k, v in named_references(c).items() if not any(
                expdata.is_file_reference(x) for x in (v if isinstance(v, list) else [v]))}
            if "gauges" not in refs and "sensors" not in refs and "probes" not in refs:
                continue
            runs = {}
            for r, sc in scores[c.name]:
                for name, e in (sc.get("probes") or {}).items():
                    self._row(c, r, "marin_kleefsman_2005", f"{name} (highest particle, legacy)",
                              e["rms_m"], e["max_m"], "m", f"{e['n_points']} outputs, 0-{r['steps'] * c.dt:.0f} s")
                if not sc.get("measurements_current"):
                    continue
                runs[run_label(r)] = r["series"]
                for name, e in (sc.get("gauges") or {}).items():
                    self._row(c, r, e["dataset"], f"{name} gauge", e["rms"], e["max"], "m",
                              f"0-6 s; max height sim {e['max_sim_m']:.3f} / exp {e['max_exp_m']:.3f} m")
                for name, e in (sc.get("sensors") or {}).items():
                    w = e.get("wall_face")
                    self._row(c, r, e["dataset"], f"{name} sensor", e["rms"], e["max"], "Pa",
                              f"raw RMS {e['rms_raw']:.0f}; impact {e.get('impact_dt', float('nan')):+.3f} s; "
                              f"peak {e['peak_sim']:.0f} at {e['t_peak_sim']:.3f} s vs "
                              f"{e['peak_exp']:.0f} at {e['t_peak_exp']:.3f} s (x{e['peak_ratio']:.2f}); plateau "
                              f"x{e.get('plateau_ratio', float('nan')):.2f}"
                              + (f"; wall-face read: peak x{w['peak_ratio']:.2f}, plateau "
                                 f"x{w['plateau_ratio']:.2f}" if w else ""))
            self.md += [f"### MARIN / SPHERIC Test 2: `{c.name}` (l0 = {c.spacing:g} m)", ""]
            for what in ("gauges", "sensors"):
                if what in refs and runs:
                    png = plot_marin(runs, c, self.out / f"validation_{c.name}_{what}.png", what)
                    self.files.append(png)
                    self.md += [f"![]({png.name})", ""]
            rows = self._md_rows(lambda x: x["case"] == c.name)
            self.md += [fmt.md_table(rows, self.HEAD) if rows else "_no current full run_", ""]
            if not runs:
                self.md += ["_No current full run with the gauges and sensors (run `emps validate "
                            f"{c.name} --impl openmp --threads 2`)._", ""]

    def _datasets(self, cases, runs, scores):
        """The cases' own data-set files (harness/studies/dataset_scores.py): one table, one
        figure per case and file."""
        from emps_bench.harness.studies.validate_plots import plot_datasets
        first, md_at = len(self.rows), len(self.md)
        for c in cases:
            scored = [(r, sc) for r, sc in scores[c.name] if sc.get("datasets")]
            if not scored:
                continue
            for r, sc in scored:
                for label, e in sc["datasets"].items():
                    if e.get("missing"):
                        continue
                    ts = e.get("time_shift") or {}
                    extra = (f"{e['n_points']} points, {e['time_unit']} in {e['t_from']:.3g}-"
                             f"{e['t_to']:.3g} ({e['t_from_s']:.3g}-{e['t_to_s']:.3g} s); best time "
                             f"shift {ts.get('shift', float('nan')):+.3g} (diagnostic)")
                    if "peak_sim" in e:
                        extra += (f"; {e['filter']}; peak {e['peak_sim']:.3g} at {e['t_peak_sim_s']:.3f} s "
                                  f"vs {e['peak_exp']:.3g} at {e['t_peak_exp_s']:.3f} s")
                    self._row(c, r, e["dataset"], label, e["rms"], e["max"], e["unit"], extra)
            recs = {run_label(r): r for r, _ in scored}
            for p in plot_datasets(recs, c, self.out / "validation", "all"):
                self.files.append(p)
                self.md += [f"![{c.name}: {p.stem}]({p.relative_to(self.out)})", ""]
        if len(self.rows) > first:
            mine = self.rows[first:]
            self.md[md_at:md_at] = [
                "### The cases' own data sets", "",
                "Data-set files named by a case (a CSV with a header block: citation, kind, each "
                "column's unit or scaling, the scales; `harness/case/datafile.py`), scored in the "
                "data set's own units at its points inside the simulated time range:", "",
                fmt.md_table(self._md_rows(lambda x: any(x is y for y in mine)), self.HEAD), ""]
