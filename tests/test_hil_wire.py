"""The harness's cantools codec and its bus-log analysis on hand-made frame sequences."""
import can
import numpy as np
import pytest

from hil.bus import wire
from hil.report import buslog


def test_crc8_j1850_check_value():
    # The catalogue check value of CRC-8/SAE-J1850 over "123456789".
    assert wire.crc8_j1850(b"123456789") == 0x4B


def test_encode_decode_round_trip_with_counter_and_crc():
    enc = wire.Encoder()
    msgs = [enc.encode(wire.TORQUE_CMD, ECHO=i % 16, TAU_R=1.234, TAU_L=-15.0) for i in range(18)]
    assert [m.arbitration_id for m in msgs] == [256] * 18
    cnts = [m.data[1] & 0xF for m in msgs]
    assert cnts == [i % 16 for i in range(18)]
    name, sig = wire.decode(msgs[3])
    assert name == wire.TORQUE_CMD
    assert sig["ECHO"] == 3 and sig["TAU_R"] == pytest.approx(1.234) and sig["TAU_L"] == -15.0
    bad = bytearray(msgs[3].data)
    bad[4] ^= 1
    with pytest.raises(wire.BadFrame, match="CRC"):
        wire.decode(can.Message(arbitration_id=256, data=bytes(bad), is_extended_id=False))
    with pytest.raises(wire.BadFrame, match="unknown"):
        wire.decode(can.Message(arbitration_id=0x7FF, data=b"\0", is_extended_id=False))


def _lockstep_log(n, latency, miss=()):
    """WHEEL_ENC every ms, each answered by a TORQUE_CMD `latency` later, except ticks in miss."""
    enc = wire.Encoder()
    out = []
    for k in range(n):
        t = k * 1e-3
        m = enc.encode(wire.WHEEL_ENC, ENC_R=k, ENC_L=k)
        m.timestamp = t
        out.append(m)
        if k not in miss:
            c = enc.encode(wire.TORQUE_CMD, ECHO=k % 16, TAU_R=k * 0.001, TAU_L=-k * 0.001)
            c.timestamp = t + latency
            out.append(c)
    return out


def test_latencies_torques_and_bus_load_from_a_log(tmp_path):
    msgs = _lockstep_log(100, 2e-4, miss={10, 11})
    lat = buslog.round_trip_latencies(msgs)
    assert lat.size == 98 and lat == pytest.approx(np.full(98, 2e-4))
    tau = buslog.torques(msgs)
    assert tau.shape == (98, 2) and tau[-1] == pytest.approx([0.099, -0.099])
    # per tick: one 8-byte frame (135 bits worst case) + 98/100 of a 6-byte frame (115 bits)
    load = buslog.bus_load_per_tick(msgs, n_ticks=100, dt=1e-3)
    assert load["bus_load"] == pytest.approx((100 * 135 + 98 * 115) / 0.1 / 1e6)
    # the same through a candump log file
    path = tmp_path / "bus.log"
    with can.Logger(str(path)) as log:
        for m in msgs:
            m.channel = "vcan0"
            log.on_message_received(m)
    back = buslog.read_log(path)
    assert buslog.torque_frames(back) == buslog.torque_frames(msgs)
    assert buslog.frame_counts(back) == {"TORQUE_CMD": 98, "WHEEL_ENC": 100}
