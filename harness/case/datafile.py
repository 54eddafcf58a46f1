"""The data-set file format: CSV with a '#' header block that says what the numbers are.

A data set is one file (`.csv`, or `.csv.gz` for long series). Lines starting with '#'
form its header; the first other non-blank line is the CSV column row, the rest are data.
Header lines of the form `# key: value` with one of the keys below are read; every other
header line is free text (kept, shown as the citation block).

    # citation: Koshizuka, S. & Oka, Y. (1996) ... Nucl. Sci. Eng. 123:421-434
    # kind: front                    front | column_height | gauge_height | sensor_pressure
    # column T: time, T = t sqrt(2 g / L)
    # column Z: front position from the back wall, Z = z / L
    # scale L: 0.146 m               or: width of block column / height of block column
    # uncertainty: +-0.05 in T and Z (digitised from a figure)
    # label: Koshizuka & Oka 1996, front      (optional: the legend text)

Every CSV column needs a `column` line: what it is, then its unit in brackets
(`[s]`, `[ms]`, `[m]`, `[mm]`, `[cm]`, `[Pa]`, `[kPa]`, `[mbar]`, `[bar]`), or its scaling
after '=': time `t sqrt(g / S)` or `t sqrt(k g / S)`, a length `x / S` (any lower-case
letter or name: z, h, eta, ...), a pressure `p / (rho g S)`, with S a `scale` line (metres,
or the width / height of a named fluid block of the case, as the lattice made it). A text
column is declared `column NAME: text`. Exactly one column is the time; the others are the
values (lengths for front, column_height and gauge_height data, pressures for
sensor_pressure data).

The reader is bounded: a regular file, at most MAX_BYTES on disk (and MAX_TEXT_BYTES of
text once decompressed), at most MAX_ROWS data rows; every number finite; the time column
non-decreasing. A malformed file raises DatasetError naming the file and the line.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import re
import stat
from pathlib import Path

import numpy as np

from emps_bench.harness.core.errors import BadInput

MAX_BYTES = 32 * 2**20          # on disk
MAX_TEXT_BYTES = 128 * 2**20    # once decompressed
MAX_ROWS = 2_000_000
MAX_LINE = 100_000              # characters of one line

KINDS = ("front", "column_height", "gauge_height", "sensor_pressure")
# the observable of a case that each kind is scored against
KIND_OBSERVABLE = {"front": "front", "column_height": "column_height",
                   "gauge_height": "gauges", "sensor_pressure": "sensors"}
KIND_QUANTITY = {"front": "length", "column_height": "length", "gauge_height": "length",
                 "sensor_pressure": "pressure"}
UNITS = {"s": ("time", 1.0), "ms": ("time", 1e-3),
         "m": ("length", 1.0), "mm": ("length", 1e-3), "cm": ("length", 1e-2),
         "Pa": ("pressure", 1.0), "kPa": ("pressure", 1e3), "mbar": ("pressure", 100.0),
         "bar": ("pressure", 1e5)}
KEYS = ("citation", "kind", "column", "scale", "uncertainty", "label", "source", "digitised")

_TIME = re.compile(r"^t\*?sqrt\((?:([0-9]*\.?[0-9]+)\*?)?g/([A-Za-z][A-Za-z0-9_]*)\)$")
_LENGTH = re.compile(r"^([a-z][a-z0-9_]*)/([A-Za-z][A-Za-z0-9_]*)$")
_PRESSURE = re.compile(r"^p/\(rho\*?g\*?([A-Za-z][A-Za-z0-9_]*)\)$")
_BLOCK_SCALE = re.compile(r"^(width|height) of block ([a-z0-9_]{1,64})$")
_METRES = re.compile(r"^([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*m$")


class DatasetError(BadInput):
    """A data-set file is missing, too large, or malformed; the message names the file and
    the line (or the header field)."""


def _fail(path, line, msg: str):
    where = f"{path}:{line}" if line else f"{path}"
    raise DatasetError(f"data set {where}: {msg}")


def read_text(path: Path) -> str:
    """The whole text of a data-set file, bounded (regular file, size limits, UTF-8)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        _fail(path, None, "no such file")
    except OSError as exc:
        _fail(path, None, f"cannot be read: {exc.strerror or exc}")
    if not stat.S_ISREG(st.st_mode):
        _fail(path, None, "not a regular file; allowed: a .csv or .csv.gz file")
    if st.st_size > MAX_BYTES:
        _fail(path, None, f"{st.st_size:,} bytes; allowed: at most {MAX_BYTES:,}")
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as f:
                raw = f.read(MAX_TEXT_BYTES + 1)
        else:
            with open(path, "rb") as f:
                raw = f.read(MAX_BYTES + 1)
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        _fail(path, None, f"cannot be read: {exc}")
    if len(raw) > MAX_TEXT_BYTES:
        _fail(path, None, f"more than {MAX_TEXT_BYTES:,} bytes of text; allowed: at most that")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        _fail(path, line, f"not UTF-8 text (byte {exc.start}); allowed: a UTF-8 CSV file")


