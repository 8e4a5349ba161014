"""The bus-level faults of a scenario's `[faults]` table (and of `hil run --fault`), parsed and
range-checked in one place: what a real CAN segment does to frames between two nodes. The
harness's bus layer (hil.bus.faults) acts on them; the scenario loader refuses a bad value with
`file: faults.field: ...` where the file is read, so no command meets an unchecked one.

    drop=P            each frame lost with probability P
    delay_ms=D        each frame held back D ms
    dup=P             each frame delivered twice with probability P
    reorder=P         with probability P a frame is held and delivered after the next frame
    corrupt=P         with probability P one random payload bit is flipped
    silence=T0:DT     nothing passes in [T0, T0+DT) s (a cable pulled, a bus-off node)
    babble=ID:HZ[:T0] a foreign node floods id ID (hex ok) at HZ frames/s (from T0 s on)
    ids=ID,ID,...     restrict drop/delay/dup/reorder/corrupt to these ids (default: all)
    seed=K            the seed of the fault draws
"""
from __future__ import annotations

import dataclasses

BUS_FAULTS = ("drop", "delay_ms", "dup", "reorder", "corrupt", "silence", "babble", "ids")


class BusFaultError(ValueError):
    """A bad value: `field` names it, str() is "fault FIELD: what is wrong"."""

    def __init__(self, field: str, problem: str):
        super().__init__(f"fault {field}: {problem}")
        self.field, self.problem = field, problem


@dataclasses.dataclass(frozen=True)
class BusFaultSpec:
    drop: float = 0.0
    delay_ms: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    silence: tuple[float, float] | None = None
    babble: tuple[int, float] | None = None
    babble_from_s: float = 0.0
    ids: frozenset[int] | None = None
    seed: int = 0

    @property
    def active(self) -> bool:
        return any((self.drop, self.delay_ms, self.dup, self.reorder, self.corrupt,
                    self.silence, self.babble))


def _prob(name: str, text) -> float:
    try:
        p = float(text)
    except (TypeError, ValueError):
        raise BusFaultError(name, f"{text!r} is not a number") from None
    if not 0.0 <= p <= 1.0:
        raise BusFaultError(name, f"probability must be in [0, 1], got {p}")
    return p


def _int_id(name: str, text) -> int:
    try:
        v = int(str(text), 0)
    except ValueError:
        raise BusFaultError(name, f"{text!r} is not a CAN id (e.g. 0x7ff)") from None
    if not 0 <= v <= 0x7FF:
        raise BusFaultError(name, f"CAN id {v:#x} is not an 11-bit id")
    return v


def _pair(name: str, text, first=float) -> tuple:
    parts = list(text) if isinstance(text, (list, tuple)) else str(text).split(":")
    if len(parts) != 2:
        raise BusFaultError(name, f"expected A:B, got {text!r}")
    try:
        a, b = first(parts[0]), float(parts[1])
    except (TypeError, ValueError) as exc:
        why = exc.problem if isinstance(exc, BusFaultError) else exc
        raise BusFaultError(name, f"{text!r}: {why}") from None
    if b < 0:
        raise BusFaultError(name, f"{text!r}: second value must be >= 0")
    return a, b


def parse(items: dict, seed: int = 0) -> BusFaultSpec:
    """From a scenario [faults] table or parsed --fault NAME=VALUE pairs (names that are no
    bus fault are left to their owners). Raises BusFaultError."""
    kw: dict = {"seed": seed}
    for name, val in items.items():
        if name == "seed":
            try:
                kw["seed"] = int(val)
            except (TypeError, ValueError):
                raise BusFaultError("seed", f"{val!r} is not an integer") from None
            if not 0 <= kw["seed"] < 2**63:
                raise BusFaultError("seed", f"must be in [0, 2^63), got {val!r}")
            continue
        if name not in BUS_FAULTS:
            continue
        if name in ("drop", "dup", "reorder", "corrupt"):
            kw[name] = _prob(name, val)
        elif name == "delay_ms":
            try:
                kw[name] = float(val)
            except (TypeError, ValueError):
                raise BusFaultError(name, f"{val!r} is not a number") from None
            if not 0 <= kw[name] <= 10_000:
                raise BusFaultError(name, f"must be in [0, 10000], got {val}")
        elif name == "silence":
            kw[name] = _pair(name, val)
        elif name == "babble":
            parts = list(val) if isinstance(val, (list, tuple)) else str(val).split(":")
            if len(parts) == 3:
                try:
                    kw["babble_from_s"] = float(parts[2])
                except (TypeError, ValueError):
                    raise BusFaultError(name, f"{val!r}: T0 {parts[2]!r} is not a number") from None
                if not 0 <= kw["babble_from_s"] <= 1e6:
                    raise BusFaultError(name, f"{val!r}: T0 must be >= 0 s")
                parts = parts[:2]
            kw[name] = _pair(name, parts, first=lambda s: _int_id("babble", s))
        elif name == "ids":
            vals = val if isinstance(val, (list, tuple)) else str(val).split(",")
            kw[name] = frozenset(_int_id("ids", v) for v in vals if str(v).strip())
    return BusFaultSpec(**kw)
