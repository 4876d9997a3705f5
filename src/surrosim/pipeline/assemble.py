"""Assembling the vehicle's GSBM (paper 5.5) from a fitted study, and running it like the reference.

:func:`assemble_vehicle` chains the fitted ``models/<submodel>.npz`` in the decomposition's
cascade order into a :class:`~surrosim.gsbm.GSBM` (inputs wired by column name, torn inputs
from the previous step), attaches the training :class:`~surrosim.gsbm.Envelope` and saves
``models/gsbm.npz``.  :class:`VehicleGSBM` is that cascade behind the reference vehicle's step
protocol: driver inputs in, the reference's output columns out, the road looked up from the
GSBM's own travelled distance (``road_mode="coupled"``) or fed by the caller (``"fed"``).
:func:`simulate_gsbm` and :func:`compare_to_reference` run scenarios (docs/gsbm-vehicle.md).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._lock import writes_study
from ..errors import DivergenceError, ModelFileError, NotWritableError, ValidationError
from ..evaluate import pre_summary
from ..gsbm import GSBM, Envelope, Excursion, GSBMState, Stage, check_paced, load_gsbm, save_gsbm
from ..system import System
from ..vehicle import VehicleModel, build_reference, get_scenario
from ..vehicle.model import EXTRA_COLUMNS, OUTPUT_COLUMNS, PAPER_OUTPUTS, simulate_scenario
from ..vehicle.road import (
    ROAD_COLUMNS,
    RoadEnvironment,
    RoadProfile,
    _road_kernel,
    default_wheelbase,
)
from ..vehicle.scenario import DRIVER_COLUMNS, Scenario
from ._vehicle_step import VehicleStep
from .fit import load_fitted, load_training, map_file, submodel_maps

__all__ = ["assemble_vehicle", "VehicleGSBM", "VehicleGSBMState", "simulate_gsbm", "run_excursions",
           "compare_to_reference", "format_comparison", "gsbm_initial", "GSBM_FILE", "ROAD_MODES"]

log = logging.getLogger(__name__)
#: File name of the assembled cascade inside ``study_dir/models``.
GSBM_FILE = "gsbm.npz"
#: How the road reaches the GSBM: looked up from its own distance, or fed by the caller.
ROAD_MODES = ("coupled", "fed")
_EXTERNAL = DRIVER_COLUMNS + ROAD_COLUMNS


def _decomposition(root: Path) -> list[dict[str, Any]]:
    files = sorted((root / "training").glob("*.parquet"))
    if not files:
        raise ValidationError(f"assemble_vehicle: no training sets in {str(root / 'training')!r}; run "
                              f"`surrosim sample` and `surrosim fit` into this study first.")
    return list(load_training(files[0]).meta["decomposition"]["submodels"])


def _phases(strides: list[int], stagger: bool) -> list[int]:
    """Phase of each submodel: those with strided maps share out the steps of the longest stride evenly.

    Strides 10, 10, 5 give phases 0, 3, 1: map steps 0, 10, ...; 3, 13, ...; 1, 6, 11, ...
    """
    strided = [i for i, s in enumerate(strides) if s > 1]
    out = [0] * len(strides)
    if stagger and strided:
        span = max(strides)
        for j, i in enumerate(strided):
            out[i] = ((j * span) // len(strided)) % strides[i]
    return out


@writes_study("assemble")
def assemble_vehicle(study_dir: str | Path, *, stagger: bool = True) -> Path:
    """Chain the study's fitted submodels into a GSBM, save ``models/gsbm.npz``, return its path.

    Parameters
    ----------
    study_dir : path-like
        Study folder with ``training/<submodel>.parquet`` (``surrosim sample``) and
        ``models/<submodel>.npz`` (``surrosim fit``).
    stagger : bool, default=True
        Spread the submodels whose maps run every s steps evenly over the s phases (the
        engine's maps at steps 0, 10, ..., the handling block's at 5, 15, ... for two such
        submodels), so no step evaluates every map: the slowest step, and so the p99, is
        about halved.  False evaluates them all at the same steps.

    Returns
    -------
    Path
        ``study_dir/models/gsbm.npz``: the safe, hashed GSBM file (:func:`surrosim.gsbm.save_gsbm`).

    Raises
    ------
    ModelFileError
        If a submodel of the decomposition has no fitted model file.
    ValidationError
        If the study has no training sets, or the models were fitted on data at different steps.

    Notes
    -----
    The cascade runs at the data step (1 ms, the reference's): a map fitted with ``stride``
    s (10 by default) runs every s steps on its own histories, and its outputs are
    extrapolated linearly in between (:class:`~surrosim.gsbm.Stage`).  A torn input is the
    producing stage's output one step earlier, as in the training rows.
    External inputs are the driver and road columns; the envelope boxes every training row's.
    """
    root = Path(study_dir)
    subs = _decomposition(root)
    fitted, dts, runs = [], set(), {}
    for s in subs:
        paths = submodel_maps(root, s["name"])
        if not paths:
            raise ModelFileError(f"assemble_vehicle: submodel {s['name']!r} ({', '.join(s['members'])}) has no fitted "
                                 f"model {str(root / 'models' / map_file(s['name'], 0))!r}; run `surrosim fit {root}` first.")
        fitted.append([(path, *load_fitted(path)) for path in paths])   # the dynamic map, then its static maps
        dts.update(float(fit["dt"]) for _, _, fit in fitted[-1])
        for name, cols in load_training(root / "training" / f"{s['name']}.parquet").runs.items():
            runs.setdefault(name, {}).update({c: v for c, v in cols.items() if c in _EXTERNAL})
    if len(dts) != 1:
        raise ValidationError(f"assemble_vehicle: the models of {str(root)!r} were fitted on data at different steps "
                              f"({sorted(dts)} s); refit them from one sampling.")
    missing = sorted({c for cols in runs.values() for c in _EXTERNAL if c not in cols})
    if missing:
        raise ValidationError(f"assemble_vehicle: the training sets of {str(root)!r} lack external columns {missing}.")
    dt = dts.pop()
    # a submodel's maps share one phase (its static maps read its dynamic map's same-step outputs)
    strides = [min((int(m.stride) for _, m, _ in maps if int(m.stride) > 1), default=1) for maps in fitted]
    stages = [Stage(path.stem, model, inputs=tuple(fit["inputs"]), outputs=tuple(fit["outputs"]), torn=tuple(fit["torn"]),
                    phase=ph if int(model.stride) > 1 else 0)
              for maps, ph in zip(fitted, _phases(strides, stagger), strict=True) for path, model, fit in maps]
    envelope = Envelope.from_data(_EXTERNAL, [np.column_stack([cols[c] for c in _EXTERNAL]) for cols in runs.values()])
    produced = {c for st in stages for c in st.outputs}
    outputs = tuple(c for c in OUTPUT_COLUMNS + EXTRA_COLUMNS if c in produced)
    gsbm = GSBM(stages, dt=dt, input_names=_EXTERNAL, output_names=outputs, envelope=envelope)
    out = root / "models" / GSBM_FILE
    h = save_gsbm(gsbm, out)
    log.info("assemble_vehicle: %d stages at dt = %g s -> %s (model hash %s).", len(stages), dt, out, h[:12])
    return out


# ------------------------------------------------------------------------------ the model
def gsbm_initial(gsbm: GSBM, row: Any) -> dict[str, float]:
    """The GSBM's carried columns (``state_names``) read from one row of a reference frame.

    ``row`` is a row of ``Record.to_frame(states=True)``: each stage output is a signal column
    of that name or the state ``state.<name>``.

    Raises
    ------
    ValidationError
        If a stage output is neither.
    """
    initial = {}
    for c in gsbm.state_names:
        key = c if c in row.index else f"state.{c}"
        if key not in row.index:
            raise ValidationError(f"VehicleGSBM: stage output {c!r} is neither a signal nor a state of the reference.")
        initial[c] = float(row[key])
    return initial


@dataclass(frozen=True)
class VehicleGSBMState:
    """What :class:`VehicleGSBM` needs to continue: the cascade's state, the travelled distance (m), the pose."""

    gsbm: GSBMState
    distance: float
    t: float
    pose: tuple[float, ...] = ()


_REFERENCE: dict[str, System] = {}


def _reference_system() -> System:
    if "ref" not in _REFERENCE:
        _REFERENCE["ref"] = build_reference()
    return _REFERENCE["ref"]


class VehicleGSBM:
    """The assembled GSBM behind the reference vehicle's step protocol (``surrosim.system.Model``).

    Parameters
    ----------
    source : path-like or GSBM
        A study folder (reads ``models/gsbm.npz``, assembling it if absent), a GSBM file, or a GSBM.
    road : RoadProfile or None, default=None
        The road of ``road_mode="coupled"`` (None: flat and dry); not allowed with ``"fed"``.
    initial_speed : float, default=0.0
        Speed (m/s) ``reset`` starts from unless told otherwise.
    road_mode : {"coupled", "fed"}, default="coupled"
        ``"coupled"``: inputs are the driver columns; the road under each wheel is looked up
        each step from the GSBM's own travelled distance (the reference road Environment's
        lookup: front wheels at ``s``, rear at ``s - wheelbase``).  ``"fed"``: inputs are the
        driver columns then :data:`~surrosim.vehicle.road.ROAD_COLUMNS`, fed by the caller.

    Attributes
    ----------
    dt : float
        Step (s), the cascade's: the data step, 1 ms for the bundled vehicle.
    input_names, output_names : tuple of str
        Outputs: the reference's columns the stages produce (``OUTPUT_COLUMNS`` then
        ``EXTRA_COLUMNS`` order), then ``travelled_distance`` (integral of the GSBM's
        longitudinal velocity).
    """

    def __init__(self, source: Any, *, road: RoadProfile | None = None, initial_speed: float = 0.0,
                 road_mode: str = "coupled"):
        if road_mode not in ROAD_MODES:
            raise ValidationError(f"VehicleGSBM: road_mode = {road_mode!r}, expected one of {list(ROAD_MODES)}.")
        if road_mode == "fed" and road is not None:
            raise ValidationError("VehicleGSBM: road is given with road_mode='fed'; the road columns are inputs then.")
        #: Where the GSBM came from, for messages (None: given as an object).
        self.source: str | None = None if isinstance(source, GSBM) else str(source)
        if isinstance(source, GSBM):
            self.gsbm = source
        else:
            p = Path(source)
            if p.is_dir():
                f = p / "models" / GSBM_FILE
                if not f.is_file():
                    log.warning("VehicleGSBM: study %r has no models/%s; assembling it there from the fitted maps.",
                                str(p), GSBM_FILE)
                    try:
                        f = assemble_vehicle(p)
                    except NotWritableError as exc:
                        raise NotWritableError(f"VehicleGSBM: study {str(p)!r} has no assembled GSBM (models/{GSBM_FILE}) "
                                               f"and cannot get one there: {exc}") from exc
                p = f
            self.gsbm = load_gsbm(p)
        g = self.gsbm
        if tuple(g.input_names) != _EXTERNAL or "longitudinal_velocity" not in g.output_names:
            raise ValidationError(f"VehicleGSBM: the GSBM takes {list(g.input_names)} and gives {list(g.output_names)}; "
                                  f"expected inputs {list(_EXTERNAL)} and longitudinal_velocity among the outputs.")
        self.road_mode = road_mode
        self.wheelbase = default_wheelbase()
        self.road = road if road is not None else RoadProfile.flat()
        self.dt = float(g.dt)
        self.input_names = DRIVER_COLUMNS + (ROAD_COLUMNS if road_mode == "fed" else ())
        extra = tuple(c for c in ("x", "y", "heading") if c not in g.output_names)
        self.output_names = tuple(g.output_names) + extra + ("travelled_distance",)
        self.initial_speed = float(initial_speed)
        self._vx = g.output_names.index("longitudinal_velocity")
        self._vy = g.output_names.index("lateral_velocity") if "lateral_velocity" in g.output_names else -1
        self._r = g.output_names.index("yaw_rate") if "yaw_rate" in g.output_names else -1
        # road lookup, cascade, pose (x, y, heading from the velocities) and distance: one compiled call
        self._vs = VehicleStep(g._c, self._tables, fed=road_mode == "fed", idx=(self._vx, self._vy, self._r),
                               pose=bool(extra), dt=self.dt, n_out=len(self.output_names), n_road=len(ROAD_COLUMNS))
        self._pose, self._s = self._vs.pose, self._vs.s
        self._in_shape = (len(self.input_names),)
        self._u = np.zeros(len(_EXTERNAL))
        self._road = np.zeros(len(ROAD_COLUMNS))
        self._initials: dict[tuple[float, bytes], dict[str, float]] = {}
        self.reset()

    @property
    def road(self) -> RoadProfile:
        """The road of ``road_mode="coupled"``; assigning one takes effect at the next step."""
        return self._road_profile

    @road.setter
    def road(self, road: RoadProfile) -> None:
        if not isinstance(road, RoadProfile):
            raise ValidationError(f"VehicleGSBM.road: got a {type(road).__name__}, expected a RoadProfile.")
        self._road_profile = road
        self._tables = RoadEnvironment(road, wheelbase=self.wheelbase).params
        if hasattr(self, "_vs"):
            self._vs.tables = self._tables   # what the compiled step looks the road up in

    @property
    def compiled_step(self) -> VehicleStep:
        """The compiled step (road, cascade, pose): ``cached`` and ``cache_use()``, as :attr:`surrosim.gsbm.GSBM.compiled_step`."""
        return self._vs

    @property
    def t(self) -> float:
        """Time (s) of the next step."""
        return float(self._vs.t[0])

    @t.setter
    def t(self, value: float) -> None:
        self._vs.t[0] = float(value)

    @property
    def distance(self) -> float:
        """Distance travelled since ``reset`` (m), the integral of the GSBM's longitudinal velocity."""
        return float(self._s[0])

    # ----------------------------------------------------------------- protocol
    def _vector(self, who: str, u: Any) -> np.ndarray:
        a = np.asarray(u, dtype=np.float64)
        if a.size != len(self.input_names) or a.ndim > 2:
            raise ValidationError(f"{who}: u has shape {a.shape}, expected ({len(self.input_names)},) with columns "
                                  f"{list(self.input_names)}.")
        return a.reshape(-1)

    def _external(self, u: np.ndarray) -> np.ndarray:
        nd = len(DRIVER_COLUMNS)
        self._u[:nd] = u[:nd]
        if self.road_mode == "fed":
            self._u[nd:] = u[nd:]
        else:
            _road_kernel(self._tables, 0, self.t, self._s, self._road)
            self._u[nd:] = self._road
        return self._u

    def reference_initial(self, u0: Any = None, initial_speed: float | None = None) -> dict[str, float]:
        """Stage outputs at t0 taken from the reference vehicle cruising at ``initial_speed`` (m/s).

        The reference is reset (``VehicleModel.reset(initial_speed=v)``) and stepped once with
        ``u0`` (zeros if None; the road at ``s = 0`` in coupled mode); its signals and states
        (``state.<subsystem>.<state>``) at t0 give every column the stages feed back. The
        reference's step is deterministic, so its result is kept per speed and inputs (the
        last few): a reset with the same start costs no reference step.
        """
        v = self.initial_speed if initial_speed is None else float(initial_speed)
        u = np.zeros(len(self.input_names)) if u0 is None else self._vector("VehicleGSBM.reset", u0)
        self._s[0] = 0.0
        full = self._external(u).copy()
        key = (v, full.tobytes())
        if key not in self._initials:
            ref = VehicleModel(False, system=_reference_system(), initial_speed=v)
            order = [list(_EXTERNAL).index(c) for c in ref.input_names]
            frame = ref.simulate(full[order][None, :]).to_frame(states=True)
            if len(self._initials) >= 8:
                self._initials.pop(next(iter(self._initials)))
            self._initials[key] = gsbm_initial(self.gsbm, frame.iloc[0])
        return dict(self._initials[key])

    def reset(self, u0: Any = None, *, initial_speed: float | None = None) -> None:
        """Back to ``t = 0`` cruising at ``initial_speed`` (m/s; default the constructor's), distance 0.

        Parameters
        ----------
        u0 : array-like of shape (n_in,) or None, default=None
            Inputs at t0 (the first step's); the stages' outputs at t0 are the reference's for them.
        initial_speed : float or None, default=None
        """
        initial = self.reference_initial(u0, initial_speed)
        self.t = 0.0
        self._s[0] = 0.0
        self._pose[:] = 0.0
        self.gsbm.reset(initial=initial)

    def step(self, u: Any) -> np.ndarray:
        """Inputs at ``t`` -> outputs ``(1, n_out)`` at ``t``; advance by ``dt``.

        Pose (``x``, ``y``, ``heading``) and ``travelled_distance`` are the integrals of the
        GSBM's velocities up to the previous step (the road is looked up at that distance).
        """
        if type(u) is not np.ndarray or u.dtype != np.float64 or u.shape != self._in_shape:
            u = np.ascontiguousarray(self._vector("VehicleGSBM.step", u))
        return self._vs(u)

    #: ``paced`` runs the whole real-time loop compiled (:func:`surrosim.realtime.run_realtime`).
    pace_compiled = True

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, keep: bool,
              P: np.ndarray) -> int:
        """Steps ``k0``.. of ``U`` paced to the wall clock in one compiled call, as :meth:`surrosim.gsbm.GSBM.paced`."""
        check_paced("VehicleGSBM.paced", len(self.input_names), len(self.output_names), U, Y, Z, RT, k0, k1, keep, P)
        return self._vs.paced(U, Y, Z, RT, k0, k1, bool(keep), P)

    def get_state(self) -> VehicleGSBMState:
        """A copy of the cascade's state, the travelled distance and the time."""
        return VehicleGSBMState(self.gsbm.get_state(), float(self._s[0]), float(self.t),
                                tuple(float(v) for v in self._pose))

    def set_state(self, state: VehicleGSBMState) -> None:
        """Continue exactly from a state taken by :meth:`get_state`."""
        if not isinstance(state, VehicleGSBMState):
            raise ValidationError(f"VehicleGSBM.set_state: state is a {type(state).__name__}, expected a VehicleGSBMState.")
        self.gsbm.set_state(state.gsbm)
        self._s[0] = state.distance
        self.t = state.t
        if state.pose:
            self._pose[:] = state.pose

    def simulate(self, inputs: Any) -> np.ndarray:
        """Free run from ``reset(inputs[0])``: outputs ``(T, n_out)`` for inputs ``(T, n_in)``."""
        U = np.asarray(inputs, dtype=np.float64)
        if U.ndim != 2 or U.shape[1] != len(self.input_names) or U.shape[0] < 1:
            raise ValidationError(f"VehicleGSBM.simulate: inputs have shape {U.shape}, expected (T, "
                                  f"{len(self.input_names)}) with columns {list(self.input_names)}.")
        self.reset(U[0])
        Y = np.empty((U.shape[0], len(self.output_names)))
        self._vs.run(np.ascontiguousarray(U), Y)
        return Y


