"""Record archives: `emps results archive` compresses the large live shards of the record store.

    emps results archive [--min-bytes N] [--results DIR]

Every live shard (results/records/**/<case>__<group>.jsonl) larger than N bytes (default
100,000) is merged into its read-only archive <case>__<group>.jsonl.gz: under the shard's lock
(the one `append_record` takes), the archive's lines first, then the live shard's, written as
gzip that depends on the lines alone (no time stamp, no file name in the header: the same
lines give the same bytes, so git stores an unchanged archive once) to a temporary file
renamed over the archive; then the live shard is removed. The next record appended to the
shard starts a new live shard beside the archive; the reader (harness.store.results) reads
both, the archive first, so the records and their order are the same before and after.

Exit status: 0 ok (nothing to archive included); 2 bad input (an option out of range, no
records folder, a shard or archive that is a link or cannot be read).
"""

from __future__ import annotations

import argparse
import os
import stat
import struct
import sys
import zlib
from pathlib import Path

from emps_bench.harness.case.case import option_type
from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core.paths import (OutputError, confined, read_bounded,
                                          read_gzip_bounded)
from emps_bench.harness.store.results import (MAX_SHARD_BYTES, archive_of, locked_shard,
                                             records_folder_problem, replace_file, results_dir)

DEFAULT_MIN_BYTES = 100_000
# one gzip member's header: deflate, no flags (no file name), time stamp 0, best compression
# (XFL 2), operating system unknown (255)
_GZIP_HEADER = b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x02\xff"


def gzip_bytes(data: bytes) -> bytes:
    """data as one gzip member that depends on data alone (no time stamp, no file name)."""
    c = zlib.compressobj(9, zlib.DEFLATED, -zlib.MAX_WBITS)
    return (_GZIP_HEADER + c.compress(data) + c.flush()
            + struct.pack("<II", zlib.crc32(data), len(data) & 0xFFFFFFFF))


def merged_lines(archived: bytes, live: bytes) -> bytes:
    """The archive's lines, then the live shard's, each part ending in a newline; a live line
    already in the archive (an archive interrupted before the live shard was removed) is not
    added twice."""
    if archived and not archived.endswith(b"\n"):
        archived += b"\n"
    if archived:
        have = set(archived.split(b"\n"))
        live = b"".join(ln + b"\n" for ln in live.split(b"\n") if ln.strip() and ln not in have)
    elif live and not live.endswith(b"\n"):
        live += b"\n"
    return archived + live


def archive_shard(path: Path, root: Path | None = None) -> Path | None:
    """Merge the live shard `path` (<case>__<group>.jsonl) into its archive (.jsonl.gz) and
    remove it, under the shard's lock; every path confined (under root, the results folder, when
    given), no link followed. Returns the archive, or None when there was no live shard (an
    archiver that held the lock first took it). OutputError when the shard or the archive is a
    link, the archive cannot be read or the merged lines would pass MAX_SHARD_BYTES."""
    path = Path(path)
    if not path.name.endswith(".jsonl"):
        raise OutputError(f"record shard {path}: allowed: a live shard <case>__<group>.jsonl")
    with locked_shard(path, root) as folder:
        live = confined(folder, path.name)
        gz = confined(folder, archive_of(path).name)
        if not os.path.lexists(live):
            return None
        try:
            new = read_bounded(live, "record shard", MAX_SHARD_BYTES, follow=False)
            old = (read_gzip_bounded(gz, "record archive", MAX_SHARD_BYTES, follow=False)
                   if os.path.lexists(gz) else b"")
        except BadInput as exc:
            raise OutputError(f"{exc} (nothing archived)") from None
        data = merged_lines(old, new)
        if len(data) > MAX_SHARD_BYTES:
            raise OutputError(f"record archive {gz}: would hold {len(data):,} bytes, decompressed; "
                              f"allowed: at most {MAX_SHARD_BYTES:,} (nothing archived)")
        replace_file(gz, gzip_bytes(data))
        os.unlink(live)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return gz


def large_shards(base: Path, min_bytes: int) -> list[Path]:
    """The live shards under base (regular files, links left alone) larger than min_bytes."""
    out = []
    for p in sorted(base.rglob("*.jsonl")):
        st = os.lstat(p)
        if stat.S_ISREG(st.st_mode) and st.st_size > min_bytes:
            out.append(p)
    return out


def cmd_archive(args) -> int:
    results = Path(args.results) if args.results else results_dir()
    problem = records_folder_problem(results)
    if problem:
        raise BadInput(f"emps results archive: {problem}; allowed: a results folder with a "
                       "records/ folder (--results, EMPS_RESULTS_DIR)")
    base = results / "records"
    before = after = n = 0
    for shard in large_shards(base, args.min_bytes):
        gz = archive_of(shard)
        size = shard.stat().st_size + (gz.stat().st_size if gz.is_file() else 0)
        if archive_shard(shard, results) is None:
            continue
        n, before, after = n + 1, before + size, after + gz.stat().st_size
        print(f"  {shard.relative_to(base)}: {size:,} -> {gz.name} {gz.stat().st_size:,} bytes")
    if n:
        print(f"emps results archive: {n} shards archived ({before:,} -> {after:,} bytes) "
              f"in {base}")
    else:
        print(f"emps results archive: no live shard above {args.min_bytes:,} bytes in {base}",
              file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("results", help="maintain the record store (results/records)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="results_command", required=True)
    a = actions.add_parser("archive", help="compress the large live shards into their read-only "
                                           ".jsonl.gz archives")
    a.add_argument("--min-bytes", type=option_type("--min-bytes"), default=DEFAULT_MIN_BYTES,
                   help=f"archive the live shards larger than this (default {DEFAULT_MIN_BYTES:,})")
    a.add_argument("--results", default=None,
                   help="results folder (default: $EMPS_RESULTS_DIR or results)")
    a.set_defaults(func=cmd_archive)
