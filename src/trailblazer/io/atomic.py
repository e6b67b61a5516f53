"""Atomic outputs: one file (temporary name, then rename) or a set of files (a staging folder).

:func:`atomic_path` writes one file under a hidden temporary name beside the target and
renames it over the target only when the write succeeded, so a failure leaves the previous
file as it was. :class:`StagedOutputs` does the same for a set of files: they are written
into a hidden staging folder beside their destination and :meth:`StagedOutputs.commit`
renames each one into place at the end (on POSIX a rename over an existing file is atomic
per file; a crash *during* the swap, which takes microseconds, can leave a mix of old and new
files that are each complete, which is why a caller records the new set only after
:meth:`~StagedOutputs.commit` returned). :func:`staged_folder` replaces a whole folder (a
simulated dataset) by a staging folder renamed into its place.

Temporary names
---------------
A temporary file is ``.<name>.<pid>-<host>-<random>.tmp<suffix>`` (``<suffix>`` is the
target's, so drivers that choose a format by extension still work; GDAL and SQLite may add
``.aux.xml`` or ``-journal`` beside it), a staging folder
``.<name>.<pid>-<host>-<random>.tmp``. ``<host>`` is a short hash of the host name. The pid
says whose it is: :func:`remove_stale_temporaries` removes those whose process (on this
host) is no longer alive, and never one of a live process (nor of another host: a shared
network folder keeps those). Older versions wrote ``.<name>.<random>.tmp<suffix>`` (no pid);
those are removed when older than the current process and for a file Trailblazer writes
there (the target of a write, a site's outputs). The first atomic write of a process into a
folder sweeps it; ``trailblazer run`` sweeps the site's folders on every run.

Signals
-------
Ctrl-C (``KeyboardInterrupt``) unwinds like any exception and removes the temporaries.
While one exists, SIGTERM and SIGHUP (when their handler is the default, which kills the
process without any clean-up) get a handler that removes this process's temporaries and
then terminates the process by the same signal. :func:`deferred_signals` holds SIGINT,
SIGTERM and SIGHUP during a commit, so a signal lands before or after the swap, not inside.
Only SIGKILL or a power cut can leave temporaries or a half-done swap; the next run cleans
the former and redoes the latter.

Write failures
--------------
A full disk, a file size limit (``ulimit -f``), a read-only file system or a permission
refused while writing raises :class:`~trailblazer.errors.OutputWriteError` naming the file
and the cause in words, however the writing library reported it (GDAL, for one, only logs
a failed write and leaves a truncated file: the size limit and the disk's free space are
checked before a file is renamed into place). A write past the file size limit is known
for certain, whatever GDAL made of it or deleted afterwards: while a temporary is tracked
the main thread catches SIGXFSZ (Python ignores it; the write still fails with EFBIG) and
counts it.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Collection, Iterator, Mapping
from pathlib import Path
from types import FrameType
from typing import Any

from trailblazer.errors import InputFileError, OutputExistsError, OutputWriteError, TrailblazerError

if sys.platform != "win32":
    import resource

__all__ = [
    "StagedOutputs",
    "atomic_path",
    "check_output",
    "deferred_signals",
    "made_folder",
    "remove_stale_temporaries",
    "size_limit_mark",
    "staged_folder",
    "write_failure",
]

#: When this process started (as far as this module knows): older legacy temporaries are stale.
_PROCESS_START = time.time()
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
_TMP_RE = re.compile(
    r"^\.(?P<name>.+)\.(?P<pid>\d+)-(?P<host>[0-9a-f]{8})-[a-z0-9_]{8}\.tmp(\..*)?$"
)
_LEGACY_RE = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp(\..*)?$")
#: What GDAL and SQLite may write beside a temporary file (".ovr.tmp": the COG driver's
#: overviews while it copies).
_SIDECARS = ("", ".aux.xml", ".ovr.tmp", "-journal", "-wal", "-shm")
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
#: How far below the file size limit a failed write's file may stop (a GDAL or SQLite block).
_BLOCK_MARGIN = 1 << 16
_TERMINATING = tuple(getattr(signal, s) for s in ("SIGTERM", "SIGHUP") if hasattr(signal, s))
_DEFERRED = {signal.SIGINT, *_TERMINATING}

_tracked: set[str] = set()  # this process's temporaries (files and staging folders)
_XFSZ = getattr(signal, "SIGXFSZ", None)
#: SIGXFSZ signals caught while temporaries were tracked (writes past the file size limit).
_size_limit_hits = 0
_xfsz_before: Any = None  # SIGXFSZ's disposition before _track installed the counter
_tracked_lock = threading.Lock()
#: Folders this process swept, with the older versions' temporaries found there, by file name.
_legacy_seen: dict[str, dict[str, list[Path]]] = {}


# ------------------------------------------------------------------------------ checks
def check_output(path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Validate an output path before any work is done.

    Raises
    ------
    OutputExistsError
        If the file exists and ``overwrite`` is false.
    InputFileError
        If a folder stands where the file goes (``overwrite`` or not: no file replaces a
        folder), or its folder does not exist or is not writable.
    """
    p = Path(path)
    if p.is_dir():
        raise InputFileError(
            p, "is a folder, not a file to write: name the file to write (e.g. a file in it)"
        )
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p}: output exists (use --overwrite to replace it)")
    parent = p.parent if str(p.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise InputFileError(p, f"{parent} is a file, not a folder to write into")
    if not parent.is_dir():
        raise InputFileError(p, f"output folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputFileError(p, f"output folder {parent} is not writable")
    return p


# ----------------------------------------------------------------------------- signals
@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP until the block has run (then they are delivered).

    For short critical sections such as renaming a set of files into place; a no-op where
    the platform has no signal masks. Only the calling thread's mask changes.

    Examples
    --------
    >>> with deferred_signals():
    ...     pass
    """
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _DEFERRED)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _on_terminate(signum: int, frame: FrameType | None) -> None:
    """Remove this process's temporaries, then die of the signal as without this handler."""
    for p in list(_tracked):
        _remove_temporary(Path(p))
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)
    raise SystemExit(128 + signum)  # pragma: no cover - only if the signal did not kill us


def _on_size_limit(signum: int, frame: FrameType | None) -> None:
    """Count a write past the file size limit (the write itself fails with EFBIG)."""
    global _size_limit_hits
    _size_limit_hits += 1


def _track(p: Path) -> None:
    """Remember a temporary; install the SIGTERM/SIGHUP clean-up where they would just kill,
    and the SIGXFSZ counter (:func:`_on_size_limit`)."""
    global _xfsz_before
    with _tracked_lock:
        _tracked.add(str(p))
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in _TERMINATING:
            if signal.getsignal(sig) is signal.SIG_DFL:
                signal.signal(sig, _on_terminate)
        # (A program exec'd meanwhile starts with SIGXFSZ's default, not ignored; Python
        # programs, Dask workers among them, ignore it again as they start.)
        if _XFSZ is not None and signal.getsignal(_XFSZ) in (signal.SIG_IGN, signal.SIG_DFL):
            _xfsz_before = signal.signal(_XFSZ, _on_size_limit)


def _untrack(p: Path) -> None:
    """Forget a temporary; with none left, give SIGTERM/SIGHUP their default back."""
    with _tracked_lock:
        _tracked.discard(str(p))
        if _tracked or threading.current_thread() is not threading.main_thread():
            return
        for sig in _TERMINATING:
            if signal.getsignal(sig) is _on_terminate:
                signal.signal(sig, signal.SIG_DFL)
        if _XFSZ is not None and signal.getsignal(_XFSZ) is _on_size_limit:
            signal.signal(_XFSZ, _xfsz_before)


def _remove_temporary(p: Path) -> None:
    """Remove a temporary file (and what GDAL or SQLite put beside it) or staging folder."""
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
        return
    for extra in _SIDECARS:
        with contextlib.suppress(OSError):
            Path(str(p) + extra).unlink(missing_ok=True)


#: Longest file name most file systems take, in bytes (ext4, XFS, btrfs, APFS, NTFS).
_NAME_MAX = 255
#: Bytes kept free beside a temporary's name for what GDAL and SQLite add (``_SIDECARS``).
_SIDECAR_ROOM = max(len(s) for s in _SIDECARS)


def _temporary_prefix(name: str, suffix: str = "") -> str:
    """``.<name>.<pid>-<host>-``, ``<name>`` cut to fit a name of :data:`_NAME_MAX` bytes.

    A target name of 230 bytes is legal, but its temporary, 30-odd bytes longer, was not
    ("File name too long", naming the temporary). The name in a temporary's name only helps
    a person reading the folder: the clean-up goes by pid and host.
    """
    tail = f".{os.getpid()}-{_HOST}-"
    room = _NAME_MAX - _SIDECAR_ROOM - 1 - len(tail) - 8 - len(suffix.encode("utf-8"))
    raw = name.encode("utf-8")
    if len(raw) > room:
        name = raw[: max(room, 1)].decode("utf-8", errors="ignore") or "_"
    return f".{name}{tail}"


def _make_temporary(
    folder: Path, name: str, suffix: str, make: Callable[[Path], None], held: list[Path]
) -> Path:
    """Create a new temporary (``make(path)``: a file or a folder) for ``name`` in ``folder``.

    Its path is in ``held`` (and tracked) before it exists, so that an interrupt at any point,
    even one a signal handler raises right after the creation, leaves it to the caller's
    clean-up of ``held`` (``tempfile.mkstemp`` returns the name only after creating it).
    Written by hand for that reason; the names are those of :data:`_TMP_RE`.
    """
    with deferred_signals():  # (signals that come meanwhile are delivered after it)
        for _ in range(64):
            tmp = folder / f"{_temporary_prefix(name, suffix)}{secrets.token_hex(4)}{suffix}"
            held.append(tmp)
            _track(tmp)
            try:
                make(tmp)
            except FileExistsError:  # another temporary's name: draw again
                held.remove(tmp)
                _untrack(tmp)
                continue
            return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(folder / name))


