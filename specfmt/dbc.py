"""protocol/robot.dbc, the wire format, loaded once for the packages that read it through
cantools (the plant and the harness; the firmware packs by hand and tests check it
against this): the database, frame ids by name, and the VAL_ tables of the enumerated
signals (states, modes, commands, faults).

Ids, lengths, bit layouts and VAL_ tables come from the DBC's layout: cantools' reading of
it, saved in protocol/robot_layout.json with the DBC's sha256 (`python -m specfmt.dbc`
writes it; a test checks it is cantools' reading of the DBC as it is). A process that needs
no more (the plant) then never imports cantools, ~0.3 s of CPU on the host and ~15 s in an
emulated guest; a saved layout of another DBC is not used: cantools reads the DBC."""
from __future__ import annotations

import functools
import hashlib
import json
import typing
from pathlib import Path

if typing.TYPE_CHECKING:
    import cantools

DBC_PATH = Path(__file__).resolve().parent.parent / "protocol" / "robot.dbc"
LAYOUT_PATH = DBC_PATH.with_name("robot_layout.json")


@functools.lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    import cantools
    return cantools.database.load_file(str(DBC_PATH))


class Signal(typing.NamedTuple):
    name: str
    start: int
    length: int
    is_signed: bool
    byte_order: str                 # cantools' words: little_endian / big_endian
    choices: dict[str, int]         # the VAL_ table, {name: raw value}


class Message(typing.NamedTuple):
    name: str
    frame_id: int
    length: int
    senders: tuple[str, ...]
    signals: tuple[Signal, ...]

    def signal(self, name: str) -> Signal:
        return next(s for s in self.signals if s.name == name)


def read_layout(db) -> dict:
    """The layout of a cantools database, as robot_layout.json holds it (messages in the
    DBC's order)."""
    return {"messages": [
        {"name": m.name, "frame_id": m.frame_id, "length": m.length, "senders": list(m.senders),
         "signals": [{"name": s.name, "start": s.start, "length": s.length,
                      "is_signed": s.is_signed, "byte_order": s.byte_order,
                      "choices": {str(n): int(v) for v, n in (s.choices or {}).items()}}
                     for s in m.signals]}
        for m in db.messages]}


def dbc_sha256() -> str:
    return hashlib.sha256(DBC_PATH.read_bytes()).hexdigest()


def saved_layout() -> dict | None:
    """robot_layout.json when it was made from the DBC as it is now, else None."""
    try:
        saved = json.loads(LAYOUT_PATH.read_text())
    except (OSError, ValueError):
        return None
    return saved if isinstance(saved, dict) and saved.get("dbc_sha256") == dbc_sha256() else None


def write_layout() -> Path:
    LAYOUT_PATH.write_text(json.dumps({"dbc_sha256": dbc_sha256(), **read_layout(database())},
                                      indent=1) + "\n")
    return LAYOUT_PATH


@functools.lru_cache(maxsize=1)
def messages() -> dict[str, Message]:
    """Every message of the DBC by name: from the saved layout, else from cantools."""
    layout = saved_layout() or read_layout(database())
    return {m["name"]: Message(m["name"], m["frame_id"], m["length"], tuple(m["senders"]),
                               tuple(Signal(**s) for s in m["signals"]))
            for m in layout["messages"]}


@functools.lru_cache(maxsize=1)
def _by_id() -> dict[int, Message]:
    return {m.frame_id: m for m in messages().values()}


def message_by_id(can_id: int) -> Message:
    """KeyError for an id the DBC does not have (one dict lookup: the receivers ask it of
    every frame, foreign ones included)."""
    return _by_id()[can_id]


def frame_id(name: str) -> int:
    return messages()[name].frame_id


def choices(frame: str, signal: str) -> dict[str, int]:
    """The VAL_ table of one signal as {name: raw value}, e.g. choices("FW_STATUS", "STATE")
    -> {"DISARMED": 0, "ARMED": 1, "FAULT": 2}."""
    return dict(messages()[frame].signal(signal).choices)


def names(frame: str, signal: str) -> tuple[str, ...]:
    """The VAL_ names of a signal indexed by value (values 0..n-1, as every enum here)."""
    c = choices(frame, signal)
    out = tuple(sorted(c, key=c.get))
    if [c[n] for n in out] != list(range(len(out))):
        raise ValueError(f"{frame}.{signal}: VAL_ values are not 0..{len(out) - 1}")
    return out


if __name__ == "__main__":
    print(f"wrote {write_layout()}")
