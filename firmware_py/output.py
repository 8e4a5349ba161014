"""What the node sends: the TORQUE_CMD of every tick, the status (FW_STATUS, REF_ACK), the
telemetry (FW_TELEM_E, FW_TELEM_K), each with its own 4-bit rolling counter, and the
trace row of a control tick (TRACE_COLUMNS, docs/contracts.md).

Torques are computed in Q16 N*m and sent in mN*m, rounded half up (torque_frame).
"""
from __future__ import annotations

import itertools

from . import fx
from . import wire

TRACE_COLUMNS = ("tick", "state", "mode", "fault", "x", "y", "th", "xr", "yr", "thr",
                 "ex", "ey", "eth", "kx", "ky", "kth", "kd", "vc", "wc", "v", "w",
                 "tau_r", "tau_l", "drops", "foreign", "lag_us")
# the last three are the node's bus counters when the row was made: frames dropped so far
# (FW_STATUS.DROPS, unsaturated), frames of ids outside the protocol, the encoder lag (us)
ROW_COLUMNS = len(TRACE_COLUMNS) - 3
EX, KX = TRACE_COLUMNS.index("ex"), TRACE_COLUMNS.index("kx")
MASK48 = (1 << 48) - 1
_TORQUE_CMD = wire.TORQUE_CMD
_pack_torque = wire.pack_torque


SENT = (wire.TORQUE_CMD, wire.REF_ACK, wire.FW_STATUS, wire.FW_TELEM_E, wire.FW_TELEM_K,
        wire.SEC_STATUS)


def tx_counters() -> dict:
    """The rolling counter of each id the node sends, 0 first: next(tx[id]) is the id's
    next counter (0..15, then 0 again)."""
    return {arb_id: itertools.cycle(range(16)) for arb_id in SENT}


def to_mnm(tau_q16: int) -> int:
    """A torque in Q16 N*m as TORQUE_CMD's mN*m, rounded half up."""
    return (tau_q16 * 1000 + (1 << 15)) >> 16


def torque_frame(tx: dict, echo: int, tau_r_q16: int, tau_l_q16: int):
    """TORQUE_CMD: the torques, Q16 N*m, as its mN*m (to_mnm)."""
    return (_TORQUE_CMD, _pack_torque(next(tx[_TORQUE_CMD]), echo, to_mnm(tau_r_q16),
                                      to_mnm(tau_l_q16)))


def ack_frame(fw):
    """REF_ACK: the sequence number expected next, the free and the queued slots."""
    ref = fw.ref
    q = len(ref.queue)
    word = (next(fw.tx[wire.REF_ACK]) << 8) | (ref.next_seq << 12) \
        | ((ref.depth - q) << 16) | (q << 24)
    return (wire.REF_ACK, wire.seal(wire.REF_ACK, 4, word))


def sec_status_frame(fw):
    """SEC_STATUS: the freshness floor, the lockout, the failed authentications."""
    word = (next(fw.tx[wire.SEC_STATUS]) << 8) | fw.auth.status_word()
    return (wire.SEC_STATUS, wire.seal(wire.SEC_STATUS, 8, word))


def status_frames(fw):
    """FW_STATUS and REF_ACK (the counters saturate at 16 bits on the wire), and SEC_STATUS
    when the node has a key."""
    drops = fw.intake.drops if fw.intake.drops < 0xFFFF else 0xFFFF
    ovf = fw.sat.count if fw.sat.count < 0xFFFF else 0xFFFF
    word = (next(fw.tx[wire.FW_STATUS]) << 8) | (fw.state << 12) | (fw.mode << 14) \
        | (fw.fault << 16) | (drops << 24) | (ovf << 40) | ((fw.run_tick & 0xFF) << 56)
    out = [(wire.FW_STATUS, wire.seal(wire.FW_STATUS, 8, word)), ack_frame(fw)]
    if fw.auth is not None:
        out.append(sec_status_frame(fw))
    return out


def telem_e(fw):
    """FW_TELEM_E: the last tick's e_x, e_y and the heading error now."""
    ex, ey = fw.last[EX], fw.last[EX + 1]
    sh = 16 - wire.TELEM_E_BITS
    ex = fx.clamp(fx.rshift_round(ex, sh), -32768, 32767) & 0xFFFF
    ey = fx.clamp(fx.rshift_round(ey, sh), -32768, 32767) & 0xFFFF
    eth = (((((fw.ref.thr - fw.pose.th) & MASK48) >> 16) + (1 << 15)) >> 16) & 0xFFFF
    word = (next(fw.tx[wire.FW_TELEM_E]) << 8) | (ex << 16) | (ey << 32) | (eth << 48)
    return (wire.FW_TELEM_E, wire.seal(wire.FW_TELEM_E, 8, word))


def telem_k(fw):
    """FW_TELEM_K: the last tick's gains."""
    sh = 16 - wire.TELEM_K_BITS
    word = next(fw.tx[wire.FW_TELEM_K]) << 8
    for g, start in zip(fw.last[KX:KX + 4], (12, 25, 38, 51)):
        word |= fx.clamp(fx.rshift_round(g, sh), 0, 8191) << start
    return (wire.FW_TELEM_K, wire.seal(wire.FW_TELEM_K, 8, word))


def telemetry(fw):
    """Every telemetry_every-th tick: FW_STATUS, REF_ACK, FW_TELEM_E, FW_TELEM_K."""
    return status_frames(fw) + [telem_e(fw), telem_k(fw)]


def trace_row(fw):
    """The trace row of the node's last control tick: TRACE_COLUMNS, all ints, Q16 of SI
    units, angles wrapped to (-pi, pi], then the three bus counters (counts, us)."""
    r = fw.last
    r16, rad = fx.rshift_round, fx.bam_to_rad_q16
    return (r[0], r[1], r[2], r[3], r16(r[4], 16), r16(r[5], 16), rad(r[6] >> 16),
            r16(r[7], 16), r16(r[8], 16), rad(r[9] >> 16)) + r[10:] + (
                fw.intake.drops, fw.intake.foreign, fw.lag_us)
