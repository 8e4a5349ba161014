"""Authenticated commands in the firmware (firmware_py/secoc.py, its C twin): refused
without their authenticator, accepted with it, never twice; an unauthenticated DISARM
honoured; the lockout; the freshness floor across a restart and its resynchronisation;
the end of the counter; both twins the same on fuzzed keyed traffic. Without a key the
node is the one it always was (SEC_AUTH is a frame for someone else)."""
from __future__ import annotations

import pytest

from firmware_py import controller as ctl
from firmware_py import secoc
from firmware_py import wire as fw_wire
from hil.bus import wire
from hil.report import metrics
from hil.errors import UserError
from hil.studies.fuzz import fuzz_twins
from hil.bus.secoc import Signer

KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
OTHER = bytes.fromhex("f0e0d0c0b0a090807060504030201000")


def _make(kind, table, key=KEY, **auth):
    if kind == "c":
        from firmware_c.binding import CFirmware, available
        ok, why = available()
        if not ok:
            pytest.skip(why)
        fw = CFirmware(table)
    else:
        fw = ctl.Firmware(table)
    if key is not None:
        fw.set_key(key, **auth)
    return fw


def _queued(fw):
    return len(fw.queue) if isinstance(fw, ctl.Firmware) else fw.queued


def _counters(fw):
    return fw.auth.counters() if isinstance(fw.auth, secoc.Auth) else fw.auth_counters()


class Owner:
    """The harness side: frames and their authenticators."""

    def __init__(self, key=KEY, fv=0):
        self.enc = wire.Encoder()
        self.signer = Signer(key, fv) if key is not None else None

    def frames(self, name, signed=True, **sig):
        msg = self.enc.encode(name, **sig)
        out = [(msg.arbitration_id, bytes(msg.data))]
        if signed and self.signer is not None:
            a = self.signer.authenticator(self.enc, msg)
            out.append((a.arbitration_id, bytes(a.data)))
        return out

    def arm_sequence(self, signed=True):
        out = self.frames("FW_CMD", signed, CMD=wire.CMD_RESET_REF)
        out += self.frames("REF_ORIGIN", signed)
        out += self.frames("REF_SEG_A", signed, SEQ=0, DUR=60000, V_R=0.5)
        out += self.frames("REF_SEG_B", signed, SEQ=0)
        out += self.frames("FW_CMD", signed, CMD=wire.CMD_ARM)
        return out


def feed(fw, frames, t0=0, step=1000):
    out = []
    for i, (arb, data) in enumerate(frames):
        out += fw.on_frame(arb, data, t0 + i * step)
    return out


def sec_status(out):
    got = [fw_wire.unpack(arb, data)[1] for arb, data in out if arb == fw_wire.SEC_STATUS]
    return got[-1] if got else None


KINDS = ["py", "c"]


@pytest.mark.parametrize("kind", KINDS)
def test_without_a_key_nothing_changes(kind, paper_flut):
    fw = _make(kind, paper_flut.read_bytes(), key=None)
    out = feed(fw, Owner().arm_sequence())      # the authenticators are someone else's
    assert fw.state == ctl.STATE_ARMED
    assert fw.ignored == 5 and fw.drops == 0
    assert all(arb != fw_wire.SEC_STATUS for arb, _ in out)


@pytest.mark.parametrize("kind", KINDS)
def test_unauthenticated_commands_are_refused_and_authenticated_ones_act(kind, paper_flut):
    fw = _make(kind, paper_flut.read_bytes())
    feed(fw, Owner(key=None).arm_sequence())
    assert fw.state == ctl.STATE_DISARMED and _queued(fw) == 0
    c = _counters(fw)
    assert c["auth_accepted"] == 0 and c["auth_unauthenticated"] == 1   # the FW_CMD replaced
    owner = Owner()
    out = feed(fw, owner.arm_sequence(), t0=3 * 10**6)   # after the E2E counters' timeout
    assert fw.state == ctl.STATE_ARMED
    c = _counters(fw)
    assert c["auth_accepted"] == 5 and c["auth_failed"] == 0 and c["auth_floor"] == 5
    assert sec_status(out)["FV"] == 5            # announced with the status of the arm


