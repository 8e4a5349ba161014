"""The harness's side of the authenticated commands (docs/protocol.md): after every secured
frame (FW_CMD, REF_SEG_A, REF_SEG_B, REF_ORIGIN) a SEC_AUTH with the low byte of a 32-bit
freshness counter and 24 bits of AES-128-CMAC. The MAC comes from the `cryptography`
library, not from firmware_py's: a mistake on one side fails every frame instead of
agreeing with itself."""
from __future__ import annotations

from pathlib import Path

import can
from cryptography.hazmat.primitives.cmac import CMAC
from cryptography.hazmat.primitives.ciphers import algorithms

from firmware_py.secoc import FV_MAX, parse_key

from . import wire
from ..errors import UserError

SECURED = (wire.FW_CMD, wire.REF_SEG_A, wire.REF_SEG_B, wire.REF_ORIGIN)   # SEC_AUTH.PDU
SEC_AUTH, SEC_STATUS = "SEC_AUTH", "SEC_STATUS"


def read_key_file(path) -> bytes:
    """The 128-bit key of a key file (32 hex digits), or UserError in one line (the key
    itself is never shown)."""
    try:
        text = Path(path).read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise UserError(f"key file {path}: cannot read: {exc.strerror}") from None
    try:
        return parse_key(text)
    except ValueError as exc:
        raise UserError(f"key file {path}: {exc}") from None


def mac24(key: bytes, arb_id: int, data: bytes, fv: int) -> int:
    """The 24-bit MAC: the first 3 bytes of AES-CMAC over id (2 bytes big-endian), data,
    freshness (4 bytes big-endian)."""
    c = CMAC(algorithms.AES(key))
    c.update(arb_id.to_bytes(2, "big") + bytes(data) + fv.to_bytes(4, "big"))
    return int.from_bytes(c.finalize()[:3], "big")


class Signer:
    """One sender's freshness counter and key. `fv` is the last value used."""

    def __init__(self, key: bytes, fv: int = 0):
        if len(key) != 16:
            raise UserError("a key is 128 bits (16 bytes)")
        self._key = bytes(key)
        self.fv = fv

    def __repr__(self) -> str:          # never the key
        return f"Signer(fv={self.fv})"

    def resync(self, floor: int) -> None:
        """The firmware announced its floor (SEC_STATUS.FV): go on above it. A counter more
        than the 8-bit window (255) ahead of the floor (frames lost or held back on the
        way) would never be rebuilt right: it goes back to the floor, whose values the
        firmware has never accepted."""
        if floor > self.fv or self.fv - floor >= 255:
            self.fv = floor

    def authenticator(self, enc: wire.Encoder, msg: can.Message) -> can.Message:
        """The SEC_AUTH that follows the secured frame msg (the counter steps by one)."""
        if self.fv >= FV_MAX:
            raise UserError("the freshness counter is exhausted (0xFFFFFFFF): the firmware "
                            "accepts nothing more under this key; change the key")
        self.fv += 1
        name = wire.frame_name(msg.arbitration_id)
        return enc.encode(SEC_AUTH, PDU=SECURED.index(name), FV=self.fv & 0xFF,
                          MAC=mac24(self._key, msg.arbitration_id, bytes(msg.data), self.fv))
