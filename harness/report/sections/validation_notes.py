"""Notes on the spec and the reference data (where the spec's observables and the data sets'
conventions need a word), closing the validation part of the report."""

from __future__ import annotations

from emps_bench.harness.report.context import Context, Part


class ValidationNotes:
    order = 124
    writes = ()

    def build(self, ctx: Context) -> Part:
        return Part(["### Notes on the spec and the data", "",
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
                    "digitizations and are drawn, not scored.", ""])
