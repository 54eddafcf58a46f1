"""`emps compare A B`: is B faster or slower than A, and is the difference real?

    emps compare A B [--case NAME[,NAME]] [--impl NAME[,NAME]] [--threshold 0.05]
                     [--results DIR] [--json]

A and B each select records: a commit (a prefix of the records' source commit, or any
name git resolves here, e.g. HEAD~1), a machine (its id or slug), or a record id; write
commit:X, machine:X or record:X to say which. Only like is compared with like: records
pair when they share the case (name and hash), implementation, threads, precision, solver
options and steps measured, and, unless A and B are machines or records, the machine.
Between machines or records like code pairs with like: the records of the newest
implementation version both sides ran are pooled, and a group whose versions differ is not
paired (listed with both versions and which is older). Between commits the newest version
of each side is pooled, and a pair whose versions differ says so and which side is older;
what could not be paired is listed with the reason.

Per pair: B/A, the ratio of the per-step medians, with a bootstrap confidence interval
(BOOTSTRAP_RESAMPLES resamples, seeded: the same records give the same interval; the
records of a side are resampled, then the per-step samples of each, so several runs of one
side bring the run-to-run spread in; with one run the interval is that run's noise only,
and the notes say so). A pair is 'slower' when the interval lies above 1 and B/A exceeds
1 + threshold, 'faster' when it lies below 1 and B/A is under 1 / (1 + threshold), else
'not significant'. Records made before samples were kept are compared by their medians
only ('no samples: significance unknown'). A run whose timing was unstable (busy machine,
wide spread) is named in the notes.

Exit status: 0 when nothing got significantly slower, 1 when something did (for CI),
2 when a selector matches nothing usable (one line naming it and what was found).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core import present as fmt
from emps_bench.harness.store import keys, machine
from emps_bench.harness.store import rows as tables
from emps_bench.harness.store.noise import unstable_reason
from emps_bench.harness.store.results import read_records, results_dir

DEFAULT_THRESHOLD = 0.05       # a change smaller than 5 % is never flagged
CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20240601
MIN_SAMPLES = 5                # per side; fewer: significance unknown
KINDS = ("commit", "machine", "record")


class SelectorError(BadInput):
    """A selector matches no usable record (exit status 2)."""


@dataclass
class Side:
    selector: str
    kind: str
    label: str
    records: list = field(default_factory=list)


def _commit(r: dict) -> Optional[str]:
    c = (r.get("source") or {}).get("commit")
    return c if isinstance(c, str) else None


def _git_resolve(name: str) -> Optional[str]:
    """The full commit of a name git knows here (HEAD~1, a branch, a tag), or None."""
    if name.startswith("-"):
        return None
    root = Path(__file__).resolve().parents[2]
    out = machine._run(["git", "-C", str(root), "rev-parse", "--verify", "--quiet",
                        f"{name}^{{commit}}"])
    return out if re.fullmatch(r"[0-9a-f]{40}", out or "") else None


def _by_commit(prefix: str, recs: list[dict]) -> dict:
    p = prefix.lower()
    found: dict = {}
    for r in recs:
        c = _commit(r)
        if c and c.lower().startswith(p):
            found.setdefault(c, []).append(r)
    return found


def resolve(selector: str, recs: list[dict]) -> Side:
    """The records a selector names (SelectorError when none, or when it is ambiguous)."""
    kind, _, value = selector.partition(":")
    if kind not in KINDS or not value:
        kind, value = None, selector
    value = value.strip()
    if not value:
        raise SelectorError(f"selector {selector!r}: empty")
    hits: dict = {}
    if kind in (None, "record"):
        rs = [r for r in recs if r.get("id") == value]
        if rs:
            hits["record"] = (f"record {value}", rs)
    if kind in (None, "machine"):
        rs = [r for r in recs if value in ((r.get("machine") or {}).get("machine_id"),
                                           (r.get("machine") or {}).get("machine_slug"))]
        if rs:
            hits["machine"] = (f"machine {rs[0]['machine'].get('machine_slug') or value}", rs)
    if kind in (None, "commit"):
        found = _by_commit(value, recs) if re.fullmatch(r"[0-9A-Fa-f]{4,40}", value) else {}
        if not found:
            full = _git_resolve(value)
            found = _by_commit(full, recs) if full else {}
        if len(found) > 1:
            raise SelectorError(f"selector {selector!r}: the commit prefix matches "
                                f"{len(found)} commits ({', '.join(sorted(c[:12] for c in found))}); "
                                "give more digits")
        if found:
            c, rs = next(iter(found.items()))
            hits["commit"] = (f"commit {c[:12]}", rs)
    if not hits:
        raise SelectorError(f"selector {selector!r}: no {kind or 'record id, machine or commit'} "
                            f"matches it among {len(recs)} records ({_known(recs)})")
    if len(hits) > 1:
        raise SelectorError(f"selector {selector!r} is ambiguous: it names a "
                            f"{' and a '.join(sorted(hits))}; write "
                            f"{' or '.join(k + ':' + value for k in sorted(hits))}")
    k, (label, rs) = next(iter(hits.items()))
    return Side(selector, k, label, rs)


def _known(recs: list[dict]) -> str:
    commits = sorted({c[:10] for c in map(_commit, recs) if c})
    slugs = sorted({(r.get("machine") or {}).get("machine_slug") or "?" for r in recs})
    out = []
    if commits:
        out.append(f"commits {', '.join(commits[:6])}" + (", ..." if len(commits) > 6 else ""))
    if slugs:
        out.append(f"machines {', '.join(slugs[:4])}" + (", ..." if len(slugs) > 4 else ""))
    return "; ".join(out) or "none"


def _usable(side: Side, cases: Optional[set], impl_names: Optional[set]) -> list[dict]:
    """The side's ok records with a per-step median, within --case / --impl (SelectorError
    naming the selector and what it found when none is left)."""
    rs = [r for r in side.records if r.get("status") == "ok"
          and ((r.get("timings") or {}).get("per_step_s") or {}).get("median")]
    n_ok = len(rs)
    if cases:
        rs = [r for r in rs if (r.get("case") or {}).get("name") in cases]
    if impl_names:
        rs = [r for r in rs if (r.get("impl") or {}).get("name") in impl_names]
    if not rs:
        what = (f"{len(side.records)} records, {n_ok} of them timed runs (status ok)"
                + (f", none of case {', '.join(sorted(cases))}" if cases and n_ok else "")
                + (f", none of implementation {', '.join(sorted(impl_names))}"
                   if impl_names and n_ok else ""))
        raise SelectorError(f"selector {side.selector!r} ({side.label}): nothing to compare: {what}")
    return rs


# --- grouping ------------------------------------------------------------------------

def group_key(r: dict, with_machine: bool) -> tuple:
    imp, case = r.get("impl") or {}, r.get("case") or {}
    k = (case.get("name"), case.get("hash"), imp.get("name"), imp.get("threads"),
         imp.get("precision"),
         keys.extra_key(imp.get("extra"), (r.get("tags") or {}).get("conditions")), r.get("steps"))
    return k + (((r.get("machine") or {}).get("machine_id"),) if with_machine else ())


def _label(k: tuple) -> dict:
    extra, _, cond = k[5].partition("|")            # solver options | run conditions
    return {"case": k[0], "case_hash": k[1], "impl": k[2], "threads": k[3], "precision": k[4],
            "options": tables.options_label(json.loads(extra),
                                            json.loads(cond) if cond else None) or None,
            "steps": k[6],
            **({"machine_id": k[7]} if len(k) > 7 else {})}


def _groups(recs: list[dict], with_machine: bool) -> dict:
    """key -> {implementation version: its records, oldest first}."""
    g: dict = {}
    for r in recs:
        ver = (r.get("tags") or {}).get("impl_version")
        g.setdefault(group_key(r, with_machine), {}).setdefault(ver, []).append(r)
    for vs in g.values():
        for rs in vs.values():
            rs.sort(key=lambda r: r.get("date") or "")
    return g


def _newest(vs: dict) -> str:
    """The version of a group's newest record."""
    return max(vs, key=lambda v: vs[v][-1].get("date") or "")


