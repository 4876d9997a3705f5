"""One safe file per GSBM: every stage's StepMap arrays, the wiring and the envelope, hashed.

The file is :mod:`surrosim._safeio`'s format (JSON header + ``.npy`` members, never pickle)
of kind ``"gsbm"``.  Stage ``k``'s arrays are stored as ``stage<k>.<name>``, the envelope's as
``envelope.<name>``; the metadata holds a format version, the wiring and a model hash over
wiring and arrays, which loading recomputes, so an edited or mixed file is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

import numpy as np

from .._safeio import digest, load_arrays, save_arrays
from ..errors import ModelFileError, SurrosimError
from ..surrogates.step_map import StepMap
from .cascade import GSBM, Stage
from .envelope import Envelope

__all__ = ["FILE_KIND", "FORMAT_VERSION", "save_gsbm", "load_gsbm", "model_hash"]

FILE_KIND = "gsbm"
FORMAT_VERSION = 1


def _hash(wiring: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(json.dumps(wiring, sort_keys=True, allow_nan=False).encode())
    for name in sorted(arrays):
        h.update(name.encode())
        h.update(digest(np.asarray(arrays[name])).encode())
    return h.hexdigest()


def _contents(gsbm: GSBM) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    arrays: dict[str, np.ndarray] = {}
    stages = []
    for k, st in enumerate(gsbm.stages):
        meta, arr = st.step_map.to_arrays()
        stages.append({"name": st.name, "inputs": list(st.inputs), "outputs": list(st.outputs),
                       "torn": list(st.torn), "phase": int(st.phase), "step_map": meta})
        arrays.update({f"stage{k}.{name}": a for name, a in arr.items()})
    env = None
    if gsbm.envelope is not None:
        env, arr = gsbm.envelope.to_arrays()
        arrays.update({f"envelope.{name}": a for name, a in arr.items()})
    wiring = {"dt": gsbm.dt, "input_names": list(gsbm.input_names), "output_names": list(gsbm.output_names),
              "stages": stages, "envelope": env}
    return wiring, arrays


def model_hash(gsbm: GSBM) -> str:
    """SHA-256 over the GSBM's wiring and every array: equal hashes, equal models."""
    return _hash(*_contents(gsbm))


def save_gsbm(gsbm: GSBM, path: str | os.PathLike) -> str:
    """Save a GSBM as one safe file (atomic); returns its model hash.

    Parameters
    ----------
    gsbm : GSBM
        Every stage's StepMap must hold one of the five surrosim families.
    path : path-like
        Target file (conventionally ``*.npz``).
    """
    wiring, arrays = _contents(gsbm)
    h = _hash(wiring, arrays)
    save_arrays(path, FILE_KIND, {"format_version": FORMAT_VERSION, "wiring": wiring, "model_hash": h}, arrays)
    return h


def load_gsbm(path: str | os.PathLike) -> GSBM:
    """Load a GSBM saved by :func:`save_gsbm`; it reproduces the saved model's free run bit for bit.

    Raises
    ------
    ModelFileError
        If the file is missing, corrupt, truncated, of another kind or format version, or
        its wiring and arrays do not match the recorded model hash.
    """
    who = f"load_gsbm({str(path)!r})"
    meta, arrays = load_arrays(path, kind=FILE_KIND)
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        version = meta.get("format_version") if isinstance(meta, dict) else None
        raise ModelFileError(f"{who}: GSBM format version {version!r} is not supported (expected {FORMAT_VERSION}).")
    wiring = meta.get("wiring")
    if not isinstance(wiring, dict) or _hash(wiring, arrays) != meta.get("model_hash"):
        raise ModelFileError(f"{who}: wiring and arrays do not match the recorded model hash (file edited or mixed).")
    where = "wiring"
    try:
        stages = []
        for k, s in enumerate(wiring["stages"]):
            where = f"stage {k} {s.get('name')!r} (arrays 'stage{k}.*')"
            prefix = f"stage{k}."
            arr = {n[len(prefix):]: a for n, a in arrays.items() if n.startswith(prefix)}
            stages.append(Stage(s["name"], StepMap.from_arrays(s["step_map"], arr), tuple(s["inputs"]),
                                tuple(s["outputs"]), tuple(s["torn"]), s.get("phase", 0)))
        env = None
        if wiring["envelope"] is not None:
            where = "envelope (arrays 'envelope.*')"
            arr = {n[len("envelope."):]: a for n, a in arrays.items() if n.startswith("envelope.")}
            env = Envelope.from_arrays(wiring["envelope"], arr)
        where = "wiring"
        return GSBM(stages, dt=wiring["dt"], input_names=wiring["input_names"],
                    output_names=wiring["output_names"], envelope=env)
    except ModelFileError as exc:
        raise ModelFileError(f"{who}: {where}: {exc}") from exc
    except SurrosimError as exc:
        raise ModelFileError(f"{who}: {where}: the stored GSBM is invalid: {exc}") from exc
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ModelFileError(f"{who}: {where} incomplete ({exc!r}); not a GSBM file.") from exc
