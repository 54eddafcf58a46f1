"""Every path the harness writes, and every user-named file it reads, goes through here.

`safe_name` validates a name that becomes part of a file name (full match, length limit);
`confined` refuses a path outside its base folder (results/, reports/, a sweep's folder) and
any symbolic link at or below the base folder (the base included: the harness never follows a
link it did not make); `ensure_dir` makes such a folder without following links;
`write_output` writes a file there atomically (a temporary file in the folder, then a rename,
so a link at the target is replaced, never written through); `open_lock` opens a lock file
with O_NOFOLLOW. `check_output` proves, before a run, that the folder of its record is writable
and has room for it, `check_outputs` the same for every output a command names (before any
work), so that work never finishes only to lose its result.

`read_bounded` is the one reader of user-named files (case files, --discussion-file, README
targets, snapshot meta.json, availability files, record shards): a regular file only (no FIFO,
device or folder), at most a size bound; anything else is a clean InputError (exit 2).
`read_gzip_bounded` reads a gzip file the same way and inflates it piece by piece, bounded on
both sides: the compressed file by read_bounded, the decompressed bytes by their own bound
(a stream that inflates past it is stopped there, never inflated whole).
"""

from __future__ import annotations

import gzip
import io
import os
import re
import shutil
import stat
import tempfile
import zlib
from pathlib import Path

from emps_bench.harness.core.errors import BadInput

# a name inside a file name: letters, digits, _ . -, not starting with a dot or a dash
NAME_RE = r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}"
NAME_MAX = 64
# head room kept free on the results file system besides the record itself
FREE_MARGIN_BYTES = 16 * 2**20


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def cases_dir() -> Path:
    """The case folder: $EMPS_CASES_DIR, else ./cases, else the repository's cases/."""
    env = os.environ.get("EMPS_CASES_DIR")
    if env:
        return Path(env)
    local = Path.cwd() / "cases"
    if local.is_dir():
        return local
    return repo_root() / "cases"


class OutputError(BadInput):
    """The harness cannot write where it must (exit 2, nothing run)."""


def safe_name(field: str, value: object, pattern: str = NAME_RE) -> str:
    if not isinstance(value, str) or not re.fullmatch(pattern, value):
        shown = value[:80] if isinstance(value, str) else value
        raise OutputError(f"{field} = {shown!r}: allowed: a full match of {pattern} "
                          f"(at most {NAME_MAX} characters, no path separator)")
    return value


class InputError(BadInput):
    """A user-named input file is missing, not a regular file, too large or not text (exit 2)."""


# the default bound of read_bounded: far above any case file, README or meta.json
READ_MAX_BYTES = 8 * 2**20
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def read_bounded(path: Path | str, what: str, max_bytes: int = READ_MAX_BYTES,
                 follow: bool = True) -> bytes:
    """The bytes of a user-named file: a regular file (opened without blocking, so a FIFO or a
    device is refused, not waited on or read forever) of at most max_bytes; with follow=False
    a symbolic link is refused, not followed (opened with O_NOFOLLOW)."""
    p = Path(path)
    allowed = f"allowed: a regular file of at most {max_bytes:,} bytes"
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | _CLOEXEC | (0 if follow else _NOFOLLOW))
    except OSError as exc:
        raise InputError(f"{what} {p}: cannot be read ({exc.strerror or exc}); {allowed}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{what} {p}: not a regular file; {allowed}")
        if st.st_size > max_bytes:
            raise InputError(f"{what} {p}: {st.st_size:,} bytes; {allowed}")
        chunks, n = [], 0
        while n <= max_bytes:
            b = os.read(fd, min(1 << 20, max_bytes + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
        if n > max_bytes:
            raise InputError(f"{what} {p}: grew past {max_bytes:,} bytes while read; {allowed}")
        return b"".join(chunks)
    except OSError as exc:
        raise InputError(f"{what} {p}: cannot be read ({exc.strerror or exc}); {allowed}") from None
    finally:
        os.close(fd)


def read_gzip_bounded(path: Path | str, what: str, max_bytes: int = READ_MAX_BYTES,
                      follow: bool = True) -> bytes:
    """The decompressed bytes of a gzip file (one or more members): the file read by
    read_bounded (at most max_bytes), then inflated piece by piece and stopped as soon as the
    decompressed bytes pass max_bytes. A stream that inflates further, or one that is corrupt or
    truncated, is a clean InputError naming the file and the bound."""
    p = Path(path)
    data = read_bounded(p, what, max_bytes, follow=follow)
    allowed = f"allowed: a gzip file of at most {max_bytes:,} bytes, decompressed"
    chunks, n = [], 0
    try:
        with gzip.GzipFile(fileobj=io.BytesIO(data), mode="rb") as f:
            while n <= max_bytes:
                b = f.read(min(1 << 20, max_bytes + 1 - n))
                if not b:
                    break
                chunks.append(b)
                n += len(b)
    except (OSError, EOFError, zlib.error) as exc:      # gzip.BadGzipFile is an OSError
        raise InputError(f"{what} {p}: not a complete gzip stream ({exc}); {allowed}") from None
    if n > max_bytes:
        raise InputError(f"{what} {p}: decompresses to more than {max_bytes:,} bytes; {allowed}")
    return b"".join(chunks)


def read_text_bounded(path: Path | str, what: str, max_bytes: int = READ_MAX_BYTES) -> str:
    raw = read_bounded(path, what, max_bytes)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path}: not UTF-8 text (byte {exc.start}); allowed: a UTF-8 "
                         "text file") from None


