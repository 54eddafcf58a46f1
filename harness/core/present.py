"""Figures and text, written one way: every PNG of the project goes through `save_figure` /
`save_png` (a PNG quantised to a 256-colour palette with Pillow, which matplotlib requires,
so committed reports stay small; line plots lose nothing visible), every table through
`md_table` / `text_table`, every number in a table through `fnum` / `fmt_value`."""

from __future__ import annotations

import math
from pathlib import Path


# --------------------------------------------------------------------------- figures
def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def compact_png(data: bytes) -> bytes:
    """A PNG with a 256-colour palette (adaptive), optimised."""
    import io
    from PIL import Image
    with Image.open(io.BytesIO(data)) as im:
        q = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    buf = io.BytesIO()
    q.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def save_png(fig, path, root=None, **kwargs) -> Path:
    """fig.savefig to memory, compacted, then written through the one confinement (under root,
    default its folder: atomically, never through a link)."""
    import io
    from emps_bench.harness.core.paths import write_output
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **kwargs)
    return write_output(path, compact_png(buf.getvalue()), root=root)


def save_figure(fig, path, *, dpi: int, root=None, **kwargs) -> Path:
    """Lay out, save (compacted) and close a figure; the folders are made (under root, default
    its folder) without following links."""
    path = Path(path)
    fig.tight_layout()
    try:
        save_png(fig, path, root=root, dpi=dpi, **kwargs)
    finally:
        pyplot().close(fig)
    return path


def no_data(ax, text: str) -> None:
    """A panel that says why it is empty."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9,
            color="0.4", wrap=True)


# --------------------------------------------------------------------------- text
def write_csv(df, path, root=None, **kwargs) -> Path:
    """A data frame as CSV through the one confinement (atomically, never through a link)."""
    from emps_bench.harness.core.paths import write_output
    return write_output(path, df.to_csv(None, **kwargs), root=root)


def short_machine(name: str) -> str:
    """A CPU or GPU model name without trade marks and filler, at most 40 characters."""
    s = (name or "?").replace("(R)", "").replace("(TM)", "").replace("CPU ", "").replace("Processor", "")
    s = s.replace("NVIDIA ", "").replace("  ", " ").replace(" ,", ",").replace(" )", ")").strip()
    return s if len(s) <= 40 else s[:39] + "…"


def rel_path(p) -> str:
    """A path relative to the working directory when under it (reports name no home folder)."""
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def fmt_value(x, fmt: str) -> str:
    """format(x, fmt); '-' for None, 'nan' for a non-finite float, str(x) when it won't format."""
    if x is None:
        return "-"
    try:
        if isinstance(x, float) and not math.isfinite(x):
            return "nan"
        return format(x, fmt)
    except (TypeError, ValueError):
        return str(x)


def fnum(x, fmt="{:.3g}", none="-") -> str:
    """fmt.format(x); `none` for None, NaN and inf (pandas' NA too)."""
    if x is None:
        return none
    try:
        if isinstance(x, float) and not math.isfinite(x):
            return none
    except TypeError:
        return str(x)
    try:
        import pandas as pd
        if pd.isna(x):
            return none
    except (ImportError, TypeError, ValueError):
        pass
    return fmt.format(x)


def fsec(x) -> str:
    if x is None:
        return "-"
    return fnum(x, "{:,.2f}") if x < 1e4 else fnum(x, "{:,.0f}")


def md_table(rows: list[list], headers: list[str]) -> str:
    """A Markdown table; '|' and newlines inside cells are escaped."""
    def esc(v):
        return str(v).replace("|", "\\|").replace("\n", " ")
    lines = ["| " + " | ".join(esc(h) for h in headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(esc(v) for v in r) + " |")
    return "\n".join(lines)


def text_table(rows: list[list], headers: list[str]) -> str:
    """A plain-text table for the terminal: first column left-aligned, the rest right."""
    cells = [[str(h) for h in headers]] + [[str(v) for v in r] for r in rows]
    w = [max(len(c[i]) for c in cells) for i in range(len(headers))]
    out = []
    for k, c in enumerate(cells):
        out.append("  ".join(v.rjust(w[i]) if i else v.ljust(w[i]) for i, v in enumerate(c)))
        if k == 0:
            out.append("  ".join("-" * x for x in w))
    return "\n".join(out)
