"""Co-simulation core: subsystems with declared ports, wired by name, solved step by step.

Knows nothing of vehicles or surrogates.
"""

from ._model import Model, ModelState, SystemModel
from ._ports import Port, State, flat_names, layout
from ._record import Record
from ._solve import Environment, FixedPoint, compile_system
from ._subsystem import HeldInstances, Subsystem
from ._system import Coupling, Group, System
from .fmu import FMUSubsystem

__all__ = ["Port", "State", "layout", "flat_names", "Subsystem", "System", "Coupling", "Group",
           "FixedPoint", "Environment", "compile_system", "Record", "Model", "ModelState", "SystemModel",
           "HeldInstances", "FMUSubsystem"]
