"""Atomic file writes: a temporary name beside the target, fsync, then rename; and their clean-up.

The lowest file-writing layer (imports nothing of surrosim but its errors), so that
``surrosim._jsonio`` and ``surrosim._safeio`` can both write through it; ``surrosim._safeio``
re-exports every name.
"""

from __future__ import annotations

import io
import os
import re
import stat
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

from .errors import NotWritableError

__all__ = ["atomic_write", "atomic_write_text", "remove_stale_parts", "current_umask", "PART_PATTERN"]

_UMASK_GUARD = threading.Lock()
#: Name of a temporary file of :func:`atomic_write`: ``.<target name>.<8 tempfile characters>.part``.
PART_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.part$")


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows.

    Linux (4.7+) reports it in ``/proc/self/status``, which is thread-safe to read.  Elsewhere
    it is read by setting and restoring it under a lock, with 0o077 in between, so a file
    another thread creates in that instant is too private rather than too open.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_GUARD:
        old = os.umask(0o077)
        os.umask(old)
    return old


def atomic_write(path: str | os.PathLike, write: Callable[[io.BufferedWriter], None]) -> Path:
    """Write a file through ``write(fh)`` to a temporary name, fsync, then rename over ``path``.

    A crash at any point leaves either the old file or the complete new one, never a half
    (the temporary ``.<name>.<random>.part`` may stay; :func:`remove_stale_parts` clears it).
    A new file gets mode ``0o666 & ~umask``, as ``open()`` would give it; a replaced file keeps
    its mode.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        mode = 0o666 & ~current_umask()
    else:
        if not stat.S_ISREG(st.st_mode):
            raise NotWritableError(f"atomic_write: {str(path)!r} exists and is not a regular file (a directory?); "
                                   "expected a file name to write.")
        mode = stat.S_IMODE(st.st_mode)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def remove_stale_parts(root: str | os.PathLike, *, depth: int = 2) -> list[Path]:
    """Delete the temporaries of :func:`atomic_write` (:data:`PART_PATTERN`) in ``root`` and ``depth`` levels below.

    Only safe while no process writes there: call it under the study's lock (``surrosim._lock``).
    Returns what was deleted.
    """
    gone: list[Path] = []
    level = [Path(root)]
    for _ in range(depth + 1):
        below = []
        for d in level:
            try:
                entries = sorted(d.iterdir())
            except OSError:
                continue
            for p in entries:
                if p.is_symlink():
                    continue
                if p.is_dir():
                    below.append(p)
                elif PART_PATTERN.match(p.name) and p.is_file():
                    p.unlink(missing_ok=True)
                    gone.append(p)
        level = below
    return gone


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically write UTF-8 text."""
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))
