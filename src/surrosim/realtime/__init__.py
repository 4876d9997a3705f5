"""Real time: a model paced to wall-clock, driver inputs from a scenario or UDP, state over UDP.

Works on any model meeting ``surrosim.system.Model`` (reference or surrogate). Measures and
counts deadline misses; it cannot promise hard real time on a general-purpose OS.
"""

from .auth import KEY_ENV, PacketMac, load_key
from .bench import bench_loop, bench_pacing
from .client import InputSender, StateReceiver, StateSample
from .fmu import FMUVariableInfo, InitialTable, MissingDependencyError, export_fmu, simulate_fmu
from .guard import CopyState, GuardedModel, GuardedState, Handover
from .pacing import LATE_POLICIES, Pacer
from .packets import VERSION as PACKET_VERSION
from .packets import InputCodec, StateCodec, decode_description, encode_description, layout_id
from .recording import Recording, read_recording
from .runner import ArrayInput, InputSource, LiveStatus, RunReport, RunResult, run_realtime
from .udp import (
    DEFAULT_RESYNC_AFTER,
    DEFAULT_STATE_NAMES,
    DEFAULT_WINDOW,
    PacketCounts,
    UdpInputSource,
    UdpStatePublisher,
    format_address,
    input_ranges,
    parse_address,
    state_names,
)

__all__ = ["Pacer", "LATE_POLICIES", "run_realtime", "ArrayInput", "InputSource", "RunReport",
           "RunResult", "LiveStatus", "Recording", "read_recording", "UdpInputSource",
           "UdpStatePublisher", "PacketCounts", "DEFAULT_STATE_NAMES", "input_ranges",
           "parse_address", "format_address", "state_names", "DEFAULT_WINDOW", "DEFAULT_RESYNC_AFTER",
           "KEY_ENV", "PacketMac", "load_key", "InputSender", "StateReceiver", "StateSample",
           "InputCodec", "StateCodec", "encode_description", "decode_description", "layout_id",
           "PACKET_VERSION", "bench_pacing", "bench_loop", "FMUVariableInfo", "InitialTable", "MissingDependencyError",
           "export_fmu", "simulate_fmu",
           "CopyState", "GuardedModel", "GuardedState", "Handover"]
