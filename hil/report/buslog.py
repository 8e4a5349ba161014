"""What the recorded bus says: torque commands in order, lockstep round-trip latencies and
the bus load, from a python-can log (candump .log, .blf, .asc) or a list of messages."""
from __future__ import annotations

from pathlib import Path

import can
import numpy as np

from ..bus import wire
from . import metrics


def read_log(path) -> list[can.Message]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(path)
    return [m for m in can.LogReader(str(path)) if not m.is_error_frame]


def torque_frames(messages) -> list[bytes]:
    """Raw payloads of every TORQUE_CMD, in bus order (for byte-identical comparisons)."""
    tid = wire.frame_id(wire.TORQUE_CMD)
    return [bytes(m.data) for m in messages if m.arbitration_id == tid]


def loop_torque_frames(messages) -> list[bytes]:
    """The TORQUE_CMD payloads of the control loop: as many as there were WHEEL_ENC frames,
    in order. (After the run a still-armed firmware may add a zero-torque frame when it
    declares the encoders stale; that one is not part of the loop.)"""
    eid = wire.frame_id(wire.WHEEL_ENC)
    n = sum(1 for m in messages if m.arbitration_id == eid)
    return torque_frames(messages)[:n]


def torques(messages, loop_only: bool = False) -> np.ndarray:
    """(n, 2) array of (TAU_R, TAU_L) in N*m decoded with cantools, one row per TORQUE_CMD
    (only the control loop's with loop_only)."""
    tid = wire.frame_id(wire.TORQUE_CMD)
    payloads = loop_torque_frames(messages) if loop_only else torque_frames(messages)
    out = []
    for data in payloads:
        _, sig = wire.decode(can.Message(arbitration_id=tid, data=data, is_extended_id=False))
        out.append((sig["TAU_R"], sig["TAU_L"]))
    return np.array(out, dtype=float).reshape(-1, 2)


def running_window(messages) -> tuple[float, float] | None:
    """Timestamps of the first and last WHEEL_ENC: the part of the log where the loop ran
    (cia402 profile: the first and last SYNC the plant integrated on)."""
    eid = wire.frame_id(wire.WHEEL_ENC)
    ts = [m.timestamp for m in messages if m.arbitration_id == eid]
    if not ts:
        ts = [m.timestamp for m in cia402_loop_syncs(messages)]
    return (ts[0], ts[-1]) if ts else None


CIA402_SYNC = 0x080
_PLANT_RUNNING, _PLANT_FINISHED = 1, 2


def cia402_loop_syncs(messages) -> list:
    """The SYNCs of a cia402-profile run that each integrated one plant tick: those after
    PLANT_STATUS(RUNNING) (sent on the SYNC of tick 0) up to PLANT_STATUS(FINISHED)."""
    sid = wire.frame_id(wire.PLANT_STATUS)
    out, running = [], False
    for m in messages:
        if m.arbitration_id == sid and len(m.data) > 1:
            state = m.data[1] >> 4
            if state == _PLANT_RUNNING:
                running = True
            elif state == _PLANT_FINISHED and running:
                break
        elif running and m.arbitration_id == CIA402_SYNC:
            out.append(m)
    return out


def _cia402_bus_load(messages, n_ticks: int, dt: float, bitrate: float) -> dict:
    """bus_load_per_tick of a cia402-profile log: every frame from the SYNC of tick 0 (the
    last one before PLANT_STATUS(RUNNING)) up to the SYNC after the last tick, excluded."""
    none = {"bus_load": None, "bits_per_tick": None, "frames_per_tick": None}
    loop = cia402_loop_syncs(messages)
    sid = wire.frame_id(wire.PLANT_STATUS)
    run = next((i for i, m in enumerate(messages) if m.arbitration_id == sid
                and len(m.data) > 1 and m.data[1] >> 4 == _PLANT_RUNNING), None)
    if not loop or run is None:
        return none
    starts = [i for i in range(run) if messages[i].arbitration_id == CIA402_SYNC]
    if not starts:
        return none
    end = next(i for i in range(run, len(messages)) if messages[i] is loop[-1])
    sel = messages[starts[-1]:end]
    bits = sum(metrics.can_frame_bits_worst(m.dlc, m.is_extended_id) for m in sel)
    return {"bus_load": bits / (n_ticks * dt * bitrate), "bits_per_tick": bits / n_ticks,
            "frames_per_tick": len(sel) / n_ticks, "bitrate": bitrate,
            "bus_load_exact": exact_bits(sel) / (n_ticks * dt * bitrate)}


def exact_bits(messages) -> int:
    """Bits on the wire of these frames with the stuff bits their own bits need (what
    can-utils' `canbusload -e` counts; hil.bus.timing), error frames excluded."""
    from ..bus.timing import message_bits
    return sum(message_bits(m) for m in messages if not m.is_error_frame)


