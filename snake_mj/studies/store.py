"""The results store: files that are written whole or not at all, one writer at a time, read back only
after every record has been checked.

- Writes go to ``NAME.<pid>-<random>.tmp`` beside the target, are fsynced and renamed over it, with
  the permissions a plain ``open`` would give (the user's umask) or those of the file replaced.
  Temp files left by killed writers (dead pid) are removed by the next write of the same file.
- :class:`FileLock` (``fcntl.flock`` on ``NAME.lock``, made with O_EXCL or opened with O_NOFOLLOW: a
  symlink or other file planted there is refused, never written): a second job on the same file *waits*
  for the first and then reuses what it finished - never two writers, never a silent loss.
- :class:`TimedWriter`: a running job's file is rewritten about a second after each result, whether or
  not another comes. A write the disk fails (full, quota, too large) is :class:`ResultsWriteError`
  naming the file, which is left as it was.
- :func:`load_csv_rows` checks the header and every row; a row that is not a complete, well-formed
  record is not a result: it is set aside in ``NAME.rejected`` and reported once. Every field is
  checked by type and range (:func:`check_row`): finite numbers, slip percentages in [0, 100],
  periods an integer >= 1, nulls only where a metric is undefined (gamma and kappa exactly where
  Delta d = 0; anything but the point and its error in a failed row).
- Row checksums: every write of a sweep CSV (:func:`csv_text` through :func:`atomic_write_text`) first
  writes ``NAME.rows.sha256``, the checksum of each row (:func:`row_sha`: sha256 of the header's
  columns and the row's CSV record as the csv module writes it, 16 hex digits). A row whose checksum
  is not there (edited in place, even to another plausible number) is set aside and recomputed, never
  reused; like two different rows for one point, it takes the point's other row with it (neither can
  be vouched for). The CSV's columns are unchanged, so readers of the file see no difference.
  Files without ``NAME.rows.sha256`` (written before checksums were kept) keep being resumed: their
  rows are checked by type and range only (counted in :attr:`Loaded.unsigned`) and get checksums at
  the next write of the file. Deleting the checksum file of a newer file downgrades it to that check.
- :func:`artefact_ok`: whether a cached figure or video (PNG signature and end, MP4 box structure) can
  be reused rather than made again.
"""

from __future__ import annotations

import contextvars
import csv
import errno
import fcntl
import hashlib
import json
import math
import os
import re
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

#: Fields of a sweep row that are not numbers (everything else must parse as a float).
TEXT_FIELDS = ("converged", "method", "stable", "floquet", "error")
#: Optional columns holding JSON (snake_mj.studies.sweep's extra columns): a list of [min, max] pairs, a list
#: of numbers.
PAIR_FIELDS = ("normal_force_ratio",)
LIST_FIELDS = ("friction_usage", "slip_percent_common", "slip_percent_force")
#: The LIST_FIELDS that hold one slip % per wheel (checked against the row's wheels and 0 .. 100).
SLIP_LISTS = ("slip_percent_common", "slip_percent_force")
#: Optional column: a JSON list, per wheel null or why a soft engine could not resolve its slip; exactly there
#: the wheel's slip_percent_i is empty (analytic.slip_estimate).
UNRESOLVED_FIELD = "slip_unresolved"
#: Engines whose slip % may be null (soft contacts: analytic.slip_estimate): their sweeps carry UNRESOLVED_FIELD.
SOFT_ENGINES = ("mujoco",)


class ResultsFileError(ValueError):
    """A results file (or its identity file) cannot be trusted or written; the message names it and says what to do."""


