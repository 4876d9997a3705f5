"""UDP ends of the runner: a live driver-input source and a state publisher (non-blocking).

Neither ever raises from inside the loop on bad traffic: every packet that is malformed,
short, from another sender, badly signed, stale, too far ahead or out of range is counted
and dropped, and the last good input holds.
"""

from __future__ import annotations

import errno
import math
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .._checks import check_positive, did_you_mean
from ..errors import ValidationError
from .packets import MAX_PACKET, InputCodec, StateCodec, encode_description

__all__ = ["DEFAULT_STATE_NAMES", "DEFAULT_WINDOW", "DEFAULT_RESYNC_AFTER", "PacketCounts",
           "UdpInputSource", "UdpStatePublisher", "parse_address", "format_address", "input_ranges",
           "state_names"]

#: Sequence numbers accepted ahead of the last accepted one (see :class:`UdpInputSource`).
DEFAULT_WINDOW = 1000
#: Consecutive in-order packets from the peer, all outside the window, that resynchronise.
DEFAULT_RESYNC_AFTER = 20
_SEQ_MASK = 0xFFFFFFFF
_SEQ_HALF = 0x80000000

#: What a visual and a motion system need, in packet order, if the model has them.
DEFAULT_STATE_NAMES = ("x", "y", "heading", "longitudinal_velocity", "lateral_velocity",
                       "longitudinal_acceleration", "lateral_acceleration", "vertical_acceleration",
                       "yaw_rate", "bounce", "roll", "pitch")