def _match_versions(va: dict, vb: dict, like_code: bool) -> tuple:
    """(records of A, records of B, note or None, reason they cannot pair or None).
    Across machines or records (like_code) only equal implementation versions pair: the
    newest version both sides have. Between commits the code is what is compared: the newest
    of each side pair, and a note says when their versions differ and which side is older."""
    if like_code:
        common = [v for v in set(va) & set(vb) if v is not None]
        if common:
            v = max(common, key=lambda v: max(va[v][-1].get("date") or "", vb[v][-1].get("date") or ""))
            return va[v], vb[v], None, None
        a, b = _newest(va), _newest(vb)
        if a is None or b is None:
            who = " and ".join(s for s, v in (("A", a), ("B", b)) if v is None)
            return None, None, None, (f"{who} recorded no implementation version, so like code "
                                      "cannot be paired with like")
        older = "A" if (va[a][-1].get("date") or "") < (vb[b][-1].get("date") or "") else "B"
        return None, None, None, (f"implementation versions differ (A {a}, B {b}; {older} is the "
                                  "older code): a machine comparison would mix in a code change")
    a, b = _newest(va), _newest(vb)
    note = None
    if a != b:
        older = "A" if (va[a][-1].get("date") or "") < (vb[b][-1].get("date") or "") else "B"
        note = (f"implementation versions differ: A {a or 'unrecorded'}, B {b or 'unrecorded'} "
                f"({older} is the older code)")
    return va[a], vb[b], note, None


