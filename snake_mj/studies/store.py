"""The results store: files that are written whole or not at all, one writer at a time, read back only
after every record has been checked.

- Writes go to ``NAME.<pid>-<random>.tmp`` beside the target, are fsynced and renamed over it, with
  the permissions a plain ``open`` would give (the user's umask) or those of the file replaced.
  Temp files left by killed writers (dead pid) are removed by the next write of the same file.
- :class:`FileLock` (``fcntl.flock`` on ``NAME.lock``): a second job on the same file *waits* for
  the first and then reuses what it finished - never two writers, never a silent loss.
- :func:`load_csv_rows` checks the header and every row; a row that is not a complete, well-formed
  record is not a result: it is set aside in ``NAME.rejected`` and reported once.
"""

from __future__ import annotations

import contextvars
import csv
import fcntl
import io
import json
import math
import os
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

#: Fields of a sweep row that are not numbers (everything else must parse as a float).
TEXT_FIELDS = ("converged", "method", "stable", "floquet", "error")
#: Optional columns holding JSON (snake_mj.studies.sweep's extra columns): a list of [min, max] pairs, a list
#: of numbers.
PAIR_FIELDS = ("normal_force_ratio",)
LIST_FIELDS = ("friction_usage",)


class ResultsFileError(ValueError):
    """A results file (or its identity file) cannot be trusted or written; the message names it and says what to do."""


# -- output paths -----------------------------------------------------------------------------------


def _check_writable(target: Path, dir_: Path, what: str) -> None:
    """Probe (without creating ``dir_``) that a file can be made in ``dir_`` or its nearest existing ancestor."""
    base = dir_
    while not base.exists() and base != base.parent:
        base = base.parent
    try:
        if not base.is_dir():
            raise NotADirectoryError(20, f"{base} is not a directory")
        fd, probe = tempfile.mkstemp(dir=base, prefix=".snake-probe-")
    except OSError as exc:
        raise ResultsFileError(f"{what} {str(target)!r}: cannot write in {base} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def check_output_file(path: str | Path, what: str = "--out") -> Path:
    """``path`` as a Path if a regular file can be written there (checked before any work is done)."""
    if not str(path).strip():
        raise ResultsFileError(f"{what} is empty: give a file path")
    p = Path(path)
    if p.is_dir():
        raise ResultsFileError(f"{what} {str(p)!r} is a directory: give a file path inside it")
    if p.exists() and not p.is_file():
        raise ResultsFileError(f"{what} {str(p)!r} is not a regular file (a device, pipe or socket): "
                               "results need a regular file")
    _check_writable(p, p.parent, what)
    return p


def check_output_dir(path: str | Path, what: str = "--out") -> Path:
    """``path`` as a Path if it is a writable directory or can be created as one (it is not created here)."""
    if not str(path).strip():
        raise ResultsFileError(f"{what} is empty: give a directory")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ResultsFileError(f"{what} {str(p)!r} exists and is not a directory")
    _check_writable(p, p, what)
    return p


# -- atomic writes ----------------------------------------------------------------------------------


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(path: Path) -> int:
    """Remove temp files of ``path`` whose writer is dead (and old-style ``NAMExxxxxxxx.tmp`` ones); their count."""
    n = 0
    for tmp in path.parent.glob(f"{path.name}*.tmp"):
        rest = tmp.name[len(path.name):-len(".tmp")]
        if rest.startswith("."):
            pid = rest[1:].split("-", 1)[0]
            if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
                continue
        elif len(rest) != 8:  # tempfile.mkstemp's 8 random characters: versions before this store
            continue
        try:
            tmp.unlink()
            n += 1
        except FileNotFoundError:
            pass
    return n


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some filesystems cannot fsync a directory; the rename is still atomic
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """A temp path beside ``path`` to write to; on success it is fsynced and renamed over ``path``.

    On any exception (a signal included) the temp file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path)
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        mode = 0o666 & ~_umask()  # what open() would give; mkstemp's 0600 is for secrets
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f"{path.name}.{os.getpid()}-", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, mode)
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically: readers see the old file or the new one, never half of one."""
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def csv_text(rows: Sequence[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns))
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


# -- one writer per file ----------------------------------------------------------------------------


class FileLock:
    """Exclusive ``flock`` on ``PATH.lock`` for as long as a job writes ``PATH``.

    Policy: a second job on the same file waits (saying so once on stderr) and then resumes from what
    the first one finished. The lock file holds the owner's pid and is removed on release; the
    inode check after locking makes that removal race-free.
    """

    def __init__(self, path: str | Path, quiet: bool = False) -> None:
        self.path = Path(str(path) + ".lock")
        self.quiet = quiet
        self.fd: int | None = None

    def _owner(self) -> str:
        try:
            pid = self.path.read_text().strip()
        except OSError:
            return ""
        return f" (pid {pid})" if pid.isdigit() else ""

    def acquire(self) -> None:
        told = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    if not told and not self.quiet:
                        print(f"snake: {self.path.name[:-5]} is being written by another snake process{self._owner()}; "
                              "waiting for it to finish (its finished points are then reused)", file=sys.stderr)
                        told = True
                    fcntl.flock(fd, fcntl.LOCK_EX)
                if os.path.exists(self.path) and os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                    os.ftruncate(fd, 0)
                    os.write(fd, f"{os.getpid()}\n".encode())
                    self.fd = fd
                    return
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)  # the previous owner removed this lock file while we waited: lock the new one

    def release(self) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> FileLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


