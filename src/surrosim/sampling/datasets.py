"""Resumable datasets: one Parquet file per part, written atomically, under a config-hashed manifest.

A part is finished once its ``<part>.parquet`` exists: it is written under a temporary
``.<part>.parquet.<random>.part`` name in the same folder, fsynced and renamed, so a crash
leaves either nothing or the complete file, and a ``.part`` file is never read as a part.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .._checks import is_version
from .._jsonio import read_json
from .._safeio import atomic_write, atomic_write_json, digest
from ..errors import SurrosimError

__all__ = ["DatasetError", "write_part", "read_part", "read_dataset", "finished_parts", "record_failure", "FAILED_SUFFIX",
           "canonical_json", "config_hash", "StudyDataset", "MANIFEST", "PART_SUFFIX"]

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
#: A run that raised (a crashing model) is recorded as ``<part>.failed.json``: finished, with no data.
FAILED_SUFFIX = ".failed.json"
PART_SUFFIX = ".parquet"
_META_KEY = b"surrosim"
_FORMAT = "surrosim-dataset"
_VERSION = 1
_PART_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.=+-]*$")


class DatasetError(SurrosimError, ValueError):
    """A dataset directory or part is invalid, foreign, or was made with another config."""


# ----------------------------------------------------------------------- config hash
def _canonical(obj: Any, where: str) -> Any:
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise DatasetError(f"config: key {k!r} at {where} is not a string.")
            out[k] = _canonical(v, f"{where}.{k}")
        return out
    if isinstance(obj, list | tuple):
        return [_canonical(v, f"{where}[{j}]") for j, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return {"ndarray_sha256": digest(obj)}
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        if not math.isfinite(float(obj)):
            raise DatasetError(f"config: value {obj!r} at {where} is not finite.")
        return float(obj)
    if obj is None or isinstance(obj, str):
        return obj
    raise DatasetError(f"config: value of type {type(obj).__name__} at {where} is not JSON data "
                       "(use str, number, bool, None, list, dict or ndarray).")


def canonical_json(config: Mapping[str, Any]) -> str:
    """Canonical JSON of a config: sorted keys, no spaces, tuples as lists, arrays by SHA-256."""
    return json.dumps(_canonical(config, "config"), sort_keys=True, separators=(",", ":"),
                      allow_nan=False)


def config_hash(config: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of :func:`canonical_json` of ``config``."""
    return hashlib.sha256(canonical_json(config).encode("utf-8")).hexdigest()


# ----------------------------------------------------------------------------- parts
def _as_table(data: Any) -> pa.Table:
    if isinstance(data, pa.Table):
        return data
    if isinstance(data, Mapping):
        cols = {}
        n = None
        for k, v in data.items():
            a = np.asarray(v)
            if a.ndim != 1:
                raise DatasetError(f"write_part: column {k!r} has shape {a.shape}, expected 1-D.")
            if n is not None and a.shape[0] != n:
                raise DatasetError(f"write_part: column {k!r} has {a.shape[0]} rows, expected {n}.")
            n = a.shape[0]
            cols[str(k)] = a
        return pa.table(cols)
    raise DatasetError(f"write_part: data must be a pyarrow Table or a dict of 1-D arrays, got {type(data).__name__}.")


def write_part(path: str | os.PathLike, data: Any, metadata: Mapping[str, Any] | None = None) -> Path:
    """Write one part atomically as Parquet, with JSON metadata in the file's schema.

    Parameters
    ----------
    path : path-like
        Target ``*.parquet`` file; its folder is created.
    data : pyarrow.Table or mapping of str to 1-D array
        Columns of equal length.
    metadata : mapping or None, default=None
        JSON data (see :func:`canonical_json`) stored under the schema key ``surrosim``.

    Returns
    -------
    Path
    """
    path = Path(path)
    if path.suffix != PART_SUFFIX:
        raise DatasetError(f"write_part: {str(path)!r} must end in {PART_SUFFIX!r}.")
    table = _as_table(data)
    meta = json.loads(canonical_json(dict(metadata or {})))
    schema_meta = dict(table.schema.metadata or {})
    schema_meta[_META_KEY] = json.dumps(meta, sort_keys=True).encode("utf-8")
    table = table.replace_schema_metadata(schema_meta)
    return atomic_write(path, lambda fh: pq.write_table(table, fh, compression="zstd"))