# ---------------------------------------------------------------------------- scenarios
def _scenario(scenario: Scenario | str) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else get_scenario(scenario, system=_reference_system())


def simulate_gsbm(source: Any, scenario: Scenario | str, *, road_mode: str = "coupled",
                  road_inputs: np.ndarray | None = None, check_finite: bool = True) -> Any:
    """Run the GSBM over a scenario; a DataFrame with ``time`` and the output columns.

    Parameters
    ----------
    source : path-like, GSBM or VehicleGSBM
        As :class:`VehicleGSBM` (a study folder, a GSBM file or a GSBM), or a built model.
    scenario : Scenario or str
        A scenario, a bundled scenario's name or a scenario file.
    road_mode : {"coupled", "fed"}, default="coupled"
        ``"fed"`` needs ``road_inputs``.
    road_inputs : ndarray of shape (T, 6) or None, default=None
        Road columns (:data:`ROAD_COLUMNS`) at the GSBM's steps, e.g. from the reference record.
    check_finite : bool, default=True
        Refuse a run whose outputs go non-finite (False: return them, e.g. to score a
        diverging candidate).

    Raises
    ------
    DivergenceError
        If ``check_finite`` and an output is NaN or infinite: names the model, the scenario,
        the first column and time.
    """
    import pandas as pd

    sc = _scenario(scenario)
    if isinstance(source, VehicleGSBM):
        if source.road_mode != road_mode:
            raise ValidationError(f"simulate_gsbm: the model runs road_mode={source.road_mode!r}, asked {road_mode!r}.")
        m = source
        if road_mode == "coupled":
            m.road = sc.road
        m.initial_speed = float(sc.initial_speed)
    else:
        m = VehicleGSBM(source, road=sc.road if road_mode == "coupled" else None, road_mode=road_mode,
                        initial_speed=sc.initial_speed)
    U = sc.driver_inputs(m.dt)
    if road_mode == "fed":
        R = None if road_inputs is None else np.asarray(road_inputs, dtype=np.float64)
        if R is None or R.shape != (U.shape[0], len(ROAD_COLUMNS)):
            raise ValidationError(f"simulate_gsbm: road_mode='fed' needs road_inputs of shape ({U.shape[0]}, "
                                  f"{len(ROAD_COLUMNS)}) (columns {list(ROAD_COLUMNS)}), got "
                                  f"{None if R is None else R.shape}.")
        U = np.hstack([U, R])
    Y = m.simulate(U)
    bad = np.argwhere(~np.isfinite(Y)) if check_finite else ()
    if len(bad):
        k, j = (int(i) for i in bad[0])
        model = f"the GSBM of {m.source!r}" if m.source is not None else "the GSBM"
        raise DivergenceError(f"simulate_gsbm: {model} went non-finite on scenario {sc.name!r}: "
                              f"{m.output_names[j]!r} = {float(Y[k, j])!r} at t = {k * m.dt:g} s (step {k} of {len(Y)}); "
                              "the model diverged or its file was edited.")
    df = pd.DataFrame({"time": np.arange(U.shape[0]) * m.dt, **{c: Y[:, j] for j, c in enumerate(m.output_names)}})
    df.attrs["outside_envelope"] = run_excursions(m, U, Y)
    return df