def split(path: Path, text: str) -> tuple[list, list, int]:
    """(header lines as (line number, text), body lines as (line number, text), the column
    row's line number)."""
    header, body = [], []
    for n, ln in enumerate(text.splitlines(), start=1):
        if len(ln) > MAX_LINE:
            _fail(path, n, f"a line of {len(ln):,} characters; allowed: at most {MAX_LINE:,}")
        if ln.startswith("#"):
            if not body:
                header.append((n, ln[1:].strip()))
            continue
        if ln.strip():
            body.append((n, ln))
    if not body:
        _fail(path, None, "no column row and no data; allowed: a CSV column row after the header")
    if len(body) - 1 > MAX_ROWS:
        _fail(path, body[MAX_ROWS + 1][0], f"more than {MAX_ROWS:,} data rows")
    return header, body, body[0][0]


def columns(path: Path, body: list, text_cols=()) -> dict:
    """name -> array (float, or str for the declared text columns) from the CSV lines."""
    reader = csv.reader(io.StringIO("\n".join(ln for _, ln in body)))
    rows = list(reader)
    names = [c.strip() for c in rows[0]]
    line0 = body[0][0]
    if len(set(names)) != len(names) or any(not c for c in names):
        _fail(path, line0, f"column row {names}: names must be non-empty and unique")
    data = {c: [] for c in names}
    for (n, _), row in zip(body[1:], rows[1:]):
        if len(row) != len(names):
            _fail(path, n, f"{len(row)} fields; the column row has {len(names)} ({', '.join(names)})")
        for c, v in zip(names, row):
            data[c].append((n, v.strip()))
    out = {}
    for c, vals in data.items():
        if c in text_cols:
            out[c] = np.array([v for _, v in vals])
            continue
        arr = np.empty(len(vals))
        for i, (n, v) in enumerate(vals):
            if v == "":
                arr[i] = math.nan
                continue
            try:
                arr[i] = float(v)
            except ValueError:
                _fail(path, n, f"column {c}: {v[:40]!r} is not a number")
            if math.isinf(arr[i]) or (math.isnan(arr[i]) and v.lower() != "nan"):
                _fail(path, n, f"column {c}: {v[:40]!r} is not a finite number")
        out[c] = arr
    return out


def _scaling(path, n, name: str, text: str) -> dict:
    """A column's definition: {'what', 'quantity', 'factor' (to SI) | 'scale', 'k'}."""
    what, _, rest = text.partition(",")
    m = re.search(r"\[([A-Za-z]+)\]\s*$", text)
    if text.strip().lower() == "text":
        return {"what": "text", "quantity": "text"}
    if m:
        unit = m.group(1)
        if unit not in UNITS:
            _fail(path, n, f"column {name}: unit [{unit}]; allowed: {', '.join(f'[{u}]' for u in UNITS)}")
        q, f = UNITS[unit]
        return {"what": text[:m.start()].strip().rstrip(","), "quantity": q, "factor": f,
                "unit": unit, "text": f"{unit}"}
    if "=" not in text:
        _fail(path, n, f"column {name}: no unit and no scaling; allowed: 'what it is [unit]' or "
                       f"'what it is, {name} = <scaling>' (t sqrt(g / S), x / S, p / (rho g S))")
    lhs, _, expr = text.rpartition("=")
    lhs = lhs.split(",")[-1].strip()
    if lhs and lhs != name:
        _fail(path, n, f"column {name}: the scaling defines '{lhs}', not '{name}'")
    e = re.sub(r"\s+", "", expr)
    desc = what.strip() if rest else name
    if (t := _TIME.match(e)):
        return {"what": desc, "quantity": "time", "k": float(t.group(1) or 1.0), "scale": t.group(2),
                "text": f"{name} = {expr.strip()}"}
    if (p := _PRESSURE.match(e)):
        return {"what": desc, "quantity": "pressure", "scale": p.group(1),
                "text": f"{name} = {expr.strip()}"}
    if (ln := _LENGTH.match(e)):
        return {"what": desc, "quantity": "length", "scale": ln.group(2),
                "text": f"{name} = {expr.strip()}"}
    _fail(path, n, f"column {name}: scaling '{expr.strip()}' is not one of t sqrt(g / S), "
                   "t sqrt(k g / S), x / S, p / (rho g S)")