def read_part(path: str | os.PathLike) -> tuple[pa.Table, dict[str, Any]]:
    """Read one finished part: its table (schema metadata stripped) and its metadata dict."""
    path = Path(path)
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise DatasetError(f"read_part: {str(path)!r} is not a readable Parquet part ({exc}).") from exc
    raw = (table.schema.metadata or {}).get(_META_KEY)
    meta = json.loads(raw.decode("utf-8")) if raw is not None else {}
    return table.replace_schema_metadata(None), meta


def finished_parts(directory: str | os.PathLike) -> list[Path]:
    """Finished ``*.parquet`` parts of a folder, sorted by file name (temporary files excluded)."""
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted((p for p in d.iterdir() if p.is_file() and p.suffix == PART_SUFFIX
                   and not p.name.startswith(".")), key=lambda p: p.name)


def read_dataset(directory: str | os.PathLike, *, columns: list[str] | None = None,
                 as_table: bool = False) -> Any:
    """Concatenate every finished part of ``directory`` in file-name order.

    Parameters
    ----------
    directory : path-like
    columns : list of str or None, default=None
        Columns to read (default: all).
    as_table : bool, default=False
        Return a ``pyarrow.Table`` instead of a ``pandas.DataFrame``.

    Raises
    ------
    DatasetError
        If the folder holds no finished part, or parts disagree on their columns.
    """
    parts = finished_parts(directory)
    if not parts:
        raise DatasetError(f"read_dataset: {str(directory)!r} holds no finished {PART_SUFFIX} part.")
    tables = []
    for p in parts:
        t = read_part(p)[0]
        if columns is not None:
            missing = [c for c in columns if c not in t.column_names]
            if missing:
                raise DatasetError(f"read_dataset: part {p.name!r} has no columns {missing}.")
            t = t.select(columns)
        if tables and t.schema != tables[0].schema:
            raise DatasetError(f"read_dataset: part {p.name!r} has columns {t.column_names}, "
                               f"but {parts[0].name!r} has {tables[0].column_names}.")
        tables.append(t)
    table = pa.concat_tables(tables)
    return table if as_table else table.to_pandas()


def record_failure(folder: str | os.PathLike, part_id: str, error: str, metadata: Mapping[str, Any]) -> Path:
    """Record, atomically, that part ``part_id``'s run raised ``error`` (the exception's text):
    ``<folder>/<part>.failed.json`` with ``metadata`` (scenario, seed, config hash...)."""
    return atomic_write_json(Path(folder) / f"{part_id}{FAILED_SUFFIX}", {**dict(metadata), "part": part_id,
                                                                          "error": error})


