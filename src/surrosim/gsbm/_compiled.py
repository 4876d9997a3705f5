"""The whole cascade's real-time step as one compiled, allocation-free Numba function.

Each stage's family kernel (``fast_spec`` of its StepMap's inner surrogate) is wrapped in a
small njit closure that gathers the stage's inputs from the signal vector by index arrays,
shifts its lag histories, assembles the regressor in a preallocated buffer, calls the kernel
and scatters the new outputs back.  The closures are chained in cascade order into one
njit step, so one call advances every stage.

Where every stage's kernel is a module-level Numba function over plain arrays (the five
families and the tree) or a composite of them written as source (``Residual``, ``Symmetric``:
:func:`surrosim._codegen.composite_kernel`, inlined into the module), the step is instead generated as source over a few flat buffers
(every float64 array in one, every int64 and int8 array in one each) and compiled through a
file in the cache folder (:mod:`surrosim._codegen`), so a later process loads it from Numba's
disk cache instead of compiling it again (closures cannot be cached). Both paths run the same
helpers in the same order, so they give the same numbers bit for bit. Closures are memoised
per kernel and chain shape, so cascades of the same families share compiled code within a
process. Assumes single-instance float64 buffers owned by one :class:`CompiledCascade`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import Any

import numba
import numpy as np
from numba import njit
from numba.experimental import jitclass

from .._codegen import generated_module, inline_kernels
from .._paced import PACED_KERNELS, paced_closure, paced_source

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


class _Flat:
    """Arrays laid out in one flat buffer per dtype; ``put`` returns where an array went."""

    def __init__(self):
        self.parts: dict[str, list[np.ndarray]] = {}
        self.size: dict[str, int] = {}

    def put(self, a: np.ndarray) -> tuple[str, int, tuple[int, ...]]:
        a = np.ascontiguousarray(a)
        key = a.dtype.str
        off = self.size.get(key, 0)
        self.parts.setdefault(key, []).append(a.reshape(-1))
        self.size[key] = off + a.size
        return key, off, a.shape

    def buffers(self) -> dict[str, np.ndarray]:
        return {k: (np.concatenate(v) if v else np.zeros(0, dtype=np.dtype(k))) for k, v in self.parts.items()}


_MAIN = {np.dtype(np.float64).str: "F", np.dtype(np.int64).str: "I", np.dtype(np.int8).str: "B"}


def _flat_kernels(specs) -> tuple[str, dict[str, Any]] | None:
    """The stages' kernels as ``_k<j>`` for a generated module: ``(source of the composites, leaves)``.

    None unless every kernel is a module-level dispatcher or a composite of them
    (:func:`surrosim._codegen.composite_kernel`: Residual, Symmetric) over plain arrays.
    """
    for sp in specs:
        if not all(isinstance(x, np.ndarray) and x.ndim >= 1 for x in sp[1]):
            return None
    return inline_kernels({f"_k{j}": sp[0] for j, sp in enumerate(specs)})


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
    buffer ``y`` and returns it (``call(u)`` does both in one compiled call).  State is
    ``V`` (signals), ``VP`` (previous step's signals), ``K`` (steps taken), and per stage
    ``HU`` (input history, row ``l`` = lag ``l``), ``HY`` (output history, row ``l - 1``), in
    the map's own steps, and ``YX`` (its last two outputs, for the steps in between).
    ``cached`` tells whether the step came from the generated, disk-cached module.

    ``box`` and ``advance`` (the njit step ``advance(box, u, y)``, for callers composing it
    into their own njit code) are the closure chain's; on a cached cascade they are built on
    first use, over the same state buffers.  Nothing is allocated inside a step.
    """

    def __init__(self, specs, n_inputs: int, n_signals: int, output_idx: np.ndarray):
        self._specs = list(specs)
        inlined = _flat_kernels(self._specs)
        flat = _Flat()
        n_out = int(np.asarray(output_idx).shape[0])
        self.cached = inlined is not None
        # the state every path shares, first in the float buffer
        widths = [len(sp[4]) for sp in specs]
        loc: dict[str, Any] = {"V": flat.put(np.zeros(n_signals)), "VP": flat.put(np.zeros(n_signals)),
                               "YX": flat.put(np.zeros((2, sum(widths)))), "K": flat.put(np.zeros(1, dtype=np.int64))}
        stages = []
        for _fn, arrays, gi, gt, si, il, ol, inc, _stride, rnd, _phase, lo, hi in specs:
            n_u, n_y = len(gi), len(si)
            st = {"HU": flat.put(np.zeros((max(il, default=0) + 1, n_u))), "HY": flat.put(np.zeros((max(ol, default=1), n_y))),
                  "gi": flat.put(np.asarray(gi, dtype=np.int64)), "gt": flat.put(np.asarray(gt, dtype=np.int8)),
                  "si": flat.put(np.asarray(si, dtype=np.int64)), "il": flat.put(np.asarray(il, dtype=np.int64)),
                  "ol": flat.put(np.asarray(ol, dtype=np.int64)), "x": flat.put(np.zeros(len(il) * n_u + len(ol) * n_y)),
                  "out": flat.put(np.zeros(n_y)), "rnd": flat.put(np.ascontiguousarray(rnd, dtype=np.int8)),
                  "lo": flat.put(np.ascontiguousarray(lo, dtype=np.float64)),
                  "hi": flat.put(np.ascontiguousarray(hi, dtype=np.float64)), "inc": 0 if inc else -1}
            if self.cached:
                st["A"] = [flat.put(x) for x in arrays]
            stages.append(st)
        S = np.array([max(1, int(sp[8])) for sp in specs], dtype=np.int64)
        P = np.array([int(sp[10]) for sp in specs], dtype=np.int64)
        loc.update(oi=flat.put(np.ascontiguousarray(output_idx, dtype=np.int64)), S=flat.put(S), P=flat.put(P),
                   due=flat.put(np.zeros(len(specs), dtype=np.int8)),
                   xs=flat.put(np.concatenate([np.asarray(sp[4], dtype=np.int64) for sp in specs] or [np.zeros(0, np.int64)])),
                   xst=flat.put(np.repeat(np.arange(len(specs), dtype=np.int64), widths)),
                   xr=flat.put(np.concatenate([np.ascontiguousarray(sp[9], dtype=np.int8) for sp in specs]
                                              or [np.zeros(0, np.int8)])))
        bufs = flat.buffers()
        extra = sorted(k for k in bufs if k not in _MAIN)
        self._F = bufs.get(np.dtype(np.float64).str, np.zeros(0))
        self._I = bufs.get(np.dtype(np.int64).str, np.zeros(0, dtype=np.int64))
        self._B = bufs.get(np.dtype(np.int8).str, np.zeros(0, dtype=np.int8))
        self._X = tuple(bufs[k] for k in extra)

        def view(where):
            key, off, shape = where
            n = int(np.prod(shape, dtype=np.int64))
            return bufs[key][off:off + n].reshape(shape)

        self.V, self.VP, self._YX, self.K = (view(loc[k]) for k in ("V", "VP", "YX", "K"))
        self.oi = view(loc["oi"])
        self.u = np.zeros(n_inputs)
        self.y = np.zeros(n_out)
        offsets = np.concatenate([[0], np.cumsum(widths)]).astype(int)
        self.HU = [view(st["HU"]) for st in stages]
        self.HY = [view(st["HY"]) for st in stages]
        self.YX = [self._YX[:, offsets[j]:offsets[j + 1]] for j in range(len(stages))]
        self._views = {"stages": [{k: (view(v) if isinstance(v, tuple) else v) for k, v in st.items() if k != "A"}
                                  for st in stages], **{k: view(loc[k]) for k in ("S", "P", "due", "xs", "xst", "xr")}}
        if self.cached:
            args = (self._F, self._I, self._B, self._X)
            composites, leaves = inlined
            ns = generated_module("gsbm", f"a GSBM cascade of {len(specs)} stages",
                                  "import numpy as np\n\n\n" + composites
                                  + _source(loc, stages, offsets, extra, n_inputs, n_signals, n_out)
                                  + paced_source("F, I, B, X", "advance"),
                                  {"_gather": _gather, "_assemble": _assemble, "_emit": _emit, **PACED_KERNELS,
                                   **leaves})
            gstep, grun, gcall, gpaced = ns["step"], ns["run"], ns["call"], ns["paced"]
            self._generated = (gstep, grun, gcall, gpaced)
            self._composable = (args, ns["advance"])
            self.source = ns["__source__"]
            u, y = self.u, self.y
            self._step = lambda: gstep(*args, u, y)
            self._run = lambda U, Y: grun(*args, U, Y)
            self._call = lambda uu: gcall(*args, uu, y)
            self._paced = lambda *a: gpaced(*args, *a)
        else:
            self._closures()
            box = self.box
            self._step = lambda: self._box_step(box)
            self._run = lambda U, Y: self._box_run(box, U, Y)
            self._call = lambda uu: self._box_call(box, uu)
            self._paced = lambda *a: paced_closure(self.advance)(box, *a)

    def _closures(self) -> None:
        """The closure chain over the state buffers (``box``, ``advance``)."""
        chain, args = _no_stage, np.zeros(0)   # the first link's "stages before": nothing
        v = self._views
        for j, (sp, st) in enumerate(zip(self._specs, v["stages"], strict=True)):
            stage_args = (tuple(sp[1]), st["gi"], st["gt"], st["si"], self.HU[j], self.HY[j], st["il"], st["ol"],
                          st["x"], st["out"], st["inc"], st["rnd"], st["lo"], st["hi"], self.YX[j])
            sbox = _stage_box_class(numba.typeof(stage_args))(stage_args)
            chain = _chain(chain, _make_stage(sp[0]), j)
            args = _link_class(numba.typeof(args), numba.typeof(sbox))(args, sbox)
        self.__dict__["box"] = _box_class(numba.typeof(args))(args, self.V, self.VP, self.K, self.u, self.y, self.oi,
                                                             v["S"], v["P"], v["due"], v["xs"], v["xst"], v["xr"],
                                                             self._YX)
        self._box_step, self._box_run, self._box_call, self.__dict__["advance"] = _make_top(chain)

    def __getattr__(self, name: str) -> Any:
        if name in ("box", "advance") and "_specs" in self.__dict__:   # a cached cascade composed into njit code
            self._closures()
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def composable(self) -> tuple[tuple[Any, ...], Any]:
        """``(state, advance)`` for composing the step into other njit code as ``advance(*state, u, y)``.

        On a cached cascade ``state`` is the flat buffers and ``advance`` the generated module's
        (importable, so code that calls it can be generated and cached too:
        :func:`surrosim._codegen.generated_module`); otherwise ``((box,), advance)`` of the
        closure chain. Both advance the same state buffers.
        """
        if self.cached:
            return self._composable
        return (self.box,), self.advance

    def cache_use(self) -> dict[str, int]:
        """Compilations of the generated step so far: ``{"loaded": n, "compiled": n}``.

        ``loaded`` counts entry points (``step``, ``run``, ``call``, ``paced``) taken from Numba's disk
        cache, ``compiled`` those compiled in this process; both 0 until first used, and
        for a cascade that is not ``cached`` (its closures compile in every process).
        """
        hits = misses = 0
        for fn in getattr(self, "_generated", ()):
            hits += sum(fn.stats.cache_hits.values())
            misses += sum(fn.stats.cache_misses.values())
        return {"loaded": hits, "compiled": misses}

    def step(self) -> np.ndarray:
        """Advance one step with the external inputs written into ``u``; returns the ``y`` buffer."""
        self._step()
        return self.y

    def call(self, u: np.ndarray) -> np.ndarray:
        """One step with external inputs ``u`` (n_in,) float64, unchecked; a new ``(1, n_out)`` array."""
        return self._call(u)

    def run(self, U: np.ndarray, Y: np.ndarray) -> None:
        """``T`` steps with inputs ``U`` (T, n_in) C-contiguous, outputs written into ``Y`` (T, n_out)."""
        self._run(U, Y)

    def run_many(self, U: np.ndarray, Y: np.ndarray, workers: int = 1) -> None:
        """``S`` runs, each from the current state: ``U`` (S, T, n_in), outputs into ``Y`` (S, T, n_out).

        The state is left as it is. On a ``cached`` cascade the runs go to ``workers`` threads,
        each on its own copy of the mutable buffers (float64 state and scratch, the step count,
        the schedule flags; the other dtypes hold constants), so the compiled runs, which
        release the GIL, use that many cores; each run is bit-identical to ``run`` from the same
        state, whatever ``workers`` is. Otherwise (the closure chain shares one state) the runs
        go one after another in this thread, restoring the state before each.
        """
        S = U.shape[0]
        if not self.cached:
            saved = [a.copy() for a in self._state_arrays()]
            try:
                for s in range(S):
                    for a, b in zip(self._state_arrays(), saved, strict=True):
                        a[...] = b
                    self._run(U[s], Y[s])
            finally:
                for a, b in zip(self._state_arrays(), saved, strict=True):
                    a[...] = b
            return
        grun = self._generated[1]
        start = (self._F.copy(), self._I.copy(), self._B.copy())
        X = self._X

        def runs(chunk: range) -> None:
            F, I, B = (a.copy() for a in start)
            for s in chunk:
                F[:], I[:], B[:] = start
                grun(F, I, B, X, U[s], Y[s])

        w = max(1, min(int(workers), S))
        chunks = [range(S * j // w, S * (j + 1) // w) for j in range(w)]
        if w == 1:
            runs(chunks[0])
            return
        grun(*(a.copy() for a in start), X, U[0, :0], Y[0, :0])   # compile or load once, before the threads
        with ThreadPoolExecutor(max_workers=w, thread_name_prefix="surrosim-batch") as pool:
            for f in [pool.submit(runs, c) for c in chunks]:
                f.result()

    def _state_arrays(self) -> list[np.ndarray]:
        """Every mutable array of the closure chain's state (the buffers it advances in place)."""
        v = self._views
        return [self.V, self.VP, self._YX, self.K, v["due"], *self.HU, *self.HY]

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, n_sub: int,
              keep: bool, P: np.ndarray) -> int:
        """Steps ``k0``.. of ``U`` paced to the wall clock, in one compiled call (see :mod:`surrosim._paced`).

        Step ``k`` holds ``U[k]`` over ``n_sub`` cascade steps and writes the first one's outputs
        into ``Y[k]`` (``Y[0]`` unless ``keep``; ``Z`` (n_out,) takes the others), its start,
        lateness and compute time (s) into ``RT[k]``. Returns the next step to run: ``k1``, or
        earlier when the pacer state ``P`` says the status is due.
        """
        return int(self._paced(U, Y, Z, RT, k0, k1, n_sub, keep, P))


def _source(loc, stages, offsets, extra, n_inputs: int, n_signals: int, n_out: int) -> str:
    """The generated step over the flat buffers ``F`` (float64), ``I`` (int64), ``B`` (int8), ``X`` (others)."""

    def ref(where) -> str:
        key, off, shape = where
        n = int(np.prod(shape, dtype=np.int64))
        buf = _MAIN.get(key) or f"X[{extra.index(key)}]"
        s = f"{buf}[{off}:{off + n}]"
        return s if len(shape) == 1 else f"{s}.reshape({tuple(int(d) for d in shape)})"

    sig = "F, I, B, X"
    L: list[str] = []
    for j, st in enumerate(stages):
        L += ["@njit(cache=CACHE, nogil=True)", f"def _stage{j}({sig}, V, VP, k):"]
        for name in ("gi", "gt", "si", "HU", "HY", "il", "ol", "x", "out", "rnd", "lo", "hi"):
            L.append(f"    {name} = {ref(st[name])}")
        L.append(f"    YX = {ref(loc['YX'])}[:, {offsets[j]}:{offsets[j + 1]}]")
        L += ["    if k == 0:", "        _gather(V, VP, gi, gt, HU, True)", "        for c in range(si.shape[0]):",
              "            YX[0, c] = V[si[c]]", "            YX[1, c] = V[si[c]]", "        return None",
              "    _gather(V, VP, gi, gt, HU, False)", "    _assemble(HU, HY, il, ol, x)",
              f"    _k{j}({''.join(ref(a) + ', ' for a in st['A'])}x, out)",
              f"    _emit(V, si, HY, out, {st['inc']}, rnd, lo, hi)", "    for c in range(si.shape[0]):",
              "        YX[0, c] = YX[1, c]", "        YX[1, c] = out[c]", "    return None", "", ""]
    L += ["@njit(cache=CACHE, nogil=True)", f"def advance({sig}, u, y):",
          f"    V = {ref(loc['V'])}", f"    VP = {ref(loc['VP'])}", f"    K = {ref(loc['K'])}",
          f"    S = {ref(loc['S'])}", f"    P = {ref(loc['P'])}", f"    due = {ref(loc['due'])}",
          f"    xs = {ref(loc['xs'])}", f"    xst = {ref(loc['xst'])}", f"    xr = {ref(loc['xr'])}",
          f"    YX = {ref(loc['YX'])}", f"    oi = {ref(loc['oi'])}",
          f"    for c in range({n_signals}):", "        VP[c] = V[c]",
          f"    for c in range({n_inputs}):", "        V[c] = u[c]",
          "    k = K[0]",
          "    for j in range(S.shape[0]):",
          "        due[j] = 1 if k == 0 or (k + S[j] - P[j]) % S[j] == 0 else 0",
          "    for c in range(xs.shape[0]):",
          "        j = xst[c]",
          "        if not due[j]:",
          "            w = ((k + S[j] - P[j]) % S[j]) / S[j]",
          "            V[xs[c]] = YX[1, c] if xr[c] else YX[1, c] + (YX[1, c] - YX[0, c]) * w"]
    for j in range(len(stages)):
        L += [f"    if due[{j}]:", f"        _stage{j}({sig}, V, VP, k)"]
    L += [f"    for c in range({n_out}):", "        y[c] = V[oi[c]]", "    K[0] += 1", "", "",
          "@njit(cache=CACHE, nogil=True)", f"def step({sig}, u, y):", f"    advance({sig}, u, y)", "", "",
          "@njit(cache=CACHE, nogil=True)", f"def run({sig}, U, Y):", "    for t in range(U.shape[0]):",
          f"        advance({sig}, U[t], Y[t])", "", "",
          "@njit(cache=CACHE, nogil=True)", f"def call({sig}, u, y):", f"    advance({sig}, u, y)",
          f"    res = np.empty((1, {n_out}))", f"    for c in range({n_out}):", "        res[0, c] = y[c]",
          "    return res", ""]
    return "\n".join(L)