class ResultsWriteError(RuntimeError):
    """A write of a results file failed mid-run for want of room (disk full, quota, file too large) or an I/O
    error: a run failure (the CLI's exit 4), not bad input. The message names the file; the file itself is left
    as it was before the write (atomic writes), so it stays valid and a rerun resumes from it."""

    def __init__(self, message: str, errno: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno


#: errno values of a write that failed for want of room or an I/O error (not for a bad path): ResultsWriteError.
DISK_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EIO") if hasattr(errno, n))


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
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        clean_stale_temps(path)
        try:
            mode = stat.S_IMODE(path.stat().st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~_umask()  # what open() would give; mkstemp's 0600 is for secrets
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f"{path.name}.{os.getpid()}-", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        if exc.errno in DISK_ERRNOS:
            raise _write_error(path, exc) from exc
        raise
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, mode)
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in DISK_ERRNOS:
            raise _write_error(path, exc) from exc
        raise
    _fsync_dir(path.parent)


def _write_error(path: Path, exc: OSError) -> ResultsWriteError:
    """A write of ``path`` that the disk failed (``exc.errno`` in DISK_ERRNOS), naming ``path``: the OSError names
    the temp file, or no file at all. A bad path stays the OSError it is."""
    return ResultsWriteError(f"cannot write {path}: {exc.strerror or exc}; {path.name} is left as it was before "
                             "this write", exc.errno)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically: readers see the old file or the new one, never half of one.

    For a sweep CSV made by :func:`csv_text`, its row checksums (``PATH.rows.sha256``) are written first:
    a kill between the two writes leaves checksums for a superset of the rows the file holds.
    """
    if isinstance(text, CsvText):
        write_row_sums(Path(path), text.shas)
    with atomic_output(path) as tmp:
        tmp.write_text(text)


class CsvText(str):
    """What :func:`csv_text` returns: the CSV text, and ``shas``, the checksum of each data row in it."""

    shas: tuple[str, ...] = ()


class _Records(list):
    """A file for csv.writer that keeps each record it is given (one write call per record)."""

    write = list.append


def csv_text(rows: Sequence[dict], columns: Sequence[str]) -> CsvText:
    """The CSV of ``rows`` under the header ``columns``, with the checksum of each row (:func:`row_sha`)."""
    records = _Records()
    w = csv.DictWriter(records, fieldnames=list(columns))
    w.writeheader()
    w.writerows(rows)
    out = CsvText("".join(records))
    sha = row_hasher(columns)
    out.shas = tuple(sha(r.rstrip("\r\n")) for r in records[1:])
    return out


# -- row checksums ----------------------------------------------------------------------------------

#: First line of a NAME.rows.sha256 file.
SUMS_HEADER = "# snake row checksums v1: sha256 of the columns and each row's CSV record, first 16 hex digits"
_SHA = re.compile(r"[0-9a-f]{16}")


def sums_path(path: Path) -> Path:
    """The checksum file beside a results file: FILE.rows.sha256."""
    return path.with_name(path.name + ".rows.sha256")


def row_hasher(columns: Sequence[str]) -> Callable[[str], str]:
    """:func:`row_sha` for rows under ``columns`` (the columns' part hashed once)."""
    base = hashlib.sha256((json.dumps(list(columns)) + "\n").encode())

    def sha(record: str) -> str:
        h = base.copy()
        h.update(record.encode("utf-8", "surrogatepass"))
        return h.hexdigest()[:16]

    return sha


def row_sha(columns: Sequence[str], record: str) -> str:
    """The checksum of one row: 16 hex digits of the sha256 of the JSON list of ``columns``, a newline and the row's
    CSV record as this store writes it (``record``: its line without the line end)."""
    return row_hasher(columns)(record)


def write_row_sums(path: Path, shas: Sequence[str]) -> None:
    """Write the checksums of ``path``'s rows to FILE.rows.sha256 (atomically)."""
    atomic_write_text(sums_path(path), "".join(f"{s}\n" for s in [SUMS_HEADER, *sorted(set(shas))]))


def read_row_sums(path: Path) -> set[str] | None:
    """The row checksums recorded for ``path``, or None where it has no checksum file (an older version).

    An unreadable or damaged checksum file vouches only for the checksums still legible in it: the rows
    it no longer vouches for are recomputed, never trusted."""
    side = sums_path(path)
    if not side.exists():
        return None
    try:
        text = side.read_bytes().decode("ascii", "replace")
    except OSError:
        return set()
    return {x for x in text.split("\n") if _SHA.fullmatch(x)}


class TimedWriter:
    """Keeps ``path`` up to date with ``render()`` (the file's whole text) while a job runs: written at most
    ``every`` seconds after a change (:meth:`changed`) from a thread of its own, whether or not a further change
    comes, and whenever :meth:`flush` is called. Why a thread: written only as results arrived, a job whose
    workers stalled kept hundreds of finished points in memory, on no disk (issue 30).

    ``lock`` guards the state ``render()`` reads: hold it while changing that state (``with w.lock: ...;
    w.changed()``). Writes never overlap and each writes the latest state. A write that fails in the thread is
    raised again by the next :meth:`check` or :meth:`flush`. Use as a context manager: leaving it stops the thread
    (after its write in progress, if any), without a final write: call :meth:`flush` for that.
    """

    #: Seconds between the thread's looks at the state (how late past ``every`` a write may start).
    TICK_S = 0.05

    def __init__(self, path: Path, render: Callable[[], str], every: float = 1.0) -> None:
        self.path, self.render, self.every = Path(path), render, every
        self.lock = threading.Lock()
        self._writing = threading.Lock()
        self._since: float | None = None  # when the first change not yet on disk was made
        self._error: BaseException | None = None
        #: The text of the last write that succeeded (None before one).
        self.written: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"snake-writer {self.path.name}", daemon=True)

    def changed(self) -> None:
        """The state changed (call with ``lock`` held)."""
        if self._since is None:
            self._since = time.monotonic()

    @property
    def failed(self) -> bool:
        """Whether a write failed in the thread (:meth:`check` and :meth:`flush` raise its error)."""
        return self._error is not None

    def check(self) -> None:
        """Raise the error of a write that failed in the thread, if one did."""
        if self._error is not None:
            raise self._error

    def flush(self) -> bool:
        """Write the latest state now if it is not on disk; whether a write was made."""
        self.check()
        with self._writing:
            with self.lock:
                if self._since is None:
                    return False
                since = self._since
                text = self.render()
                self._since = None  # after render(): a signal inside it leaves the change to the next flush
            try:
                atomic_write_text(self.path, text)
                self.written = text
            except BaseException:
                with self.lock:  # not on disk after all
                    self._since = since if self._since is None else min(since, self._since)
                raise
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.TICK_S):
            since = self._since
            if since is None or time.monotonic() - since < self.every:
                continue
            try:
                self.flush()
            except BaseException as exc:  # noqa: BLE001 - the job's thread raises it (check / flush)
                self._error = exc
                return

    def __enter__(self) -> TimedWriter:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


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

    def _open(self) -> int | None:
        """A descriptor of the lock file: made afresh (O_EXCL), or the one another job holds, opened without
        following a symlink (O_NOFOLLOW) and only where it is a plain file of one link; None where it vanished
        between the two opens. Why: a symlink (or hard link) planted at PATH.lock had its target truncated and
        overwritten with the pid (issue 30); such a path is refused, naming it."""
        flags = os.O_RDWR | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
        try:
            return os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            pass
        except OSError as exc:
            raise self._refused(exc) from None
        try:
            fd = os.open(self.path, flags)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise self._refused(exc) from None
        st = os.fstat(fd)
        if stat.S_ISREG(st.st_mode) and st.st_nlink == 0:  # its owner removed it between our open and now
            os.close(fd)
            return None
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            what = "not a regular file" if not stat.S_ISREG(st.st_mode) else f"a file with {st.st_nlink} hard links"
            raise ResultsFileError(f"lock file {self.path} is {what}: a snake lock file is a plain file that snake "
                                   "makes and removes; remove it (no snake job is using it) and rerun")
        return fd

    def _refused(self, exc: OSError) -> ResultsFileError:
        if exc.errno == errno.ELOOP or self.path.is_symlink():
            try:
                to = f" (to {os.readlink(self.path)!r})"
            except OSError:
                to = ""
            why = f"a symbolic link{to}, which snake never follows"
        elif self.path.is_dir():
            why = "a directory"
        elif not os.path.lexists(self.path):
            return ResultsFileError(f"lock file {self.path} cannot be made ({exc.strerror or exc})")
        else:
            why = f"not usable ({exc.strerror or exc})"
        return ResultsFileError(f"lock file {self.path} is {why}: remove it and rerun")

    def acquire(self) -> None:
        told = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = self._open()
            if fd is None:  # the previous owner removed its lock file between our two opens: try again
                continue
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