def run_excursions(model: VehicleGSBM, inputs: np.ndarray, outputs: np.ndarray) -> list[Excursion]:
    """Every external input of a finished run outside its training range (:meth:`Envelope.excursions`).

    The envelope boxes all of the GSBM's external inputs, the road's too (friction among them,
    which no map reads): coupled, the road each step met is looked up at the GSBM's own
    ``travelled_distance`` as the step did; fed, it is the fed columns.  A GSBM without an
    envelope reports nothing.
    """
    env = model.gsbm.envelope
    if env is None:
        return []
    driver = inputs[:, :len(DRIVER_COLUMNS)]
    if model.road_mode == "fed":
        road = inputs[:, len(DRIVER_COLUMNS):]
    else:
        road = model.road.lookup(outputs[:, model.output_names.index("travelled_distance")], model.wheelbase)
    return env.excursions(np.hstack([driver, road]))


def _hold_last(y: np.ndarray) -> np.ndarray:
    return np.broadcast_to(y[:1], y.shape)


def compare_to_reference(source: Any, scenario_names: Sequence[str], *,
                         outputs: Sequence[str] = PAPER_OUTPUTS) -> dict[str, Any]:
    """|PRE| of the GSBM's free run against the reference, per scenario and road mode.

    Parameters
    ----------
    source : path-like or GSBM
        As :class:`VehicleGSBM`.
    scenario_names : sequence of str
        Bundled scenario names or scenario files.
    outputs : sequence of str, default=PAPER_OUTPUTS
        Columns compared (every one must be a GSBM output).

    Returns
    -------
    dict
        ``{scenario: {"coupled": [PreSummary dict per output], "fed": [...], "hold": [...],
        "dt": s, "steps": T}}``: mean/max |PRE| and acceptance (paper: max <= 20 %, mean
        <= 10 %) with ``pre_summary``'s floors, on the GSBM's time grid (the 1 ms reference
        sampled at every GSBM step).  ``"hold"`` is the baseline that holds every output at its
        t0 value.  In ``"fed"`` mode the road columns come from the reference record.
    """
    models = {mode: VehicleGSBM(source, road_mode=mode) for mode in ROAD_MODES}
    bad = [c for c in outputs if c not in models["fed"].output_names]
    if bad:
        raise ValidationError(f"compare_to_reference: outputs {bad} are not produced by the GSBM "
                              f"(it gives {list(models['fed'].output_names)}).")
    ref_sys = _reference_system()
    result: dict[str, Any] = {}
    for name in scenario_names:
        sc = _scenario(name)
        ref = simulate_scenario(sc, system=ref_sys, columns=tuple(outputs) + ROAD_COLUMNS)
        dt_ref = float(ref["time"].iloc[1] - ref["time"].iloc[0])
        k = int(round(models["fed"].dt / dt_ref))
        coarse = ref.iloc[::k].reset_index(drop=True)
        entry: dict[str, Any] = {"dt": models["fed"].dt}
        for mode, m in models.items():
            T = sc.driver_inputs(m.dt).shape[0]
            road = coarse[list(ROAD_COLUMNS)].to_numpy()[:T] if mode == "fed" else None
            if road is not None and road.shape[0] < T:
                road = np.vstack([road, np.repeat(road[-1:], T - road.shape[0], axis=0)])
            df = simulate_gsbm(m, sc, road_mode=mode, road_inputs=road)
            n = min(len(df), len(coarse))
            y = coarse[list(outputs)].to_numpy()[:n]
            entry[mode] = [p.to_dict() for p in pre_summary(y, df[list(outputs)].to_numpy()[:n], outputs)]
            entry["steps"] = n
        entry["hold"] = [p.to_dict() for p in pre_summary(y, _hold_last(y), outputs)]
        result[str(name)] = entry
    return result


def format_comparison(result: dict[str, Any]) -> str:
    """The table of :func:`compare_to_reference`: one line per scenario, mode and output."""
    lines = [f"{'scenario':<16} {'mode':<8} {'output':<22} {'mean|PRE|%':>11} {'max|PRE|%':>10}  ok"]
    for name, entry in result.items():
        for mode in (*ROAD_MODES, "hold"):
            for p in entry[mode]:
                lines.append(f"{name:<16} {mode:<8} {p['output']:<22} {p['mean_abs_pre']:>11.3g} "
                             f"{p['max_abs_pre']:>10.3g}  {'yes' if p['accepted'] else 'no'}")
    return "\n".join(lines)
