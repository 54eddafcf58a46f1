"""The one loader of experimental reference data (cases/data/*.csv).

Each file keeps its '#' citation header (the original publication and the
public source of the numbers); `load(name)` returns the header and columns.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .case import cases_dir

DATASETS = {
    "martin_moyce_1952_n2eq2": "martin_moyce_1952_n2eq2_front_table.csv",
    "marin_kleefsman_2005": "marin_kleefsman_2005_water_height_H2_H4.csv",
}
# Martin & Moyce: the 'ocellaris' transcription (Table 2 and 6) is used; the
# 'lethe' one agrees within 0.02 in T and 0.01 in Z.
PRIMARY_SOURCE = {"martin_moyce_1952_n2eq2": "ocellaris"}


@dataclass
class Dataset:
    name: str
    path: Path
    header: list
    columns: dict

    @property
    def citation(self) -> str:
        return "\n".join(self.header)


def load(name: str) -> Dataset:
    if name not in DATASETS:
        raise KeyError(f"unknown dataset '{name}'; allowed: {', '.join(DATASETS)}")
    path = cases_dir() / "data" / DATASETS[name]
    header, rows = [], []
    with open(path) as f:
        lines = [ln for ln in f]
    body = []
    for ln in lines:
        if ln.startswith("#"):
            header.append(ln[1:].strip())
        elif ln.strip():
            body.append(ln)
    reader = csv.DictReader(body)
    rows = list(reader)
    cols = {}
    for key in reader.fieldnames or []:
        vals = [r[key] for r in rows]
        try:
            cols[key] = np.array([float(v) for v in vals])
        except ValueError:
            cols[key] = np.array(vals)
    src = PRIMARY_SOURCE.get(name)
    if src and "source" in cols:
        keep = cols["source"] == src
        cols = {k: v[keep] for k, v in cols.items()}
    return Dataset(name=name, path=path, header=header, columns=cols)