def check_side_files(out: Path, meta: Path | None = None) -> None:
    """Refuse, naming it, a side file of the results file ``out`` that its writes could not replace (a directory
    at FILE.rows.sha256, the identity file, FILE.rejected or FILE.lock): checked before any point is computed. Why:
    with FILE.rows.sha256 a directory, a job computed every point and then dropped them all at its first write,
    naming a temp file (issue 30). A symlink is no obstacle (a write replaces the link, never its target)."""
    out = Path(out)
    sides = {sums_path(out): "row checksums", Path(meta) if meta is not None else meta_path(out): "identity file",
             out.with_name(out.name + ".rejected"): "set-aside rows", Path(str(out) + ".lock"): "lock file"}
    for side, what in sides.items():
        try:
            st = os.lstat(side)
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise ResultsFileError(f"{side} (the {what} of {out.name}) cannot be checked ({exc.strerror or exc}); "
                                   "fix its directory or use another --out") from None
        if stat.S_ISDIR(st.st_mode):
            raise ResultsFileError(f"{side} is a directory; it should be the {what} of {out.name}, which snake writes "
                                   "there: remove it or use another --out")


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
    for p in (out, meta, sums_path(out)):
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
    #: Rows accepted without a checksum (a file written before checksums were kept).
    unsigned: int = 0


#: Digits after the point to which a results file keys its points (:func:`grid_key`): values closer than
#: KEY_RESOLUTION are one point, one row.
KEY_DIGITS = 9
KEY_RESOLUTION = 10.0 ** -KEY_DIGITS


def grid_key(x):
    """Parameter values equal to KEY_DIGITS (9) digits are one point: a float, or a tuple of them (a map's (x, y))."""
    if isinstance(x, tuple):
        return tuple(round(float(v), KEY_DIGITS) for v in x)
    return round(x, KEY_DIGITS)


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


def is_number(x, lo: float = -math.inf, hi: float = math.inf) -> bool:
    """Whether ``x`` is a finite JSON number (not a bool) in [lo, hi]: the check of one parsed value."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and lo <= x <= hi


def number_list(v, n: int | None = None, lo: float = -math.inf, hi: float = math.inf) -> bool:
    """Whether ``v`` is a list of finite numbers in [lo, hi], of length ``n`` where given."""
    return isinstance(v, list) and (n is None or len(v) == n) and all(is_number(x, lo, hi) for x in v)


def floquet_list_ok(v) -> bool:
    """Whether ``v`` (parsed) is a list of Floquet multipliers: finite reals or [re, im] pairs of them."""
    return isinstance(v, list) and all(is_number(m) or number_list(m, 2) for m in v)


def _json_list(text: str, pairs: bool) -> bool:
    """Whether ``text`` is a JSON list of finite numbers, or of [min, max] pairs of them."""
    try:
        v = json.loads(text)
    except ValueError:
        return False
    if pairs:
        return isinstance(v, list) and all(number_list(p, 2) for p in v)
    return number_list(v)


#: Inclusive ranges of numeric columns of a sweep row; every other numeric column need only be finite.
RANGES: dict[str, tuple[float, float]] = {"delta_d_over_l": (0.0, math.inf), "mean_speed": (0.0, math.inf),
                                          "wall_s": (0.0, math.inf), "gamma": (0.0, math.pi)}
#: slip_percent_i is a share of the period in percent: [0, 100], 1e-9 over for the rounding of a sum of time steps.
SLIP_RANGE = (0.0, 100.0 + 1e-9)
#: Metrics undefined where Delta d = 0 (analytic.metrics): empty exactly there (in a converged row).
NULL_AT_ZERO_DISPLACEMENT = ("gamma", "kappa")
_PERIODS = re.compile(r"[1-9][0-9]*")


def _floquet_ok(text: str) -> bool:
    """Whether ``text`` is a JSON list of multipliers: finite reals or [re, im] pairs of them."""
    try:
        v = json.loads(text)
    except ValueError:
        return False
    return floquet_list_ok(v)


def _check_number(k: str, v: str) -> str:
    if k == "periods":
        return "" if _PERIODS.fullmatch(v) else f"periods {v!r} is not an integer >= 1"
    x = _float(v)
    if x is None:
        return f"{k} {v!r} is not a number"
    if not math.isfinite(x):
        return f"{k} {v!r} is not finite"
    lo, hi = SLIP_RANGE if k.startswith("slip_percent_") else RANGES.get(k, (-math.inf, math.inf))
    return "" if lo <= x <= hi else f"{k} {v!r} is outside [{lo:g}, {hi:g}]"


def _unresolved(row: dict) -> tuple[set[str], str]:
    """The slip_percent_i columns ``row``'s slip_unresolved marks unresolved, and why that column is invalid ("" if
    it is valid: empty, or a JSON list with one entry per wheel, each null or a non-empty reason)."""
    v = row.get(UNRESOLVED_FIELD) or ""
    if not v:
        return set(), ""
    wheels = sum(1 for c in row if c.startswith("slip_percent_") and c[len("slip_percent_"):].isdigit())
    try:
        vals = json.loads(v)
    except ValueError:
        vals = None
    if not (isinstance(vals, list) and len(vals) == wheels and all(x is None or (isinstance(x, str) and x)
                                                                     for x in vals)):
        return set(), f"{UNRESOLVED_FIELD} is not a JSON list of {wheels} reasons or nulls"
    return {f"slip_percent_{i}" for i, x in enumerate(vals) if x is not None}, ""


def check_row(row: dict, key) -> str:
    """Why ``row`` (one CSV record as a dict of strings) is not a valid sweep result, or "" if it is.

    Each field by type and range: the point and every number finite, slip_percent_i in [0, 100], Delta d,
    mean speed, wall time >= 0, gamma in [0, pi], periods an integer >= 1, converged True/False with an
    error exactly when False, stable True/False/empty, floquet a list of finite multipliers. Empty fields:
    in a converged row only gamma and kappa, and exactly where delta_d_over_l = 0 (undefined there); in a
    failed or non-converged row any metric (a present one is checked all the same).
    """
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
    failed = conv == "False"
    unresolved, why = _unresolved(row)
    if why:
        return why
    for k, v in row.items():
        if k in TEXT_FIELDS or k in keys or k == UNRESOLVED_FIELD:
            continue
        if k in unresolved:  # a wheel the engine could not resolve: its slip % is null with the reason
            if v != "":
                return f"{k} is {v!r} where slip_unresolved says it is unresolved"
            continue
        if k in PAIR_FIELDS or k in LIST_FIELDS:
            if v and not _json_list(v, pairs=k in PAIR_FIELDS):
                return f"{k} is not a JSON list of " + ("[min, max] pairs" if k in PAIR_FIELDS else "numbers")
            if v and k in SLIP_LISTS:  # a slip % per wheel, each a share of the period
                wheels = sum(1 for c in row if c.startswith("slip_percent_") and c[len("slip_percent_"):].isdigit())
                vals = json.loads(v)
                if len(vals) != wheels or not all(SLIP_RANGE[0] <= x <= SLIP_RANGE[1] for x in vals):
                    return f"{k} is not {wheels} slip percentages in 0 .. 100"
            continue
        if v == "":
            if failed or k in NULL_AT_ZERO_DISPLACEMENT:
                continue
            return f"{k} is empty in a converged row"
        why = _check_number(k, v)
        if why:
            return why
    dd = row.get("delta_d_over_l", "")
    if dd != "":
        zero = float(dd) == 0.0
        for k in NULL_AT_ZERO_DISPLACEMENT:
            if k in row and zero and row[k] != "":
                return f"{k} is {row[k]!r} where delta_d_over_l is 0 (undefined there: empty)"
            if k in row and not zero and not failed and row[k] == "":
                return f"{k} is empty where delta_d_over_l is {dd} (it is undefined only at 0)"
    if row["stable"] not in ("", "True", "False"):
        return f"stable is {row['stable']!r}"
    if row["floquet"] and not _floquet_ok(row["floquet"]):
        return "floquet is not a JSON list of finite multipliers"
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


def _fields(text: str) -> list[str] | None:
    """The CSV fields of one line, or None if it is not one CSV record (a stray quote or carriage return,
    a NUL byte, a field over the csv module's size limit)."""
    try:
        return next(csv.reader([text]), [])
    except csv.Error:
        return None


def _check_header(path: Path, first: str | None, columns: Sequence[str]) -> None:
    fix = "move it away or use another --out"
    header = _fields(first) if first is not None else None
    if header is None:
        raise ResultsFileError(f"{path} line 1 is not " + ("UTF-8 text" if first is None else "a CSV header") +
                               f": not a sweep CSV; {fix}")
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
    is), has one field per column, passes ``checker`` and its checksum is in FILE.rows.sha256 (files
    without that file: see the module's docstring). Two different rows for one point are both
    rejected (neither can be vouched for), and so is a point's row when a plausible row for it fails its
    checksum; identical duplicates collapse to one.
    """
    out = Loaded()
    if not _has_records(path):
        return out
    lines = _lines(path.read_bytes())
    _, first, _ = next(lines)
    _check_header(path, first, columns)
    sums, sha = read_row_sums(path), row_hasher(columns)
    conflicted: set = set()
    for no, text, ended in lines:
        if text is None:
            out.rejected.append((no, "not UTF-8 text", ""))
            continue
        if not text.strip():
            continue
        fields = _fields(text)
        forged = False
        if not ended:
            reason = "cut short (no line end)"
        elif fields is None:
            reason = "not one CSV record"
        elif len(fields) != len(columns):
            reason = f"{len(fields)} fields, expected {len(columns)}"
        else:
            row = dict(zip(columns, fields))
            reason = checker(row, key)
            if not reason and sums is not None and sha(text) not in sums:
                reason = f"its checksum is not in {sums_path(path).name} (changed after it was written)"
                forged = True
        if reason and not forged:
            out.rejected.append((no, reason, text))
            continue
        k = row_key(row, key)
        where = ", ".join(f"{c} = {row[c]}" for c in key_columns(key))
        if forged:
            out.rejected.append((no, reason, text))
            conflicted.add(k)
            out.rows.pop(k, None)
        elif k in conflicted:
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
    if sums is None:
        out.unsigned = len(out.rows)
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
    if loaded.unsigned:
        print(f"snake: {loaded.unsigned} {what} in {path} have no checksums (written by an older version): "
              "checked by type and range only; checksums are added when it is next written", file=sys.stderr)


# -- cached figures and videos ----------------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"


def _mp4_ok(f, size: int) -> bool:
    """Whether the top-level boxes of an MP4 tile the file exactly, start with ``ftyp`` and hold ``moov``."""
    pos, types = 0, []
    while pos < size:
        if len(types) > 10_000:  # a real MP4 has a handful of top-level boxes
            return False
        f.seek(pos)
        head = f.read(8)
        if len(head) < 8:
            return False
        n, kind = int.from_bytes(head[:4], "big"), head[4:]
        if n == 1:
            ext = f.read(8)
            if len(ext) < 8:
                return False
            n = int.from_bytes(ext, "big")
        elif n == 0:
            n = size - pos
        if n < 8 or pos + n > size:
            return False
        types.append(kind)
        pos += n
    return bool(types) and types[0] == b"ftyp" and b"moov" in types


def artefact_ok(path: str | Path, kind: str | None = None) -> bool:
    """Whether the figure or video at ``path`` is whole enough to reuse rather than make again: a non-empty
    regular file; a PNG with its signature and IEND chunk at the end; an MP4 whose boxes tile the file,
    ``ftyp`` first, with a ``moov``. ``kind`` ("png", "mp4"; default: ``path``'s suffix) - other kinds: non-empty.
    """
    p = Path(path)
    kind = (kind or p.suffix.lstrip(".")).lower()
    try:
        size = p.stat().st_size if p.is_file() else 0
        if size == 0:
            return False
        with p.open("rb") as f:
            if kind == "png":
                head = f.read(len(PNG_SIGNATURE))
                f.seek(max(0, size - len(_PNG_END)))
                return head == PNG_SIGNATURE and f.read() == _PNG_END
            if kind == "mp4":
                return _mp4_ok(f, size)
    except OSError:
        return False
    return True