_FIELDS = ("case hash", "implementation", "threads", "precision", "solver options", "steps",
           "machine")


def _why_unpaired(k: tuple, other: dict) -> str:
    """What differs between an unpaired group and the closest group of the other side."""
    best, diff = None, None
    for o in other:
        if o[0] != k[0]:
            continue
        d = [i for i in range(1, len(k)) if k[i] != o[i]]
        if diff is None or len(d) < len(diff):
            best, diff = o, d
    if best is None:
        return "the other side has no record of this case"
    parts = []
    for i in diff:
        a, b = k[i], best[i]
        if i in (1, 5):
            parts.append(f"{_FIELDS[i - 1]} differs")
        else:
            parts.append(f"{_FIELDS[i - 1]} {a} vs {b}")
    return "nearest record of the other side: " + ", ".join(parts)


# --- statistics ----------------------------------------------------------------------

def _samples(rs: list[dict]) -> Optional[list]:
    """Each record's per-step samples (one array per record), or None when one has none."""
    parts = []
    for r in rs:
        s = ((r.get("timings") or {}).get("samples") or {}).get("per_step_s")
        v = np.asarray(s or [], float)
        v = v[np.isfinite(v) & (v > 0)]
        if not len(v):
            return None
        parts.append(v)
    return parts


def _resampled_medians(runs: list, resamples: int, rng) -> np.ndarray:
    """Bootstrap medians of pooled runs: the runs resampled with replacement, then the samples
    of each drawn run (so the spread between runs counts as well as the spread within one)."""
    if len(runs) == 1:
        v = runs[0]
        return np.median(v[rng.integers(0, len(v), (resamples, len(v)))], axis=1)
    n = np.array([len(v) for v in runs])
    pad = np.full((len(runs), n.max()), np.nan)
    for i, v in enumerate(runs):
        pad[i, :len(v)] = v
    drawn = rng.integers(0, len(runs), (resamples, len(runs)))               # runs
    pos = np.floor(rng.random((resamples, len(runs), n.max())) * n[drawn][..., None]).astype(int)
    vals = pad[drawn[..., None], pos]                                       # their samples
    vals[np.arange(n.max()) >= n[drawn][..., None]] = np.nan                # each run its own n
    return np.nanmedian(vals.reshape(resamples, -1), axis=1)


def bootstrap_ratio(a, b, resamples: int = BOOTSTRAP_RESAMPLES,
                    confidence: float = CONFIDENCE, seed: int = BOOTSTRAP_SEED) -> tuple:
    """(median(b) / median(a), low, high): the percentile bootstrap interval of the ratio of
    the pooled medians; a and b are arrays of samples or lists of them (one per run), seeded."""
    a = [np.asarray(a, float)] if not isinstance(a, list) else a
    b = [np.asarray(b, float)] if not isinstance(b, list) else b
    rng = np.random.default_rng(seed)
    r = _resampled_medians(b, resamples, rng) / _resampled_medians(a, resamples, rng)
    tail = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(r, [tail, 1.0 - tail])
    return float(np.median(np.concatenate(b)) / np.median(np.concatenate(a))), float(lo), float(hi)


