"""Atomic file writes and the safe model file: JSON header + NumPy arrays, never pickle.

A model file is a ``.npz`` zip whose members are plain ``.npy`` arrays (loaded with
``allow_pickle=False``) plus ``__header__``: UTF-8 JSON holding the format name, version,
kind, user metadata, and the SHA-256 of every array and of the metadata.  Loading verifies
all of it, so a corrupt, truncated or foreign file is refused before any value is used.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import stat
import tempfile
import threading
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._jsonio import parse_json
from .errors import ModelFileError

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json", "remove_stale_parts", "current_umask", "PART_PATTERN", "save_arrays", "load_arrays",
           "FORMAT_NAME", "FORMAT_VERSION", "digest"]

FORMAT_NAME = "surrosim-arrays"
FORMAT_VERSION = 1
_UMASK_GUARD = threading.Lock()
#: Name of a temporary file of :func:`atomic_write`: ``.<target name>.<8 tempfile characters>.part``.
PART_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.part$")
_ALLOWED_DTYPES = {"float64", "float32", "int64", "int32", "int8", "uint8", "bool"}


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
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except (FileNotFoundError, NotADirectoryError):
        mode = 0o666 & ~current_umask()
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


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as indented JSON (NaN refused)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def digest(a: np.ndarray) -> str:
    """SHA-256 over dtype, shape and bytes of an array."""
    h = hashlib.sha256()
    h.update(str(a.dtype).encode())
    h.update(str(a.shape).encode())
    h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _meta_digest(kind: str, meta: Any) -> str:
    return hashlib.sha256(json.dumps([kind, meta], sort_keys=True).encode()).hexdigest()


def save_arrays(path: str | os.PathLike, kind: str, meta: Mapping[str, Any],
                arrays: Mapping[str, np.ndarray]) -> Path:
    """Save named arrays and JSON-able metadata atomically as a safe model file.

    Parameters
    ----------
    path : path-like
        Target file (conventionally ``*.npz``).
    kind : str
        What the file holds (e.g. ``"surrogate/Polynomial"``); ``load_arrays`` can insist on it.
    meta : mapping
        JSON-serialisable metadata (no NaN).
    arrays : mapping of str to ndarray
        Arrays with dtypes among float64, float32, int64, int32, int8, uint8, bool.
    """
    header = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "kind": kind,
              "meta": meta, "meta_sha256": _meta_digest(kind, meta), "arrays": {}}
    clean: dict[str, np.ndarray] = {}
    for name, a in arrays.items():
        a = np.asarray(a)
        if str(a.dtype) not in _ALLOWED_DTYPES:
            raise ModelFileError(f"save_arrays: array {name!r} has dtype {a.dtype}, expected one of {sorted(_ALLOWED_DTYPES)}.")
        if name.startswith("__"):
            raise ModelFileError(f"save_arrays: array name {name!r} is reserved.")
        clean[name] = np.ascontiguousarray(a)
        header["arrays"][name] = {"dtype": str(a.dtype), "shape": list(a.shape), "sha256": digest(a)}
    try:
        head_bytes = json.dumps(header, sort_keys=True, allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"save_arrays: metadata of {kind!r} is not plain JSON: {exc}") from exc

    def write(fh: io.BufferedWriter) -> None:
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED) as zf:
            zf.writestr("__header__.json", head_bytes)
            for name, a in clean.items():
                buf = io.BytesIO()
                np.save(buf, a, allow_pickle=False)
                zf.writestr(f"{name}.npy", buf.getvalue())

    return atomic_write(path, write)


def load_arrays(path: str | os.PathLike, kind: str | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Load a file written by :func:`save_arrays`, verifying format, version, kind and hashes.

    Returns
    -------
    meta : dict
    arrays : dict of str to ndarray

    Raises
    ------
    ModelFileError
        If the file is missing, not a surrosim file, of another version or kind, truncated,
        or if any array or the metadata does not match its recorded hash.
    """
    path = Path(path)
    who = f"load_arrays({str(path)!r})"
    if not path.is_file():
        raise ModelFileError(f"{who}: no such file.")
    try:
        zf = zipfile.ZipFile(path, "r")
    except (zipfile.BadZipFile, OSError) as exc:
        raise ModelFileError(f"{who}: not a surrosim model file (not a zip archive: {exc}).") from exc
    with zf:
        names = set(zf.namelist())
        if "__header__.json" not in names:
            raise ModelFileError(f"{who}: not a surrosim model file (no __header__.json).")
        try:
            head_text = zf.read("__header__.json").decode("utf-8")
        except (ValueError, zipfile.BadZipFile, OSError) as exc:
            raise ModelFileError(f"{who}: header is unreadable ({exc}).") from exc
        header = parse_json(head_text, f"{who}: header", error=ModelFileError)
        if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
            raise ModelFileError(f"{who}: foreign file (format {header.get('format') if isinstance(header, dict) else None!r}, expected {FORMAT_NAME!r}).")
        if type(header.get("version")) is not int or header.get("version") != FORMAT_VERSION:
            raise ModelFileError(f"{who}: format version {header.get('version')!r} is not supported (expected {FORMAT_VERSION}).")
        if kind is not None and header.get("kind") != kind:
            raise ModelFileError(f"{who}: holds {header.get('kind')!r}, expected {kind!r}.")
        if _meta_digest(header.get("kind"), header.get("meta")) != header.get("meta_sha256"):
            raise ModelFileError(f"{who}: metadata does not match its hash (file corrupt or edited).")
        arrays: dict[str, np.ndarray] = {}
        for name, spec in header.get("arrays", {}).items():
            member = f"{name}.npy"
            if member not in names:
                raise ModelFileError(f"{who}: array {name!r} is missing (truncated file).")
            try:
                a = np.load(io.BytesIO(zf.read(member)), allow_pickle=False)
            except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
                raise ModelFileError(f"{who}: array {name!r} is unreadable ({exc}).") from exc
            if str(a.dtype) != spec.get("dtype") or list(a.shape) != spec.get("shape") or digest(a) != spec.get("sha256"):
                raise ModelFileError(f"{who}: array {name!r} does not match its recorded dtype, shape or hash.")
            arrays[name] = a
    return header["meta"], arrays
