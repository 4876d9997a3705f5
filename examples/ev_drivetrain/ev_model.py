"""A battery-electric vehicle drivetrain as a surrosim System: the second case study.

Written as a user of surrosim would write a model: only the public co-simulation API
(:mod:`surrosim.system`) and the public exception types (:mod:`surrosim.errors`) are used.

Four subsystems (instance names), wired by port name:

``battery``
    96s lithium-ion pack: Thevenin model (open-circuit voltage against SOC, ``R0`` against
    temperature, one RC pair) and a lumped thermal model.
``motor_drive``
    Inverter and PMSM with the pedal map, regenerative/friction brake blending, the
    max-torque / max-power (field-weakening) envelope, the battery current limits and a
    first-order torque response; DC current from a bilinear efficiency map.
``driveline``
    Rotor inertia on a compliant shaft into a single-ratio reduction gear, integrated by
    fixed RK4 sub-steps whose size is set by the shaft's natural frequency.
``vehicle``
    Longitudinal dynamics: aero drag, rolling resistance, grade, friction brakes, and a
    standstill clamp (the speed never goes negative).

``battery_voltage`` depends directly on ``dc_current`` and ``dc_current`` directly on
``battery_voltage``: the algebraic loop {battery, motor_drive} is solved by the System's
fixed point at every step. See ``README.md`` in this folder.
"""

from __future__ import annotations

import difflib
import json
import math
import os
from typing import Any, NamedTuple

import numba
import numpy as np

from surrosim.errors import ValidationError
from surrosim.system import FixedPoint, Port, State, Subsystem, System

__all__ = ["BatteryParams", "BatteryKernel", "battery_kernel", "MotorDriveParams", "DrivelineParams", "VehicleParams",
           "Battery", "MotorDrive", "Driveline", "Vehicle", "SCHEDULE", "SOLVER",
           "default_parameters", "load_parameters", "make_system", "default_efficiency_map",
           "read_scenario", "scenario_inputs", "INPUT_NAMES"]

#: External inputs in the column order of :func:`scenario_inputs`.
INPUT_NAMES = ("accelerator", "brake", "grade")


