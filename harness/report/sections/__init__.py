"""The sections of `emps report`, one module each. A section is a class with

    order       its place in README.md (ascending)
    writes      the files under reports/ it always writes (besides any it names at build)
    build(ctx)  -> harness.report.context.Part: its Markdown lines and the files it wrote

SECTIONS is the one list `emps report` walks: a new table is a new module here and its
entry below."""

from emps_bench.harness.report.sections import (
    comparison,
    convergence,
    figure4,
    figure6,
    figure7,
    figure8,
    figureA1,
    front_rms,
    headline,
    not_rebuilt,
    preamble,
    records,
    size,
    stale,
    table1,
    table2,
    table2_gpu,
    validation,
    validation_notes,
)

SECTIONS = (
    comparison.Comparison,
    convergence.Convergence,
    figure4.Figure4,
    figure6.Figure6,
    figure7.Figure7,
    figure8.Figure8,
    figureA1.FigureA1,
    front_rms.FrontRMS,
    headline.Headline,
    not_rebuilt.NotRebuilt,
    preamble.Preamble,
    records.Records,
    size.Size,
    stale.Stale,
    table1.Table1,
    table2.Table2,
    table2_gpu.Table2GPU,
    validation.Validation,
    validation_notes.ValidationNotes,
)
