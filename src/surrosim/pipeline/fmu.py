"""The vehicle GSBM as an FMI 2.0 co-simulation FMU, and running an FMU with FMPy step by step.

:func:`export_vehicle_fmu` exports a study's ``models/gsbm.npz`` (fed road: the driver columns
then the road columns are FMU inputs) with the stage outputs at t0 of the reference vehicle
cruising at the given speeds, selected by the FMU parameter ``initial_speed``, so that the FMU
starts exactly as ``VehicleGSBM(..., road_mode="fed", initial_speed=v).simulate(U)``.
:func:`simulate_fmu` (from :mod:`surrosim.realtime.fmu`) runs an FMU with FMPy: one ``doStep``
per input row, the row held over the step (docs/fmu.md).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path

from ..errors import ValidationError
from ..gsbm import GSBM
from ..realtime.fmu import FMUVariableInfo, InitialTable, export_fmu, simulate_fmu
from ..vehicle.road import ROAD_COLUMNS, RoadProfile
from ..vehicle.scenario import DRIVER_COLUMNS
from .assemble import GSBM_FILE, VehicleGSBM, _reference_system

__all__ = ["export_vehicle_fmu", "vehicle_fmu_variables", "simulate_fmu", "VEHICLE_FMU_NAME", "INITIAL_SPEED"]

log = logging.getLogger(__name__)

#: Model name (and modelIdentifier) of the vehicle FMU.
VEHICLE_FMU_NAME = "surrosim_vehicle"
#: The FMU parameter that selects the stored initial state (m/s).
INITIAL_SPEED = "initial_speed"


def vehicle_fmu_variables(gsbm: GSBM) -> dict[str, FMUVariableInfo]:
    """The reference vehicle's ports as the fed-road FMU's variables: unit, range, ``doc``.

    Inputs start at zero driver inputs on a flat, dry road (``RoadProfile.flat()``: friction 1),
    the conditions of the stored t0 states; outputs are the GSBM's columns that are ports of the
    reference (every one for the bundled vehicle).
    """
    system = _reference_system()
    ins = {c: p for p in system.external_inputs for c in p.columns}
    outs = {c: p for sub in system.subsystems for p in sub.outputs for c in p.columns}
    rest = dict(zip(DRIVER_COLUMNS + ROAD_COLUMNS,
                    [0.0] * len(DRIVER_COLUMNS) + RoadProfile.flat().lookup(0.0)[0].tolist(), strict=True))
    out = {c: FMUVariableInfo.from_port(ins[c], c, start=rest[c]) for c in gsbm.input_names if c in ins}
    out.update({c: FMUVariableInfo.from_port(outs[c], c) for c in gsbm.output_names if c in outs})
    return out


def export_vehicle_fmu(study_dir: str | Path, out_fmu: str | Path, *, initial_speed: float = 0.0,
                       initial_speeds: Sequence[float] = ()) -> Path:
    """Export a vehicle study's GSBM as an FMI 2.0 co-simulation FMU; return its path.

    Parameters
    ----------
    study_dir : path-like
        A study folder (its ``models/gsbm.npz``, assembled first if absent) or a vehicle GSBM file.
    out_fmu : path-like
        Target ``.fmu`` (written atomically).
    initial_speed : float, default=0.0
        Default of the FMU parameter ``initial_speed`` (m/s).
    initial_speeds : sequence of float, default=()
        Further speeds (m/s) the FMU can start from; the FMU accepts exactly
        ``{initial_speed, *initial_speeds}`` (each stores the reference's stage outputs at t0).

    Returns
    -------
    Path

    Notes
    -----
    The stage outputs at t0 are ``VehicleGSBM.reference_initial(None, v)``: the reference
    vehicle reset to cruise at ``v`` on a flat road with zero driver inputs.  They come from
    the reference's states at t0, which the t0 inputs do not change, so the FMU equals
    ``VehicleGSBM(road_mode="fed", initial_speed=v).simulate(U)`` for any ``U`` (tested).
    The variables carry the reference's units, ranges and descriptions
    (:func:`vehicle_fmu_variables`); inputs start at zero driver inputs on a flat, dry road.
    """
    who = "export_vehicle_fmu"
    speeds = sorted({float(initial_speed), *map(float, initial_speeds)})
    bad = [v for v in speeds if not math.isfinite(v) or v < 0.0]
    if bad:
        raise ValidationError(f"{who}: initial speeds {bad} m/s, expected finite values >= 0.")
    src = Path(study_dir)
    model = VehicleGSBM(src, road_mode="fed", initial_speed=float(initial_speed))
    gsbm_file = src / "models" / GSBM_FILE if src.is_dir() else src
    rows = {v: model.reference_initial(None, v) for v in speeds}
    table = InitialTable(INITIAL_SPEED, rows, start=float(initial_speed), unit="m/s",
                         description=f"speed the vehicle cruises at t0, one of {speeds} m/s")
    out = export_fmu(gsbm_file, out_fmu, model_name=VEHICLE_FMU_NAME, initial_table=table,
                     variables=vehicle_fmu_variables(model.gsbm))
    log.info("%s: %s -> %s (initial speeds %s m/s)", who, gsbm_file, out, speeds)
    return out