@pytest.mark.parametrize("kind", KINDS)
def test_replayed_and_forged_commands_are_refused(kind, paper_flut):
    fw = _make(kind, paper_flut.read_bytes())
    owner = Owner()
    recorded = owner.arm_sequence()
    feed(fw, recorded)
    assert fw.state == ctl.STATE_ARMED
    feed(fw, owner.frames("FW_CMD", CMD=wire.CMD_DISARM), t0=10**6)
    assert fw.state == ctl.STATE_DISARMED
    # the recorded sequence again, after the E2E counters' timeout (a patient attacker)
    out = feed(fw, recorded, t0=5 * 10**6)
    assert fw.state == ctl.STATE_DISARMED and _queued(fw) == 1   # not reset either
    c = _counters(fw)
    assert c["auth_failed"] == 5 and c["auth_accepted"] == 6
    assert sec_status(out)["FV"] == 6 and sec_status(out)["FAILS"] == 5
    # a forged ARM with a valid CRC: the attacker's key, a flipped MAC bit, a random MAC
    attacker = Owner(key=OTHER, fv=6)
    forged = attacker.frames("FW_CMD", CMD=wire.CMD_ARM)
    arb, data = owner.frames("FW_CMD", CMD=wire.CMD_ARM)[1]
    flipped = bytearray(data)
    flipped[4] ^= 0x10
    flipped[0] = wire.frame_crc(arb, bytes(flipped))
    owner.enc.encode("FW_CMD")
    feed(fw, forged + [owner.frames("FW_CMD", signed=False, CMD=wire.CMD_ARM)[0],
                       (arb, bytes(flipped))], t0=7 * 10**6)
    assert fw.state == ctl.STATE_DISARMED
    assert _counters(fw)["auth_failed"] == 7


@pytest.mark.parametrize("kind", KINDS)
def test_an_unauthenticated_disarm_is_honoured(kind, paper_flut):
    """docs/safety.md: a stop from anyone is the safe reaction."""
    fw = _make(kind, paper_flut.read_bytes())
    feed(fw, Owner().arm_sequence())
    assert fw.state == ctl.STATE_ARMED
    feed(fw, Owner(key=None).frames("FW_CMD", CMD=wire.CMD_DISARM), t0=2 * 10**6)
    assert fw.state == ctl.STATE_DISARMED
    # ... and nothing else: the same frame with CMD = REARM is held and never acted on
    feed(fw, Owner(key=None).frames("FW_CMD", CMD=wire.CMD_REARM), t0=4 * 10**6)
    assert fw.state == ctl.STATE_DISARMED


@pytest.mark.parametrize("kind", KINDS)
def test_a_flood_of_bad_macs_locks_out_until_the_timeout(kind, paper_flut):
    fw = _make(kind, paper_flut.read_bytes(), fail_limit=4, window_us=1_000_000,
               lockout_us=3_000_000)
    attacker = Owner(key=OTHER)
    flood = []
    for _ in range(10):
        flood += attacker.frames("FW_CMD", CMD=wire.CMD_ARM)
    out = feed(fw, flood, step=10_000)          # 20 frames in 0.2 s
    c = _counters(fw)
    assert c["auth_failed"] == 4 and c["auth_refused"] == 6 and c["auth_lockouts"] == 1
    assert sec_status(out)["LOCK"] == 1
    assert sum(arb == fw_wire.SEC_STATUS for arb, _ in out) == 4   # no answers while locked
    owner = Owner()
    feed(fw, owner.arm_sequence(), t0=1_000_000)  # the owner too, while it lasts
    assert fw.state == ctl.STATE_DISARMED and _counters(fw)["auth_accepted"] == 0
    fw.on_timer(3_300_000)
    owner = Owner()
    feed(fw, owner.arm_sequence(), t0=3_300_000)
    assert fw.state == ctl.STATE_ARMED
    assert _counters(fw)["auth_accepted"] == 5