# --------------------------------------------------------------------- study dataset
class StudyDataset:
    """A folder of parts made under one config, identified by the config's SHA-256.

    Parameters
    ----------
    root : path-like
        The dataset folder (created if missing).
    config : mapping
        Everything that decides the data: seed, model and parameter hash, decomposition,
        scenarios, steps... (JSON data; arrays enter by hash). Canonicalised by
        :func:`canonical_json`.
    on_mismatch : {"raise", "subfolder"}, default="raise"
        What to do when ``root`` already holds a dataset of another config. ``"raise"``
        refuses with :class:`DatasetError`; ``"subfolder"`` keeps each config in
        ``root/config-<first 12 hex digits of its hash>/``, so several coexist.

    Attributes
    ----------
    path : Path
        Folder the parts live in (``root`` or its config subfolder).
    config_sha256 : str

    Notes
    -----
    The same config reuses what exists (finished parts are kept and skipped by resumable
    runs). One writer process tree per dataset at a time; parts are written by whoever
    runs the task, so Dask workers need the folder on a shared file system.
    """

    def __init__(self, root: str | os.PathLike, config: Mapping[str, Any], *, on_mismatch: str = "raise"):
        if on_mismatch not in ("raise", "subfolder"):
            raise DatasetError(f"StudyDataset: on_mismatch = {on_mismatch!r}, expected 'raise' or 'subfolder'.")
        self.root = Path(root)
        self.config = json.loads(canonical_json(config))
        self.config_sha256 = config_hash(config)
        self.path = self.root / f"config-{self.config_sha256[:12]}" if on_mismatch == "subfolder" else self.root
        self._open()

    def _open(self) -> None:
        man = self.path / MANIFEST
        who = f"StudyDataset({str(self.path)!r})"
        if man.is_file():
            head = read_json(man, f"{who}: manifest", error=DatasetError)
            if not isinstance(head, dict) or head.get("format") != _FORMAT:
                raise DatasetError(f"{who}: {MANIFEST} is not a surrosim dataset manifest (format {head.get('format') if isinstance(head, dict) else None!r}).")
            if not is_version(head.get("version"), _VERSION):
                raise DatasetError(f"{who}: dataset format version {head.get('version')!r} is not supported (expected {_VERSION}).")
            if head.get("config_sha256") != self.config_sha256:
                diff = sorted(k for k in set(head.get("config", {})) | set(self.config)
                              if head.get("config", {}).get(k) != self.config.get(k))
                raise DatasetError(
                    f"{who}: holds data of config {str(head.get('config_sha256'))[:12]}, not {self.config_sha256[:12]} "
                    f"(differing keys: {diff}); use another directory, delete this one, or on_mismatch='subfolder'.")
            return
        if finished_parts(self.path):
            raise DatasetError(f"{who}: holds {PART_SUFFIX} parts but no {MANIFEST}; refusing to mix unknown data in.")
        atomic_write_json(man, {"format": _FORMAT, "version": _VERSION,
                                "config_sha256": self.config_sha256, "config": self.config})

    def part_path(self, part_id: str) -> Path:
        """File of part ``part_id`` (letters, digits, ``_.=+-``; not starting with ``.``)."""
        if not isinstance(part_id, str) or not _PART_ID.match(part_id) or part_id.endswith(".part"):
            raise DatasetError(f"StudyDataset: part id {part_id!r} must match {_PART_ID.pattern} (it becomes a file name).")
        return self.path / f"{part_id}{PART_SUFFIX}"

    def has_part(self, part_id: str) -> bool:
        """True once part ``part_id`` is finished."""
        return self.part_path(part_id).is_file()

    def write_part(self, part_id: str, data: Any, metadata: Mapping[str, Any] | None = None) -> Path:
        """Write part ``part_id`` atomically; its metadata also carries the config hash."""
        meta = dict(metadata or {})
        meta["config_sha256"] = self.config_sha256
        meta["part"] = part_id
        return write_part(self.part_path(part_id), data, meta)

    def failed_path(self, part_id: str) -> Path:
        """The failure record of part ``part_id`` (``<part>.failed.json``)."""
        return self.part_path(part_id).with_suffix(FAILED_SUFFIX)

    def has_failed(self, part_id: str) -> bool:
        """True once part ``part_id``'s run is recorded as failed (it raised; no data)."""
        return self.failed_path(part_id).is_file()

    def failed(self) -> dict[str, str]:
        """Part id -> error text of every run recorded as failed, sorted by id."""
        out = {}
        for p in sorted(self.path.glob(f"*{FAILED_SUFFIX}")):
            part = p.name[: -len(FAILED_SUFFIX)]
            if self.has_part(part):   # it ran since: its data wins over the old record
                continue
            doc = read_json(p, "failed run record", error=DatasetError)
            out[part] = str(doc.get("error", "")) if isinstance(doc, dict) else ""
        return out

    def part_ids(self) -> list[str]:
        """Ids of the finished parts, sorted."""
        return [p.name[: -len(PART_SUFFIX)] for p in finished_parts(self.path)]

    def remove_stale(self) -> int:
        """Delete temporary ``.part`` files left by a killed writer; returns how many."""
        n = 0
        for p in self.path.glob(f".*{PART_SUFFIX}.*.part"):
            p.unlink(missing_ok=True)
            n += 1
        return n

    def read(self, *, columns: list[str] | None = None, as_table: bool = False) -> Any:
        """All finished parts, concatenated in part-id order (see :func:`read_dataset`)."""
        return read_dataset(self.path, columns=columns, as_table=as_table)

    def __repr__(self) -> str:
        return f"StudyDataset({str(self.path)!r}, config {self.config_sha256[:12]}, {len(self.part_ids())} parts)"
