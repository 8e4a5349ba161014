"""protocol/robot.dbc, the wire format, loaded once for the packages that read it through
cantools (the plant and the harness; the firmware packs by hand and tests check it
against this): the database, frame ids by name, and the VAL_ tables of the enumerated
signals (states, modes, commands, faults)."""
from __future__ import annotations

import functools
from pathlib import Path

import cantools

DBC_PATH = Path(__file__).resolve().parent.parent / "protocol" / "robot.dbc"


@functools.lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH))


def frame_id(name: str) -> int:
    return database().get_message_by_name(name).frame_id


def choices(frame: str, signal: str) -> dict[str, int]:
    """The VAL_ table of one signal as {name: raw value}, e.g. choices("FW_STATUS", "STATE")
    -> {"DISARMED": 0, "ARMED": 1, "FAULT": 2}."""
    sig = database().get_message_by_name(frame).get_signal_by_name(signal)
    return {str(name): int(value) for value, name in sig.choices.items()}


def names(frame: str, signal: str) -> tuple[str, ...]:
    """The VAL_ names of a signal indexed by value (values 0..n-1, as every enum here)."""
    c = choices(frame, signal)
    out = tuple(sorted(c, key=c.get))
    if [c[n] for n in out] != list(range(len(out))):
        raise ValueError(f"{frame}.{signal}: VAL_ values are not 0..{len(out) - 1}")
    return out
