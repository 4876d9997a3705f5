"""Subsystem base: declarations as class-level data and a pure step kernel.

A subsystem is advanced over a macro step in two phases (Drake's output/update split):

``output(p, i, t, dt, u, x, y)``
    writes the outputs ``y`` at time ``t`` from the state ``x`` and the inputs the outputs
    depend on *directly* (declared in ``feedthrough``).
``update(p, i, t, dt, u, x, y, xn)``
    writes the state at ``t + dt`` into ``xn``, the inputs held over the step (sub-stepping
    or implicit integration of stiff parts happens here, inside the subsystem).

Both are functions over one instance: ``u``, ``x``, ``y``, ``xn`` are 1-D float64 views laid
out as the declarations (see :func:`layout`), ``p`` is the subsystem's kernel parameters (a
NamedTuple), ``i`` the instance index (for per-instance parameter tables). Kernels must not
write to ``u`` or ``x``. They are normally Numba ``njit`` functions; plain Python (NumPy)
functions with the same signatures are accepted too, and make every System that holds the
subsystem run interpreted (the same step, far slower; see ``docs/system.md``).

Port names are the wires. Several instances of one class are told apart by renaming their
ports per instance (``ports={"torque": "torque_left"}``); the kernels index by layout
position, which renaming leaves unchanged.

A subsystem whose state lives outside the System's arrays (an FMU keeps its own, inside the
FMU) returns a :class:`HeldInstances` from :meth:`Subsystem.open_instances`; native
subsystems return None and are unaffected.
"""

from __future__ import annotations

import dataclasses
import functools
import keyword
import re
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol, runtime_checkable

import numba
import numba.extending
import numpy as np

from .._checks import check_name, did_you_mean
from ..errors import SurrosimError, ValidationError
from ._ports import Port, State, flat_names

__all__ = ["Subsystem", "HeldInstances"]


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


_BATCH_CACHE: dict[tuple[int, int], Any] = {}


def is_compiled(kernel: Any) -> bool:
    """True if ``kernel`` is a Numba-jitted function (else it runs as plain Python)."""
    return bool(numba.extending.is_jitted(kernel))


def guarded(kernel: Callable[..., Any], who: str, which: str) -> Callable[..., Any]:
    """Wrap a kernel called from Python so that an exception it raises names its owner.

    ``kernel(p, i, t, ...)`` raising becomes a SurrosimError "``who``: ``which`` raised
    <type>: <message> at t = ... s, instance i", chained to the original exception.
    """

    @functools.wraps(kernel)
    def call(p, i, t, *args):
        try:
            return kernel(p, i, t, *args)
        except Exception as exc:
            raise SurrosimError(f"{who}: {which} raised {type(exc).__name__}: {exc} "
                                f"at t = {float(t):.6g} s, instance {i}.") from exc

    return call


def _batch_runner(output_kernel, update_kernel):
    """One compiled loop over instances calling both kernels (cached per kernel pair)."""
    key = (id(output_kernel), id(update_kernel))
    if key not in _BATCH_CACHE:

        @numba.njit
        def run(p, t, dt, U, X, Y, XN):
            for n in range(U.shape[0]):
                output_kernel(p, n, t, dt, U[n], X[n], Y[n])
                update_kernel(p, n, t, dt, U[n], X[n], Y[n], XN[n])

        _BATCH_CACHE[key] = run
    return _BATCH_CACHE[key]


@runtime_checkable
class HeldInstances(Protocol):
    """The per-model state of a subsystem that keeps its own (an FMU's instances).

    A :class:`~surrosim.system.SystemModel` of ``n`` instances gets one from
    :meth:`Subsystem.open_instances`, hands ``params`` to the subsystem's kernels as ``p``, calls
    ``reset(t0)`` from its own ``reset`` (before the outputs at ``t0`` are solved), and keeps
    ``get_state()`` in its :class:`~surrosim.system.ModelState` for ``set_state``. One that
    takes start values for a run (an FMU's) accepts ``reset(t0, start={variable: value})``,
    called so when ``SystemModel.reset(start=...)`` names the subsystem.
    """

    params: Any

    def reset(self, t0: float) -> None: ...

    def get_state(self) -> Any: ...

    def set_state(self, state: Any) -> None: ...