# ----------------------------------------------------------------------------- tables
@numba.njit(cache=True)
def _segment(grid, x):
    """Index ``i`` and weight ``w`` with ``x ~ (1 - w) grid[i] + w grid[i + 1]``, clamped to the grid."""
    n = grid.shape[0]
    if x <= grid[0]:
        return 0, 0.0
    if x >= grid[n - 1]:
        return n - 2, 1.0
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if grid[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo, (x - grid[lo]) / (grid[lo + 1] - grid[lo])


@numba.njit(cache=True)
def interp1(grid, values, x):
    """Piecewise-linear ``values(grid)`` at ``x``, held at the end values outside the grid."""
    i, w = _segment(grid, x)
    return values[i] + w * (values[i + 1] - values[i])


@numba.njit(cache=True)
def interp2(gx, gy, table, x, y):
    """Bilinear ``table`` at ``(x, y)``, clamped to the grid; ``table[i * len(gy) + j]`` is at ``(gx[i], gy[j])``."""
    i, wx = _segment(gx, x)
    j, wy = _segment(gy, y)
    ny = gy.shape[0]
    a = table[i * ny + j]
    b = table[i * ny + j + 1]
    c = table[(i + 1) * ny + j]
    d = table[(i + 1) * ny + j + 1]
    return (1.0 - wx) * ((1.0 - wy) * a + wy * b) + wx * ((1.0 - wy) * c + wy * d)


# ---------------------------------------------------------------------------- battery
class BatteryParams(NamedTuple):
    """Battery pack (section ``battery`` of a parameter file). SI units, temperatures in K.

    The pack is ``n_series`` cells (each a group of parallel cells) in series, resolved into
    ``n_blocks`` equal blocks of ``n_series / n_blocks`` cells, each block with its own SOC,
    RC voltage and temperature. Pack-level values below are shared equally by the blocks;
    each block's capacity and resistances are scaled by a factor of a seeded manufacturing
    spread (mean 1 over the blocks, so the pack totals are the values given).

    Attributes
    ----------
    n_series : float
        Cells in series (a whole number).
    n_blocks : float
        Blocks the pack is resolved into (a whole number dividing ``n_series``; 1 is a
        lumped pack, ``n_series`` resolves every series cell).
    capacity : float
        Capacity of the series string (A*h).
    soc_grid : ndarray of shape (n,)
        SOC grid of the open-circuit voltage table, strictly increasing in [0, 1].
    cell_ocv : ndarray of shape (n,)
        Open-circuit voltage of one cell at ``soc_grid`` (V), non-decreasing.
    temperature_grid : ndarray of shape (m,)
        Temperature grid of the ohmic resistance table (K), strictly increasing.
    r0 : ndarray of shape (m,)
        Pack ohmic resistance at ``temperature_grid`` (ohm).
    r1, c1 : float
        The pack's RC pair: polarisation resistance (ohm) and capacitance (F).
    heat_capacity : float
        Heat capacity of all cells (J/K).
    heat_transfer : float
        Conductance from all cells to the coolant plate at ambient temperature (W/K).
    block_conductance : float
        Conductance between neighbouring blocks (W/K).
    ambient_temperature : float
        Ambient and coolant temperature (K).
    capacity_spread, resistance_spread : float
        Relative standard deviation of the block capacities and resistances (1, in [0, 0.2]).
    spread_seed : float
        Seed of the spread (a whole number >= 0); the same seed gives the same pack.
    initial_soc : float
        SOC of every block after reset (1).
    initial_temperature : float
        Temperature of every block after reset (K).
    """

    n_series: float = 96.0
    n_blocks: float = 96.0
    capacity: float = 150.0
    soc_grid: np.ndarray = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    cell_ocv: np.ndarray = np.array([3.00, 3.35, 3.45, 3.55, 3.62, 3.67, 3.72, 3.79, 3.87, 3.96, 4.06, 4.18])
    temperature_grid: np.ndarray = np.array([253.15, 263.15, 273.15, 283.15, 298.15, 313.15, 333.15])
    r0: np.ndarray = np.array([0.300, 0.200, 0.145, 0.110, 0.080, 0.068, 0.060])
    r1: float = 0.035
    c1: float = 900.0
    heat_capacity: float = 3.0e5
    heat_transfer: float = 60.0
    block_conductance: float = 2.0
    ambient_temperature: float = 298.15
    capacity_spread: float = 0.01
    resistance_spread: float = 0.04
    spread_seed: float = 0.0
    initial_soc: float = 0.8
    initial_temperature: float = 298.15


class BatteryKernel(NamedTuple):
    """What the battery kernels use, per block (built by :meth:`Battery.kernel_params`)."""

    cells: float                 # cells per block
    charge: np.ndarray           # block capacity (A*s), shape (n_blocks,)
    r0_scale: np.ndarray         # block ohmic resistance over the pack table, shape (n_blocks,)
    r1: np.ndarray               # block polarisation resistance (ohm)
    decay_rate: np.ndarray       # 1 / (R1 C1) of each block (1/s)
    soc_grid: np.ndarray
    cell_ocv: np.ndarray
    temperature_grid: np.ndarray
    r0: np.ndarray               # pack table (ohm)
    heat_capacity: float         # per block (J/K)
    heat_transfer: float         # per block, to the coolant (W/K)
    block_conductance: float     # between neighbours (W/K)
    ambient_temperature: float


def battery_kernel(p: BatteryParams) -> BatteryKernel:
    """Per-block quantities of a pack: equal shares of the pack values times the seeded spread."""
    nb = int(p.n_blocks)
    rng = np.random.default_rng(int(p.spread_seed))
    z = rng.standard_normal((2, nb))
    if nb == 1:
        f_cap = f_res = np.ones(1)
    else:
        f_cap = 1.0 + p.capacity_spread * z[0]
        f_res = 1.0 + p.resistance_spread * z[1]
        f_cap, f_res = f_cap / f_cap.mean(), f_res / f_res.mean()
    r1 = p.r1 / nb * f_res
    c1 = p.c1 * nb
    return BatteryKernel(
        cells=p.n_series / nb, charge=np.ascontiguousarray(3600.0 * p.capacity * f_cap),
        r0_scale=np.ascontiguousarray(f_res / nb), r1=np.ascontiguousarray(r1),
        decay_rate=np.ascontiguousarray(1.0 / (r1 * c1)),
        soc_grid=np.ascontiguousarray(p.soc_grid, dtype=np.float64),
        cell_ocv=np.ascontiguousarray(p.cell_ocv, dtype=np.float64),
        temperature_grid=np.ascontiguousarray(p.temperature_grid, dtype=np.float64),
        r0=np.ascontiguousarray(p.r0, dtype=np.float64),
        heat_capacity=p.heat_capacity / nb, heat_transfer=p.heat_transfer / nb,
        block_conductance=p.block_conductance, ambient_temperature=p.ambient_temperature)


_BATTERY_IN = (Port("dc_current", unit="A", range=(-250.0, 500.0),
                    doc="I, pack current, positive = discharge"),)
_BATTERY_OUT = (Port("battery_voltage", unit="V", range=(250.0, 450.0),
                     doc="V_t = sum of block (OCV - v_rc - R0(T) I), terminal voltage"),
                Port("battery_soc", unit="1", range=(0.0, 1.0), doc="pack SOC: charge left over capacity"),
                Port("battery_temperature", unit="K", range=(263.15, 333.15), doc="hottest block temperature"))
_BI_CURRENT = 0
_BY_VOLTAGE, _BY_SOC, _BY_TEMPERATURE = 0, 1, 2


@numba.njit(cache=True)
def _battery_output(p, i, t, dt, u, x, y):
    current = u[_BI_CURRENT]
    nb = p.charge.shape[0]
    volts = 0.0
    charge = 0.0
    total = 0.0
    hottest = x[2 * nb]
    for b in range(nb):
        soc = x[b]
        temp = x[2 * nb + b]
        r0 = p.r0_scale[b] * interp1(p.temperature_grid, p.r0, temp)
        volts += p.cells * interp1(p.soc_grid, p.cell_ocv, soc) - x[nb + b] - r0 * current
        charge += soc * p.charge[b]
        total += p.charge[b]
        hottest = max(hottest, temp)
    y[_BY_VOLTAGE] = volts
    y[_BY_SOC] = charge / total
    y[_BY_TEMPERATURE] = hottest


@numba.njit(cache=True)
def _battery_update(p, i, t, dt, u, x, y, xn):
    current = u[_BI_CURRENT]
    nb = p.charge.shape[0]
    ga = p.heat_transfer / p.heat_capacity
    gn = p.block_conductance / p.heat_capacity
    for b in range(nb):
        soc = x[b]
        vrc = x[nb + b]
        temp = x[2 * nb + b]
        # coulomb counting, SOC held within [0, 1]
        xn[b] = min(max(soc - dt * current / p.charge[b], 0.0), 1.0)
        # RC pair: exact for a current held over the step
        a = math.exp(-dt * p.decay_rate[b])
        vrc_n = vrc * a + p.r1[b] * current * (1.0 - a)
        xn[nb + b] = vrc_n
        # heat: ohmic and RC losses; coolant and neighbours implicit in this block's own
        # temperature (neighbours from the start of the step), stable at any step
        r0 = p.r0_scale[b] * interp1(p.temperature_grid, p.r0, temp)
        vm = 0.5 * (vrc + vrc_n)
        heat = (r0 * current * current + vm * vm / p.r1[b]) / p.heat_capacity
        rhs = temp + dt * (heat + ga * p.ambient_temperature)
        diag = 1.0 + dt * ga
        if b > 0:
            rhs += dt * gn * x[2 * nb + b - 1]
            diag += dt * gn
        if b < nb - 1:
            rhs += dt * gn * x[2 * nb + b + 1]
            diag += dt * gn
        xn[2 * nb + b] = rhs / diag


class Battery(Subsystem):
    """Lithium-ion pack of series cell blocks: Thevenin cells with a thermal node each.

    Parameters
    ----------
    params : BatteryParams or None, default=None
    name : str or None, default=None

    Notes
    -----
    Block ``b`` of ``n_c = n_series / n_blocks`` cells: ``V_b = n_c OCV(soc_b) - v_rc,b -
    R0_b(T_b) I``; ``soc_b' = -I / Q_b``; ``v_rc,b' = -v_rc,b / (R1_b C1_b) + I / C1_b``
    (exact over the step, the current held); ``C_b T_b' = R0_b I^2 + v_rc,b^2 / R1_b -
    G_a (T_b - T_amb) - G_n (2 T_b - T_b-1 - T_b+1)`` (implicit in ``T_b``). The terminal
    voltage is the sum over the blocks and depends directly on the current; the pack SOC
    (charge left over capacity) and the hottest block's temperature are read from the state.
    States ``soc``, ``v_rc`` and ``temperature`` have one element per block.
    """

    inputs = _BATTERY_IN
    outputs = _BATTERY_OUT
    feedthrough = {"battery_voltage": ("dc_current",), "battery_soc": (), "battery_temperature": ()}
    Params = BatteryParams
    output_kernel = staticmethod(_battery_output)
    update_kernel = staticmethod(_battery_update)

    def __init__(self, params: BatteryParams | None = None, *, name: str | None = None):
        nb = int((params or BatteryParams()).n_blocks)
        self.states = (State("soc", unit="1", size=nb, initial=0.8, doc="state of charge of each block"),
                       State("v_rc", unit="V", size=nb, doc="voltage across each block's RC pair"),
                       State("temperature", unit="K", size=nb, initial=298.15, doc="temperature of each block"))
        super().__init__(params, name=name)

    def kernel_params(self) -> BatteryKernel:
        """Per-block quantities (:func:`battery_kernel`)."""
        return battery_kernel(self.params)

    def initial_state(self, n: int = 1) -> np.ndarray:
        """Every block at the initial SOC and temperature, RC pairs relaxed."""
        p = self.params
        nb = int(p.n_blocks)
        x0 = np.concatenate([np.full(nb, p.initial_soc), np.zeros(nb), np.full(nb, p.initial_temperature)])
        return np.tile(x0, (n, 1))


# ------------------------------------------------------------------------ motor drive
def default_efficiency_map(speed: np.ndarray, torque: np.ndarray, *, copper: float = 0.039,
                           iron: float = 0.0411, windage: float = 4.13e-4, inverter_fixed: float = 200.0,
                           inverter_proportional: float = 0.02, floor: float = 0.3) -> np.ndarray:
    """Drive (motor + inverter) efficiency on a speed x torque grid from a loss model.

    Parameters
    ----------
    speed : ndarray of shape (n_s,)
        Rotor speeds, >= 0 (rad/s).
    torque : ndarray of shape (n_t,)
        Torque magnitudes, >= 0 (N*m).
    copper, iron, windage : float
        Loss coefficients: ``P_loss = copper T^2 + iron w^1.5 + windage w^2 + P_inv``
        (W/(N*m)^2, W/(rad/s)^1.5, W/(rad/s)^2).
    inverter_fixed, inverter_proportional : float
        Inverter loss ``P_inv = inverter_fixed + inverter_proportional |T w|`` (W, 1).
    floor : float
        Lowest efficiency returned (at and near zero speed or torque) (1).

    Returns
    -------
    ndarray of shape (n_s, n_t)
        ``eta = P_m / (P_m + P_loss)``, at least ``floor``.
    """
    w, tq = np.meshgrid(np.asarray(speed, dtype=float), np.asarray(torque, dtype=float), indexing="ij")
    pm = w * tq
    loss = copper * tq ** 2 + iron * w ** 1.5 + windage * w ** 2 + inverter_fixed + inverter_proportional * pm
    return np.maximum(pm / (pm + loss), floor)


_EFF_SPEED = np.array([0.0, 50.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0, 900.0, 1000.0, 1100.0])
_EFF_TORQUE = np.array([0.0, 10.0, 20.0, 40.0, 80.0, 120.0, 160.0, 200.0, 240.0, 280.0, 320.0])


class MotorDriveParams(NamedTuple):
    """Inverter, PMSM and pedal map (section ``motor_drive`` of a parameter file). SI units.

    Attributes
    ----------
    max_torque : float
        Peak torque below base speed (N*m).
    max_power : float
        Peak mechanical power above base speed, ``max_power / max_torque`` (W).
    max_speed : float
        Rotor speed where drive torque reaches zero (rad/s).
    overspeed_band : float
        Drive torque fades linearly to zero over this band below ``max_speed`` (rad/s).
    regen_max_torque, regen_max_power : float
        Regenerative torque (N*m) and power (W) limits.
    regen_full_speed, regen_zero_speed : float
        Regeneration is fully available above the first rotor speed and fades linearly to
        zero at the second (rad/s); the friction brakes take over.
    max_discharge_current, max_charge_current : float
        Pack current limits the torque command is held within (A, both > 0).
    torque_time_constant : float
        First-order lag of the achieved torque behind the command (s).
    brake_max_wheel_torque : float
        Total wheel brake torque demanded at full brake pedal (N*m).
    brake_override : float
        Drive demand fades to zero as the brake pedal goes from 0 to this (1).
    aux_power : float
        Auxiliary load on the pack: DC/DC, inverter standby, pumps (W).
    gear_ratio : float
        Reduction ratio, for blending regenerative with friction brake torque (1); taken
        from the driveline section by :func:`make_system`.
    eff_speed, eff_torque : ndarray
        Grids of the efficiency map: rotor speed (rad/s) and torque magnitude (N*m), from 0,
        strictly increasing.
    efficiency : ndarray of shape (len(eff_speed) * len(eff_torque),)
        Drive efficiency, row-major by speed, in (0, 1]. Motoring draws ``P_m / eta`` from
        the pack, generating returns ``P_m eta``.
    """

    max_torque: float = 320.0
    max_power: float = 110.0e3
    max_speed: float = 1100.0
    overspeed_band: float = 50.0
    regen_max_torque: float = 200.0
    regen_max_power: float = 70.0e3
    regen_full_speed: float = 60.0
    regen_zero_speed: float = 20.0
    max_discharge_current: float = 450.0
    max_charge_current: float = 200.0
    torque_time_constant: float = 0.007
    brake_max_wheel_torque: float = 5000.0
    brake_override: float = 0.05
    aux_power: float = 300.0
    gear_ratio: float = 8.2
    eff_speed: np.ndarray = _EFF_SPEED
    eff_torque: np.ndarray = _EFF_TORQUE
    efficiency: np.ndarray = default_efficiency_map(_EFF_SPEED, _EFF_TORQUE).reshape(-1)


_MOTOR_IN = (Port("accelerator", unit="1", range=(0.0, 1.0), doc="accelerator pedal, 0 released, 1 floored"),
             Port("brake", unit="1", range=(0.0, 1.0), doc="brake pedal, 0 released, 1 full"),
             Port("motor_speed", unit="rad/s", range=(-20.0, 1150.0), doc="w_m, rotor speed"),
             Port("battery_voltage", unit="V", range=(250.0, 450.0), doc="DC-link (pack terminal) voltage"))
_MOTOR_OUT = (Port("motor_torque", unit="N*m", range=(-220.0, 330.0), doc="T_e, achieved air-gap torque"),
              Port("dc_current", unit="A", range=(-250.0, 500.0), doc="I = P_elec / V, positive = discharge"),
              Port("friction_brake_torque", unit="N*m", range=(0.0, 5000.0),
                   doc="total friction brake torque at the wheels (magnitude)"))
_MOTOR_X = (State("torque", unit="N*m", doc="achieved torque (first-order lag state)"),)
_MI_ACCEL, _MI_BRAKE, _MI_SPEED, _MI_VOLTAGE = 0, 1, 2, 3
_MY_TORQUE, _MY_CURRENT, _MY_FRICTION = 0, 1, 2
_MX_TORQUE = 0


@numba.njit(cache=True)
def _electrical_power(p, torque, speed):
    """Power drawn from the DC link at ``torque`` and ``speed`` (W, negative when generating)."""
    pm = torque * speed
    eta = interp2(p.eff_speed, p.eff_torque, p.efficiency, abs(speed), abs(torque))
    if pm >= 0.0:
        return pm / eta + p.aux_power
    return pm * eta + p.aux_power


@numba.njit(cache=True)
def _drive_limit(p, speed):
    """Largest drive torque at ``speed``: max torque, then max power (field weakening), then overspeed fade."""
    s = abs(speed)
    lim = p.max_torque
    if s * p.max_torque > p.max_power:
        lim = p.max_power / s
    fade_start = p.max_speed - p.overspeed_band
    if speed > fade_start:
        lim *= max(0.0, (p.max_speed - speed) / p.overspeed_band)
    return lim


@numba.njit(cache=True)
def _regen_limit(p, speed):
    """Largest regenerative torque magnitude at ``speed``, faded out at low speed."""
    s = abs(speed)
    lim = p.regen_max_torque
    if s * p.regen_max_torque > p.regen_max_power:
        lim = p.regen_max_power / s
    fade = (speed - p.regen_zero_speed) / (p.regen_full_speed - p.regen_zero_speed)
    return lim * min(max(fade, 0.0), 1.0)


@numba.njit(cache=True)
def _torque_command(p, accelerator, brake, speed, voltage):
    """Torque command from the pedals within the torque, power and battery current limits."""
    acc = min(max(accelerator, 0.0), 1.0)
    brk = min(max(brake, 0.0), 1.0)
    drive = acc * _drive_limit(p, speed) * max(0.0, 1.0 - brk / p.brake_override)
    regen = min(brk * p.brake_max_wheel_torque / p.gear_ratio, _regen_limit(p, speed))
    cmd = drive - regen
    s = abs(speed)
    v = max(voltage, 1.0)
    if cmd > 0.0 and s > 0.0:
        eta = interp2(p.eff_speed, p.eff_torque, p.efficiency, s, cmd)
        lim = max(p.max_discharge_current * v - p.aux_power, 0.0) * eta / s
        cmd = min(cmd, lim)
    elif cmd < 0.0 and s > 0.0:
        eta = interp2(p.eff_speed, p.eff_torque, p.efficiency, s, -cmd)
        lim = (p.max_charge_current * v + p.aux_power) / (eta * s)
        cmd = max(cmd, -lim)
    return cmd


@numba.njit(cache=True)
def _motor_output(p, i, t, dt, u, x, y):
    torque = x[_MX_TORQUE]
    y[_MY_TORQUE] = torque
    y[_MY_CURRENT] = _electrical_power(p, torque, u[_MI_SPEED]) / max(u[_MI_VOLTAGE], 1.0)
    demand = min(max(u[_MI_BRAKE], 0.0), 1.0) * p.brake_max_wheel_torque
    y[_MY_FRICTION] = max(0.0, demand - max(0.0, -torque) * p.gear_ratio)


@numba.njit(cache=True)
def _motor_update(p, i, t, dt, u, x, y, xn):
    cmd = _torque_command(p, u[_MI_ACCEL], u[_MI_BRAKE], u[_MI_SPEED], u[_MI_VOLTAGE])
    a = math.exp(-dt / p.torque_time_constant)
    xn[_MX_TORQUE] = cmd + (x[_MX_TORQUE] - cmd) * a


class MotorDrive(Subsystem):
    """Inverter-fed PMSM: pedal map, brake blending, torque/power/current limits, torque lag.

    Notes
    -----
    Drive demand ``a T_max(w)`` with ``T_max(w) = min(T_peak, P_peak / |w|)`` (field
    weakening above base speed) faded to zero over the last ``overspeed_band`` below
    ``max_speed``; the brake pedal cancels it (brake override). The brake demand
    ``b T_brake`` at the wheels is met by regeneration up to ``min(T_regen, P_regen / |w|)``
    (faded out at low speed), the rest by the friction brakes, which make up the difference
    to the regenerative torque actually achieved. The command is held within the pack's
    discharge and charge current limits at the present DC-link voltage (the loop's solved
    value), and the achieved torque follows it with a first-order lag (exact over the step).
    ``dc_current = P_elec / V`` with ``P_elec = T w / eta`` motoring, ``T w eta``
    generating, plus the auxiliary load: it depends directly on ``battery_voltage``.
    """

    inputs = _MOTOR_IN
    outputs = _MOTOR_OUT
    states = _MOTOR_X
    feedthrough = {"motor_torque": (), "dc_current": ("motor_speed", "battery_voltage"),
                   "friction_brake_torque": ("brake",)}
    Params = MotorDriveParams
    output_kernel = staticmethod(_motor_output)
    update_kernel = staticmethod(_motor_update)


# -------------------------------------------------------------------------- driveline
class DrivelineParams(NamedTuple):
    """Rotor, compliant shaft and reduction gear (section ``driveline`` of a parameter file).

    Attributes
    ----------
    rotor_inertia : float
        Rotor with its shaft (kg*m^2).
    shaft_stiffness : float
        Torsional stiffness between the rotor and the gear input (N*m/rad).
    shaft_damping_ratio : float
        Damping ratio of the rotor-on-shaft mode (1).
    gear_ratio : float
        Single reduction ratio, rotor to wheels (1).
    gear_efficiency : float
        Mesh and differential efficiency in (0, 1] (1).
    substep_fraction : float
        ``omega_n h_max``: the RK4 sub-step is at most this fraction of the shaft mode's
        period over 2 pi (1); the sub-step count is ``ceil(dt / h_max)``.
    """

    rotor_inertia: float = 0.03
    shaft_stiffness: float = 2.5e4
    shaft_damping_ratio: float = 0.08
    gear_ratio: float = 8.2
    gear_efficiency: float = 0.97
    substep_fraction: float = 0.1


_DRIVELINE_IN = (Port("motor_torque", unit="N*m", range=(-220.0, 330.0), doc="T_e, air-gap torque"),
                 Port("wheel_speed", unit="rad/s", range=(0.0, 145.0), doc="w_w, driven wheel speed"))
_DRIVELINE_OUT = (Port("motor_speed", unit="rad/s", range=(-20.0, 1150.0), doc="w_m, rotor speed"),
                  Port("axle_torque", unit="N*m", range=(-2500.0, 3000.0),
                       doc="torque at the driven wheels from the shaft twist, through the gear"))
_DRIVELINE_X = (State("motor_speed", unit="rad/s", doc="rotor speed"),
                State("shaft_twist", unit="rad", doc="twist of the shaft, rotor minus gear input angle"),
                State("last_wheel_speed", unit="rad/s",
                      doc="wheel speed of the previous step (extrapolates the load speed over a step)"))
_DI_TORQUE, _DI_WHEEL = 0, 1
_DY_SPEED, _DY_AXLE = 0, 1
_DX_SPEED, _DX_TWIST, _DX_LAST = 0, 1, 2


@numba.njit(cache=True)
def _axle_torque(p, twist):
    """Wheel torque from the shaft torque ``k theta`` through the gear (losses on the driven side)."""
    shaft = p.shaft_stiffness * twist
    if shaft >= 0.0:
        return shaft * p.gear_ratio * p.gear_efficiency
    return shaft * p.gear_ratio / p.gear_efficiency


@numba.njit(cache=True)
def _shaft_rates(k, c, inv_j, torque, load, w, th):
    """(d motor_speed / dt, d shaft_twist / dt) with the gear input turning at ``load``."""
    return (torque - k * th - c * (w - load)) * inv_j, w - load


@numba.njit(cache=True)
def _driveline_output(p, i, t, dt, u, x, y):
    y[_DY_SPEED] = x[_DX_SPEED]
    y[_DY_AXLE] = _axle_torque(p, x[_DX_TWIST])


@numba.njit(cache=True)
def _driveline_update(p, i, t, dt, u, x, y, xn):
    k = p.shaft_stiffness
    j = p.rotor_inertia
    c = 2.0 * p.shaft_damping_ratio * math.sqrt(k * j)
    inv_j = 1.0 / j
    h_max = p.substep_fraction * math.sqrt(j / k)
    n = max(1, int(math.ceil(dt / h_max - 1e-9)))
    h = dt / n
    torque = u[_DI_TORQUE]
    # gear-input speed extrapolated linearly from the last two wheel speeds (first-order
    # hold), so that the held wheel speed does not kick the stiff mode at every macro step
    g0 = p.gear_ratio * u[_DI_WHEEL]
    slope = p.gear_ratio * (u[_DI_WHEEL] - x[_DX_LAST]) / dt
    w = x[_DX_SPEED]
    th = x[_DX_TWIST]
    for s in range(n):  # classical RK4
        l0 = g0 + slope * (s * h)
        lm = l0 + slope * (0.5 * h)
        l1 = l0 + slope * h
        k1w, k1t = _shaft_rates(k, c, inv_j, torque, l0, w, th)
        k2w, k2t = _shaft_rates(k, c, inv_j, torque, lm, w + 0.5 * h * k1w, th + 0.5 * h * k1t)
        k3w, k3t = _shaft_rates(k, c, inv_j, torque, lm, w + 0.5 * h * k2w, th + 0.5 * h * k2t)
        k4w, k4t = _shaft_rates(k, c, inv_j, torque, l1, w + h * k3w, th + h * k3t)
        w += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    xn[_DX_SPEED] = w
    xn[_DX_TWIST] = th
    xn[_DX_LAST] = u[_DI_WHEEL]


class Driveline(Subsystem):
    """Rotor inertia on a stiff, lightly damped shaft into a single-ratio gear.

    Notes
    -----
    ``J_m w_m' = T_e - k theta - c (w_m - G w_w)``, ``theta' = w_m - G w_w``, the wheel side
    prescribed by the vehicle (its inertia referred to the rotor through the gear is about 80
    times the rotor's). Mode ``omega_n = sqrt(k / J_m)`` (913 rad/s, 145 Hz, with the
    defaults), ``c = 2 zeta sqrt(k J_m)``. Classical RK4 sub-steps of at most
    ``h_max = substep_fraction / omega_n``, so the integration is stable and accurate at any
    macro step; over the step the gear-input speed is extrapolated linearly from the last two
    wheel speeds. Outputs are read from the state: ``motor_speed`` and the axle torque
    ``G eta k theta`` (driving; ``G k theta / eta`` when the wheels drive the rotor).
    """

    inputs = _DRIVELINE_IN
    outputs = _DRIVELINE_OUT
    states = _DRIVELINE_X
    feedthrough = {"motor_speed": (), "axle_torque": ()}
    Params = DrivelineParams
    output_kernel = staticmethod(_driveline_output)
    update_kernel = staticmethod(_driveline_update)

    def __init__(self, params: DrivelineParams | None = None, *, name: str | None = None,
                 initial_wheel_speed: float = 0.0):
        super().__init__(params, name=name)
        self.initial_wheel_speed = float(initial_wheel_speed)

    def initial_state(self, n: int = 1) -> np.ndarray:
        """Rotor turning with the wheels (``initial_wheel_speed``), shaft untwisted."""
        w = self.initial_wheel_speed
        return np.tile(np.array([self.params.gear_ratio * w, 0.0, w]), (n, 1))


# ---------------------------------------------------------------------------- vehicle
class VehicleParams(NamedTuple):
    """Longitudinal vehicle (section ``vehicle`` of a parameter file). SI units.

    Attributes
    ----------
    mass : float
        Vehicle with driver (kg).
    wheel_radius : float
        Rolling radius (m).
    wheel_inertia : float
        All four wheels with hubs, brake discs and half-shafts (kg*m^2), lumped into the mass.
    drag_coefficient, frontal_area, air_density : float
        Aerodynamic drag ``0.5 rho C_d A v^2`` (1, m^2, kg/m^3).
    rolling_coefficient : float
        Rolling resistance ``C_rr m g cos(grade)`` (1).
    gravity : float
        (m/s^2).
    initial_speed : float
        Speed after reset (m/s, >= 0).
    """

    mass: float = 1550.0
    wheel_radius: float = 0.316
    wheel_inertia: float = 4.0
    drag_coefficient: float = 0.29
    frontal_area: float = 2.3
    air_density: float = 1.2
    rolling_coefficient: float = 0.009
    gravity: float = 9.81
    initial_speed: float = 0.0


_VEHICLE_IN = (Port("axle_torque", unit="N*m", range=(-2500.0, 3000.0), doc="drive torque at the wheels"),
               Port("friction_brake_torque", unit="N*m", range=(0.0, 5000.0), doc="friction brake torque (magnitude)"),
               Port("grade", unit="rad", range=(-0.1, 0.1), doc="road grade angle, positive uphill"))
_VEHICLE_OUT = (Port("vehicle_speed", unit="m/s", range=(0.0, 45.0), doc="v, forward speed"),
                Port("wheel_speed", unit="rad/s", range=(0.0, 145.0), doc="w_w = v / r"))
_VEHICLE_X = (State("vehicle_speed", unit="m/s", doc="forward speed, never negative"),
              State("distance", unit="m", doc="distance travelled"))
_VI_AXLE, _VI_FRICTION, _VI_GRADE = 0, 1, 2
_VY_SPEED, _VY_WHEEL = 0, 1
_VX_SPEED, _VX_DISTANCE = 0, 1


@numba.njit(cache=True)
def _vehicle_output(p, i, t, dt, u, x, y):
    y[_VY_SPEED] = x[_VX_SPEED]
    y[_VY_WHEEL] = x[_VX_SPEED] / p.wheel_radius


@numba.njit(cache=True)
def _vehicle_update(p, i, t, dt, u, x, y, xn):
    m_eff = p.mass + p.wheel_inertia / (p.wheel_radius * p.wheel_radius)
    grade = u[_VI_GRADE]
    mg = p.mass * p.gravity
    # forces that do not depend on the direction of motion
    push = u[_VI_AXLE] / p.wheel_radius - mg * math.sin(grade)
    # forces that oppose motion (and hold the car at rest up to their size)
    resist = p.rolling_coefficient * mg * math.cos(grade) + max(u[_VI_FRICTION], 0.0) / p.wheel_radius
    k_aero = 0.5 * p.air_density * p.drag_coefficient * p.frontal_area
    v = x[_VX_SPEED]
    a1 = (push - resist - k_aero * v * v) / m_eff
    vp = max(v + dt * a1, 0.0)
    a2 = (push - resist - k_aero * vp * vp) / m_eff
    # Heun; the clamp is the standstill element: a car at rest stays at rest until the push
    # exceeds rolling resistance and brakes, and a stopping car stops within the step
    vn = max(v + 0.5 * dt * (a1 + a2), 0.0)
    xn[_VX_SPEED] = vn
    xn[_VX_DISTANCE] = x[_VX_DISTANCE] + 0.5 * dt * (v + vn)


class Vehicle(Subsystem):
    """Longitudinal vehicle with lumped wheel inertia and a standstill clamp.

    Notes
    -----
    ``m_eff v' = T_axle / r - m g sin(grade) - 0.5 rho C_d A v^2 - C_rr m g cos(grade)
    - T_fb / r`` with ``m_eff = m + J_w / r^2``, integrated by Heun's method. Rolling
    resistance and friction brakes oppose motion; the speed is clamped at zero, so a car at
    rest stays there until the push (drive minus grade force) exceeds them, and a car
    stopping within a step stops exactly. The model has no reverse: a car at rest on an
    uphill it cannot climb is held, as by an EV's hill-hold. Outputs read from the state.
    """

    inputs = _VEHICLE_IN
    outputs = _VEHICLE_OUT
    states = _VEHICLE_X
    feedthrough = {"vehicle_speed": (), "wheel_speed": ()}
    Params = VehicleParams
    output_kernel = staticmethod(_vehicle_output)
    update_kernel = staticmethod(_vehicle_update)

    def initial_state(self, n: int = 1) -> np.ndarray:
        """At ``initial_speed``, no distance travelled."""
        return np.tile(np.array([self.params.initial_speed, 0.0]), (n, 1))


# ------------------------------------------------------------------------- parameters
_SECTIONS: dict[str, type] = {"battery": BatteryParams, "motor_drive": MotorDriveParams,
                              "driveline": DrivelineParams, "vehicle": VehicleParams}
#: Fields filled in by make_system from another section (not settable in a file).
_DERIVED = {("motor_drive", "gear_ratio"): ("driveline", "gear_ratio")}
#: Two-dimensional tables: (section, field) -> (row grid, column grid); written in a file
#: as a list of rows.
_TABLES = {("motor_drive", "efficiency"): ("eff_speed", "eff_torque")}

#: Schedule: state-carried producers first, then the loop {battery, motor_drive}.
SCHEDULE = ("driveline", "vehicle", "battery", "motor_drive")
#: Fixed-point settings of the reference.
SOLVER = FixedPoint(rtol=1e-9, atol=1e-9, max_iter=50, relaxation=1.0, on_non_convergence="raise")


def default_parameters() -> dict[str, dict[str, Any]]:
    """Every settable parameter with its default, by section (arrays as lists, tables as rows)."""
    out: dict[str, dict[str, Any]] = {}
    for sec, cls in _SECTIONS.items():
        vals: dict[str, Any] = {}
        for f in cls._fields:
            if (sec, f) in _DERIVED:
                continue
            v = cls._field_defaults[f]
            if (sec, f) in _TABLES:
                gx, gy = _TABLES[(sec, f)]
                v = np.asarray(v).reshape(len(cls._field_defaults[gx]), len(cls._field_defaults[gy])).tolist()
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            vals[f] = v
        out[sec] = vals
    return out


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _hint(name: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(name, choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _apply(values: dict[str, dict[str, Any]], overrides: object, where: str, problems: list[str]) -> None:
    """Merge ``overrides`` into ``values`` checking names and forms (not ranges)."""
    if not isinstance(overrides, dict):
        problems.append(f"{where}: the top level must be an object of sections {sorted(_SECTIONS)}")
        return
    for sec, body in overrides.items():
        if sec not in values:
            problems.append(f"{where}: unknown section {sec!r}{_hint(str(sec), list(values))}; "
                            f"sections are {sorted(values)}")
            continue
        if not isinstance(body, dict):
            problems.append(f"{where}: section {sec!r} must be an object of parameter names to values")
            continue
        for key, v in body.items():
            name = f"{sec}.{key}"
            if key not in values[sec]:
                hint = _hint(str(key), list(values[sec]))
                if (sec, key) in _DERIVED:
                    s2, k2 = _DERIVED[(sec, key)]
                    hint = f" (it is set from {s2}.{k2})"
                problems.append(f"{where}: unknown parameter {name!r}{hint}")
                continue
            default = values[sec][key]
            if isinstance(default, list) and default and isinstance(default[0], list):
                ok = isinstance(v, list) and len(v) > 0 and all(
                    isinstance(r, list) and len(r) > 0 and all(_is_number(e) for e in r) for r in v)
                if not ok:
                    problems.append(f"{where}: {name} must be a table: a list of rows of finite numbers")
                    continue
            elif isinstance(default, list):
                if not (isinstance(v, list) and len(v) > 0 and all(_is_number(e) for e in v)):
                    problems.append(f"{where}: {name} must be a list of finite numbers, got {v!r}")
                    continue
            elif not _is_number(v):
                problems.append(f"{where}: {name} must be a finite number, got {v!r}")
                continue
            values[sec][key] = v


def _check_values(v: dict[str, dict[str, Any]], problems: list[str]) -> None:
    """Range and consistency checks of a full parameter set, each problem naming its key."""

    def positive(sec: str, *keys: str) -> None:
        for k in keys:
            if not v[sec][k] > 0:
                problems.append(f"{sec}.{k} = {v[sec][k]!r} must be > 0")

    def grid(sec: str, key: str, lo: float = -math.inf, hi: float = math.inf) -> bool:
        g = np.asarray(v[sec][key], dtype=float)
        if g.size < 2 or not np.all(np.diff(g) > 0) or g[0] < lo or g[-1] > hi:
            problems.append(f"{sec}.{key} = {v[sec][key]!r} must be a strictly increasing grid of >= 2 values"
                            + (f" within [{lo:g}, {hi:g}]" if math.isfinite(lo) or math.isfinite(hi) else ""))
            return False
        return True

    def same_length(sec: str, key: str, grid_key: str) -> None:
        if len(v[sec][key]) != len(v[sec][grid_key]):
            problems.append(f"{sec}.{key} has {len(v[sec][key])} values, expected one per {sec}.{grid_key} "
                            f"({len(v[sec][grid_key])})")

    b = v["battery"]
    positive("battery", "n_series", "n_blocks", "capacity", "r1", "c1", "heat_capacity", "heat_transfer",
             "ambient_temperature", "initial_temperature")
    for k in ("n_series", "n_blocks"):
        if b[k] != int(b[k]):
            problems.append(f"battery.{k} = {b[k]!r} must be a whole number")
    if b["n_blocks"] > 0 and b["n_series"] == int(b["n_series"]) and b["n_blocks"] == int(b["n_blocks"]) \
            and int(b["n_series"]) % int(b["n_blocks"]) != 0:
        problems.append(f"battery.n_blocks = {b['n_blocks']!r} must divide battery.n_series = {b['n_series']!r}")
    if b["block_conductance"] < 0:
        problems.append(f"battery.block_conductance = {b['block_conductance']!r} must be >= 0 W/K")
    for k in ("capacity_spread", "resistance_spread"):
        if not 0.0 <= b[k] <= 0.2:
            problems.append(f"battery.{k} = {b[k]!r} must be in [0, 0.2]")
    if b["spread_seed"] < 0 or b["spread_seed"] != int(b["spread_seed"]):
        problems.append(f"battery.spread_seed = {b['spread_seed']!r} must be a whole number >= 0")
    if grid("battery", "soc_grid", 0.0, 1.0):
        same_length("battery", "cell_ocv", "soc_grid")
        if np.any(np.diff(b["cell_ocv"]) < 0) or min(b["cell_ocv"]) <= 0:
            problems.append("battery.cell_ocv must be positive and non-decreasing in SOC")
    if grid("battery", "temperature_grid", 0.0):
        same_length("battery", "r0", "temperature_grid")
        if min(b["r0"]) <= 0:
            problems.append("battery.r0 must be > 0 ohm everywhere")
    if not 0.0 <= b["initial_soc"] <= 1.0:
        problems.append(f"battery.initial_soc = {b['initial_soc']!r} must be in [0, 1]")

    m = v["motor_drive"]
    positive("motor_drive", "max_torque", "max_power", "max_speed", "overspeed_band", "regen_max_torque",
             "regen_max_power", "regen_full_speed", "max_discharge_current", "max_charge_current",
             "torque_time_constant", "brake_max_wheel_torque", "brake_override")
    if m["aux_power"] < 0:
        problems.append(f"motor_drive.aux_power = {m['aux_power']!r} must be >= 0 W")
    if not 0 <= m["regen_zero_speed"] < m["regen_full_speed"]:
        problems.append(f"motor_drive.regen_zero_speed = {m['regen_zero_speed']!r} must be >= 0 and below "
                        f"motor_drive.regen_full_speed = {m['regen_full_speed']!r} rad/s")
    if m["overspeed_band"] > m["max_speed"]:
        problems.append(f"motor_drive.overspeed_band = {m['overspeed_band']!r} must not exceed "
                        f"motor_drive.max_speed = {m['max_speed']!r} rad/s")
    if not m["brake_override"] <= 1.0:
        problems.append(f"motor_drive.brake_override = {m['brake_override']!r} must be in (0, 1]")
    ok_s = grid("motor_drive", "eff_speed", 0.0)
    ok_t = grid("motor_drive", "eff_torque", 0.0)
    if ok_s and ok_t:
        rows = m["efficiency"]
        ns, nt = len(m["eff_speed"]), len(m["eff_torque"])
        if len(rows) != ns or any(len(r) != nt for r in rows):
            problems.append(f"motor_drive.efficiency must be {ns} rows (one per eff_speed) of {nt} values "
                            "(one per eff_torque)")
        elif not all(0.0 < e <= 1.0 for r in rows for e in r):
            problems.append("motor_drive.efficiency values must be in (0, 1]")

    positive("driveline", "rotor_inertia", "shaft_stiffness", "gear_ratio", "gear_efficiency",
             "substep_fraction")
    d = v["driveline"]
    if d["shaft_damping_ratio"] < 0:
        problems.append(f"driveline.shaft_damping_ratio = {d['shaft_damping_ratio']!r} must be >= 0")
    if not d["gear_efficiency"] <= 1.0:
        problems.append(f"driveline.gear_efficiency = {d['gear_efficiency']!r} must be in (0, 1]")
    if not d["substep_fraction"] <= 1.0:
        problems.append(f"driveline.substep_fraction = {d['substep_fraction']!r} must be in (0, 1] "
                        "(RK4 is accurate for omega_n h well below 1)")

    positive("vehicle", "mass", "wheel_radius", "drag_coefficient", "frontal_area", "air_density",
             "gravity")
    for k in ("wheel_inertia", "rolling_coefficient", "initial_speed"):
        if v["vehicle"][k] < 0:
            problems.append(f"vehicle.{k} = {v['vehicle'][k]!r} must be >= 0")


def load_parameters(params: str | os.PathLike[str] | None = None) -> dict[str, dict[str, Any]]:
    """Defaults merged with the overrides of a JSON file, checked; by section.

    Parameters
    ----------
    params : path or None, default=None
        JSON file of the form ``{"battery": {"capacity": 120.0}, "vehicle": {"mass": 1700}}``:
        any subset of the sections and keys of :func:`default_parameters`. Lists replace
        whole tables (grids and values must then agree in length).

    Raises
    ------
    ValidationError
        The file cannot be read or is not JSON, or lists every problem found: unknown
        sections or keys (with a did-you-mean), values of the wrong form or out of range.
    """
    values = default_parameters()
    if params is None:
        return values
    where = f"parameter file {os.fspath(params)!r}"
    try:
        with open(params, encoding="utf-8") as fh:
            raw = json.load(fh)
    except OSError as exc:
        raise ValidationError(f"{where}: cannot be read ({exc.strerror or exc}).") from exc
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValidationError(f"{where}: is not valid JSON ({exc}).") from exc
    problems: list[str] = []
    _apply(values, raw, where, problems)
    if not problems:
        _check_values(values, problems)
    if problems:
        lines = "\n".join(f"  - {p}" for p in problems)
        raise ValidationError(f"{where}: {len(problems)} problem{'s' if len(problems) > 1 else ''}:\n{lines}")
    return values


def _params(cls: type, sec: str, values: dict[str, dict[str, Any]]) -> Any:
    kw = {}
    for f in cls._fields:
        if (sec, f) in _DERIVED:
            s2, k2 = _DERIVED[(sec, f)]
            kw[f] = float(values[s2][k2])
            continue
        v = values[sec][f]
        kw[f] = np.ascontiguousarray(v, dtype=np.float64).reshape(-1) if isinstance(v, list) else float(v)
    return cls(**kw)


def make_system(params: str | os.PathLike[str] | None = None, *, dt: float = 1e-3) -> System:
    """The reference EV drivetrain as a System of four subsystems.

    Parameters
    ----------
    params : path or None, default=None
        JSON file of parameter overrides (see :func:`load_parameters`); None: the defaults,
        a small EV (1550 kg, 110 kW / 320 N*m motor, 96s 150 A*h pack of 288-401 V).
    dt : float, default=1e-3
        Macro step (s).

    Returns
    -------
    System
        External inputs ``accelerator`` (1), ``brake`` (1), ``grade`` (rad); schedule
        :data:`SCHEDULE`; solver :data:`SOLVER`.
    """
    v = load_parameters(params)
    vp = _params(VehicleParams, "vehicle", v)
    subs = [Driveline(_params(DrivelineParams, "driveline", v), name="driveline",
                      initial_wheel_speed=vp.initial_speed / vp.wheel_radius),
            Vehicle(vp, name="vehicle"),
            Battery(_params(BatteryParams, "battery", v), name="battery"),
            MotorDrive(_params(MotorDriveParams, "motor_drive", v), name="motor_drive")]
    return System(subs, order=SCHEDULE, solver=SOLVER, dt=dt, name="ev_drivetrain")


# -------------------------------------------------------------------------- scenarios
_SCENARIO_KEYS = ("format", "version", "name", "description", "duration", "inputs")
_RANGES = {"accelerator": (0.0, 1.0), "brake": (0.0, 1.0), "grade": (-0.1, 0.1)}


def read_scenario(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a scenario file (``surrosim-scenario`` version 2) of this model.

    Returns
    -------
    dict
        ``name``, ``description``, ``duration`` and ``inputs`` (``time`` and each of
        :data:`INPUT_NAMES` as float arrays; omitted inputs are 0 throughout).

    Raises
    ------
    ValidationError
        Listing every problem: format, version, unknown keys, lengths, time stamps (from 0,
        non-decreasing, at most two equal in a row), values outside the input ranges.
    """
    where = f"scenario {os.fspath(path)!r}"
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except OSError as exc:
        raise ValidationError(f"{where}: cannot be read ({exc.strerror or exc}).") from exc
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValidationError(f"{where}: is not valid JSON ({exc}).") from exc
    if not isinstance(doc, dict):
        raise ValidationError(f"{where}: the top level must be an object.")
    problems: list[str] = []
    for k in doc:
        if k not in _SCENARIO_KEYS:
            problems.append(f"unknown key {k!r}{_hint(str(k), list(_SCENARIO_KEYS))}")
    if doc.get("format") != "surrosim-scenario":
        problems.append(f"format = {doc.get('format')!r}, expected 'surrosim-scenario'")
    if type(doc.get("version")) is not int or doc.get("version") != 2:
        problems.append(f"version = {doc.get('version')!r}, expected 2")
    duration = doc.get("duration")
    if not (_is_number(duration) and 0 < duration <= 3600):
        problems.append(f"duration = {duration!r} must be a number in (0, 3600] s")
    inputs = doc.get("inputs")
    out: dict[str, np.ndarray] = {}
    if not isinstance(inputs, dict):
        problems.append("inputs must be an object with 'time' and input columns")
    else:
        for k in inputs:
            if k != "time" and k not in INPUT_NAMES:
                problems.append(f"inputs: unknown column {k!r}{_hint(str(k), list(INPUT_NAMES))}; "
                                f"columns are 'time' and {list(INPUT_NAMES)}")
        time = inputs.get("time")
        if not (isinstance(time, list) and time and all(_is_number(e) for e in time)):
            problems.append("inputs.time must be a non-empty list of finite numbers")
        else:
            ta = np.asarray(time, dtype=float)
            if ta[0] != 0.0 or np.any(np.diff(ta) < 0):
                problems.append("inputs.time must start at 0 and never decrease")
            elif np.any((np.diff(ta[:-1]) == 0) & (np.diff(ta[1:]) == 0)):
                problems.append("inputs.time has three equal stamps in a row (two make a step)")
            out["time"] = ta
            for name in INPUT_NAMES:
                col = inputs.get(name)
                if col is None:
                    out[name] = np.zeros_like(ta)
                    continue
                if not (isinstance(col, list) and all(_is_number(e) for e in col)):
                    problems.append(f"inputs.{name} must be a list of finite numbers")
                    continue
                if len(col) != len(ta):
                    problems.append(f"inputs.{name} has {len(col)} values for {len(ta)} time stamps")
                    continue
                lo, hi = _RANGES[name]
                a = np.asarray(col, dtype=float)
                if a.min() < lo or a.max() > hi:
                    problems.append(f"inputs.{name} must stay within [{lo:g}, {hi:g}], "
                                    f"got [{a.min():g}, {a.max():g}]")
                out[name] = a
    for k in ("name", "description"):
        if k in doc and not isinstance(doc[k], str):
            problems.append(f"{k} must be a string")
    if problems:
        lines = "\n".join(f"  - {p}" for p in problems)
        raise ValidationError(f"{where}: {len(problems)} problem{'s' if len(problems) > 1 else ''}:\n{lines}")
    return {"name": doc.get("name", os.path.splitext(os.path.basename(os.fspath(path)))[0]),
            "description": doc.get("description", ""), "duration": float(duration), "inputs": out}


def scenario_inputs(scenario: dict[str, Any], dt: float = 1e-3,
                    names: tuple[str, ...] = INPUT_NAMES) -> np.ndarray:
    """Input series ``(T, len(names))`` at ``t = k dt``, ``T = round(duration / dt)``.

    Linear in time between stamps; at a repeated stamp the second value applies from that
    instant on; the end values hold beyond the last stamp.
    """
    n_steps = int(round(scenario["duration"] / dt))
    t = np.arange(n_steps) * dt
    ts = scenario["inputs"]["time"]
    j = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
    j1 = np.minimum(j + 1, len(ts) - 1)
    span = ts[j1] - ts[j]
    w = np.where(span > 0, (t - ts[j]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    cols = []
    for name in names:
        a = scenario["inputs"][name]
        cols.append(a[j] + w * (a[j1] - a[j]))
    return np.column_stack(cols)