def _release(held: list[Path]) -> None:
    """Remove and forget the temporaries of ``held`` (those renamed into place are gone)."""
    for p in held:
        _remove_temporary(p)
        _untrack(p)
    held.clear()


def _give_usual_mode(path: Path, mode: int) -> None:
    """Give a temporary made private (0600 or 0700) the mode ``mode`` less the umask, as a
    file or folder made as usual gets."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, mode & ~umask)


def _create_file(path: Path) -> None:
    """An empty private file, as ``tempfile.mkstemp`` makes it (the umask applies later)."""
    os.close(os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o600))


# ----------------------------------------------------------------------- stale clean-up
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: alive, another user's
        return True
    return True


def _stale_entry(entry: os.DirEntry[str]) -> tuple[bool, str | None]:
    """``(stale, legacy_name)`` of a folder entry.

    ``stale``: a temporary of a process of this host that is no longer alive (never this
    process's). ``legacy_name``: for an older version's temporary (no pid) older than this
    process, the name of the file it was for; None otherwise.
    """
    if not entry.name.startswith(".") or ".tmp" not in entry.name:
        return False, None
    m = _TMP_RE.match(entry.name)
    if m is not None:
        pid = int(m["pid"])
        return m["host"] == _HOST and pid != os.getpid() and not _pid_alive(pid), None
    legacy = _LEGACY_RE.match(entry.name)
    if legacy is None:
        return False, None
    try:
        old = entry.stat(follow_symlinks=False).st_mtime < _PROCESS_START
    except OSError:
        return False, None
    return False, legacy["name"] if old else None


def _scan(folder: str | os.PathLike[str]) -> tuple[list[Path], dict[str, list[Path]]]:
    """Stale temporaries of ``folder``, and older versions' ones by the file they were for."""
    stale: list[Path] = []
    legacy: dict[str, list[Path]] = {}
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return stale, legacy
    for entry in entries:
        is_stale, legacy_name = _stale_entry(entry)
        if is_stale:
            stale.append(Path(entry.path))
        elif legacy_name is not None:
            legacy.setdefault(legacy_name, []).append(Path(entry.path))
    return stale, legacy


def remove_stale_temporaries(
    folder: str | os.PathLike[str], legacy_names: Collection[str] = ()
) -> list[Path]:
    """Remove the temporaries in ``folder`` that interrupted processes left behind.

    A temporary (file or staging folder, see the module doc) is stale when its process, on
    this host, is no longer alive. Those of live processes, of other hosts (a shared network
    folder) and of this process are kept. An older version's temporary (no pid in its name)
    is removed when it is older than the current process and was for a file named in
    ``legacy_names`` (so that another program's hidden files are never taken for one).

    Returns
    -------
    list of Path
        What was removed.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / ".out.tif.999999999-00000000-abcdefgh.tmp.tif").write_text("x")
    >>> remove_stale_temporaries(d)  # another host's: kept
    []
    """
    stale, legacy = _scan(folder)
    removed = stale + [p for name in legacy_names for p in legacy.get(name, [])]
    for p in removed:
        _remove_temporary(p)
    return removed


def _sweep(folder: Path, name: str) -> None:
    """Remove the stale temporaries of ``folder`` (scanned once per process) and of ``name``."""
    key = str(folder.resolve())
    if key not in _legacy_seen:
        stale, _legacy_seen[key] = _scan(folder)
        for p in stale:
            _remove_temporary(p)
    for p in _legacy_seen[key].pop(name, []):
        _remove_temporary(p)


# ------------------------------------------------------------------------ write failures
_PLAIN: dict[int, tuple[str, str]] = {
    errno.ENOSPC: (
        "the disk is full",
        "free some space or choose an output folder on another disk",
    ),
    errno.EDQUOT: ("the disk quota is used up", "free some space or ask for a larger quota"),
    errno.EFBIG: (
        "the file size limit was reached",
        "raise the limit (ulimit -f unlimited) or write less (a coarser resolution, a smaller "
        "area)",
    ),
    errno.EROFS: ("the file system is read-only", "choose a writable output folder"),
    errno.EACCES: ("permission was denied", "check the folder's permissions or choose another"),
    errno.EPERM: ("the operation was not permitted", "check the folder's permissions"),
}


def _chain(exc: BaseException) -> Iterator[BaseException]:
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def _size_limit() -> int | None:
    if sys.platform == "win32":  # pragma: no cover - no file size limits there
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    return None if soft == resource.RLIM_INFINITY else int(soft)


def _probe_cause(folder: Path, files: list[Path], margin: int = 0) -> int | None:
    """Why writes in ``folder`` fail, judged from the limits and the disk; None if it looks fine.

    ``margin``: a file counts as at the size limit from ``limit - margin`` bytes on (a write
    past the limit at a block's offset leaves the file short of it).
    """
    limit = _size_limit()
    for f in files:
        with contextlib.suppress(OSError):
            if limit is not None and f.stat().st_size >= limit - margin:
                return errno.EFBIG
    if sys.platform == "win32":  # pragma: no cover - no statvfs there
        return None
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    if st.f_flag & os.ST_RDONLY:
        return errno.EROFS
    free = st.f_bfree if os.geteuid() == 0 else st.f_bavail  # root may use the reserve
    return errno.ENOSPC if st.f_blocks and free == 0 else None


def size_limit_mark() -> int:
    """A mark to pass as ``since`` to :func:`write_failure`: writes past the file size limit
    counted so far (by the main thread while temporaries are tracked)."""
    return _size_limit_hits


def _failure_code(
    exc: BaseException, folder: Path, files: list[Path], since: int | None
) -> int | None:
    for e in _chain(exc):
        if isinstance(e, OSError) and e.errno in _PLAIN:
            return e.errno
    if since is not None and _size_limit_hits > since:
        return errno.EFBIG
    probed = _probe_cause(folder, files, margin=_BLOCK_MARGIN)
    if probed is not None:
        return probed
    texts = " ".join(str(e) for e in _chain(exc)).lower()
    if "database or disk is full" in texts:
        return errno.ENOSPC
    return next((c for c in _PLAIN if os.strerror(c).lower() in texts), None)


def write_failure(
    exc: BaseException,
    target: str | os.PathLike[str],
    files: list[Path] | None = None,
    *,
    since: int | None = None,
) -> OutputWriteError | None:
    """The :class:`OutputWriteError` for a failed write of ``target``, or None if not one.

    A write failure is an ``OSError`` with errno ENOSPC, EDQUOT, EFBIG, EROFS, EACCES or
    EPERM anywhere in the exception's chain, or any exception (GDAL's "Write failed", a
    GeoPackage's SQLite error) while one of ``files`` reached the file size limit, a write
    went past that limit after the mark ``since`` (:func:`size_limit_mark`), or the disk is
    full or read-only. Interrupts and Trailblazer's own errors are never one.

    Examples
    --------
    >>> import errno
    >>> e = write_failure(OSError(errno.ENOSPC, "No space left on device"), "/data/out.tif")
    >>> print(e)  # doctest: +ELLIPSIS
    /data/out.tif: cannot write the file: the disk is full (No space left on device); ...
    """
    if not isinstance(exc, Exception) or isinstance(exc, TrailblazerError):
        return None
    target = Path(target)
    folder = target.parent if str(target.parent) else Path(".")
    code = _failure_code(exc, folder, files or [], since)
    if code is None:
        return None
    cause, todo = _PLAIN[code]
    detail = os.strerror(code)
    if code == errno.EFBIG and (limit := _size_limit()) is not None:
        detail += f", {limit} bytes"
    err = OutputWriteError(
        f"{target}: cannot write the file: {cause} ({detail}); the previous outputs are "
        f"unchanged. To fix it: {todo}"
    )
    err.errno = code
    return err


def _raise_write_failure(
    exc: BaseException, target: Path, files: list[Path], since: int | None = None
) -> None:
    """Raise :func:`write_failure`'s error from ``exc`` if it is one (else return)."""
    failure = write_failure(exc, target, files, since=since)
    if failure is not None:
        raise failure from exc


def _check_written(tmp: Path, folder: Path, since: int) -> None:
    """Raise when a write that reported success may have been cut short (limit, full disk).

    Raises
    ------
    OSError
        EFBIG, ENOSPC or EROFS (turned into :class:`OutputWriteError` by the caller).
    """
    code = errno.EFBIG if _size_limit_hits > since else None
    code = code or _probe_cause(folder, [Path(str(tmp) + s) for s in _SIDECARS])
    if code is not None:
        raise OSError(code, os.strerror(code), str(tmp))


# ---------------------------------------------------------------------------- one file
def _new_temporary(folder: Path, target: Path, held: list[Path]) -> Path:
    """The temporary of ``target`` (in ``held`` before it exists: see :func:`_make_temporary`)."""
    try:
        return _make_temporary(folder, target.name, f".tmp{target.suffix}", _create_file, held)
    except OSError as exc:
        _raise_write_failure(exc, target, [])
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it to ``path`` on success.

    The temporary file keeps the target's suffix, so drivers that choose a format by
    extension (GDAL, matplotlib) still work. On any failure, or SIGTERM, it is removed and
    the target is left as it was; write failures raise :class:`OutputWriteError`.

    Raises
    ------
    OutputExistsError
        If the target exists (or appears while writing) and ``overwrite`` is false.
    OutputWriteError
        If the file cannot be written (disk full, file size limit, read-only folder).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "out.txt") as tmp:
    ...     _ = tmp.write_text("hello")
    >>> (d / "out.txt").read_text(), [p.name for p in d.iterdir()]
    ('hello', ['out.txt'])
    """
    target = check_output(path, overwrite)
    folder = target.parent if str(target.parent) else Path(".")
    _sweep(folder, target.name)
    held: list[Path] = []
    try:
        tmp = _new_temporary(folder, target, held)
        mark = size_limit_mark()
        try:
            yield tmp
            if tmp.exists():
                _check_written(tmp, folder, mark)
                _give_usual_mode(tmp, 0o666)  # it was made private (0600)
            if not overwrite and target.exists():
                raise OutputExistsError(f"{target}: output appeared while writing")
            os.replace(tmp, target)
        except Exception as exc:
            _raise_write_failure(exc, target, [Path(str(tmp) + s) for s in _SIDECARS], mark)
            raise
    finally:
        _release(held)


# ---------------------------------------------------------------------------- a whole folder
@contextlib.contextmanager
def made_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Create the folder ``path`` (and its missing parents) for the block that writes into it.

    When the block fails (an error, Ctrl-C, SIGTERM), the folders this call created are
    removed again if they are still empty, so a failed command leaves no empty output
    folder behind; a folder that existed before, or that holds anything, is kept.

    Raises
    ------
    OutputWriteError
        If the folder cannot be created for a write reason (read-only, disk full).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> try:
    ...     with made_folder(d / "a" / "b"):
    ...         raise ValueError("failed before the first file")
    ... except ValueError:
    ...     pass
    >>> list(d.iterdir())
    []
    """
    target = Path(path)
    created = [p for p in (target, *target.parents) if not p.exists()]
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _raise_write_failure(exc, target, [])
        raise
    try:
        yield target
    except BaseException:
        for folder in created:  # the deepest first
            try:
                folder.rmdir()
            except OSError:  # not empty (or gone): kept
                break
        raise


