"""What a real-time run recorded per step, kept in preallocated chunks and written atomically.

Per step: simulated time, wall time, lateness, compute time, the inputs as actually applied,
the outputs. Written as CSV (``.csv``) or as a safe array file (``.npz``, no pickle).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._safeio import atomic_write_text, load_arrays, save_arrays
from ..errors import ModelFileError, ValidationError

__all__ = ["Recording", "Recorder", "read_recording", "RECORDING_KIND"]

RECORDING_KIND = "realtime/recording"
_CHUNK = 1 << 16
_META = ("time", "wall_time", "lateness", "compute_time")


@dataclass(frozen=True)
class Recording:
    """A run's per-step record.

    Attributes
    ----------
    input_names, output_names : tuple of str
    dt : float
        Model step (s).
    initial_inputs : ndarray of shape (n_in,)
        What ``model.reset(u0)`` was given before step 0.
    time : ndarray of shape (T,)
        Simulated time of each step, ``k·dt`` (s).
    wall_time : ndarray of shape (T,)
        When each step started, from the first release time (s).
    lateness, compute : ndarray of shape (T,)
        Start lateness and compute time of each step (s).
    inputs : ndarray of shape (T, n_in)
        The inputs as applied to ``model.step``.
    outputs : ndarray of shape (T, n_out)
        What ``model.step`` returned.
    """

    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    dt: float
    initial_inputs: np.ndarray
    time: np.ndarray
    wall_time: np.ndarray
    lateness: np.ndarray
    compute: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray

    def columns(self) -> tuple[str, ...]:
        """CSV column names: time, wall_time, lateness, compute_time, inputs, outputs.

        An input whose name is also an output's (or a time column's) is written ``input_<name>``.
        """
        taken = set(self.output_names) | set(_META)
        ins = tuple(f"input_{n}" if n in taken else n for n in self.input_names)
        cols = _META + ins + self.output_names
        if len(set(cols)) != len(cols):
            dup = sorted({c for c in cols if cols.count(c) > 1})
            raise ValidationError(f"Recording: column names {dup} occur twice; rename the model's outputs.")
        return cols

    def write(self, path: str | os.PathLike) -> Path:
        """Write atomically: CSV for ``*.csv`` (17 significant digits, exact), else a safe ``.npz``."""
        path = Path(path)
        if path.suffix.lower() == ".csv":
            table = np.column_stack([self.time, self.wall_time, self.lateness, self.compute,
                                     self.inputs, self.outputs]) if self.time.size else \
                np.zeros((0, len(_META) + len(self.input_names) + len(self.output_names)))
            buf = io.StringIO()
            np.savetxt(buf, table, fmt="%.17g", delimiter=",", header=",".join(self.columns()), comments="")
            return atomic_write_text(path, buf.getvalue())
        meta = {"input_names": list(self.input_names), "output_names": list(self.output_names), "dt": self.dt}
        return save_arrays(path, RECORDING_KIND, meta, {
            "initial_inputs": self.initial_inputs, "time": self.time, "wall_time": self.wall_time,
            "lateness": self.lateness, "compute": self.compute, "inputs": self.inputs, "outputs": self.outputs})


def read_recording(path: str | os.PathLike) -> Recording:
    """Read a recording written as ``.npz`` by :meth:`Recording.write` (verifies its hashes)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        raise ModelFileError(f"read_recording({str(path)!r}): CSV recordings are for other tools (pandas.read_csv); read the .npz form here.")
    meta, a = load_arrays(path, kind=RECORDING_KIND)
    return Recording(tuple(meta["input_names"]), tuple(meta["output_names"]), float(meta["dt"]),
                     a["initial_inputs"], a["time"], a["wall_time"], a["lateness"], a["compute"],
                     a["inputs"], a["outputs"])


class Recorder:
    """Preallocated per-step storage (one block when the length is known, else 65,536-row chunks).

    Parameters
    ----------
    input_names, output_names : sequence of str
    dt : float
        Model step (s).
    initial_inputs : ndarray of shape (n_in,)
    steps : int or None
        Known run length (one allocation), or None (chunks, one allocation per 65,536 steps).
    keep : bool, default=True
        If False, the inputs and outputs are not kept (timing always is: 24 bytes a step).
    """

    def __init__(self, input_names: Sequence[str], output_names: Sequence[str], dt: float,
                 initial_inputs: np.ndarray, steps: int | None, *, keep: bool = True):
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self.dt = float(dt)
        self.initial_inputs = np.array(initial_inputs, dtype=np.float64)
        self.keep = keep
        self._size = max(steps, 1) if steps is not None else _CHUNK
        self._done: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._n = 0
        self._new()

    def _new(self) -> None:
        n_in, n_out = len(self.input_names), len(self.output_names)
        rows = self._size if self.keep else 0
        self._T = np.zeros((self._size, 3))  # wall, lateness, compute (s)
        self._U = np.zeros((rows, n_in))
        self._Y = np.zeros((rows, n_out))
        self._i = 0

    def add(self, u: np.ndarray, y: np.ndarray, wall_ns: int, lateness_ns: int, compute_ns: int) -> None:
        """Store one step (times in ns)."""
        if self._i == self._T.shape[0]:
            self._done.append((self._T, self._U, self._Y))
            self._size = _CHUNK
            self._new()
        row = self._T[self._i]
        row[0] = wall_ns * 1e-9
        row[1] = lateness_ns * 1e-9
        row[2] = compute_ns * 1e-9
        if self.keep:
            self._U[self._i] = u
            self._Y[self._i] = y
        self._i += 1
        self._n += 1

    def direct(self, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The timing rows ``(steps, 3)`` (s) and output rows (``(steps, n_out)``, one scratch row when not
        kept) for a loop that writes them itself, then calls :meth:`filled`; needs the run's length."""
        if self._n or self._done or self._size < steps:
            raise ValidationError(f"Recorder.direct: needs a fresh recorder sized for the run's {steps} steps.")
        return self._T, (self._Y if self.keep else np.zeros((1, len(self.output_names))))

    def filled(self, k: int, inputs: np.ndarray) -> None:
        """Steps ``0..k-1`` were written through :meth:`direct`, with inputs ``inputs[0..k-1]``."""
        if self.keep:
            self._U[self._i:k] = inputs[self._i:k]
        self._i = self._n = k

    def window(self, n: int = 1000) -> tuple[np.ndarray, np.ndarray]:
        """Lateness and compute time (s) of up to the last ``n`` steps (of the current chunk)."""
        T = self._T[max(0, self._i - n):self._i]
        return T[:, 1], T[:, 2]

    def finish(self) -> Recording:
        """Everything stored, as a Recording (inputs and outputs empty when ``keep`` is False)."""
        blocks = [*self._done, (self._T[:self._i], self._U[:self._i], self._Y[:self._i])]
        T = np.concatenate([b[0] for b in blocks])
        U = np.concatenate([b[1] for b in blocks])
        Y = np.concatenate([b[2] for b in blocks])
        t = np.arange(T.shape[0]) * self.dt
        return Recording(self.input_names, self.output_names, self.dt, self.initial_inputs, t,
                         np.ascontiguousarray(T[:, 0]), np.ascontiguousarray(T[:, 1]),
                         np.ascontiguousarray(T[:, 2]), U, Y)
