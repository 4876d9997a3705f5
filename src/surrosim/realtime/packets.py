"""The versioned UDP packet formats (input, state, description): encode and validate.

Every packet is a fixed little-endian struct: a 24-byte header, then float64 values; an
authenticated input packet (magic ``SSIA``) ends with a 32-byte HMAC-SHA256 tag over every
byte before it. The format is documented in ``docs/realtime.md``; bump ``VERSION`` on any change.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import ValidationError
from .auth import MAC_SIZE, PacketMac

__all__ = ["VERSION", "INPUT_MAGIC", "SIGNED_INPUT_MAGIC", "STATE_MAGIC", "DESCRIBE_MAGIC", "HEADER", "layout_id",
           "InputCodec", "StateCodec", "encode_description", "decode_description", "Header",
           "unpack_header", "MAX_PACKET"]

VERSION = 1
INPUT_MAGIC = b"SSIN"
SIGNED_INPUT_MAGIC = b"SSIA"
STATE_MAGIC = b"SSST"
DESCRIBE_MAGIC = b"SSDS"
#: magic (4s), version (u16), count n (u16), sequence (u32), layout id (u32), stamp (i64, ns)
HEADER = struct.Struct("<4sHHIIq")
MAX_PACKET = 65507


def layout_id(names: Sequence[str]) -> int:
    """CRC-32 of the comma-joined names: both ends must agree on the order of the values."""
    return zlib.crc32(",".join(names).encode("utf-8")) & 0xFFFFFFFF


@dataclass(frozen=True)
class Header:
    """A decoded packet header."""

    magic: bytes
    version: int
    count: int
    seq: int
    layout: int
    stamp_ns: int


def unpack_header(buf: bytes | bytearray | memoryview, nbytes: int) -> Header | None:
    """Return the header of a packet of ``nbytes`` bytes, or None if it is shorter than one."""
    if nbytes < HEADER.size:
        return None
    return Header(*HEADER.unpack_from(buf, 0))


class InputCodec:
    """Input packet (driver → runner): header, ``n`` float64 values, with a key a 32-byte tag.

    Without a key the magic is ``SSIN``; with one it is ``SSIA`` and the packet ends with
    the HMAC-SHA256 tag of every byte before it, so the two layouts never read as each other.

    Parameters
    ----------
    names : sequence of str
        The input names in packet order (the model's ``input_names``).
    ranges : sequence of (float, float)
        Accepted closed range of each value, in the same order (use ±inf for none).
    key : bytes or None, default=None
        Shared key (see :func:`~surrosim.realtime.auth.load_key`): packets are signed and
        only correctly signed ones decode.
    """

    def __init__(self, names: Sequence[str], ranges: Sequence[tuple[float, float]], *, key: bytes | None = None):
        self.names = tuple(names)
        if len(ranges) != len(self.names):
            raise ValidationError(f"InputCodec: {len(ranges)} ranges for {len(self.names)} inputs {list(self.names)}.")
        self.ranges = tuple((float(lo), float(hi)) for lo, hi in ranges)
        self.layout = layout_id(self.names)
        self.n = len(self.names)
        self._mac = None if key is None else PacketMac(key)
        self.signed = self._mac is not None
        self.magic = SIGNED_INPUT_MAGIC if self.signed else INPUT_MAGIC
        self.body = HEADER.size + 8 * self.n
        self.size = self.body + (MAC_SIZE if self.signed else 0)
        self._values = struct.Struct(f"<{self.n}d")
        self._views: tuple[object, memoryview, memoryview] | None = None

    def encode(self, values: Sequence[float], seq: int, stamp_ns: int) -> bytes:
        """Pack ``values`` (one per name) with sequence number and sender time (ns since the epoch); signed with a key."""
        if len(values) != self.n:
            raise ValidationError(f"InputCodec.encode: {len(values)} values for inputs {list(self.names)}.")
        pkt = HEADER.pack(self.magic, VERSION, self.n, seq & 0xFFFFFFFF, self.layout, int(stamp_ns)) + \
            self._values.pack(*(float(v) for v in values))
        return pkt + self._mac.sign(pkt) if self._mac is not None else pkt

    def _tag_views(self, buf: bytes | bytearray | memoryview) -> tuple[memoryview, memoryview]:
        # views of the signed bytes and the tag, made once per receive buffer (no per-packet allocation)
        v = self._views
        if v is None or v[0] is not buf:
            mv = memoryview(buf)
            v = self._views = (buf, mv[:self.body], mv[self.body:self.size])
        return v[1], v[2]

    def decode(self, buf: bytes | bytearray | memoryview, nbytes: int) -> tuple[str, Header | None, tuple[float, ...]]:
        """Validate a received packet: return ``(verdict, header, values)``.

        ``verdict`` is ``"ok"``, ``"short"`` (fewer bytes than the header says),
        ``"malformed"`` (wrong magic, version, count, layout or length), ``"bad_mac"`` (with
        a key: unsigned, or a tag that does not match; without one: a signed packet, which
        cannot be checked) or ``"out_of_range"`` (a value outside its range or not
        finite). ``values`` is empty unless ``"ok"``.
        """
        h = unpack_header(buf, nbytes)
        if h is None:
            return "short", None, ()
        if h.magic not in (INPUT_MAGIC, SIGNED_INPUT_MAGIC) or h.version != VERSION or h.count != self.n \
                or h.layout != self.layout:
            return "malformed", h, ()
        if h.magic != self.magic:
            return "bad_mac", h, ()
        if nbytes < self.size:
            return "short", h, ()
        if nbytes > self.size:
            return "malformed", h, ()
        if self._mac is not None:
            signed, tag = self._tag_views(buf)
            if not self._mac.verify(signed, tag):
                return "bad_mac", h, ()
        vals = self._values.unpack_from(buf, HEADER.size)
        for v, (lo, hi) in zip(vals, self.ranges, strict=True):
            if not math.isfinite(v) or not lo <= v <= hi:
                return "out_of_range", h, ()
        return "ok", h, vals


class StateCodec:
    """State packet (runner → visual/motion systems): header ``SSST``, sim time, ``n`` values.

    The header's sequence number is the step index; its stamp is the runner's wall time (ns
    since the epoch) at sending. After it: the simulated time (float64, s), then one float64
    per name, in the order the description packet gives.

    Parameters
    ----------
    names : sequence of str
        The published output names, in packet order.
    """

    def __init__(self, names: Sequence[str]):
        self.names = tuple(names)
        self.layout = layout_id(self.names)
        self.n = len(self.names)
        self.size = HEADER.size + 8 * (self.n + 1)
        if self.size > MAX_PACKET:
            raise ValidationError(f"StateCodec: {self.n} outputs make a {self.size}-byte packet, over the UDP limit {MAX_PACKET}.")
        self._values = struct.Struct(f"<{self.n + 1}d")

    def encode_into(self, buf: bytearray, values: Sequence[float], sim_time: float, seq: int, stamp_ns: int) -> None:
        """Pack into a preallocated ``bytearray`` of ``self.size`` bytes (no allocation of the buffer)."""
        HEADER.pack_into(buf, 0, STATE_MAGIC, VERSION, self.n, seq & 0xFFFFFFFF, self.layout, int(stamp_ns))
        self._values.pack_into(buf, HEADER.size, float(sim_time), *values)

    def encode(self, values: Sequence[float], sim_time: float, seq: int, stamp_ns: int) -> bytes:
        """Pack one state packet and return its bytes."""
        buf = bytearray(self.size)
        self.encode_into(buf, values, sim_time, seq, stamp_ns)
        return bytes(buf)

    def decode(self, buf: bytes | bytearray | memoryview, nbytes: int) -> tuple[Header, float, tuple[float, ...]] | None:
        """Return ``(header, sim_time, values)``, or None if the packet is not of this layout."""
        h = unpack_header(buf, nbytes)
        if h is None or h.magic != STATE_MAGIC or h.version != VERSION or h.count != self.n \
                or h.layout != self.layout or nbytes != self.size:
            return None
        vals = self._values.unpack_from(buf, HEADER.size)
        return h, vals[0], vals[1:]


def encode_description(names: Sequence[str], *, dt: float, decimation: int, seq: int, stamp_ns: int,
                       units: Sequence[str] | None = None) -> bytes:
    """Description packet ``SSDS``: the header, then UTF-8 JSON naming the state packet's values.

    JSON keys: ``names`` (list of str), ``units`` (list of str or null), ``dt`` (model step,
    s), ``decimation`` (steps per state packet), ``layout`` (the state packets' layout id).
    """
    names = tuple(names)
    body = json.dumps({"names": list(names), "units": list(units) if units is not None else None,
                       "dt": float(dt), "decimation": int(decimation), "layout": layout_id(names)},
                      separators=(",", ":")).encode("utf-8")
    pkt = HEADER.pack(DESCRIBE_MAGIC, VERSION, len(names), seq & 0xFFFFFFFF, layout_id(names), int(stamp_ns)) + body
    if len(pkt) > MAX_PACKET:
        raise ValidationError(f"encode_description: {len(names)} output names make a {len(pkt)}-byte packet, over {MAX_PACKET}.")
    return pkt


def decode_description(buf: bytes | bytearray | memoryview, nbytes: int) -> dict | None:
    """Return the description's JSON as a dict, or None if the packet is not a valid description."""
    h = unpack_header(buf, nbytes)
    if h is None or h.magic != DESCRIBE_MAGIC or h.version != VERSION:
        return None
    try:
        d = json.loads(bytes(buf[HEADER.size:nbytes]).decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(d, dict) or not isinstance(d.get("names"), list) or len(d["names"]) != h.count \
            or layout_id(d["names"]) != h.layout:
        return None
    return d