@contextlib.contextmanager
def staged_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a hidden staging folder beside ``path`` that replaces it when the block succeeds.

    On success the folder at ``path`` (if any) is renamed aside, the staging folder renamed
    into its place and the old one removed, with signals held (:func:`deferred_signals`)
    through the two renames. On any failure, Ctrl-C or SIGTERM the staging folder is removed
    and ``path`` is left as it was. Checking whether ``path`` may be replaced is the caller's
    (it knows what a folder of its own looks like). Only SIGKILL or a power cut between the
    two renames leaves ``path`` missing, its old content in a temporary the next run removes.

    Raises
    ------
    OutputWriteError
        If the staging folder cannot be made or the renames fail for a write reason.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with staged_folder(d / "set") as stage:
    ...     _ = (stage / "a.txt").write_text("a")
    >>> sorted(p.name for p in d.iterdir()), (d / "set" / "a.txt").read_text()
    (['set'], 'a')
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    _sweep(folder, target.name)
    held: list[Path] = []
    try:
        try:
            stage = _make_temporary(folder, target.name, ".tmp", lambda p: p.mkdir(0o700), held)
        except OSError as exc:
            _raise_write_failure(exc, target, [])
            raise
        yield stage
        _give_usual_mode(stage, 0o777)  # it was made private (0700)
        with deferred_signals():
            aside = None
            try:
                if target.exists():  # aside under a temporary's name, removed below
                    aside = _make_temporary(
                        folder, target.name, ".tmp", lambda p: os.rename(target, p), held
                    )
                os.replace(stage, target)
            except OSError as exc:
                if aside is not None and not target.exists():  # the old folder back
                    os.rename(aside, target)
                    held.remove(aside)
                    _untrack(aside)
                _raise_write_failure(exc, target, [])
                raise
    finally:
        _release(held)


