"""The whole cascade's real-time step as one compiled, allocation-free Numba function.

Each stage's family kernel (``fast_spec`` of its StepMap's inner surrogate) is wrapped in a
small njit closure that gathers the stage's inputs from the signal vector by index arrays,
shifts its lag histories, assembles the regressor in a preallocated buffer, calls the kernel
and scatters the new outputs back.  The closures are chained in cascade order into one
njit step (no generated source, no ``exec``), so one call advances every stage.  Closures are
memoised per kernel and chain shape, so cascades of the same families share compiled code
within a process.  Assumes
single-instance float64 buffers owned by one :class:`CompiledCascade`.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numba
import numpy as np
from numba import njit
from numba.experimental import jitclass

__all__ = ["CompiledCascade"]


@njit(cache=True, nogil=True)
def _gather(V, VP, gi, gt, HU, first):
    """Shift the input history and push the stage's inputs of this step (all rows if first)."""
    for j in range(HU.shape[0] - 1, 0, -1):
        for c in range(HU.shape[1]):
            HU[j, c] = HU[j - 1, c]
    for c in range(gi.shape[0]):
        HU[0, c] = VP[gi[c]] if gt[c] else V[gi[c]]
    if first:
        for j in range(1, HU.shape[0]):
            for c in range(HU.shape[1]):
                HU[j, c] = HU[0, c]


@njit(cache=True, nogil=True)
def _assemble(HU, HY, il, ol, x):
    """Regressor ``[u(t - l) for l in il] + [y(t - l) for l in ol]`` into ``x``."""
    p = 0
    for lag in il:
        for c in range(HU.shape[1]):
            x[p] = HU[lag, c]
            p += 1
    for lag in ol:
        for c in range(HY.shape[1]):
            x[p] = HY[lag - 1, c]
            p += 1


@njit(cache=True, nogil=True)
def _emit(V, si, HY, out, inc, rnd, lo, hi):
    """New outputs (``out``, or ``HY[inc] + out`` when ``inc >= 0``; rounded where ``rnd``, held in ``[lo, hi]``) into the history and the signals."""
    for c in range(out.shape[0]):
        if inc >= 0:
            out[c] += HY[inc, c]
        if rnd[c]:
            out[c] = np.round(out[c])
        out[c] = min(max(out[c], lo[c]), hi[c])   # +-inf where not held
    for j in range(HY.shape[0] - 1, 0, -1):
        for c in range(HY.shape[1]):
            HY[j, c] = HY[j - 1, c]
    for c in range(out.shape[0]):
        HY[0, c] = out[c]
        V[si[c]] = out[c]


@njit(nogil=True)
def _no_stage(args, V, VP, k, due):
    return None


@cache
def _make_stage(fn: Any):
    """One stage over its box: ``b.a = (kernel arrays, gi, gt, si, HU, HY, il, ol, x, out, inc, rnd, lo, hi, YX)``.

    Called only at the steps where its map runs (``k - phase`` divisible by its stride) and at
    ``k = 0``; in between the top-level step extrapolates its outputs from ``YX`` (the outputs
    of its last two map steps), a view of the cascade's flat buffer.
    """
    @njit(nogil=True)
    def stage(b, V, VP, k):
        A, gi, gt, si, HU, HY, il, ol, x, out, inc, rnd, lo, hi, YX = b.a
        if k == 0:
            _gather(V, VP, gi, gt, HU, True)
            for c in range(si.shape[0]):
                YX[0, c] = V[si[c]]
                YX[1, c] = V[si[c]]
            return None
        _gather(V, VP, gi, gt, HU, False)
        _assemble(HU, HY, il, ol, x)
        fn(*A, x, out)
        _emit(V, si, HY, out, inc, rnd, lo, hi)
        for c in range(si.shape[0]):
            YX[0, c] = YX[1, c]
            YX[1, c] = out[c]
        return None
    return stage


class _LinkTemplate:
    def __init__(self, prev, cur):
        self.prev = prev
        self.cur = cur


@cache
def _link_class(prev_type: Any, cur_type: Any):
    return jitclass([("prev", prev_type), ("cur", cur_type)])(_LinkTemplate)


