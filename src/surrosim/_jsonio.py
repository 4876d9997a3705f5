"""Safe reading of user-supplied text and JSON files, and the one writer of JSON documents.

Refuses, before or while reading: a path that is not a regular file (a directory, a FIFO,
a device; checked with ``os.stat`` so a FIFO is never opened), a file above a size limit,
UTF-16/UTF-32 (by byte-order mark), binary content (NUL bytes) and invalid UTF-8. For JSON
it also refuses duplicate keys, integers with more than :data:`MAX_INT_DIGITS` digits and
nesting deeper than :data:`MAX_DEPTH`. A UTF-8 byte-order mark is accepted and dropped.
NaN and Infinity literals parse (the callers' finiteness checks name the field).

Writing: :func:`to_json_data` turns results into plain JSON data (NaN and infinity become
null, since strict JSON has neither), :func:`to_json_text` gives its strict text and
:func:`write_json` writes it atomically.
"""

from __future__ import annotations

import json
import math
import os
import stat
from collections.abc import Mapping
from pathlib import Path, PurePath
from typing import Any

from ._atomic import atomic_write_text
from .errors import SurrosimError, ValidationError

__all__ = ["read_text", "read_json", "parse_json", "to_json_data", "to_json_text", "write_json",
           "MAX_BYTES", "MAX_DEPTH", "MAX_INT_DIGITS"]

#: Largest file read (bytes): 64 MiB.
MAX_BYTES = 64 * 1024 * 1024
#: Deepest nesting of arrays and objects a JSON document may have.
MAX_DEPTH = 64
#: Most digits an integer literal may have (a float holds about 1e308).
MAX_INT_DIGITS = 100

_BOMS = ((b"\x00\x00\xfe\xff", "UTF-32 (big-endian)"), (b"\xff\xfe\x00\x00", "UTF-32 (little-endian)"),
         (b"\xfe\xff", "UTF-16 (big-endian)"), (b"\xff\xfe", "UTF-16 (little-endian)"))


class _Refused(Exception):
    """Raised inside the JSON parser hooks; turned into the caller's error by read_json."""


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def read_text(path: str | os.PathLike, what: str = "file", *, error: type[SurrosimError] = ValidationError,
              max_bytes: int = MAX_BYTES) -> str:
    """Return the UTF-8 text of a regular file, or raise ``error`` naming the file and the problem.

    Parameters
    ----------
    path : path-like
    what : str, default="file"
        What the file is, for the message (e.g. ``"scenario file"``).
    error : SurrosimError subclass, default=ValidationError
        The exception raised.
    max_bytes : int, default=MAX_BYTES
        Largest size accepted (bytes).

    Raises
    ------
    error
        If the path is missing, not a regular file (directory, FIFO, device), larger than
        ``max_bytes``, unreadable, UTF-16/32, binary or not valid UTF-8.
    """
    where = f"{what} {os.fspath(path)!r}"
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{where}: cannot be read: no such file.") from None
    except OSError as exc:
        raise error(f"{where}: cannot be read ({exc.strerror or exc}).") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{where}: is {_kind(st.st_mode)}, expected a regular file.")
    if st.st_size > max_bytes:
        raise error(f"{where}: is {st.st_size} bytes, above the limit of {max_bytes} bytes.")
    try:
        # O_NONBLOCK: should the path be swapped for a FIFO after the stat, open must not hang
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise error(f"{where}: is not a regular file (changed while being opened).")
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{where}: cannot be read ({exc.strerror or exc}).") from None
    if len(raw) > max_bytes:
        raise error(f"{where}: is larger than the limit of {max_bytes} bytes.")
    for bom, enc in _BOMS:
        if raw.startswith(bom):
            raise error(f"{where}: is {enc} text (byte-order mark {bom.hex(' ')}); expected UTF-8, "
                        f"save it as UTF-8.")
    nul = raw.find(b"\x00")
    if nul >= 0:
        raise error(f"{where}: holds a NUL byte at offset {nul} (binary, or UTF-16/32 without a byte-order "
                    f"mark); expected UTF-8 text.")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{where}: is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
                    f"expected UTF-8.") from None


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _Refused(f"duplicate key {k[:80]!r} in one object (each key may appear once)")
        out[k] = v
    return out