def verdict(ratio: float, lo: Optional[float], hi: Optional[float], threshold: float) -> str:
    if lo is None or hi is None:
        return "unknown"
    if lo > 1.0 and ratio > 1.0 + threshold:
        return "slower"
    if hi < 1.0 and ratio < 1.0 / (1.0 + threshold):
        return "faster"
    return "not significant"


def compare_pair(ra: list[dict], rb: list[dict], threshold: float) -> dict:
    pa, pb = _samples(ra), _samples(rb)
    sa = np.concatenate(pa) if pa else None
    sb = np.concatenate(pb) if pb else None
    notes = []
    if sa is not None and sb is not None and min(len(sa), len(sb)) >= MIN_SAMPLES:
        ratio, lo, hi = bootstrap_ratio(pa, pb)
        ma, mb = float(np.median(sa)), float(np.median(sb))
        if len(pa) == 1 or len(pb) == 1:
            one = " and ".join(x for x, p in (("A", pa), ("B", pb)) if len(p) == 1)
            notes.append(f"one run of {one}: the interval is the noise within a run only")
    else:
        ma = float(np.median([r["timings"]["per_step_s"]["median"] for r in ra]))
        mb = float(np.median([r["timings"]["per_step_s"]["median"] for r in rb]))
        ratio, lo, hi = mb / ma, None, None
        if sa is None or sb is None:
            notes.append("no samples: significance unknown")
        else:
            notes.append(f"too few samples ({min(len(sa), len(sb))} < {MIN_SAMPLES}): "
                         "significance unknown")
    dirty = []
    for side, rs in (("A", ra), ("B", rb)):
        noisy = [(r["id"], unstable_reason(r)) for r in rs if unstable_reason(r)]
        if len(noisy) == 1 and len(rs) == 1:
            notes.append(f"{side} unstable: {noisy[0][1]}")
        elif noisy:
            notes.append(f"{side}: {len(noisy)} of {len(rs)} runs unstable "
                         f"(e.g. {noisy[-1][0]}: {noisy[-1][1]})")
        k = sum(1 for r in rs if (r.get("source") or {}).get("dirty"))
        if k:
            dirty.append(side if k == len(rs) else f"{k} of {len(rs)} runs of {side}")
    if dirty:
        notes.append(f"{' and '.join(dirty)} from a tree with uncommitted changes")
    v = verdict(ratio, lo, hi, threshold)
    if v == "not significant" and lo is not None and (lo > 1.0 or hi < 1.0):
        notes.append(f"real but within the {threshold:.0%} threshold")
    return {"a_ms_per_step": ma * 1e3, "b_ms_per_step": mb * 1e3, "ratio": ratio,
            "ci_low": lo, "ci_high": hi, "verdict": v,
            "a_records": [r["id"] for r in ra], "b_records": [r["id"] for r in rb],
            "a_samples": int(len(sa)) if sa is not None else 0,
            "b_samples": int(len(sb)) if sb is not None else 0, "notes": notes}


def compare(a: Side, b: Side, threshold: float = DEFAULT_THRESHOLD,
            cases: Optional[set] = None, impl_names: Optional[set] = None) -> dict:
    ra, rb = _usable(a, cases, impl_names), _usable(b, cases, impl_names)
    with_machine = a.kind == "commit" and b.kind == "commit"
    ga, gb = _groups(ra, with_machine), _groups(rb, with_machine)
    rows, unpaired = [], []
    for k in sorted(set(ga) & set(gb), key=lambda k: tuple(str(x) for x in k)):
        xa, xb, note, why = _match_versions(ga[k], gb[k], like_code=not with_machine)
        if why:
            for side, vs in (("A", ga[k]), ("B", gb[k])):
                unpaired.append({"side": side, **_label(k), "reason": why,
                                 "records": [r["id"] for rs in vs.values() for r in rs]})
            continue
        pair = compare_pair(xa, xb, threshold)
        if note:
            pair["notes"].append(note)
        rows.append({**_label(k), **pair, "versions_equal": note is None})
    for side, mine, other in (("A", ga, gb), ("B", gb, ga)):
        for k in sorted(set(mine) - set(other), key=lambda k: tuple(str(x) for x in k)):
            unpaired.append({"side": side, **_label(k),
                             "records": [r["id"] for rs in mine[k].values() for r in rs],
                             "reason": _why_unpaired(k, other)})
    count = {v: sum(1 for r in rows if r["verdict"] == v)
             for v in ("slower", "faster", "not significant", "unknown")}
    return {"a": {"selector": a.selector, "kind": a.kind, "label": a.label, "records": len(ra)},
            "b": {"selector": b.selector, "kind": b.kind, "label": b.label, "records": len(rb)},
            "threshold": threshold, "confidence": CONFIDENCE, "resamples": BOOTSTRAP_RESAMPLES,
            "seed": BOOTSTRAP_SEED, "rows": rows, "unpaired": unpaired, "counts": count,
            "exit_status": 1 if count["slower"] else 0}