@cache
def _chain(prev: Any, cur: Any, i: int):
    # the chain walks linked boxes (link.prev: the stages before, link.cur: this one), one
    # pointer per level: passing the stages as a tuple costs every level a refcount per stage,
    # O(stages^2) per step (16 stages: 11 µs per step, most of it)
    @njit(nogil=True)
    def chained(link, V, VP, k, due):
        prev(link.prev, V, VP, k, due)
        if due[i]:   # a stage between its map steps is not even called
            cur(link.cur, V, VP, k)
        return None
    return chained


class _StageTemplate:
    def __init__(self, a):
        self.a = a


@cache
def _stage_box_class(a_type: Any):
    """A stage's arrays behind one pointer (its schedule and extrapolation live in the top box)."""
    return jitclass([("a", a_type)])(_StageTemplate)


class _BoxTemplate:
    def __init__(self, args, V, VP, K, u, y, oi, S, P, due, xs, xst, xr, YX):
        self.args = args
        self.V = V
        self.VP = VP
        self.K = K
        self.u = u
        self.y = y
        self.oi = oi
        self.S = S
        self.P = P
        self.due = due
        self.xs = xs
        self.xst = xst
        self.xr = xr
        self.YX = YX


@cache
def _box_class(args_type: Any):
    """A jitclass holding every buffer, so a call from Python unboxes one object, not ~40 arrays."""
    spec = [("args", args_type), ("V", numba.float64[::1]), ("VP", numba.float64[::1]),
            ("K", numba.int64[::1]), ("u", numba.float64[::1]), ("y", numba.float64[::1]),
            ("oi", numba.int64[::1]), ("S", numba.int64[::1]), ("P", numba.int64[::1]), ("due", numba.int8[::1]),
            ("xs", numba.int64[::1]), ("xst", numba.int64[::1]), ("xr", numba.int8[::1]),
            ("YX", numba.float64[:, ::1])]
    return jitclass(spec)(_BoxTemplate)


@cache
def _make_top(chain: Any):
    @njit(nogil=True)
    def advance(box, u, y):
        V, VP = box.V, box.VP
        for c in range(V.shape[0]):
            VP[c] = V[c]
        for c in range(u.shape[0]):
            V[c] = u[c]
        k = box.K[0]
        S, P, due = box.S, box.P, box.due
        for j in range(S.shape[0]):
            due[j] = 1 if k == 0 or (k + S[j] - P[j]) % S[j] == 0 else 0
        # outputs of the stages between their map steps: along the slope of their last two
        xs, xst, xr, YX = box.xs, box.xst, box.xr, box.YX
        for c in range(xs.shape[0]):
            j = xst[c]
            if not due[j]:
                w = ((k + S[j] - P[j]) % S[j]) / S[j]
                V[xs[c]] = YX[1, c] if xr[c] else YX[1, c] + (YX[1, c] - YX[0, c]) * w
        chain(box.args, V, VP, k, due)
        for c in range(box.oi.shape[0]):
            y[c] = V[box.oi[c]]
        box.K[0] += 1

    @njit(nogil=True)
    def step(box):
        advance(box, box.u, box.y)

    @njit(nogil=True)
    def run(box, U, Y):
        for t in range(U.shape[0]):
            advance(box, U[t], Y[t])

    @njit(nogil=True)
    def call(box, u):
        advance(box, u, box.y)
        res = np.empty((1, box.y.shape[0]))
        for c in range(box.y.shape[0]):
            res[0, c] = box.y[c]
        return res

    return step, run, call, advance


