"""A small reference client of the runner: a driver-input sender and a state receiver.

What a visual or motion system, or a driver rig, would implement; the tests drive the
runner with it over loopback.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import ValidationError
from .packets import (
    MAX_PACKET,
    STATE_MAGIC,
    InputCodec,
    StateCodec,
    decode_description,
    unpack_header,
)
from .udp import _as_address, _family

__all__ = ["InputSender", "StateReceiver", "StateSample"]


class InputSender:
    """Sends input packets (``SSIN``, or ``SSIA`` signed with a key) to a runner's ``--udp-in`` address.

    Parameters
    ----------
    address : str or (str, int)
        The runner's ``"HOST:PORT"``.
    input_names : sequence of str
        The model's ``input_names``, in order (both ends derive the layout id from them).
    key : bytes or None, default=None
        Shared key (see :func:`~surrosim.realtime.auth.load_key`): every packet is signed.
    source : str or (str, int) or None, default=None
        Where to send from, ``"HOST:PORT"`` (a fixed port keeps the runner's peer lock across
        restarts of the sender); None lets the OS choose.
    """

    def __init__(self, address: str | tuple[str, int], input_names: Sequence[str], *,
                 key: bytes | None = None, source: str | tuple[str, int] | None = None):
        self.codec = InputCodec(input_names, [(float("-inf"), float("inf"))] * len(tuple(input_names)), key=key)
        self.destination = _as_address(address, "InputSender")
        self.sock = socket.socket(_family(self.destination[0]), socket.SOCK_DGRAM)
        if source is not None:
            src = _as_address(source, "InputSender: source")
            try:
                self.sock.bind(src)
            except OSError as exc:
                self.sock.close()
                raise ValidationError(f"InputSender: cannot send from {src[0]}:{src[1]} ({exc}).") from exc
        self.seq = 0
        self.sent = 0

    @property
    def address(self) -> tuple[str, int]:
        """The ``(host, port)`` packets are sent from (the runner's peer): ``("0.0.0.0", 0)`` before the first send unless ``source`` was given."""
        a = self.sock.getsockname()
        return a[0], a[1]

    def packet(self, values: Sequence[float], *, seq: int | None = None, stamp_ns: int | None = None) -> bytes:
        """Encode one packet; the next sequence number and the current wall time by default."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        return self.codec.encode(values, seq, time.time_ns() if stamp_ns is None else stamp_ns)

    def send(self, values: Sequence[float], *, seq: int | None = None, stamp_ns: int | None = None) -> int:
        """Send the inputs (one value per name); return the sequence number used."""
        pkt = self.packet(values, seq=seq, stamp_ns=stamp_ns)
        self.send_raw(pkt)
        return unpack_header(pkt, len(pkt)).seq

    def send_raw(self, data: bytes) -> None:
        """Send arbitrary bytes (for tests of the runner's packet checks)."""
        self.sock.sendto(data, self.destination)
        self.sent += 1

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> InputSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class StateSample:
    """One received state packet."""

    step: int
    sim_time: float
    stamp_ns: int
    values: dict[str, float]


class StateReceiver:
    """Receives a runner's state packets (``--udp-out``), learning their layout from ``SSDS``.

    Parameters
    ----------
    address : str or (str, int), default="127.0.0.1:0"
        Where to listen; port 0 lets the OS choose (see ``address``).

    Attributes
    ----------
    names : tuple of str or None
        The state values' names, from the last description packet (None before one arrives).
    description : dict or None
        The last description (names, units, dt, decimation, layout).
    ignored : int
        Packets that were neither a valid description nor a state packet of its layout.
    """

    def __init__(self, address: str | tuple[str, int] = "127.0.0.1:0"):
        host, port = _as_address(address, "StateReceiver")
        self.sock = socket.socket(_family(host), socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ValidationError(f"StateReceiver: cannot listen on {host}:{port} ({exc}).") from exc
        self._buf = bytearray(MAX_PACKET + 1)
        self.names: tuple[str, ...] | None = None
        self.description: dict | None = None
        self._codec: StateCodec | None = None
        self.ignored = 0

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        a = self.sock.getsockname()
        return a[0], a[1]

    def receive(self, timeout: float = 0.0) -> list[StateSample]:
        """Return every state packet pending, waiting up to ``timeout`` seconds for the first."""
        out: list[StateSample] = []
        self.sock.settimeout(timeout if timeout > 0 else 0.0)  # 0.0: non-blocking
        while True:
            try:
                n = self.sock.recv_into(self._buf)
            except (BlockingIOError, TimeoutError, InterruptedError):
                break
            self.sock.settimeout(0.0)
            self._take(n, out)
        return out

    def _take(self, n: int, out: list[StateSample]) -> None:
        h = unpack_header(self._buf, n)
        d = decode_description(self._buf, n)
        if d is not None:
            self.description = d
            if self.names != tuple(d["names"]):
                self.names = tuple(d["names"])
                self._codec = StateCodec(self.names)
            return
        if h is None or h.magic != STATE_MAGIC or self._codec is None:
            self.ignored += 1
            return
        got = self._codec.decode(self._buf, n)
        if got is None:
            self.ignored += 1
            return
        hdr, t, vals = got
        out.append(StateSample(hdr.seq, t, hdr.stamp_ns, dict(zip(self.names, vals, strict=True))))

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> StateReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