def parse_header(path: Path, header: list, names: list) -> dict:
    """The data set's definition from its header lines; DatasetError naming the line."""
    meta: dict = {"columns": {}, "scales": {}, "free": [], "citation": []}
    seen_at: dict = {}
    for n, ln in header:
        key, sep, val = ln.partition(":")
        key, val = key.strip(), val.strip()
        head = key.split(" ")[0].lower() if sep else ""
        if head not in KEYS:
            meta["free"].append(ln)
            continue
        if head == "column":
            name = key[len("column"):].strip()
            if not name:
                _fail(path, n, "'column' needs a column name: '# column NAME: what [unit]'")
            meta["columns"][name] = {**_scaling(path, n, name, val), "line": n}
        elif head == "scale":
            name = key[len("scale"):].strip()
            s = val.lower()
            if (b := _BLOCK_SCALE.match(s)):
                meta["scales"][name] = {"block": b.group(2), "dim": b.group(1), "text": val}
            elif (mm := _METRES.match(s)):
                v = float(mm.group(1))
                if not (0 < v < 1e4):
                    _fail(path, n, f"scale {name}: {val}; allowed: a length in (0, 1e4) m")
                meta["scales"][name] = {"m": v, "text": val}
            else:
                _fail(path, n, f"scale {name}: '{val}'; allowed: '<number> m', 'width of block "
                               "NAME' or 'height of block NAME'")
        elif head == "kind":
            if val not in KINDS:
                _fail(path, n, f"kind: '{val}'; allowed: {', '.join(KINDS)}")
            meta["kind"] = val
        elif head == "citation":
            meta["citation"].append(val)
        else:
            meta[head] = val
        seen_at[head] = n
        meta["free"].append(ln)
    if not meta["citation"]:
        _fail(path, None, "header: no '# citation: ...' line (where the numbers come from)")
    if "kind" not in meta:
        _fail(path, None, f"header: no '# kind: ...' line; allowed: {', '.join(KINDS)}")
    cols = meta["columns"]
    for c in names:
        if c not in cols:
            _fail(path, None, f"header: no '# column {c}: ...' line (what column {c} is, its unit "
                              "or its scaling)")
    for c in cols:
        if c not in names:
            _fail(path, cols[c]["line"], f"column {c} is described but the column row has "
                                         f"{', '.join(names)}")
    times = [c for c in names if cols[c]["quantity"] == "time"]
    if len(times) != 1:
        _fail(path, None, f"header: {len(times)} time columns ({', '.join(times) or 'none'}); "
                          "allowed: exactly one")
    want = KIND_QUANTITY[meta["kind"]]
    values = [c for c in names if cols[c]["quantity"] not in ("time", "text")]
    if not values:
        _fail(path, None, f"header: no value column; a {meta['kind']} data set needs a {want} column")
    for c in values:
        if cols[c]["quantity"] != want:
            _fail(path, cols[c]["line"], f"column {c} is a {cols[c]['quantity']}; a {meta['kind']} "
                                         f"data set's values are {want}s")
    for c in names:
        sc = cols[c].get("scale")
        if sc and sc not in meta["scales"]:
            _fail(path, cols[c]["line"], f"column {c}: scale '{sc}' has no '# scale {sc}: ...' line "
                                         "(a length in m, or the width / height of a block)")
    meta["time"], meta["values"] = times[0], values
    return meta


def check_time(path: Path, t: np.ndarray, col: str, body: list) -> None:
    bad = np.nonzero(np.diff(t) < 0)[0]
    if len(bad):
        _fail(path, body[int(bad[0]) + 2][0], f"column {col} (time) decreases; allowed: "
                                              "non-decreasing time")
    nan = np.nonzero(~np.isfinite(t))[0]
    if len(nan):
        _fail(path, body[int(nan[0]) + 1][0], f"column {col} (time) is empty")
