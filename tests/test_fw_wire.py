"""The hand codec of firmware_py.wire against cantools and protocol/robot.dbc."""
from __future__ import annotations

import random
from pathlib import Path

import cantools
import pytest

from firmware_py import wire
from hil.report import metrics

DBC = cantools.database.load_file(str(Path(__file__).resolve().parent.parent / "protocol" /
                                      "robot.dbc"))
RNG = random.Random(11)


def raw_range(sig):
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def random_raw(msg):
    vals = {}
    for sig in msg.signals:
        lo, hi = raw_range(sig)
        vals[sig.name] = RNG.choice([lo, hi, 0, RNG.randint(lo, hi), RNG.randint(lo, hi)])
    return vals


def test_crc8_check_value():
    assert wire.crc8(b"123456789") == 0x4B
    assert wire.crc8(b"") == 0x00          # init 0xFF, xor-out 0xFF


def test_frame_crc_is_over_id_then_payload():
    data = bytes([0, 0x12, 0x34, 0x56])
    assert wire.frame_crc(0x210, data) == wire.crc8(bytes([0x10, 0x02, 0x12, 0x34, 0x56]))


def test_layouts_match_the_dbc():
    assert {m.frame_id for m in DBC.messages} == set(wire.FRAMES)
    for msg in DBC.messages:
        name, dlc, signals = wire.FRAMES[msg.frame_id]
        assert (name, dlc) == (msg.name, msg.length)
        want = {(s.name, s.start, s.length, s.is_signed) for s in msg.signals
                if s.name not in ("CRC", "CNT")}
        assert want == set(signals)
        assert all(s.byte_order == "little_endian" for s in msg.signals)
        crc, cnt = msg.get_signal_by_name("CRC"), msg.get_signal_by_name("CNT")
        assert (crc.start, crc.length, cnt.start, cnt.length) == (0, 8, 8, 4)


@pytest.mark.parametrize("msg", DBC.messages, ids=lambda m: m.name)
def test_hand_packed_frames_decode_with_cantools(msg):
    for _ in range(300):
        vals = random_raw(msg)
        cnt = RNG.randrange(16)
        vals_no_e2e = {k: v for k, v in vals.items() if k not in ("CRC", "CNT")}
        data = wire.pack(msg.frame_id, cnt, **vals_no_e2e)
        raw = DBC.decode_message(msg.frame_id, data, scaling=False, decode_choices=False)
        assert raw["CNT"] == cnt
        assert raw["CRC"] == wire.frame_crc(msg.frame_id, data)
        for k, v in vals_no_e2e.items():
            assert raw[k] == v, k
        phys = DBC.decode_message(msg.frame_id, data, decode_choices=False)
        for sig in msg.signals:
            if sig.name in vals_no_e2e:
                assert phys[sig.name] == pytest.approx(vals_no_e2e[sig.name] * sig.scale,
                                                       abs=1e-12)


@pytest.mark.parametrize("msg", DBC.messages, ids=lambda m: m.name)
def test_cantools_encoded_frames_unpack_by_hand(msg):
    for _ in range(300):
        vals = random_raw(msg)
        vals["CRC"] = 0
        data = bytearray(DBC.encode_message(msg.frame_id, vals, scaling=False))
        data[0] = wire.frame_crc(msg.frame_id, data)
        cnt, sig = wire.unpack(msg.frame_id, bytes(data))
        assert cnt == vals["CNT"]
        for k, v in sig.items():
            assert v == vals[k], k


def test_physical_values_through_cantools():
    # physical in (cantools scales) -> hand raw -> the scales docs/protocol.md states
    data = bytearray(DBC.encode_message(wire.POSE_FIX, {"CRC": 0, "CNT": 3, "X": -1.25,
                                                        "Y": 100.5, "TH": -3.141592653589793}))
    data[0] = wire.frame_crc(wire.POSE_FIX, data)
    _, sig = wire.unpack(wire.POSE_FIX, bytes(data))
    assert sig == {"X": -1.25 * 4096, "Y": 100.5 * 4096, "TH": -2048}
    data = wire.pack_torque(5, 9, -15000, 32767)
    assert DBC.decode_message(wire.TORQUE_CMD, data) == pytest.approx(
        {"CRC": data[0], "CNT": 5, "ECHO": 9, "TAU_R": -15.0, "TAU_L": 32.767})


def test_pack_torque_equals_generic_pack():
    for _ in range(2000):
        c, e = RNG.randrange(16), RNG.randrange(16)
        r, l = RNG.randint(-32768, 32767), RNG.randint(-32768, 32767)
        assert wire.pack_torque(c, e, r, l) == wire.pack(wire.TORQUE_CMD, c, ECHO=e, TAU_R=r,
                                                          TAU_L=l)


def test_unpack_rejects_bad_frames():
    good = wire.pack(wire.WHEEL_ENC, 1, ENC_R=123, ENC_L=456)
    wire.unpack(wire.WHEEL_ENC, good)
    for bit in range(64):                      # CRC8 catches every single-bit error
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(wire.WireError, match="CRC"):
            wire.unpack(wire.WHEEL_ENC, bytes(bad))
    with pytest.raises(wire.WireError, match="length"):
        wire.unpack(wire.WHEEL_ENC, good[:7])
    with pytest.raises(wire.WireError, match="length"):
        wire.unpack(wire.WHEEL_ENC, b"")
    with pytest.raises(wire.WireError, match="unknown"):
        wire.unpack(0x7FF, good)
    # the same bytes under another id fail the CRC (the id is part of it)
    with pytest.raises(wire.WireError, match="CRC"):
        wire.unpack(wire.POSE_FIX, good)


def test_seal_equals_generic_pack():
    for _ in range(500):
        x, y, th = RNG.randint(-(1 << 19), (1 << 19) - 1), RNG.randint(0, 5), RNG.randrange(4096)
        word = (3 << 8) | ((x & 0xFFFFF) << 12) | (y << 32) | (th << 52)
        assert wire.seal(wire.POSE_FIX, 8, word) == wire.pack(wire.POSE_FIX, 3, X=x, Y=y,
                                                               TH=th)


def test_bus_load_at_1_khz_is_below_35_percent():
    """docs/protocol.md's table: 1 kHz ticks, 100 Hz pose, telemetry every 10 ticks."""
    per_s = {"WHEEL_ENC": 1000, "TORQUE_CMD": 1000, "POSE_FIX": 100, "FW_STATUS": 100,
             "REF_ACK": 110, "FW_TELEM_E": 100, "FW_TELEM_K": 100, "PLANT_STATUS": 10,
             "REF_SEG_A": 10, "REF_SEG_B": 10, "FW_CMD": 1}
    bits = sum(metrics.can_frame_bits_worst(DBC.get_message_by_name(n).length) * r
               for n, r in per_s.items())
    assert bits == 318385
    assert bits / 1e6 <= 0.35
