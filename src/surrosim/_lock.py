"""One writer at a time: an advisory, non-blocking ``flock`` on a lock file beside what is written.

A study directory is locked through ``<study>/.surrosim.lock``; a single output file ``F``
through ``.<F's name>.lock`` in F's folder.  The lock file records who holds it (pid, host,
command line, start time), so a second writer is refused with a message naming the first.
The kernel drops an ``flock`` when its process dies, so a lock file left by a killed process
(``kill -9``) never blocks; the holder deletes the file on release.  A process that already
holds a lock takes it again freely (nested calls: ``build`` runs ``fit``, which locks too).
Locks are POSIX-only (``fcntl``) and hold between processes on one host; they are advisory.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import inspect
import json
import logging
import os
import shlex
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, TypeVar

from ._safeio import remove_stale_parts
from .errors import LockError, NotWritableError, ValidationError

__all__ = ["STUDY_LOCK", "study_lock", "file_lock", "lock_holder", "writes_study"]

log = logging.getLogger(__name__)
F = TypeVar("F", bound=Callable[..., Any])

STUDY_LOCK = ".surrosim.lock"
_held: dict[str, int] = {}          # lock file (resolved) -> nesting depth, in this process
_guard = threading.Lock()


def _command() -> str:
    argv = [Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python", *sys.argv[1:]]
    return shlex.join(argv)


def lock_holder(lock_path: str | os.PathLike) -> dict[str, Any]:
    """What a lock file says about its holder (``pid``, ``host``, ``command``, ``since``); {} if unreadable."""
    try:
        doc = json.loads(Path(lock_path).read_text(encoding="utf-8") or "{}")
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _describe(holder: dict[str, Any]) -> str:
    if not holder.get("pid"):
        return "another process (it has not recorded itself yet)"
    since = holder.get("since")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since)) if isinstance(since, int | float) else "?"
    return f"process {holder['pid']} on {holder.get('host', '?')} (`{holder.get('command', '?')}`, since {when})"


def _acquire(lock_path: Path, who: str, what: str, hint: str) -> int:
    """Open, lock and stamp ``lock_path``; the file descriptor.  Retries if the file was swapped under us."""
    for _ in range(20):
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise NotWritableError(f"{who}: cannot write {what} (cannot create its lock file {str(lock_path)!r}: "
                                   f"{exc.strerror}){'; ' + hint if hint else '.'}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise NotWritableError(f"{who}: cannot lock {what} through {str(lock_path)!r} ({exc.strerror}).") from exc
            raise LockError(f"{who}: {what} is being written by {_describe(lock_holder(lock_path))}; wait for it to "
                            f"finish, or write elsewhere (lock file {str(lock_path)!r}).") from None
        try:
            same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:        # the previous holder deleted the file between our open and our lock
            os.close(fd)
            continue
        stamp = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": _command(),
                            "since": time.time()}).encode("utf-8")
        os.ftruncate(fd, 0)
        os.pwrite(fd, stamp, 0)
        return fd
    raise LockError(f"{who}: could not take the lock {str(lock_path)!r} (it kept being replaced).")


@contextmanager
def _locked(lock_path: Path, who: str, what: str, hint: str) -> Iterator[bool]:
    key = os.path.realpath(lock_path)
    with _guard:
        if _held.get(key):
            _held[key] += 1
            fd = None
        else:
            fd = _acquire(lock_path, who, what, hint)
            _held[key] = 1
    try:
        yield fd is not None
    finally:
        with _guard:
            _held[key] -= 1
            if fd is not None:
                del _held[key]
                with suppress(OSError):      # still locked: whoever opened it meanwhile sees another inode
                    os.unlink(lock_path)
                os.close(fd)


@contextmanager
def study_lock(study: str | os.PathLike, who: str, *, hint: str = "", clean: bool = False,
               label: str = "study", create: bool = True) -> Iterator[bool]:
    """Hold the write lock of a study directory (created if missing and ``create``) for the ``with`` block.

    Parameters
    ----------
    study : path-like
        The study directory; the lock file is ``<study>/.surrosim.lock``.
    who : str
        The command or function, first word of the error messages.
    hint : str, default=""
        What to do when the directory cannot be written (e.g. "give --out DIR").
    clean : bool, default=False
        On taking the lock, delete the ``.*.part`` temporaries a killed writer left in the study
        (no live writer can hold one then: every writer of a study holds its lock).
    label : str, default="study"
        What the directory is, in messages ("study", "output folder").
    create : bool, default=True
        Create a missing directory; False refuses it (a stage that reads an existing study must
        not make a mistyped path).

    Yields
    ------
    bool
        True where this call took the lock, False where this process already held it.

    Raises
    ------
    LockError
        Another live process holds the lock; the message names it.
    NotWritableError
        The directory cannot be created or written.
    ValidationError
        ``create`` is False and the directory does not exist.
    """
    root = Path(study)
    if not create and not root.is_dir():
        raise ValidationError(f"{who}: {label} {str(root)!r} is not a directory; make the study with `surrosim build` "
                              f"(or `surrosim sample`) first.")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NotWritableError(f"{who}: cannot create {label} {str(root)!r} ({exc.strerror})"
                               f"{'; ' + hint if hint else '.'}") from exc
    with _locked(root / STUDY_LOCK, who, f"{label} {str(root)!r}", hint) as first:
        if first and clean:
            for p in remove_stale_parts(root):
                log.info("%s: removed %s, left by an interrupted writer.", who, p)
        yield first


@contextmanager
def file_lock(target: str | os.PathLike, who: str) -> Iterator[bool]:
    """Hold the write lock of one output file (``.<name>.lock`` in its folder, created) for the ``with`` block.

    Raises as :func:`study_lock`.
    """
    path = Path(target)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NotWritableError(f"{who}: cannot create the folder of {str(path)!r} ({exc.strerror}).") from exc
    with _locked(path.parent / f".{path.name}.lock", who, f"{str(path)!r}", "") as first:
        yield first


def writes_study(who: str, *, out: str | None = None, create: bool = False) -> Callable[[F], F]:
    """Run the decorated function under :func:`study_lock` of its first argument (a study directory).

    With ``out`` (the name of an output-folder parameter) given and not None in a call, that
    folder is locked instead (created if missing; the study is only read then); otherwise the
    study is, and stale ``.part`` files in it are removed first.  The study must exist unless
    ``create`` (the stage that starts a study).
    """
    def decorate(fn: F) -> F:
        sig = inspect.signature(fn)
        first = next(iter(sig.parameters.values()))

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            bound = sig.bind_partial(*args, **kwargs).arguments
            target = bound.get(out) if out is not None else None
            if target is not None:
                lock = study_lock(target, who, label="output folder")
            else:
                hint = (f"give --out DIR ({out}= in Python) to write elsewhere" if out is not None
                        else "copy the study somewhere writable")
                lock = study_lock(bound.get(first.name, first.default), who, hint=hint, clean=True, create=create)
            with lock:
                return fn(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate
