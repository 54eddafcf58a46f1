"""Why an implementation did not run, said short: one line per reason and machine, with the
implementations that share it (the full text stays in results/availability/<machine>.json
and in `emps list`)."""

from __future__ import annotations

import re
from typing import Iterable, Optional

from emps_bench import impls

MAX_LEN = 70
_GPU = re.compile(r"\b(cuda|gpu|nvidia|nvml|driver)\b", re.I)


def short(reason: Optional[str]) -> str:
    """One short clause for a table footnote: a missing GPU or driver is said one way for
    every implementation; anything else is its first clause, cut at MAX_LEN characters."""
    text = " ".join(str(reason or "unknown reason").split())
    text = re.sub(r"^not run here:\s*", "", text)
    text = re.sub(r"^[\w.-]+ is not available here:\s*", "", text)
    if _GPU.search(text):
        return "no usable CUDA GPU or driver"
    if text.startswith("not installed or not built"):
        return "not installed or not built"
    first = re.split(r"(?<=[.;])\s|:\s", text, maxsplit=1)[0].rstrip(".;")
    return first if len(first) <= MAX_LEN else first[:MAX_LEN - 3].rstrip() + "..."


def grouped(reasons: dict) -> list[tuple[str, list[str]]]:
    """name -> reason, as (short reason, names in report order), in the order of each
    reason's first implementation."""
    out: dict[str, list[str]] = {}
    for name in sorted(reasons, key=impls.rank):
        out.setdefault(short(reasons[name]), []).append(name)
    return list(out.items())


def lines(reasons: dict, prefix: str = "not run here") -> Iterable[str]:
    """`not run here: a, b: reason`, one line per short reason."""
    for why, names in grouped(reasons):
        yield f"{prefix}: {', '.join(names)}: {why}"