def _base(root: Path | str) -> Path:
    """The base folder, absolute: its parents resolved (they are the user's), itself not."""
    a = Path(os.path.abspath(root))
    return a if a.parent == a else a.parent.resolve() / a.name


def _walk(base: Path, parts: tuple, make: bool, dirs: int) -> Path:
    """base / parts with every existing component at or below base lstat-checked: never a
    symbolic link, the first `dirs` of them (base counted) folders; made when make."""
    chain = [base]
    for part in parts:
        for x in Path(part).parts:
            if x in ("", ".") :
                continue
            if x in ("..", "/") or os.sep in x or Path(x).is_absolute():
                raise OutputError(f"output path {base.joinpath(*parts)}: '{x}' leaves {base}; "
                                  f"allowed: a path inside {base}")
            chain.append(chain[-1] / x)
    for i, p in enumerate(chain):
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            if make and i < dirs:
                try:
                    (p.mkdir(parents=True) if i == 0 else p.mkdir())
                except FileExistsError:
                    pass
                except OSError as exc:
                    raise OutputError(f"folder {p}: cannot be created ({exc.strerror or exc}); "
                                      "allowed: a writable folder") from None
                st = os.lstat(p)
            else:
                continue
        except NotADirectoryError:
            raise OutputError(f"output path {p}: a part of it is a file, not a folder; allowed: "
                              "a folder") from None
        except OSError as exc:
            raise OutputError(f"output path {p}: {exc.strerror or exc}; allowed: a writable "
                              "folder") from None
        if stat.S_ISLNK(st.st_mode):
            raise OutputError(f"output path {p} is a symbolic link (not followed); allowed: a "
                              f"real folder or file (remove the link, or name its target)")
        if i < dirs and not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"output path {p}: not a folder; allowed: a folder")
    return chain[-1]


def confined(root: Path | str, *parts: str) -> Path:
    """root / parts (absolute); OutputError if a part leaves root (.., absolute parts) or any
    existing component at or below root, root included, is a symbolic link."""
    base = _base(root)
    n = sum(len([x for x in Path(q).parts if x not in ("", ".")]) for q in parts)
    return _walk(base, parts, make=False, dirs=n)


def ensure_dir(root: Path | str, *parts: str) -> Path:
    """The folder root / parts, made where missing; never through a link (OutputError)."""
    base = _base(root)
    n = sum(len([x for x in Path(q).parts if x not in ("", ".")]) for q in parts)
    return _walk(base, parts, make=True, dirs=n + 1)


def _split(path: Path | str, root: Path | str | None) -> tuple[Path, tuple]:
    """(base, parts) of path under root (default: its own folder), lexically."""
    p = Path(os.path.abspath(path))
    if root is None:
        return _base(p.parent), (p.name,)
    base = _base(root)
    try:
        rel = p.relative_to(Path(os.path.abspath(root)))
    except ValueError:
        try:
            rel = p.relative_to(base)
        except ValueError:
            raise OutputError(f"output path {path}: outside {base}; allowed: a path inside "
                              f"{base}") from None
    return base, rel.parts


