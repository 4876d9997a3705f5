"""Atomic file writes and the safe model file: JSON header + NumPy arrays, never pickle.

A model file is a ``.npz`` zip whose members are plain ``.npy`` arrays (loaded with
``allow_pickle=False``) plus ``__header__``: UTF-8 JSON holding the format name, version,
kind, user metadata, and the SHA-256 of every array and of the metadata.  Loading verifies
all of it, so a corrupt, truncated or foreign file is refused before any value is used, and
bounds every member's size before reading it.  The hashes carry no key (anyone can re-hash an
edited file), so the loaders also check each array's content; with ``SURROSIM_MODEL_KEY`` set,
files are signed (HMAC-SHA256 over the header) and only files signed with that key load.

The atomic writes (:func:`atomic_write`, :func:`atomic_write_text`, :func:`remove_stale_parts`,
:func:`current_umask`, :data:`PART_PATTERN`) live in ``surrosim._atomic`` and are re-exported
here.
"""

from __future__ import annotations

import hashlib
import hmac
import io
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import (
    PART_PATTERN,
    atomic_write,
    atomic_write_text,
    current_umask,
    remove_stale_parts,
)
from ._checks import is_version
from ._jsonio import parse_json
from .errors import ModelFileError

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json", "remove_stale_parts", "current_umask",
           "PART_PATTERN", "save_arrays", "load_arrays", "FORMAT_NAME", "FORMAT_VERSION", "digest",
           "MAX_ARRAY_BYTES", "KEY_VARIABLE"]

FORMAT_NAME = "surrosim-arrays"
#: Environment variable holding the key that signs saved files and that loading insists on.
KEY_VARIABLE = "SURROSIM_MODEL_KEY"
FORMAT_VERSION = 1
_ALLOWED_DTYPES = {"float64", "float32", "int64", "int32", "int8", "uint8", "bool"}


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


def _model_key() -> bytes | None:
    """The signing key from ``SURROSIM_MODEL_KEY`` (UTF-8), or None when unset or empty."""
    key = os.environ.get(KEY_VARIABLE, "")
    return key.encode("utf-8") if key else None


def _signature(key: bytes, header: Mapping[str, Any]) -> str:
    """HMAC-SHA256 under ``key`` of the canonical header without its signature (it holds every hash)."""
    body = json.dumps({k: v for k, v in header.items() if k != "signature"}, sort_keys=True, allow_nan=False)
    return hmac.new(key, body.encode("utf-8"), hashlib.sha256).hexdigest()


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

    Notes
    -----
    With the environment variable ``SURROSIM_MODEL_KEY`` set (non-empty), the header carries
    ``signature``: HMAC-SHA256 under that key (UTF-8) of the canonical header JSON without the
    signature, which holds the hash of every array and of the metadata.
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
        key = _model_key()
        if key is not None:
            header["signature"] = _signature(key, header)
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


#: Largest header member (bytes) and, by default, the largest total of array bytes a file may declare.
MAX_HEADER_BYTES = 16 * 2**20
MAX_ARRAY_BYTES = 2**30


def _array_nbytes(who: str, name: str, spec: Any) -> tuple[np.dtype, tuple[int, ...], int]:
    """Dtype, shape and byte count an array's header entry declares, checked before any byte is read."""
    if not isinstance(spec, dict) or spec.get("dtype") not in _ALLOWED_DTYPES:
        got = spec.get("dtype") if isinstance(spec, dict) else spec
        raise ModelFileError(f"{who}: array {name!r} declares dtype {got!r}, expected one of {sorted(_ALLOWED_DTYPES)}.")
    shape = spec.get("shape")
    if (not isinstance(shape, list) or len(shape) > 32
            or not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n for n in shape)):
        raise ModelFileError(f"{who}: array {name!r} declares shape {shape!r}, expected a list of sizes >= 0.")
    dtype = np.dtype(spec["dtype"])
    count = 1
    for n in shape:
        count *= n
    return dtype, tuple(shape), count * dtype.itemsize


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, who: str, name: str,
                 dtype: np.dtype, shape: tuple[int, ...], nbytes: int) -> np.ndarray:
    """Read one ``.npy`` member whose size was checked, refusing a header that disagrees with the file's."""
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            npy_shape, fortran, npy_dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            npy_shape, fortran, npy_dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f".npy version {version}")
        if npy_dtype != dtype or tuple(npy_shape) != shape or fortran:
            raise ModelFileError(f"{who}: array {name!r} holds a {npy_dtype} array of shape {tuple(npy_shape)}, "
                                 f"its header declares {dtype} of shape {shape}.")
        if info.file_size != fh.tell() + nbytes:
            raise ModelFileError(f"{who}: member {info.filename!r} is {info.file_size} bytes, expected "
                                 f"{fh.tell() + nbytes} for {dtype} of shape {shape}.")
        raw = fh.read(nbytes)
    if len(raw) != nbytes:
        raise ModelFileError(f"{who}: array {name!r} is truncated ({len(raw)} of {nbytes} bytes).")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


