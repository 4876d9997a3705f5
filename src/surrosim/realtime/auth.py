"""Shared-key packet authentication: HMAC-SHA256 over a packet, and where the key comes from.

The key is a byte string both ends hold (a key file, or the ``SURROSIM_UDP_KEY``
environment variable); it never travels in a packet. See ``docs/realtime.md``.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from collections.abc import Mapping
from pathlib import Path

from ..errors import ValidationError

__all__ = ["KEY_ENV", "MAC_SIZE", "MIN_KEY_BYTES", "PacketMac", "load_key"]

#: Environment variable read for the key when no key file is given.
KEY_ENV = "SURROSIM_UDP_KEY"
#: Bytes of the HMAC-SHA256 tag appended to an authenticated packet.
MAC_SIZE = 32
#: Shortest key accepted (128 bits).
MIN_KEY_BYTES = 16
_BLOCK = 64  # SHA-256 block size


def _check_key(key: bytes, where: str) -> bytes:
    if not isinstance(key, (bytes, bytearray)):
        raise ValidationError(f"PacketMac: the key from {where} is a {type(key).__name__}; expected bytes.")
    if len(key) < MIN_KEY_BYTES:
        raise ValidationError(f"PacketMac: the key from {where} has {len(key)} bytes; expected at least {MIN_KEY_BYTES} "
                              "(e.g. the 64 characters of 'openssl rand -hex 32').")
    return bytes(key)


class PacketMac:
    """HMAC-SHA256 (RFC 2104) with the key's pads hashed once, so a packet costs two hash copies.

    Parameters
    ----------
    key : bytes
        The shared key, at least ``MIN_KEY_BYTES`` (16) bytes.
    where : str, default="the caller"
        Where the key came from, for error messages.
    """

    def __init__(self, key: bytes, *, where: str = "the caller"):
        key = _check_key(key, where)
        if len(key) > _BLOCK:
            key = hashlib.sha256(key).digest()
        key = key.ljust(_BLOCK, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in key))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in key))

    def sign(self, data: bytes | bytearray | memoryview) -> bytes:
        """The 32-byte tag of ``data`` (equal to ``hmac.digest(key, data, "sha256")``)."""
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()

    def verify(self, data: bytes | bytearray | memoryview, tag: bytes | bytearray | memoryview) -> bool:
        """Whether ``tag`` is the tag of ``data`` (constant-time compare)."""
        return hmac.compare_digest(self.sign(data), tag)

    def __repr__(self) -> str:
        return "PacketMac(<key hidden>)"


def load_key(path: str | os.PathLike | None = None, *, env: Mapping[str, str] | None = None) -> bytes | None:
    """The shared key: the bytes of the file ``path``, else of ``$SURROSIM_UDP_KEY``, else None.

    Surrounding whitespace (a trailing newline) is stripped; what remains is the key, byte
    for byte (a hex string is used as its characters, not decoded). Both ends must hold
    the same bytes.

    Parameters
    ----------
    path : str or path-like or None, default=None
        A key file; it must exist, be readable and hold at least 16 bytes.
    env : mapping or None, default=None
        Where to look for ``SURROSIM_UDP_KEY`` when no path is given (default ``os.environ``).

    Raises
    ------
    ValidationError
        The file cannot be read, or the key is shorter than 16 bytes.
    """
    if path is not None:
        p = Path(path)
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise ValidationError(f"key file {str(p)!r}: cannot be read ({exc.strerror or exc}); expected a file holding the shared UDP key.") from exc
        return _check_key(data.strip(), f"key file {str(p)!r}")
    value = (os.environ if env is None else env).get(KEY_ENV)
    if value is None or value == "":
        return None
    return _check_key(value.strip().encode("utf-8"), f"${KEY_ENV}")