# ---------------------------------------------------------------------------- a set of files
class StagedOutputs:
    """A hidden staging folder beside ``dest``; :meth:`commit` renames its files into ``dest``.

    Use it as a context manager: files are written into :attr:`path`, then committed; the
    folder and whatever is left in it are removed on leaving (also after a failure, Ctrl-C
    or SIGTERM), so an uncommitted set never touches ``dest``.

    Parameters
    ----------
    dest : path-like
        Where the files go (created if missing); the staging folder is made inside it, so
        both are on the same file system and a rename moves a file without copying.
    name : str
        Names the staging folder (``.<name>.<pid>-<host>-<random>.tmp``).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with StagedOutputs(d, "exports") as stage:
    ...     _ = (stage.path / "a.txt").write_text("a")
    ...     final = stage.commit({"a": stage.path / "a.txt"})
    >>> final["a"].read_text(), sorted(p.name for p in d.iterdir())
    ('a', ['a.txt'])
    """

    def __init__(self, dest: str | os.PathLike[str], name: str = "outputs") -> None:
        self.dest = Path(dest)
        self.name = name
        self._path: Path | None = None
        self._held: list[Path] = []

    @property
    def path(self) -> Path:
        """The staging folder (only inside the ``with`` block)."""
        if self._path is None:
            raise RuntimeError("StagedOutputs.path is only there inside its `with` block")
        return self._path

    def __enter__(self) -> StagedOutputs:
        try:
            self.dest.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            _raise_write_failure(exc, self.dest, [])
            raise InputFileError(self.dest, f"cannot create the folder ({exc.strerror})") from exc
        _sweep(self.dest, self.name)
        try:
            self._path = _make_temporary(
                self.dest, self.name, ".tmp", lambda p: p.mkdir(0o700), self._held
            )
        except OSError as exc:
            self.__exit__()
            _raise_write_failure(exc, self.dest / self.name, [])
            raise
        except BaseException:  # an interrupt: no folder left behind
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        _release(self._held)
        self._path = None

    def commit(
        self,
        staged: Mapping[str, Path],
        *,
        overwrite: bool = True,
        then: Callable[[dict[str, Path]], Any] | None = None,
    ) -> dict[str, Path]:
        """Rename staged files into :attr:`dest`, all or none; return their final paths by key.

        The previous file of each name is set aside in the staging folder before the new one
        is renamed in; if any rename (or ``then``) fails, the files already moved are put
        back as they were, so ``dest`` holds either the whole new set or the old one.

        Parameters
        ----------
        staged : mapping of str to Path
            Files directly inside :attr:`path`.
        overwrite : bool
            Replace existing files of the same names (checked for all before any is moved).
        then : callable, optional
            ``then(final_paths)`` runs right after the renames with signals still held, for
            recording that the set is in place (a stage state file).

        Raises
        ------
        OutputExistsError
            If a file exists in ``dest`` and ``overwrite`` is false (nothing is moved).
        OutputWriteError
            If a target is a folder (nothing is moved), or a rename fails (the previous files
            are put back).
        """
        final = self._targets(staged, overwrite)
        with deferred_signals():
            moved: list[tuple[Path, Path | None]] = []  # (target, its previous file set aside)
            key = ""
            try:
                for key, p in staged.items():
                    moved.append((final[key], self._set_aside(final[key])))
                    os.replace(p, final[key])
                key = ""  # a failure from here on is the record's, not a file's
                if then is not None:
                    then(final)
            except Exception as exc:
                self._put_back(moved)
                target = final.get(key, self.dest)
                _raise_write_failure(exc, target, [])
                if isinstance(exc, OSError):
                    raise OutputWriteError(
                        f"{target}: cannot replace it ({exc.strerror}); the previous outputs "
                        "are unchanged"
                    ) from exc
                raise
        return final

    def _targets(self, staged: Mapping[str, Path], overwrite: bool) -> dict[str, Path]:
        """The final path of each staged file, checked before any is moved."""
        final: dict[str, Path] = {}
        for key, p in staged.items():
            if Path(p).parent != self.path:
                raise ValueError(f"{p} is not a file of the staging folder {self.path}")
            final[key] = self.dest / Path(p).name
            if final[key].is_dir():
                raise OutputWriteError(
                    f"{final[key]}: a folder stands where this output goes; move or remove it "
                    "(the previous outputs are unchanged)"
                )
            if not overwrite and final[key].exists():
                raise OutputExistsError(f"{final[key]}: output exists (use --overwrite)")
        return final

    def _set_aside(self, target: Path) -> Path | None:
        """Move ``target``'s previous file (if any) into the staging folder; return where."""
        if not os.path.lexists(target):
            return None
        previous = self.path / ".previous"
        previous.mkdir(exist_ok=True)
        aside = previous / target.name
        os.rename(target, aside)
        return aside

    @staticmethod
    def _put_back(moved: list[tuple[Path, Path | None]]) -> None:
        """Undo :meth:`commit`'s moves, last first: each target as it was before."""
        for target, aside in reversed(moved):
            with contextlib.suppress(OSError):
                if aside is not None and os.path.lexists(aside):
                    os.replace(aside, target)
                elif aside is None:
                    target.unlink(missing_ok=True)