# --- output --------------------------------------------------------------------------

def _fmt_ci(r: dict) -> str:
    if r["ci_low"] is None:
        return "-"
    return f"{r['ci_low']:.3f}-{r['ci_high']:.3f}"


def print_text(res: dict, out) -> None:
    a, b = res["a"], res["b"]
    def n(k):
        return f"{k} timed record{'s' if k != 1 else ''}"
    print(f"A = {a['label']} ({n(a['records'])}), B = {b['label']} ({n(b['records'])}); "
          "ms/step: the median of the per-step samples of every repeat", file=out)
    rows = []
    notes = []
    for i, r in enumerate(res["rows"], 1):
        case = r["case"] + (f" [{r['options']}]" if r["options"] else "")
        rows.append([case, r["impl"], r["threads"], r["precision"], r["steps"],
                     f"{r['a_ms_per_step']:.4g}", f"{r['b_ms_per_step']:.4g}", f"{r['ratio']:.3f}",
                     _fmt_ci(r), r["verdict"] + (f" [{i}]" if r["notes"] else "")])
        notes += [f"  [{i}] {n}" for n in r["notes"]]
    if rows:
        print(fmt.text_table(rows, ["case", "implementation", "threads", "prec", "steps",
                                       "A ms/step", "B ms/step", "B/A",
                                       f"{res['confidence']:.0%} CI", "verdict"]), file=out)
    else:
        print("nothing paired: no run of A matches a run of B", file=out)
    for n in notes:
        print(n, file=out)
    for u in res["unpaired"]:
        print(f"  not paired: {u['side']} {u['case']} {u['impl']} {u['threads']}T "
              f"{u['precision']} {u['steps']} steps (records {', '.join(u['records'])}): "
              f"{u['reason']}", file=out)
    c = res["counts"]
    print(f"{c['slower']} slower, {c['faster']} faster, {c['not significant']} not significant, "
          f"{c['unknown']} unknown (threshold {res['threshold']:.0%}; {res['confidence']:.0%} "
          f"bootstrap interval of the ratio of per-step medians, {res['resamples']} resamples)",
          file=out)


def _names(text: Optional[str]) -> Optional[set]:
    return {x.strip() for x in text.split(",") if x.strip()} if text else None


def cmd_compare(args) -> int:
    th = args.threshold
    if not (isinstance(th, float) and math.isfinite(th) and 0.0 <= th <= 10.0):
        raise BadInput(f"--threshold: must be a fraction in [0, 10], got {th}")
    root = Path(args.results) if args.results else results_dir()
    recs = read_records(root).records
    try:
        a, b = resolve(args.a, recs), resolve(args.b, recs)
        res = compare(a, b, th, _names(args.case), _names(args.impl))
    except SelectorError as exc:
        print(f"emps compare: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res, indent=1, sort_keys=True))
    else:
        print_text(res, sys.stdout)
    return res["exit_status"]


def add_parser(sub) -> None:
    p = sub.add_parser("compare", help="is B faster or slower than A (commits, machines or "
                                       "records), and is the difference real?",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", metavar="A", help="baseline: commit, machine id/slug or record id")
    p.add_argument("b", metavar="B", help="the runs compared with it (same forms)")
    p.add_argument("--case", default=None, help="only these cases (comma-separated names)")
    p.add_argument("--impl", default=None, help="only these implementations (comma-separated)")
    p.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD,
                   help="smallest change flagged, as a fraction (default 0.05: 5%%)")
    p.add_argument("--results", default=None, help="results folder (default: $EMPS_RESULTS_DIR or results)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON only")
    p.set_defaults(func=cmd_compare)