def _int(s: str) -> int:
    digits = len(s.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise _Refused(f"an integer with {digits} digits (at most {MAX_INT_DIGITS} allowed)")
    return int(s)


def _depth_exceeds(doc: Any, limit: int) -> bool:
    stack = [(doc, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, dict):
            children = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        if d > limit:
            return True
        stack.extend((c, d + 1) for c in children if isinstance(c, dict | list))
    return False


def parse_json(text: str, where: str, *, error: type[SurrosimError] = ValidationError) -> Any:
    """Parse JSON text strictly (see the module docstring); ``where`` names the source in messages."""
    try:
        doc = json.loads(text, object_pairs_hook=_pairs, parse_int=_int)
    except _Refused as exc:
        raise error(f"{where}: {exc}.") from None
    except RecursionError:
        raise error(f"{where}: nested deeper than {MAX_DEPTH} levels.") from None
    except ValueError as exc:
        raise error(f"{where}: not valid JSON ({exc}).") from None
    if _depth_exceeds(doc, MAX_DEPTH):
        raise error(f"{where}: nested deeper than {MAX_DEPTH} levels.")
    return doc


def read_json(path: str | os.PathLike, what: str = "file", *, error: type[SurrosimError] = ValidationError,
              max_bytes: int = MAX_BYTES) -> Any:
    """Read a JSON file with :func:`read_text` and :func:`parse_json`; returns plain data.

    Raises
    ------
    error
        Naming the file: every problem of :func:`read_text`, invalid JSON, a duplicate key,
        an integer of more than ``MAX_INT_DIGITS`` digits, nesting deeper than ``MAX_DEPTH``.
    """
    text = read_text(path, what, error=error, max_bytes=max_bytes)
    return parse_json(text, f"{what} {os.fspath(path)!r}", error=error)


def to_json_data(x: Any) -> Any:
    """Plain JSON data of ``x``: what :func:`json.dumps` writes with ``allow_nan=False``.

    Mappings become dicts with ``str`` keys, lists and tuples become lists, NumPy scalars and
    0-d arrays their Python value, arrays (anything with ``tolist``) nested lists, and
    non-finite floats (NaN, ±inf) None: strict JSON has no infinity, so None stands for
    "diverged" or "not measured".  Paths and any other object become their ``str``.

    Examples
    --------
    >>> import numpy as np
    >>> to_json_data({"err": np.float64("inf"), "sizes": (np.int64(2), 3.5), 1: np.arange(2)})
    {'err': None, 'sizes': [2, 3.5], '1': [0, 1]}
    """
    if isinstance(x, Mapping):
        return {str(k): to_json_data(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_json_data(v) for v in x]
    if hasattr(x, "item") and callable(x.item) and getattr(x, "ndim", 1) == 0:
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if x is None or isinstance(x, bool | int | float | str):
        return x
    if isinstance(x, PurePath):
        return str(x)
    if hasattr(x, "tolist"):
        return to_json_data(x.tolist())
    return str(x)


def to_json_text(doc: Any, *, indent: int | None = 1) -> str:
    """Strict JSON text of :func:`to_json_data` of ``doc`` (no NaN or Infinity literals), without a newline."""
    return json.dumps(to_json_data(doc), indent=indent, allow_nan=False)


def write_json(path: str | os.PathLike, doc: Any) -> Path:
    """Write ``doc`` as strict JSON (:func:`to_json_text`, indent 1, a final newline), atomically; return the path.

    The file is written to a temporary name beside ``path`` and renamed over it
    (``surrosim._safeio.atomic_write_text``), so a reader sees the old file or the new one.
    """
    return atomic_write_text(path, to_json_text(doc) + "\n")
