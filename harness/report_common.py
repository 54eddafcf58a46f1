"""Shared pieces of the report sections: the implementations the tables are relative to,
figure helpers, the availability files."""

from __future__ import annotations

import json
from pathlib import Path

import impls

from .figsave import save_png

BASE, REF = impls.role_of("baseline"), impls.role_of("reference")
# Table 2's serial row on a machine: the baseline, its paper-style twin, then the other
# serial / parallel CPU implementations (at 1 thread), fastest first
SERIAL_PREF = list(dict.fromkeys(
    [BASE, impls.get(BASE).twin] + impls.by_speed(impls.with_role("parallel") + impls.with_role("serial"))))

DPI = 90
DAGGER = "†"


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _short(machine: str) -> str:
    s = machine.replace("(R)", "").replace("(TM)", "").replace("CPU ", "").replace("Processor", "")
    s = s.replace("NVIDIA ", "").replace("  ", " ").replace(" ,", ",").replace(" )", ")").strip()
    return s if len(s) <= 40 else s[:39] + "…"


def _rel(p: Path) -> str:
    """A path relative to the working directory when under it (reports name no home folder)."""
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def load_availability(root: Path) -> dict:
    """machine_id -> {impl: {'ok', 'reason'}} from results/availability/*.json."""
    out = {}
    for p in sorted((root / "availability").glob("*.json")):
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        mid = d.get("machine", {}).get("machine_id")
        if mid:
            out.setdefault(mid, {}).update(d.get("impls", {}))
    return out


def _no_data(ax, text):
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9,
            color="0.4", wrap=True)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    save_png(fig, path, dpi=DPI)
    _plt().close(fig)
    return path