class CompiledCascade:
    """Buffers and compiled step of one cascade instance.

    Parameters
    ----------
    specs : sequence of tuple
        Per stage in cascade order: ``(fn, arrays, gather_idx, gather_torn, scatter_idx,
        input_lags, output_lags, increment, stride, round, phase, lo, hi)`` where ``fn(*arrays, x, out)`` is
        the family kernel, the map runs every ``stride`` steps, at the steps ``phase`` modulo
        ``stride`` (lags count its own steps; in between its outputs are extrapolated linearly), ``round`` (n_y,) int8 1 where an output is rounded, ``lo``, ``hi`` (n_y,) float64 the range each output is held in (+-inf: free), ``gather_idx`` (n_u,) the signal indices of the stage's inputs,
        ``gather_torn`` (n_u,) 1 where the input is read from the previous step, and
        ``scatter_idx`` (n_y,) the signal indices of its outputs.
    n_inputs : int
        External inputs (the first signals).
    n_signals : int
        Length of the signal vector (external inputs first, then every stage output).
    output_idx : ndarray of int64, shape (n_out,)
        Signal indices of the model's outputs.

    Notes
    -----
    Write the external inputs into ``u``; ``step()`` then writes the outputs into the reused
    buffer ``y`` and returns it (``call(u)`` does both in one compiled call; ``advance`` is
    the njit step ``advance(box, u, y)`` for callers composing it into their own njit code).  Every buffer lives in one jitclass instance, so a call
    crosses the Python boundary with one argument, and nothing is allocated inside.  State is
    ``V`` (signals), ``VP`` (previous step's signals), ``K`` (steps taken), and per stage
    ``HU`` (input history, row ``l`` = lag ``l``), ``HY`` (output history, row ``l - 1``), in
    the map's own steps, and ``YX`` (its last two outputs, for the steps in between).
    """

    def __init__(self, specs, n_inputs: int, n_signals: int, output_idx: np.ndarray):
        self.V = np.zeros(n_signals)
        self.VP = np.zeros(n_signals)
        self.K = np.zeros(1, dtype=np.int64)
        self.oi = np.ascontiguousarray(output_idx, dtype=np.int64)
        self.y = np.zeros(self.oi.shape[0])
        self.HU: list[np.ndarray] = []
        self.HY: list[np.ndarray] = []
        self.YX: list[np.ndarray] = []
        # every stage's last two map-step outputs in one buffer (views per stage), so the step
        # extrapolates all stages between their map steps in one loop
        widths = [len(sp[4]) for sp in specs]
        self._YX = np.zeros((2, sum(widths)))
        offsets = np.concatenate([[0], np.cumsum(widths)]).astype(int)
        chain, args = _no_stage, np.zeros(0)   # the first link's "stages before": nothing
        for j, (fn, arrays, gi, gt, si, il, ol, inc, _stride, rnd, _phase, lo, hi) in enumerate(specs):
            n_u, n_y = len(gi), len(si)
            HU = np.zeros((max(il, default=0) + 1, n_u))
            HY = np.zeros((max(ol, default=1), n_y))
            YX = self._YX[:, offsets[j]:offsets[j + 1]]
            self.HU.append(HU)
            self.HY.append(HY)
            self.YX.append(YX)
            stage_args = (tuple(arrays), np.asarray(gi, dtype=np.int64), np.asarray(gt, dtype=np.int8),
                          np.asarray(si, dtype=np.int64), HU, HY, np.asarray(il, dtype=np.int64),
                          np.asarray(ol, dtype=np.int64), np.zeros(len(il) * n_u + len(ol) * n_y),
                          np.zeros(n_y), 0 if inc else -1, np.ascontiguousarray(rnd, dtype=np.int8),
                          np.ascontiguousarray(lo, dtype=np.float64), np.ascontiguousarray(hi, dtype=np.float64), YX)
            sbox = _stage_box_class(numba.typeof(stage_args))(stage_args)
            chain = _chain(chain, _make_stage(fn), j)
            args = _link_class(numba.typeof(args), numba.typeof(sbox))(args, sbox)
        self.u = np.zeros(n_inputs)
        S = np.array([max(1, int(sp[8])) for sp in specs], dtype=np.int64)
        P = np.array([int(sp[10]) for sp in specs], dtype=np.int64)
        xs = np.concatenate([np.asarray(sp[4], dtype=np.int64) for sp in specs])
        xst = np.repeat(np.arange(len(specs), dtype=np.int64), widths)
        xr = np.concatenate([np.ascontiguousarray(sp[9], dtype=np.int8) for sp in specs])
        self.box = _box_class(numba.typeof(args))(args, self.V, self.VP, self.K, self.u, self.y, self.oi, S, P,
                                                  np.zeros(len(specs), dtype=np.int8), xs, xst, xr, self._YX)
        self._step, self._run, self._call, self.advance = _make_top(chain)

    def step(self) -> np.ndarray:
        """Advance one step with the external inputs written into ``u``; returns the ``y`` buffer."""
        self._step(self.box)
        return self.y

    def call(self, u: np.ndarray) -> np.ndarray:
        """One step with external inputs ``u`` (n_in,) float64, unchecked; a new ``(1, n_out)`` array."""
        return self._call(self.box, u)

    def run(self, U: np.ndarray, Y: np.ndarray) -> None:
        """``T`` steps with inputs ``U`` (T, n_in) C-contiguous, outputs written into ``Y`` (T, n_out)."""
        self._run(self.box, U, Y)