@pytest.mark.parametrize("kind", KINDS)
def test_freshness_survives_a_restart_and_resyncs_in_one_round_trip(kind, paper_flut):
    table = paper_flut.read_bytes()
    fw = _make(kind, table, floor=0, reserved=1000)
    owner = Owner()
    recorded = owner.arm_sequence()
    feed(fw, recorded)
    assert fw.state == ctl.STATE_ARMED
    # restart: the node starts from the ceiling it had made durable
    fw = _make(kind, table, floor=1000, reserved=2000)
    out = feed(fw, recorded, t0=10**6)
    assert fw.state == ctl.STATE_DISARMED and _counters(fw)["auth_accepted"] == 0
    # the owner, who does not know of the restart: its first frame fails, the answer
    # carries the floor, and the frame sent again above it is accepted
    out = feed(fw, owner.frames("FW_CMD", CMD=wire.CMD_RESET_REF), t0=3 * 10**6)
    st = sec_status(out)
    assert st["FV"] == 1000 and _counters(fw)["auth_failed"] == 6
    owner.signer.resync(st["FV"])
    feed(fw, owner.arm_sequence(), t0=4 * 10**6)
    assert fw.state == ctl.STATE_ARMED
    assert _counters(fw)["auth_floor"] == 1005


@pytest.mark.parametrize("kind", KINDS)
def test_the_counter_does_not_wrap(kind, paper_flut):
    fw = _make(kind, paper_flut.read_bytes(), floor=secoc.FV_MAX - 1)
    owner = Owner(fv=secoc.FV_MAX - 1)
    feed(fw, owner.frames("FW_CMD", CMD=wire.CMD_RESET_REF))
    assert _counters(fw)["auth_floor"] == secoc.FV_MAX and _counters(fw)["auth_accepted"] == 1
    with pytest.raises(UserError, match="exhausted"):
        owner.frames("FW_CMD", CMD=wire.CMD_RESET_REF)
    # whatever low byte comes now rebuilds beyond 2**32 - 1: refused
    wrapped = Owner(fv=0xFF)
    feed(fw, wrapped.frames("FW_CMD", CMD=wire.CMD_RESET_REF), t0=3 * 10**6)
    assert _counters(fw)["auth_failed"] == 1 and _counters(fw)["auth_accepted"] == 1


def test_the_reservation_moves_ahead_of_the_floor():
    a = secoc.Auth(KEY, 0, 100)
    assert a.next_reserve() == secoc.RESERVE_STEP
    a.reserve(secoc.RESERVE_STEP)
    assert a.next_reserve() is None
    a.reserve(5)                                  # never backwards
    assert a.reserved == secoc.RESERVE_STEP


def test_bad_key_files_say_why_without_the_key():
    assert secoc.parse_key(" " + KEY.hex() + "\n") == KEY
    for text in ("abc", KEY.hex() + "00", "zz" * 16):
        with pytest.raises(ValueError) as e:
            secoc.parse_key(text)
        assert text.strip() not in str(e.value)


@pytest.mark.parametrize("kind", ["rules", None])
def test_fuzzed_keyed_traffic_gets_the_same_answers_from_both_twins(kind, paper_flut):
    from firmware_c.binding import available
    ok, why = available()
    if not ok:
        pytest.skip(why)
    table = paper_flut.read_bytes() if kind else None
    res = fuzz_twins(17, 6000 if kind else 3000, table, key=KEY,
                     auth={"fail_limit": 3, "window_us": 1_000_000, "lockout_us": 200_000})
    assert res["differences"] == []
    assert res["auth_accepted"] > 0 and res["auth_failed"] > 0 and res["auth_lockouts"] > 0
    assert kind is None or res["armed_frames"] > 0


def test_the_keyed_bus_load_of_docs_protocol_md():
    """docs/protocol.md: an authenticator after each secured frame at the table's rates
    (20 segment frames and 1 FW_CMD a second), SEC_STATUS with each of 100 FW_STATUS."""
    from specfmt.dbc import database
    db = database()
    def bits(name):
        return metrics.can_frame_bits_worst(db.get_message_by_name(name).length)
    added = 21 * bits("SEC_AUTH") + 100 * bits("SEC_STATUS")
    assert added == 15915
    assert 318385 + added == 334300 and (318385 + added) / 1e6 <= 0.35
