"""The plant's wire: CRC8 J1850, counters, cantools agreement, TORQUE_CMD checks."""
import pytest

from plant_sim import wire

DB = wire.database()


def crc8_bitwise(data: bytes) -> int:
    """SAE J1850 written out bit by bit, independent of the table version."""
    crc = 0xFF
    for byte in data:
        for i in range(7, -1, -1):
            bit = (byte >> i) & 1
            top = (crc >> 7) & 1
            crc = (crc << 1) & 0xFF
            if top ^ bit:
                crc ^= 0x1D
    return crc ^ 0xFF


def test_crc_check_value_and_agreement():
    assert wire.crc8_j1850(b"123456789") == 0x4B
    assert crc8_bitwise(b"123456789") == 0x4B
    for n in range(0, 40):
        data = bytes((i * 37 + n * 11) & 0xFF for i in range(n))
        assert wire.crc8_j1850(data) == crc8_bitwise(data)


def test_frame_crc_covers_the_id_little_endian():
    data = bytes([0, 0x21, 1, 2, 3, 4, 5, 6])
    assert wire.frame_crc(0x110, data) == crc8_bitwise(bytes([0x10, 0x01, 0x21, 1, 2, 3, 4, 5, 6]))
    assert wire.frame_crc(0x110, data) != wire.frame_crc(0x120, data)


def test_sent_frames_decode_with_cantools_and_count():
    tx = wire.Transmitter()
    for k in range(40):
        d = tx.wheel_enc(k * 1000, (1 << 24) - 1 - k, flags=k & 3)
        sig = DB.decode_message(wire.WHEEL_ENC, d)
        assert sig["CNT"] == k % 16 and sig["ENC_R"] == k * 1000
        assert sig["ENC_L"] == (1 << 24) - 1 - k and sig["FLAGS"] == k & 3
        assert wire.check_frame(wire.WHEEL_ENC, d)
    d = tx.pose_fix(-4096, 8192 * 3 + 1, 1024)
    sig = DB.decode_message(wire.POSE_FIX, d)
    assert sig["X"] == -1.0 and sig["Y"] == pytest.approx(6 + 1 / 4096)
    assert sig["TH"] == pytest.approx(1024 * 2 * 3.141592653589793 / 4096)
    d = tx.plant_status(wire.PLANT_FINISHED, 3, 30000)
    sig = DB.decode_message(wire.PLANT_STATUS, d, decode_choices=False)
    assert (sig["STATE"], sig["WDOG_TRIPS"], sig["TICK"]) == (2, 3, 30000)


def torque_frame(cnt, echo, tr, tl):
    raw = DB.get_message_by_frame_id(wire.TORQUE_CMD).encode(
        {"CRC": 0, "CNT": cnt, "ECHO": echo, "TAU_R": tr, "TAU_L": tl})
    return wire.seal(wire.TORQUE_CMD, raw)


def test_torque_receiver_accepts_good_and_counts_bad():
    rx = wire.TorqueReceiver()
    cmd = rx.accept(torque_frame(0, 5, 1.25, -14.999))
    assert cmd == wire.TorqueCmd(0, 5, 1.25, -14.999)
    bad = bytearray(torque_frame(1, 6, 1.0, 1.0))
    bad[3] ^= 0x04
    assert rx.accept(bytes(bad)) is None and rx.bad_crc == 1
    assert rx.accept(torque_frame(1, 6, 1.0, 1.0)[:5]) is None and rx.bad_length == 1
    assert rx.accept(torque_frame(1, 6, 1.0, 1.0)) is not None
    assert rx.accept(torque_frame(1, 6, 1.0, 1.0)) is None       # repeated counter
    assert rx.bad_counter == 1
    assert rx.accept(torque_frame(3, 7, 1.0, 1.0)) is not None   # one frame lost: ok
    assert rx.accept(torque_frame(9, 8, 1.0, 1.0)) is None       # jump: rejected
    assert rx.accept(torque_frame(10, 9, 1.0, 1.0)) is not None  # resynchronised
    assert rx.rejected == 4


def test_fw_status_state():
    m = DB.get_message_by_frame_id(wire.FW_STATUS)
    raw = m.encode({"CRC": 0, "CNT": 3, "STATE": 1, "MODE": 1, "FAULT": 0, "DROPS": 0,
                    "OVERFLOWS": 0, "TICK": 0}, scaling=False)
    good = wire.seal(wire.FW_STATUS, raw)
    assert wire.fw_status_state(good) == wire.FW_ARMED
    assert wire.fw_status_state(raw) is None or raw[0] == good[0]
    assert wire.fw_status_state(good[:7]) is None


def test_hand_packer_agrees_with_cantools():
    import random
    rnd = random.Random(5)
    for can_id in (wire.WHEEL_ENC, wire.POSE_FIX, wire.PLANT_STATUS, wire.TORQUE_CMD):
        msg = DB.get_message_by_frame_id(can_id)
        packer = wire.Packer(can_id)
        for _ in range(200):
            vals = {}
            for sig in msg.signals:
                lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
                hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
                vals[sig.name] = rnd.choice((lo, hi, 0, rnd.randint(lo, hi)))
            data = packer.pack(vals)
            assert data == msg.encode(vals, scaling=False), (msg.name, vals)
            assert packer.unpack(data) == msg.decode(data, scaling=False, decode_choices=False)
    with pytest.raises(ValueError):
        wire.Packer(wire.POSE_FIX).pack({"X": 1 << 19})