def write_output(path: Path | str, data: bytes | str, root: Path | str | None = None) -> Path:
    """Write a file atomically under root (default: its own folder): its folders made without
    following links, the data written to a temporary file in the same folder, fsynced, then
    renamed over the target (a link there is replaced, never written through). On failure no
    partial file is left; the OSError is raised as it came."""
    base, parts = _split(path, root)
    if not parts:
        raise OutputError(f"output path {path}: names the folder itself; allowed: a file")
    folder = ensure_dir(base, *parts[:-1])
    target = folder / parts[-1]
    try:
        st = os.lstat(target)
        if not (stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode)):
            raise OutputError(f"output path {target}: not a regular file; allowed: a file path")
    except FileNotFoundError:
        pass
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{parts[-1][:40]}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return target


def open_lock(path: Path) -> int:
    """A lock file's descriptor (created if missing), never through a link."""
    try:
        return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | _NOFOLLOW | _CLOEXEC, 0o644)
    except OSError as exc:
        if exc.errno == getattr(__import__("errno"), "ELOOP", -1):
            raise OutputError(f"lock file {path} is a symbolic link (not followed); allowed: a "
                              "regular file") from None
        raise


def check_outputs(*targets, what: str = "output") -> None:
    """Every output a command will write, checked before any work: each a (path, root) pair or
    a path (root: its folder) whose folders can be made without links, are writable, and
    where the target is not a folder or other non-file. OutputError (exit 2) on the first
    that is not."""
    for t in targets:
        path, root = t if isinstance(t, tuple) else (t, None)
        if path is None:
            continue
        base, parts = _split(path, root)
        try:
            folder = ensure_dir(base, *parts[:-1]) if parts else ensure_dir(base)
        except OutputError as exc:
            raise OutputError(f"{what} {path}: {exc}") from None
        if parts:
            try:
                st = os.lstat(folder / parts[-1])
                if stat.S_ISDIR(st.st_mode) or not (stat.S_ISREG(st.st_mode)
                                                    or stat.S_ISLNK(st.st_mode)):
                    raise OutputError(f"{what} {path}: exists and is not a regular file; "
                                      "allowed: a file path")
            except FileNotFoundError:
                pass
        _probe(folder, f"{what} {path}: folder {folder}")


def _probe(folder: Path, where: str, allowed: str = "a writable folder") -> None:
    """A small file written, fsynced and removed in `folder`: OutputError naming `where` when
    the folder takes no writes (read-only, full, not ours)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".emps-write-check.", suffix=".tmp")
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{where}: not writable ({exc.strerror or exc}); "
                          f"allowed: {allowed}") from None


def check_output(path: Path, need_bytes: int, root: Path | str | None = None) -> None:
    """The folder of `path` exists (or can be made, never through a link, under root), is
    writable and has room for need_bytes more (the shard is rewritten whole, so its current
    size counts twice)."""
    base, parts = _split(path, root)
    try:
        folder = ensure_dir(base, *parts[:-1])
    except OutputError as exc:
        raise OutputError(f"results folder {path.parent}: {exc}; allowed: a writable folder "
                          f"(EMPS_RESULTS_DIR)") from None
    _probe(folder, f"results folder {folder}", "a writable folder (EMPS_RESULTS_DIR)")
    try:
        old = path.stat().st_size if path.exists() else 0
    except OSError:
        old = 0
    need = old + need_bytes + FREE_MARGIN_BYTES
    free = shutil.disk_usage(folder).free
    if free < need:
        raise OutputError(f"results folder {folder}: {free / 2**20:.1f} MiB free, the record needs "
                          f"about {need / 2**20:.1f} MiB (shard rewrite and margin); allowed: a "
                          f"file system with room (EMPS_RESULTS_DIR)")


def save_elsewhere(name: str, text: str, folders) -> tuple[Path | None, list[str]]:
    """Finished work the harness could not write where it belonged, saved whole (atomically)
    in the first of folders that takes it: (its path, None) or (None, why each folder failed)."""
    safe_name("file name", name, r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}")
    tried = []
    for folder in folders:
        try:
            return write_output(Path(folder) / name, text, root=folder), tried
        except (OSError, OutputError) as err:
            tried.append(f"{folder} ({getattr(err, 'strerror', None) or err})")
    return None, tried