def parse_address(text: str, *, who: str = "address") -> tuple[str, int]:
    """Split ``"HOST:PORT"`` (port 0-65535; ``[::1]:PORT`` for IPv6) into ``(host, port)``."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValidationError(f"{who}: {text!r} is not HOST:PORT (e.g. '127.0.0.1:5600').")
    return host, int(port)


def format_address(address: tuple[str, int]) -> str:
    """``(host, port)`` as ``"HOST:PORT"`` (``"[::1]:PORT"`` for IPv6), as :func:`parse_address` reads it."""
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _as_address(a: str | tuple[str, int], who: str) -> tuple[str, int]:
    if isinstance(a, str):
        return parse_address(a, who=who)
    host, port = a
    return str(host), int(port)


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


def input_ranges(model: Any, ranges: Mapping[str, tuple[float, float]] | None = None) -> tuple[tuple[float, float], ...]:
    """Accepted range per model input: ``ranges`` first, then what the model declares, else ±inf.

    A model declares ranges by an ``input_ranges`` mapping attribute, or (a SystemModel) by
    the ``range`` of its system's external input ports.
    """
    names = tuple(model.input_names)
    given = dict(ranges or {})
    unknown = [k for k in given if k not in names]
    if unknown:
        raise ValidationError(f"input_ranges: ranges given for {unknown}, which are not inputs of the model {list(names)}{did_you_mean(unknown[0], names)}.")
    declared: dict[str, tuple[float, float]] = dict(getattr(model, "input_ranges", None) or {})
    system = getattr(model, "system", None)
    for p in getattr(system, "signals", ()):
        if p.range is not None:
            for c in p.columns:
                declared.setdefault(c, p.range)
    out = []
    for n in names:
        lo, hi = given.get(n, declared.get(n, (-math.inf, math.inf)))
        if not float(lo) <= float(hi):
            raise ValidationError(f"input_ranges: range of {n!r} = {(lo, hi)!r} must be (low, high) with low <= high.")
        out.append((float(lo), float(hi)))
    return tuple(out)


def state_names(output_names: Sequence[str], names: Sequence[str] | None = None) -> tuple[str, ...]:
    """The published outputs: ``names`` (each must exist), else DEFAULT_STATE_NAMES the model has.

    If the model has none of the defaults, every output is published.
    """
    have = tuple(output_names)
    if names is not None:
        names = tuple(names)
        bad = [n for n in names if n not in have]
        if bad:
            raise ValidationError(f"UdpStatePublisher: output {bad[0]!r} is not an output of the model{did_you_mean(bad[0], have)}; outputs are {list(have)}.")
        if not names:
            raise ValidationError("UdpStatePublisher: names is empty; give at least one output to publish.")
        return names
    picked = tuple(n for n in DEFAULT_STATE_NAMES if n in have)
    return picked or have


@dataclass
class PacketCounts:
    """Received input packets by verdict; ``received`` = accepted + every dropped kind.

    ``resyncs`` counts accepted packets that resynchronised the sequence (part of
    ``accepted``, not a verdict of its own).
    """

    received: int = 0
    accepted: int = 0
    wrong_peer: int = 0
    short: int = 0
    malformed: int = 0
    bad_mac: int = 0
    out_of_range: int = 0
    stale: int = 0
    too_far_ahead: int = 0
    resyncs: int = 0

    @property
    def dropped(self) -> int:
        """Packets received but not applied."""
        return self.received - self.accepted

    def to_dict(self) -> dict[str, int]:
        """The counts as a plain dict (with ``dropped``)."""
        return {**asdict(self), "dropped": self.dropped}


def _resolve_peer(peer: str | tuple[str, int], family: socket.AddressFamily) -> tuple[str, int]:
    host, port = _as_address(peer, "UdpInputSource: peer")
    try:
        infos = socket.getaddrinfo(host, port, family, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        kind = "IPv6" if family == socket.AF_INET6 else "IPv4"
        raise ValidationError(f"UdpInputSource: peer {format_address((host, port))!r} is not an {kind} address "
                              f"of the listening socket's family ({exc}); give the sender's numeric address.") from exc
    return str(infos[0][4][0]), port


class UdpInputSource:
    """Driver inputs received live over UDP; the last good packet's values hold between packets.

    Parameters
    ----------
    address : str or (str, int)
        Where to listen, ``"HOST:PORT"``; port 0 lets the OS choose (see ``address``).
    input_names : sequence of str
        The model's ``input_names``: the order of the values in an input packet.
    ranges : sequence of (float, float) or None, default=None
        Accepted range per input (see :func:`input_ranges`); None accepts any finite value.
    max_age : float or None, default=1.0
        A packet whose sender stamp is more than ``max_age`` seconds older (or newer) than
        this machine's wall clock is stale. Needs synchronised clocks across machines; None
        turns the age check off (the sequence check remains).
    initial : sequence of float or None, default=None
        Values held until the first good packet (default zeros, clipped into the ranges).
    clock : callable, default=time.time_ns
        Wall clock (ns since the epoch) that packet stamps are compared with.
    peer : str or (str, int) or None, default=None
        The only sender accepted, ``"HOST:PORT"`` (a name is resolved once, here; port 0:
        any port of that host). None locks to the first sender of a valid packet (see
        ``peer``).
    window : int, default=DEFAULT_WINDOW (1000)
        A packet is accepted if its sequence number is 1 to ``window`` ahead of the last
        accepted one (32-bit serial arithmetic); further ahead it is ``too_far_ahead``.
    resync_after : int, default=DEFAULT_RESYNC_AFTER (20)
        That many consecutive valid packets from the peer, each 1 to ``window`` ahead of the
        one before, all refused by the sequence check (a sender that restarted its count),
        resynchronise: the last of them is accepted and its number becomes the last one.
    key : bytes or None, default=None
        Shared key: only packets signed with it (HMAC-SHA256, magic ``SSIA``) are accepted.

    Notes
    -----
    Checks, in order: sender (``wrong_peer``), size, magic, version, count and layout
    (``short``, ``malformed``), signature (``bad_mac``), ranges (``out_of_range``), stamp
    age and sequence number (``stale``, ``too_far_ahead``). One packet can at most take
    the sequence ``window`` ahead, and the sender's next ``resync_after`` packets take it
    back; with a key, nobody without it can send one.
    """

    def __init__(self, address: str | tuple[str, int], input_names: Sequence[str], *,
                 ranges: Sequence[tuple[float, float]] | None = None, max_age: float | None = 1.0,
                 initial: Sequence[float] | None = None, clock: Callable[[], int] = time.time_ns,
                 peer: str | tuple[str, int] | None = None, window: int = DEFAULT_WINDOW,
                 resync_after: int = DEFAULT_RESYNC_AFTER, key: bytes | None = None):
        self.input_names = tuple(input_names)
        n = len(self.input_names)
        rng = tuple(ranges) if ranges is not None else ((-math.inf, math.inf),) * n
        self.codec = InputCodec(self.input_names, rng, key=key)
        self.max_age = None if max_age is None else check_positive("UdpInputSource", "max_age", max_age)
        self._max_age_ns = None if self.max_age is None else round(self.max_age * 1e9)
        if isinstance(window, bool) or not isinstance(window, int) or not 1 <= window < _SEQ_HALF:
            raise ValidationError(f"UdpInputSource: window = {window!r} must be an integer in [1, {_SEQ_HALF - 1}] (sequence numbers ahead accepted).")
        if isinstance(resync_after, bool) or not isinstance(resync_after, int) or resync_after < 2:
            raise ValidationError(f"UdpInputSource: resync_after = {resync_after!r} must be an integer >= 2 (packets before a resynchronisation).")
        self.window, self.resync_after = window, resync_after
        if initial is None:
            u0 = np.clip(np.zeros(n), [lo for lo, _ in rng], [hi for _, hi in rng]) if n else np.zeros(0)
        else:
            u0 = np.asarray(initial, dtype=np.float64).reshape(-1)
            if u0.shape != (n,):
                raise ValidationError(f"UdpInputSource: initial has {u0.size} values for inputs {list(self.input_names)}.")
            for v, name, (lo, hi) in zip(u0, self.input_names, rng, strict=True):
                if not np.isfinite(v) or not lo <= v <= hi:
                    raise ValidationError(f"UdpInputSource: initial {name!r} = {v:g} is outside [{lo:g}, {hi:g}].")
        self._initial = u0.copy()
        self.value = u0.copy()
        self.counts = PacketCounts()
        self.last_seq: int | None = None
        self.last_stamp_ns: int | None = None
        self._clock = clock
        self._buf = bytearray(MAX_PACKET + 1)
        self._run = 0       # consecutive in-order packets refused by the sequence check
        self._run_seq = 0   # the last of them
        host, port = _as_address(address, "UdpInputSource")
        family = _family(host)
        self.peer_fixed = peer is not None
        self._peer: tuple[str, int] | None = None if peer is None else _resolve_peer(peer, family)
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ValidationError(f"UdpInputSource: cannot listen on {host}:{port} ({exc}).") from exc
        self.sock.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (the OS-chosen port when 0 was asked)."""
        a = self.sock.getsockname()
        return a[0], a[1]

    @property
    def peer(self) -> tuple[str, int] | None:
        """The accepted sender ``(host, port)``: the configured one, or the locked first sender (None before)."""
        return self._peer

    @property
    def signed(self) -> bool:
        """Whether packets must be signed with the shared key."""
        return self.codec.signed

    @property
    def steps(self) -> int | None:
        """A live source has no length: the run ends by duration or Ctrl-C."""
        return None

    def initial(self) -> np.ndarray:
        """The values held before the first good packet, shape ``(n_in,)``."""
        return self._initial.copy()

    def _resync(self, seq: int) -> bool:
        # a run of in-order packets that the window refuses: a sender that restarted its count
        if self._run and 0 < ((seq - self._run_seq) & _SEQ_MASK) <= self.window:
            self._run += 1
        else:
            self._run = 1
        self._run_seq = seq
        if self._run < self.resync_after:
            return False
        self._run = 0
        return True

    def poll(self, k: int) -> np.ndarray:
        """Drain every pending packet, keep the newest valid one; return the held inputs ``(n_in,)``.

        ``k`` (the step index) is unused: a live source does not know the schedule.
        """
        buf, codec, counts, window = self._buf, self.codec, self.counts, self.window
        while True:
            try:
                nbytes, sender = self.sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise
            counts.received += 1
            peer = self._peer
            if peer is not None and (sender[0] != peer[0] or (peer[1] and sender[1] != peer[1])):
                counts.wrong_peer += 1
                continue
            verdict, h, vals = codec.decode(buf, nbytes)
            if verdict != "ok":
                setattr(counts, verdict, getattr(counts, verdict) + 1)
                continue
            if self._max_age_ns is not None and abs(self._clock() - h.stamp_ns) > self._max_age_ns:
                counts.stale += 1
                continue
            if self.last_seq is not None:
                ahead = (h.seq - self.last_seq) & _SEQ_MASK
                if not 0 < ahead <= window:
                    if not self._resync(h.seq):
                        if ahead == 0 or ahead >= _SEQ_HALF:
                            counts.stale += 1
                        else:
                            counts.too_far_ahead += 1
                        continue
                    counts.resyncs += 1
            if peer is None:
                self._peer = (sender[0], sender[1])
            self._run = 0
            counts.accepted += 1
            self.last_seq, self.last_stamp_ns = h.seq, h.stamp_ns
            self.value[:] = vals
        return self.value

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> UdpInputSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class UdpStatePublisher:
    """Sends the model state every ``decimation`` steps, and a description packet now and then.

    Parameters
    ----------
    address : str or (str, int)
        Destination ``"HOST:PORT"`` (a visual or motion system, or a broadcast address).
    output_names : sequence of str
        The model's ``output_names`` (the columns of the rows given to ``publish``).
    names : sequence of str or None, default=None
        Outputs to publish, in packet order (default: see :func:`state_names`).
    dt : float, default=1e-3
        Model step (s), for the description.
    decimation : int, default=1
        Publish every ``decimation``-th step (1: at the step rate).
    describe_every : float, default=1.0
        Seconds of simulated time between description packets (one is sent at step 0).
    units : mapping of str to str or None, default=None
        Unit per output name, for the description.
    """

    def __init__(self, address: str | tuple[str, int], output_names: Sequence[str], *,
                 names: Sequence[str] | None = None, dt: float = 1e-3, decimation: int = 1,
                 describe_every: float = 1.0, units: Mapping[str, str] | None = None):
        if not isinstance(decimation, int) or decimation < 1:
            raise ValidationError(f"UdpStatePublisher: decimation = {decimation!r} must be an integer >= 1.")
        self.names = state_names(output_names, names)
        self.columns = np.array([tuple(output_names).index(n) for n in self.names], dtype=np.int64)
        self.codec = StateCodec(self.names)
        self.dt = check_positive("UdpStatePublisher", "dt", dt)
        self.decimation = decimation
        self._describe_steps = max(1, round(check_positive("UdpStatePublisher", "describe_every", describe_every) / self.dt))
        self.units = tuple(units.get(n, "") for n in self.names) if units else None
        self.sent = 0
        self.descriptions = 0
        self.send_errors = 0
        self._buf = bytearray(self.codec.size)
        self.destination = _as_address(address, "UdpStatePublisher")
        self.sock = socket.socket(_family(self.destination[0]), socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.sock.setblocking(False)

    def _send(self, data: bytes | bytearray) -> bool:
        try:
            self.sock.sendto(data, self.destination)
            return True
        except OSError:
            # full buffer, nobody listening (ICMP refused), unreachable: count, never stop the loop
            self.send_errors += 1
            return False

    def describe(self, k: int = 0) -> None:
        """Send the description packet (names, units, dt, decimation)."""
        pkt = encode_description(self.names, dt=self.dt, decimation=self.decimation, seq=k,
                                 stamp_ns=time.time_ns(), units=self.units)
        if self._send(pkt):
            self.descriptions += 1

    def publish(self, k: int, sim_time: float, y: np.ndarray) -> None:
        """Send step ``k``'s outputs ``y`` (shape ``(n_out,)``) if ``k`` is a publishing step."""
        if k % self._describe_steps == 0:
            self.describe(k)
        if k % self.decimation:
            return
        self.codec.encode_into(self._buf, y[self.columns], sim_time, k, time.time_ns())
        if self._send(self._buf):
            self.sent += 1

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> UdpStatePublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