def _is_torque_rpdo(m) -> bool:
    """An RPDO1 (0x201..0x27F, 4 bytes: the target torque(s) of a drive in both layouts),
    not a harness frame of protocol/robot.dbc in that range (REF_ACK 0x210)."""
    return (0x201 <= m.arbitration_id <= 0x27F and len(m.data) == 4
            and wire.frame_name(m.arbitration_id) is None)


def cia402_round_trips(messages) -> np.ndarray:
    """cia402 profile: seconds from each SYNC until every drive has its torque RPDO1 of
    that cycle (the last of them after the SYNC: two single-axis drives, or the one of a
    dual-axis drive; the drives are those whose RPDO1 the log holds)."""
    drives = len({m.arbitration_id for m in messages if _is_torque_rpdo(m)})
    lat, t0, n = [], None, 0
    for m in messages:
        if m.arbitration_id == CIA402_SYNC:
            t0, n = m.timestamp, 0
        elif t0 is not None and _is_torque_rpdo(m):
            n += 1
            if n == drives:
                lat.append(m.timestamp - t0)
                t0 = None
    return np.array(lat, dtype=float)


def round_trip_latencies(messages) -> np.ndarray:
    """Seconds from each WHEEL_ENC to the first later TORQUE_CMD whose ECHO is its CNT
    (bytes 1 low nibble and high nibble in the DBC layout), measured on the recorder's clock.
    A WHEEL_ENC answered by none (a miss) contributes nothing here. A cia402-profile log
    (no WHEEL_ENC) gives cia402_round_trips."""
    eid = wire.frame_id(wire.WHEEL_ENC)
    tid = wire.frame_id(wire.TORQUE_CMD)
    if not any(m.arbitration_id == eid for m in messages):
        return cia402_round_trips(messages)
    pending: dict[int, float] = {}
    lat = []
    for m in messages:
        if m.arbitration_id == eid:
            pending[m.data[1] & 0xF] = m.timestamp
        elif m.arbitration_id == tid:
            echo = (m.data[1] >> 4) & 0xF
            t0 = pending.pop(echo, None)
            if t0 is not None:
                lat.append(m.timestamp - t0)
    return np.array(lat, dtype=float)


def frame_counts(messages) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in messages:
        name = wire.frame_name(m.arbitration_id) or f"0x{m.arbitration_id:X}"
        counts[name] = counts.get(name, 0) + 1
    return dict(sorted(counts.items()))


def bus_load_per_tick(messages, n_ticks: int, dt: float, bitrate: float = 1e6) -> dict:
    """Bus load at the control rate: the worst-case stuffed bits of every frame sent while
    the loop ran (first WHEEL_ENC to the answer of the last one and the telemetry sent with
    it) over n_ticks * dt of simulated time. In lockstep the wall clock runs
    slower or faster than the control period, so the simulated duration is the one a real
    bus at that control rate would see."""
    eid, tid = wire.frame_id(wire.WHEEL_ENC), wire.frame_id(wire.TORQUE_CMD)
    first = next((i for i, m in enumerate(messages) if m.arbitration_id == eid), None)
    if first is None and n_ticks > 0:
        return _cia402_bus_load(messages, n_ticks, dt, bitrate)
    if first is None or n_ticks <= 0:
        return {"bus_load": None, "bits_per_tick": None, "frames_per_tick": None}
    # to the TORQUE_CMD answering the last WHEEL_ENC (and whatever that tick sent with it),
    # not what the nodes say after the run, which depends on how fast they were stopped
    n_enc = sum(1 for m in messages if m.arbitration_id == eid)
    last, seen = len(messages) - 1, 0
    for i in range(first, len(messages)):
        if messages[i].arbitration_id == tid:
            seen += 1
            if seen == n_enc:
                last = i
                break
    while last + 1 < len(messages) and messages[last + 1].arbitration_id not in (eid, tid) \
            and wire.frame_name(messages[last + 1].arbitration_id) in (
                wire.FW_STATUS, wire.REF_ACK, wire.FW_TELEM_E, wire.FW_TELEM_K, "SEC_STATUS"):
        last += 1
    sel = messages[first:last + 1]
    bits = sum(metrics.can_frame_bits_worst(m.dlc, m.is_extended_id) for m in sel)
    duration = n_ticks * dt
    return {
        "bus_load": bits / (duration * bitrate),
        "bits_per_tick": bits / n_ticks,
        "frames_per_tick": len(sel) / n_ticks,
        "bitrate": bitrate,
        "bus_load_exact": exact_bits(sel) / (duration * bitrate),
    }