# -- identity (meta) files --------------------------------------------------------------------------


def meta_path(out: Path) -> Path:
    """The identity file beside a results file, by default: FILE.meta.json."""
    return out.with_name(out.name + ".meta.json")


def _has_records(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 0


def _read_meta(meta: Path, out: Path) -> dict:
    fix = f"delete {meta.name} and {out.name} (or use another --out)"
    if not meta.is_file():
        kind = "a directory" if meta.is_dir() else "not a regular file"
        raise ResultsFileError(f"{meta} is {kind}; it should be the identity file of {out.name}: {fix}")
    try:
        old = json.loads(meta.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultsFileError(f"{meta} is not valid JSON ({exc}): {fix}") from None
    if not isinstance(old, dict):
        raise ResultsFileError(f"{meta} holds a JSON {type(old).__name__}, not the identity object of "
                               f"{out.name}: {fix}")
    return old


def check_identity(out: Path, ident: dict, meta: Path | None = None) -> None:
    """Refuse to resume ``out`` unless its identity file (``meta``, default FILE.meta.json) says it was
    written for the same settings.

    Call with the file's lock held. Without records in ``out`` an old identity file protects
    nothing and is replaced.
    """
    meta = Path(meta) if meta is not None else meta_path(out)
    if not _has_records(out):
        if meta.is_dir():
            raise ResultsFileError(f"{meta} is a directory; it should be the identity file of {out.name}: remove it")
        if not meta.exists() or _read_meta_quietly(meta) != ident:
            atomic_write_text(meta, json.dumps(ident, indent=1))
        return
    try:
        if not meta.exists():
            raise ResultsFileError(f"{out} has no identity file {meta.name} (deleted, or written by an older "
                                   f"version): its rows cannot be vouched for; delete {out.name} or use another --out")
        old = _read_meta(meta, out)
        if old != ident:
            diff = sorted(k for k in set(old) | set(ident) if old.get(k) != ident.get(k))
            raise ResultsFileError(f"{out} holds a sweep for other settings ({', '.join(diff)} differ, per "
                                   f"{meta.name}); use another --out or delete {out.name} and {meta.name}")
    except ResultsFileError as exc:
        if not _SET_ASIDE_STALE.get() or meta.is_dir():
            raise
        _set_aside(out, meta, exc)
        atomic_write_text(meta, json.dumps(ident, indent=1))


def keyed_result(path: Path, key: dict, compute: Callable[[], dict], field: str = "result") -> dict:
    """The JSON result cached in ``path`` under ``key`` (what it depends on), or ``compute()`` written there
    atomically: for a study that is one object, not rows (an optimum, a convergence study). A file that is
    unreadable, or was made for another key, is recomputed."""
    path = Path(path)
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            if old.get("key") == key:
                return old[field]
        except (ValueError, KeyError, TypeError, AttributeError):
            pass
    result = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps({"key": key, field: result}, indent=1, allow_nan=False))
    return result


#: Set by :func:`set_aside_stale_results`: results that cannot be resumed are moved aside, not refused.
_SET_ASIDE_STALE: contextvars.ContextVar[bool] = contextvars.ContextVar("set_aside_stale", default=False)


@contextmanager
def set_aside_stale_results() -> Iterator[None]:
    """Within this block, a results file written for other settings (or without an identity) is renamed
    FILE.stale with its identity file, reported on stderr, and computed afresh instead of refused.

    For result directories the caller owns whole, such as the report's: after an upgrade that changes the
    model (its hash is in every MuJoCo identity), ``snake report --out DIR`` recomputes what is stale and
    reuses the rest. A user's own ``--out`` keeps the refusal.
    """
    token = _SET_ASIDE_STALE.set(True)
    try:
        yield
    finally:
        _SET_ASIDE_STALE.reset(token)


def _set_aside(out: Path, meta: Path, why: Exception) -> None:
    for p in (out, meta):
        if p.is_file():
            os.replace(p, p.with_name(p.name + ".stale"))
    reason = str(why).split(";")[0]
    print(f"snake: {reason}: moved aside to {out.name}.stale, computed afresh", file=sys.stderr)


def _read_meta_quietly(meta: Path) -> object:
    try:
        return json.loads(meta.read_text())
    except (OSError, ValueError):
        return None


# -- reading records back ---------------------------------------------------------------------------


@dataclass
class Loaded:
    """Records read from a results file: the valid ones by key, and the rejected (line, reason, text)."""

    rows: dict[float, dict] = field(default_factory=dict)
    rejected: list[tuple[int, str, str]] = field(default_factory=list)
    duplicates: int = 0


def grid_key(x):
    """Parameter values equal to 1e-9 are one point: a float, or a tuple of them (a map's (x, y))."""
    if isinstance(x, tuple):
        return tuple(round(float(v), 9) for v in x)
    return round(x, 9)


def key_columns(key) -> tuple[str, ...]:
    """The parameter column(s) of a results file: one name, or a map's (x, y) names."""
    return (key,) if isinstance(key, str) else tuple(key)


def row_key(row: dict, key):
    """The grid key of a (valid) row."""
    cols = key_columns(key)
    return grid_key(float(row[cols[0]])) if isinstance(key, str) else grid_key(tuple(float(row[c]) for c in cols))


def _float(v: str) -> float | None:
    try:
        return float(v)
    except ValueError:
        return None


def _json_list(text: str, pairs: bool) -> bool:
    """Whether ``text`` is a JSON list of finite numbers, or of [min, max] pairs of them."""
    try:
        v = json.loads(text)
    except ValueError:
        return False

    def num(x) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    if not isinstance(v, list):
        return False
    if pairs:
        return all(isinstance(p, list) and len(p) == 2 and all(num(x) for x in p) for p in v)
    return all(num(x) for x in v)


def check_row(row: dict, key) -> str:
    """Why ``row`` (one CSV record as a dict of strings) is not a valid sweep result, or "" if it is."""
    keys = key_columns(key)
    for k in keys:
        x = _float(row[k])
        if x is None or not math.isfinite(x):
            return f"{k} {row[k]!r} is not a finite number"
    conv = row["converged"]
    if conv not in ("True", "False"):
        return f"converged is {conv!r}, not True/False"
    if (conv == "False") != bool(row["error"]):
        return "converged and error disagree" if row["error"] else "not converged but no error recorded"
    for k, v in row.items():
        if k in TEXT_FIELDS or k in keys or (v == "" and conv == "False"):
            continue
        if k in PAIR_FIELDS or k in LIST_FIELDS:
            if v and not _json_list(v, pairs=k in PAIR_FIELDS):
                return f"{k} is not a JSON list of " + ("[min, max] pairs" if k in PAIR_FIELDS else "numbers")
            continue
        if _float(v) is None:
            return f"{k} {v!r} is not a number"
    if row["stable"] not in ("", "True", "False"):
        return f"stable is {row['stable']!r}"
    if row["floquet"]:
        try:
            ok = isinstance(json.loads(row["floquet"]), list)
        except ValueError:
            ok = False
        if not ok:
            return "floquet is not a JSON list"
    return ""


def _lines(raw: bytes) -> Iterator[tuple[int, str | None, bool]]:
    """(line number, text or None if not UTF-8, ends with a newline) for each line of ``raw``."""
    parts = raw.split(b"\n")
    if parts and parts[-1] == b"":
        parts.pop()
        ends = [True] * len(parts)
    else:
        ends = [True] * (len(parts) - 1) + [False]
    for i, (b, end) in enumerate(zip(parts, ends), start=1):
        try:
            yield i, b.decode("utf-8").rstrip("\r"), end
        except UnicodeDecodeError:
            yield i, None, end


def _check_header(path: Path, first: str | None, columns: Sequence[str]) -> None:
    fix = "move it away or use another --out"
    if first is None:
        raise ResultsFileError(f"{path} line 1 is not UTF-8 text: not a sweep CSV; {fix}")
    header = next(csv.reader([first]), [])
    if header == list(columns):
        return
    if header and _float(header[0]) is not None:
        raise ResultsFileError(f"{path} has no header line (line 1 is data): cannot tell its columns; {fix}")
    missing = [c for c in columns if c not in header]
    extra = [c for c in header if c not in columns]
    what = (f"missing {', '.join(missing) or '-'}; unexpected {', '.join(extra) or '-'}" if missing or extra
            else "columns in another order")
    raise ResultsFileError(f"{path}: header does not match a sweep CSV of this version ({what}); {fix}")


def load_csv_rows(path: Path, columns: Sequence[str], key,
                  checker: Callable[[dict, str], str] = check_row) -> Loaded:
    """The valid rows of the sweep CSV ``path``; structural problems raise ResultsFileError.

    A row is valid when its line is complete (newline-terminated, as every write of this store
    is), has one field per column and passes ``checker``. Two different rows for one point are
    both rejected (neither can be vouched for); identical duplicates collapse to one.
    """
    out = Loaded()
    if not _has_records(path):
        return out
    lines = _lines(path.read_bytes())
    _, first, _ = next(lines)
    _check_header(path, first, columns)
    conflicted: set[float] = set()
    for no, text, ended in lines:
        if text is None:
            out.rejected.append((no, "not UTF-8 text", ""))
            continue
        if not text.strip():
            continue
        fields = next(csv.reader([text]), [])
        if not ended:
            reason = "cut short (no line end)"
        elif len(fields) != len(columns):
            reason = f"{len(fields)} fields, expected {len(columns)}"
        else:
            row = dict(zip(columns, fields))
            reason = checker(row, key)
        if reason:
            out.rejected.append((no, reason, text))
            continue
        k = row_key(row, key)
        where = ", ".join(f"{c} = {row[c]}" for c in key_columns(key))
        if k in conflicted:
            out.rejected.append((no, f"another row for {where}", text))
        elif k in out.rows:
            if out.rows[k] == row:
                out.duplicates += 1
            else:
                out.rejected.append((no, f"differs from an earlier row for {where}", text))
                conflicted.add(k)
                del out.rows[k]
        else:
            out.rows[k] = row
    return out


def set_aside(path: Path, rejected: Sequence[tuple[int, str, str]]) -> Path:
    """Append rejected lines (with line number and reason) to ``PATH.rejected``; return that path."""
    side = path.with_name(path.name + ".rejected")
    old = side.read_text(errors="replace") if side.is_file() else ""
    new = "".join(f"# line {no}: {why}\n{text}\n" for no, why, text in rejected)
    atomic_write_text(side, old + new)
    return side


def report_rejected(path: Path, loaded: Loaded, what: str = "rows") -> None:
    """One stderr line about rows that were not trusted (none if all were fine)."""
    if loaded.rejected:
        side = set_aside(path, loaded.rejected)
        shown = "; ".join(f"line {no}: {why}" for no, why, _ in loaded.rejected[:3])
        more = f"; and {len(loaded.rejected) - 3} more" if len(loaded.rejected) > 3 else ""
        print(f"snake: {len(loaded.rejected)} {what} in {path} were incomplete or corrupt and are not used "
              f"(points on this job's grid are recomputed): {shown}{more}; set aside in {side.name}", file=sys.stderr)
    if loaded.duplicates:
        print(f"snake: {loaded.duplicates} duplicate {what} in {path} were dropped", file=sys.stderr)