def load_arrays(path: str | os.PathLike, kind: str | None = None, *,
                max_bytes: int = MAX_ARRAY_BYTES) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Load a file written by :func:`save_arrays`, verifying format, version, kind, sizes and hashes.

    Every member's size is checked against what the header declares (dtype x shape, plus the
    ``.npy`` header) before it is read, members are stored uncompressed within the file, the
    declared arrays total at most ``max_bytes``, and no member is left unexplained, so a file
    cannot make the loader allocate more than its own size.

    Parameters
    ----------
    path : path-like
    kind : str or None, default=None
        If given, insist on this kind.
    max_bytes : int, default=MAX_ARRAY_BYTES (1 GiB)
        Largest total of array bytes the file may declare.

    Returns
    -------
    meta : dict
    arrays : dict of str to ndarray

    Raises
    ------
    ModelFileError
        If ``SURROSIM_MODEL_KEY`` is set and the file is unsigned or signed with another key;
        if the file is missing, not a surrosim file, of another version or kind, truncated,
        holds a member it does not declare, declares more than ``max_bytes``, or if any
        member's size, any array or the metadata does not match its recorded header or hash.
    """
    path = Path(path)
    who = f"load_arrays({str(path)!r})"
    if not path.is_file():
        raise ModelFileError(f"{who}: no such file.")
    try:
        zf = zipfile.ZipFile(path, "r")
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ModelFileError(f"{who}: not a surrosim model file (not a zip archive: {exc}).") from exc
    size = path.stat().st_size
    with zf:
        infos = zf.infolist()
        members = {i.filename: i for i in infos}
        if len(members) != len(infos):
            raise ModelFileError(f"{who}: a member name appears twice (file edited or not written by surrosim).")
        for info in infos:
            if (info.compress_type != zipfile.ZIP_STORED or info.compress_size != info.file_size
                    or info.header_offset + info.file_size > size):
                raise ModelFileError(f"{who}: member {info.filename!r} declares {info.file_size} bytes, stored "
                                     f"compressed or beyond the end of the {size}-byte file (expected plain "
                                     "members inside the file).")
        head = members.get("__header__.json")
        if head is None:
            raise ModelFileError(f"{who}: not a surrosim model file (no __header__.json).")
        if head.file_size > MAX_HEADER_BYTES:
            raise ModelFileError(f"{who}: header is {head.file_size} bytes, expected at most {MAX_HEADER_BYTES}.")
        try:
            head_text = zf.read(head).decode("utf-8")
        except (ValueError, zipfile.BadZipFile, OSError, EOFError) as exc:
            raise ModelFileError(f"{who}: header is unreadable ({exc}).") from exc
        header = parse_json(head_text, f"{who}: header", error=ModelFileError)
        if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
            raise ModelFileError(f"{who}: foreign file (format {header.get('format') if isinstance(header, dict) else None!r}, expected {FORMAT_NAME!r}).")
        if not is_version(header.get("version"), FORMAT_VERSION):
            raise ModelFileError(f"{who}: format version {header.get('version')!r} is not supported (expected {FORMAT_VERSION}).")
        if kind is not None and header.get("kind") != kind:
            raise ModelFileError(f"{who}: holds {header.get('kind')!r}, expected {kind!r}.")
        if _meta_digest(header.get("kind"), header.get("meta")) != header.get("meta_sha256"):
            raise ModelFileError(f"{who}: metadata does not match its hash (file corrupt or edited).")
        key = _model_key()
        if key is not None:
            sig = header.get("signature")
            if not isinstance(sig, str):
                raise ModelFileError(f"{who}: the file is not signed, and {KEY_VARIABLE} is set (only files saved "
                                     "with that key load); re-save it with the key or unset the variable.")
            try:
                good = hmac.compare_digest(sig, _signature(key, header))
            except (TypeError, ValueError):
                good = False
            if not good:
                raise ModelFileError(f"{who}: the signature does not match the key in {KEY_VARIABLE} (file edited, "
                                     "or signed with another key).")
        specs = header.get("arrays", {})
        if not isinstance(specs, dict):
            raise ModelFileError(f"{who}: header field 'arrays' is a {type(specs).__name__}, expected a mapping.")
        extra = sorted(set(members) - {"__header__.json"} - {f"{n}.npy" for n in specs})
        if extra:
            raise ModelFileError(f"{who}: members {extra} are not declared in the header (file edited or not "
                                 "written by surrosim).")
        declared = {name: _array_nbytes(who, name, spec) for name, spec in specs.items()}
        total = sum(d[2] for d in declared.values())
        if total > max_bytes:
            raise ModelFileError(f"{who}: the header declares {total} bytes of arrays, more than the limit of "
                                 f"{max_bytes} bytes.")
        arrays: dict[str, np.ndarray] = {}
        for name, (dtype, shape, nbytes) in declared.items():
            member = f"{name}.npy"
            if member not in members:
                raise ModelFileError(f"{who}: array {name!r} is missing (truncated file).")
            try:
                a = _read_member(zf, members[member], who, name, dtype, shape, nbytes)
            except (ValueError, OSError, zipfile.BadZipFile, EOFError, SyntaxError) as exc:
                if isinstance(exc, ModelFileError):
                    raise
                raise ModelFileError(f"{who}: array {name!r} is unreadable ({exc}).") from exc
            if digest(a) != specs[name].get("sha256"):
                raise ModelFileError(f"{who}: array {name!r} does not match its recorded dtype, shape or hash.")
            arrays[name] = a
    return header["meta"], arrays