class Subsystem:
    """Base class of a co-simulated subsystem: declared ports, states, feedthrough, tearable.

    Subclasses set the class attributes and the two kernels; they do not override ``__init__``
    beyond calling it (forwarding ``ports`` if they take it).

    Attributes (class level)
    ------------------------
    inputs, outputs : tuple of Port
    states : tuple of State
    feedthrough : dict of str to tuple of str
        For each output, the inputs it depends on directly within a step. An output left out
        depends directly on every input (Drake's conservative default: a missing declaration
        can cost iterations, never a wrong answer). ``()`` means "read from the state only".
    tearable : dict of str to str
        Inputs that may be taken from the previous step, each with a one-line reason; the
        decomposition verifies every one by measuring the error the lag causes.
    output_kernel, update_kernel : numba dispatchers or plain Python functions
        The step kernels (signatures in the module docstring). Plain Python kernels make
        every System holding the subsystem run interpreted (see :attr:`compiled`).
    Params : type or None
        The kernel parameter type (a NamedTuple); ``Params()`` must give the defaults.
    keeps_own_state : bool
        True for subsystems whose state lives outside the System's arrays (an FMU's, inside
        the FMU; see :meth:`open_instances`): no state column stands for it, so a surrogate
        feeds back the outputs such a subsystem computes from its state alone.

    Parameters
    ----------
    params : Params or None, default=None
        Kernel parameters; ``None`` uses ``Params()``.
    name : str or None, default=None
        Instance name, unique within a System; defaults to the snake_case class name.
    ports : mapping of str to str or None, default=None
        This instance's signal names: class port name -> instance port name, e.g.
        ``{"torque": "torque_left"}``. A renamed port keeps its unit, range, size, labels and
        doc. Ports left out keep the class's name.

    Notes
    -----
    After construction ``inputs``, ``outputs``, ``feedthrough`` and ``tearable`` are instance
    attributes in the *instance's* port names (the class attributes keep the class's names);
    everything that wires, packs, steps or records a subsystem reads these.
    """

    inputs: tuple[Port, ...] = ()
    outputs: tuple[Port, ...] = ()
    states: ClassVar[tuple[State, ...]] = ()
    feedthrough: Mapping[str, tuple[str, ...]] = {}
    tearable: Mapping[str, str] = {}
    Params: ClassVar[Any] = None
    keeps_own_state: ClassVar[bool] = False
    output_kernel: ClassVar[Any] = None
    update_kernel: ClassVar[Any] = None

    def __init__(self, params: Any = None, *, name: str | None = None,
                 ports: Mapping[str, str] | None = None):
        cls = type(self)
        self.name = check_name(cls.__name__, "name", name if name is not None else _snake(cls.__name__))
        if params is None:
            params = cls.Params() if cls.Params is not None else ()
        self.params = params
        inputs, outputs = tuple(self.inputs), tuple(self.outputs)
        feedthrough, tearable = dict(self.feedthrough), dict(self.tearable)
        self._check_declarations(inputs, outputs, feedthrough, tearable)
        ren = self._check_ports(ports, inputs, outputs)
        #: the renaming given (class port name -> instance port name), identities left out
        self.port_renames: dict[str, str] = {k: v for k, v in ren.items() if k != v}
        self._class_port = {v: k for k, v in ren.items()}

        def new(n: str) -> str:
            return ren.get(n, n)

        self.inputs = tuple(dataclasses.replace(p, name=new(p.name)) if p.name in ren else p for p in inputs)
        self.outputs = tuple(dataclasses.replace(p, name=new(p.name)) if p.name in ren else p for p in outputs)
        self.feedthrough = {new(o): tuple(new(d) for d in deps) for o, deps in feedthrough.items()}
        self.tearable = {new(i): reason for i, reason in tearable.items()}

    # ---------------------------------------------------------------- declarations
    def _check_declarations(self, inputs: tuple[Port, ...], outputs: tuple[Port, ...],
                            feedthrough: Mapping[str, tuple[str, ...]], tearable: Mapping[str, str]) -> None:
        who = f"{type(self).__name__} {self.name!r}"
        problems: list[str] = []
        in_names = [p.name for p in inputs]
        out_names = [p.name for p in outputs]
        st_names = [s.name for s in self.states]
        for kind, names in (("input", in_names), ("output", out_names), ("state", st_names)):
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                problems.append(f"{kind} names declared twice: {sorted(dup)}")
        both = set(in_names) & set(out_names)
        if both:
            problems.append(f"ports {sorted(both)} are both input and output (keep own values in a State)")
        for out, deps in feedthrough.items():
            if out not in out_names:
                problems.append(f"feedthrough names unknown output {out!r}{did_you_mean(out, out_names)}")
            for d in deps:
                if d not in in_names:
                    problems.append(f"feedthrough of {out!r} names unknown input {d!r}{did_you_mean(d, in_names)}")
        for inp, reason in tearable.items():
            if inp not in in_names:
                problems.append(f"tearable names unknown input {inp!r}{did_you_mean(inp, in_names)}")
            if not isinstance(reason, str) or not reason.strip():
                problems.append(f"tearable input {inp!r} needs a one-line reason")
        if self.output_kernel is None or self.update_kernel is None:
            problems.append("output_kernel and update_kernel must both be set")
        else:
            for kind in ("output_kernel", "update_kernel"):
                if not callable(getattr(type(self), kind)):
                    problems.append(f"{kind} must be a function (Numba or plain Python)")
        if problems:
            raise ValidationError(f"{who}: " + "; ".join(problems) + ".")

    def _check_ports(self, ports: Mapping[str, str] | None, inputs: tuple[Port, ...],
                     outputs: tuple[Port, ...]) -> dict[str, str]:
        """Validate the instance renaming; return it complete (class name -> instance name)."""
        if ports is None:
            return {}
        who = f"{type(self).__name__} {self.name!r}"
        if not isinstance(ports, Mapping):
            raise ValidationError(f"{who}: ports = {ports!r} must be a mapping of class port name to instance port name.")
        kind = {p.name: "input" for p in inputs} | {p.name: "output" for p in outputs}
        problems: list[str] = []
        for k, v in ports.items():
            if k not in kind:
                problems.append(f"ports names unknown port {k!r}{did_you_mean(str(k), kind)} "
                                f"(ports of {type(self).__name__}: {list(kind)})")
            elif not isinstance(v, str) or not v.isidentifier() or keyword.iskeyword(v):
                problems.append(f"ports[{k!r}] = {v!r} is not a valid identifier (expected snake_case, e.g. '{k}_left')")
        if problems:
            raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
        ren = dict(ports)
        taken: dict[str, list[str]] = {}
        for n in kind:
            taken.setdefault(ren.get(n, n), []).append(n)
        for new_name, olds in taken.items():
            if len(olds) < 2:
                continue
            kept = [o for o in olds if ren.get(o, o) == o]
            moved = [o for o in olds if o not in kept]
            if kept:
                problems.append(f"ports renames {', '.join(repr(o) for o in moved)} to {new_name!r}, which is the name of "
                                f"its own {kind[kept[0]]} {kept[0]!r}; pick a name no other port of this instance uses")
            else:
                problems.append(f"ports renames {', '.join(repr(o) for o in moved)} all to {new_name!r}; each port needs its own name")
        if problems:
            raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
        return ren

    @property
    def compiled(self) -> bool:
        """True if both kernels are Numba-jitted; False if either is plain Python."""
        return is_compiled(type(self).output_kernel) and is_compiled(type(self).update_kernel)

    def class_port_name(self, name: str) -> str:
        """The class's name of this instance's port ``name`` (itself if not renamed)."""
        return getattr(self, "_class_port", {}).get(name, name)

    @property
    def n_inputs(self) -> int:
        """Flat length of the input vector."""
        return sum(p.size for p in self.inputs)

    @property
    def n_outputs(self) -> int:
        """Flat length of the output vector."""
        return sum(p.size for p in self.outputs)

    @property
    def n_states(self) -> int:
        """Flat length of the state vector."""
        return sum(s.size for s in self.states)

    def port(self, name: str) -> Port:
        """Return the input or output port called ``name``."""
        for p in self.inputs + self.outputs:
            if p.name == name:
                return p
        names = [p.name for p in self.inputs + self.outputs]
        renames = getattr(self, "port_renames", {})
        hint = f"; this instance calls the class's port {name!r} {renames[name]!r}" if name in renames \
            else did_you_mean(name, names)
        raise ValidationError(f"{type(self).__name__} {self.name!r}: no port {name!r}{hint}.")

    def direct_inputs(self, output: str) -> tuple[str, ...]:
        """Inputs that ``output`` depends on directly within a step (all, if undeclared)."""
        if output in self.feedthrough:
            return tuple(self.feedthrough[output])
        return tuple(p.name for p in self.inputs)

    def is_direct(self, input_name: str) -> bool:
        """True if any output depends directly on ``input_name`` within a step."""
        return any(input_name in self.direct_inputs(o.name) for o in self.outputs)

    def state_names(self) -> tuple[str, ...]:
        """Flattened state names."""
        return flat_names(self.states)

    # ------------------------------------------------------------------- numerics
    def kernel_params(self) -> Any:
        """The object handed to the kernels as ``p`` (default: ``self.params``)."""
        return self.params

    def open_instances(self, n: int, dt: float) -> HeldInstances | None:
        """Per-model state of ``n`` instances stepped by ``dt``, for subsystems that keep their own.

        Native subsystems keep every state in the System's arrays and return None (this
        default): their kernels get :meth:`kernel_params`. A subsystem whose state lives
        elsewhere (:class:`~surrosim.system.FMUSubsystem`: inside its FMUs) returns a
        :class:`HeldInstances`, one per :class:`~surrosim.system.SystemModel`.
        """
        return None

    def input_starts(self) -> dict[str, float]:
        """Values of input columns before anyone sets them (column -> value; default none: 0).

        A :class:`~surrosim.system.SystemModel` reset without ``u0`` holds its external inputs
        there. An FMU's inputs hold their declared start values (0 may not even be valid for
        them: an enumeration of items 1, 2, 3)."""
        return {}

    def initial_state(self, n: int = 1) -> np.ndarray:
        """State after reset, shape ``(n, n_states)``; subclasses may derive it from params."""
        x0 = np.concatenate([np.full(s.size, s.initial, dtype=np.float64) for s in self.states]) \
            if self.states else np.zeros(0)
        return np.tile(x0, (n, 1))

    def pack_inputs(self, u: Mapping[str, Any], n: int | None = None) -> np.ndarray:
        """Pack a name → array mapping into the flat ``(N, n_inputs)`` input matrix."""
        who = f"{type(self).__name__} {self.name!r}"
        missing = [p.name for p in self.inputs if p.name not in u]
        extra = [k for k in u if k not in {p.name for p in self.inputs}]
        if missing or extra:
            raise ValidationError(f"{who}: inputs missing {missing}, unknown {extra}; expected {[p.name for p in self.inputs]}.")
        cols = []
        for p in self.inputs:
            a = np.asarray(u[p.name], dtype=np.float64)
            if a.ndim == 0:
                a = a.reshape(1)
            a = a.reshape(a.shape[0], -1) if p.size > 1 or a.ndim > 1 else a.reshape(-1, 1)
            if a.shape[1] != p.size:
                raise ValidationError(f"{who}: input {p.name!r} has {a.shape[1]} elements per instance, expected {p.size}.")
            cols.append(a)
        lens = {c.shape[0] for c in cols}
        if n is not None:
            lens.add(n)
        n_inst = max(lens) if lens else (n or 1)
        cols = [np.broadcast_to(c, (n_inst, c.shape[1])) if c.shape[0] == 1 else c for c in cols]
        if any(c.shape[0] != n_inst for c in cols):
            raise ValidationError(f"{who}: inputs have different batch sizes {sorted(lens)}.")
        return np.ascontiguousarray(np.hstack(cols)) if cols else np.zeros((n_inst, 0))

    def unpack_outputs(self, Y: np.ndarray) -> dict[str, np.ndarray]:
        """Split an ``(N, n_outputs)`` matrix into name → ``(N,)`` or ``(N, size)`` arrays."""
        out, k = {}, 0
        for p in self.outputs:
            out[p.name] = Y[:, k] if p.size == 1 else Y[:, k:k + p.size]
            k += p.size
        return out

    def step(self, t: float, dt: float, u: Mapping[str, Any], x: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Advance a batch of instances over one step; pure (inputs are not modified).

        Parameters
        ----------
        t : float
            Time at the start of the step (s).
        dt : float
            Step (s).
        u : mapping of str to array of shape (N,) or (N, size)
            Every input port.
        x : ndarray of shape (N, n_states)
            States at ``t``.

        Returns
        -------
        y : dict of str to ndarray
            Outputs at ``t``.
        x_next : ndarray of shape (N, n_states)
            States at ``t + dt``.
        """
        xa = np.asarray(x, dtype=np.float64)
        if self.n_states == 0:  # stateless (e.g. quasi-static): the batch size comes from u
            U = self.pack_inputs(u, n=xa.shape[0] if xa.ndim == 2 and xa.shape[0] > 0 else None)
            X = np.zeros((U.shape[0], 0))
        else:
            X = np.ascontiguousarray(xa.reshape(-1, self.n_states))
            U = self.pack_inputs(u, n=X.shape[0])
        if U.shape[0] != X.shape[0]:
            raise ValidationError(f"{type(self).__name__} {self.name!r}: {U.shape[0]} input rows for {X.shape[0]} states.")
        Y = np.zeros((U.shape[0], self.n_outputs))
        XN = np.zeros_like(X)
        if self.compiled:
            _batch_runner(type(self).output_kernel, type(self).update_kernel)(self.kernel_params(), float(t), float(dt), U, X.copy(), Y, XN)
        else:
            who = f"subsystem {self.name!r} ({type(self).__name__})"
            out = guarded(type(self).output_kernel, who, "output_kernel")
            upd = guarded(type(self).update_kernel, who, "update_kernel")
            p, t, dt, X = self.kernel_params(), float(t), float(dt), X.copy()
            for n in range(U.shape[0]):
                out(p, n, t, dt, U[n], X[n], Y[n])
                upd(p, n, t, dt, U[n], X[n], Y[n], XN[n])
        return self.unpack_outputs(Y), XN

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"
