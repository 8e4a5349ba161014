"""The controller core: state machine, every fault cause, counters, wrap-around, reference
queue and integration, pose fusion, closed loop on a float plant, garbage on the bus."""
from __future__ import annotations

import math
import random

import pytest

from firmware_py import controller as ctl
from firmware_py import wire
from test_fw_support import (DT_US, FakeArtifact, FloatPlant, Sender, arm, decode_torque,
                             feed, q, run_closed_loop, segment_frames)

LSB = 2.0 ** -16


def make(config=None, **art):
    return ctl.Firmware(None, config, artifact=FakeArtifact(**art))


def frames_of(out, arb_id):
    return [wire.unpack(arb_id, d)[1] for i, d in out if i == arb_id]


def status(out):
    st = frames_of(out, wire.FW_STATUS)
    assert st, "no FW_STATUS"
    return st[-1]


def enc(fw, s, r, l, now):
    return fw.on_frame(wire.WHEEL_ENC, s.frame(wire.WHEEL_ENC, ENC_R=r, ENC_L=l), now)


def cmd(fw, s, c, mode=ctl.MODE_CLASSICAL, now=0):
    return fw.on_frame(wire.FW_CMD, s.frame(wire.FW_CMD, CMD=c, MODE=mode), now)


# --- state machine -----------------------------------------------------------------------

def test_arm_then_one_torque_per_encoder_frame():
    fw, s = make(), Sender()
    out = arm(fw, s)
    assert status(out)["STATE"] == ctl.STATE_ARMED and fw.state == ctl.STATE_ARMED
    assert frames_of(out, wire.REF_ACK)[-1] == {"NEXT_SEQ": 1, "FREE": 7, "QUEUED": 1}
    for k in range(25):
        out = enc(fw, s, 0, 0, k * DT_US)
        torques = [d for i, d in out if i == wire.TORQUE_CMD]
        assert len(torques) == 1
        assert decode_torque(torques[0])[0] == k & 0xF                 # ECHO = WHEEL_ENC CNT
        assert len(frames_of(out, wire.FW_TELEM_E)) == (1 if k % 10 == 0 else 0)
        assert fw.trace_row()[0] == k and len(fw.trace_row()) == len(ctl.TRACE_COLUMNS)


def test_disarmed_answers_zero_torque_and_sends_status_at_10_hz():
    fw, s = make(), Sender()
    out = enc(fw, s, 5, 5, 0)
    assert [decode_torque(d) for i, d in out if i == wire.TORQUE_CMD] == [(0, 0.0, 0.0)]
    assert fw.trace_row() is None
    sent = sum(len(frames_of(fw.on_timer(t), wire.FW_STATUS)) for t in range(0, 1000000, 5000))
    assert sent == 10
    assert status(fw.on_timer(2000000))["STATE"] == ctl.STATE_DISARMED


def test_disarm_command():
    fw, s = make(), Sender()
    arm(fw, s)
    enc(fw, s, 0, 0, 0)
    out = cmd(fw, s, ctl.CMD_DISARM, now=1000)
    assert status(out)["STATE"] == ctl.STATE_DISARMED and status(out)["FAULT"] == 0
    out = enc(fw, s, 100, 100, 2000)
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]


@pytest.mark.parametrize("table", [None, b"", b"not a table at all" * 10])
def test_bad_or_missing_table_cannot_arm(table):
    fw, s = ctl.Firmware(table), Sender()
    assert fw.table_error
    out = arm(fw, s)
    assert fw.state == ctl.STATE_DISARMED
    assert status(fw.on_timer(10 ** 6)) == pytest.approx(
        {"STATE": ctl.STATE_DISARMED, "MODE": ctl.MODE_CLASSICAL, "FAULT": ctl.FAULT_BAD_TABLE,
         "DROPS": 0, "OVERFLOWS": 0, "TICK": 0})
    assert not frames_of(out, wire.FW_TELEM_E)
    out = enc(fw, s, 1, 1, 0)
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]


def test_bad_calibration_is_a_bad_table():
    art = FakeArtifact()
    del art.calibration["mass_kg"]
    fw = ctl.Firmware(None, artifact=art)
    assert fw.fault == ctl.FAULT_BAD_TABLE and "mass_kg" in fw.table_error
    fw = make(counts_per_rev=0)
    assert fw.fault == ctl.FAULT_BAD_TABLE and "counts_per_rev" in fw.table_error


def test_cannot_arm_without_a_segment():
    fw, s = make(), Sender()
    cmd(fw, s, ctl.CMD_ARM)
    assert fw.state == ctl.STATE_DISARMED and fw.fault == ctl.FAULT_NONE


def test_stale_encoder_fault_needs_rearm():
    cfg = ctl.FirmwareConfig(stale_ticks=5)
    fw, s = make(cfg), Sender()
    arm(fw, s, segments=((60000, 0.5, 0.0),))
    for k in range(3):
        enc(fw, s, 0, 0, k * DT_US)
    assert fw.on_timer(2 * DT_US + 5 * DT_US) == []            # exactly at the limit: fine
    out = fw.on_timer(2 * DT_US + 5 * DT_US + 1)
    assert status(out)["STATE"] == ctl.STATE_FAULT
    assert status(out)["FAULT"] == ctl.FAULT_STALE_ENCODER
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]
    # FAULT: zero torque; ARM is not enough; REARM clears and arms again
    out = enc(fw, s, 50, 50, 9000)
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]
    cmd(fw, s, ctl.CMD_ARM, now=9000)
    assert fw.state == ctl.STATE_FAULT
    cmd(fw, s, ctl.CMD_RESET_REF, now=9500)                 # a new run needs a reference
    feed(fw, segment_frames(s, 0, 1000, 0.5, 0.0), 9500)
    fw.on_frame(wire.REF_ORIGIN, s.frame(wire.REF_ORIGIN), 9500)
    out = cmd(fw, s, ctl.CMD_REARM, now=10000)
    assert status(out)["STATE"] == ctl.STATE_ARMED and status(out)["FAULT"] == 0
    assert fw.faults == 1


def test_an_armed_run_whose_tick_0_never_comes_is_stale():
    # the stale guard runs from arming: a bus starved from the moment of arming is a FAULT
    # after stale_ticks periods, not a node armed for ever
    fw, s = make(ctl.FirmwareConfig(stale_ticks=5)), Sender()
    arm(fw, s, now_us=1000)
    assert fw.on_timer(1000 + 5 * DT_US) == [] and fw.state == ctl.STATE_ARMED   # at the limit
    out = fw.on_timer(1000 + 5 * DT_US + 1)
    assert (status(out)["STATE"], status(out)["FAULT"]) == (ctl.STATE_FAULT,
                                                           ctl.FAULT_STALE_ENCODER)
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]
    # the encoder frame that finally comes runs no tick
    out = enc(fw, s, 0, 0, 10 ** 6)
    assert fw.run_tick == 0 and fw.trace_row() is None
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]


def test_a_tick_0_later_than_stale_ticks_after_arming_is_stale():
    fw, s = make(ctl.FirmwareConfig(stale_ticks=5)), Sender()
    arm(fw, s, now_us=0)
    out = enc(fw, s, 0, 0, 5 * DT_US + 1)      # the timer never ran (a blocked node)
    assert status(out)["FAULT"] == ctl.FAULT_STALE_ENCODER and fw.run_tick == 0
    fw2, s2 = make(ctl.FirmwareConfig(stale_ticks=5)), Sender()
    arm(fw2, s2, now_us=0)
    enc(fw2, s2, 0, 0, 5 * DT_US)              # at the limit: tick 0 runs
    assert fw2.state == ctl.STATE_ARMED and fw2.run_tick == 1
    fw2.on_timer(10 * DT_US)
    assert fw2.fault == ctl.FAULT_NONE
    fw2.on_timer(10 * DT_US + 1)
    assert fw2.fault == ctl.FAULT_STALE_ENCODER


def _lag_run(times_us, counters=None, **cfg):
    """Arm at 0 and feed WHEEL_ENC frames at these times (counter +1 each unless given);
    returns the firmware and the outputs."""
    fw, s = make(ctl.FirmwareConfig(**cfg)), Sender()
    arm(fw, s, segments=((60000, 0.5, 0.0),))
    outs = []
    for k, t in enumerate(times_us):
        c = k & 0xF if counters is None else counters[k]
        outs.append(fw.on_frame(wire.WHEEL_ENC, wire.pack(wire.WHEEL_ENC, c), t))
    return fw, outs


def test_encoder_frames_falling_behind_the_clock_are_an_encoder_lag_fault():
    # an overloaded bus: every frame in order, none lost, one every 2 ms for 1 ms periods.
    # Each adds 2000 - 1010 us of lag (1 % tolerance); over 10 periods (10 ms) is a fault:
    # the 11th frame after tick 0 (10890 us)
    fw, outs = _lag_run([2000 * k for k in range(20)], lag_ticks=10)
    assert fw.fault_history == [ctl.FAULT_ENCODER_LAG]
    k = next(i for i, o in enumerate(outs) if frames_of(o, wire.FW_STATUS)
             and status(o)["STATE"] == ctl.STATE_FAULT)
    assert k == 11 and fw.max_lag_us == 11 * 990
    assert status(outs[k])["FAULT"] == ctl.FAULT_ENCODER_LAG
    assert [decode_torque(d)[1:] for i, d in outs[k] if i == wire.TORQUE_CMD] == [(0.0, 0.0)]
    # the fault's trace row: the frame's period, FAULT, zero torque, the lag it saw
    fw2, _ = _lag_run([2000 * i for i in range(12)], lag_ticks=10)
    row = dict(zip(ctl.TRACE_COLUMNS, fw2.trace_row()))
    assert (row["tick"], row["state"], row["fault"]) == (11, ctl.STATE_FAULT,
                                                         ctl.FAULT_ENCODER_LAG)
    assert (row["tau_r"], row["tau_l"], row["lag_us"]) == (0, 0, 11 * 990)
    # every later frame is answered with zero torque; no second fault
    assert all(decode_torque(d)[1:] == (0.0, 0.0) for o in outs[k:] for i, d in o
               if i == wire.TORQUE_CMD)


def test_a_constant_delay_jitter_and_lost_frames_are_no_lag():
    # all frames 30 ms late (tick 0 too): a delay, not a lag
    fw, _ = _lag_run([30000 + 1000 * k for k in range(200)], lag_ticks=10)
    assert fw.fault_history == [] and fw.max_lag_us == 0
    # +-400 us of jitter: the lag never exceeds the jitter
    jit = [0, 400, -400, 300, 0, -200, 400, -400]
    fw, _ = _lag_run([1000 * k + jit[k % 8] for k in range(400)], lag_ticks=1)
    assert fw.fault_history == [] and 0 < fw.max_lag_us <= 800
    # lost frames: the counter jumps by the periods that passed
    times = [0, 1000, 4000, 5000, 9000]
    fw, _ = _lag_run(times, counters=[0, 1, 4, 5, 9], lag_ticks=1)
    assert fw.fault_history == [] and fw.max_lag_us == 0 and fw.lost == 5
    # a sender 0.5 % slow stays inside the 1 % tolerance
    fw, _ = _lag_run([1005 * k for k in range(2000)], lag_ticks=1)
    assert fw.fault_history == [] and fw.max_lag_us == 0


def test_the_lag_guard_off_and_its_tolerance():
    fw, _ = _lag_run([2000 * k for k in range(100)], lag_ticks=0)      # off (lockstep)
    assert fw.fault_history == [] and fw.max_lag_us == 0
    # 2 % slow: 10 us per period above the 1 % tolerance, 1000 us after 100 periods ...
    fw, _ = _lag_run([1020 * k for k in range(102)], lag_ticks=1)
    assert fw.fault_history == [ctl.FAULT_ENCODER_LAG]
    # ... and nothing with a 2 % tolerance
    fw, _ = _lag_run([1020 * k for k in range(200)], lag_ticks=1, lag_tolerance_pct=2)
    assert fw.fault_history == [] and fw.max_lag_us == 0


def test_a_reset_reference_arms_only_with_its_origin():
    fw, s = make(), Sender()
    cmd(fw, s, ctl.CMD_RESET_REF)
    feed(fw, segment_frames(s, 0, 1000, 0.5, 0.0))
    # an ARM that overtook the REF_ORIGIN: refused, and answered at once
    out = cmd(fw, s, ctl.CMD_ARM, now=100)
    assert fw.state == ctl.STATE_DISARMED and status(out)["STATE"] == ctl.STATE_DISARMED
    assert status(out)["FAULT"] == ctl.FAULT_NONE
    fw.on_frame(wire.REF_ORIGIN, s.frame(wire.REF_ORIGIN, X=q(1.5, 12), Y=q(-0.5, 12)), 200)
    out = cmd(fw, s, ctl.CMD_ARM, now=300)              # the sender tries again: armed
    assert status(out)["STATE"] == ctl.STATE_ARMED
    enc(fw, s, 0, 0, 400)
    assert (fw.xr, fw.yr) == (3 << 31, -(1 << 31))      # tick 0 starts at that origin
    # another ARM once armed changes nothing and is not answered
    assert cmd(fw, s, ctl.CMD_ARM, now=500) == []
    # a node that never had a RESET_REF arms at the world origin (the default)
    fw, s = make(), Sender()
    feed(fw, segment_frames(s, 0, 1000, 0.5, 0.0))
    cmd(fw, s, ctl.CMD_ARM)
    assert fw.state == ctl.STATE_ARMED and fw.origin == (0, 0, 0)


def test_a_new_run_starts_at_the_latest_pose_fix():
    fw, s = make(), Sender()
    arm(fw, s)
    enc(fw, s, 0, 0, 0)
    fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(1.0, 12), Y=q(2.0, 12)), 500)
    cmd(fw, s, ctl.CMD_DISARM, now=1000)
    feed(fw, segment_frames(s, 1, 1000, 0.0, 0.0), 1000)
    cmd(fw, s, ctl.CMD_ARM, now=2000)
    enc(fw, s, 0, 0, 2000)
    assert (fw.x, fw.y) == (1 << 32, 2 << 32)


def test_late_encoder_frame_is_a_stale_fault_too():
    fw, s = make(ctl.FirmwareConfig(stale_ticks=5)), Sender()
    arm(fw, s)
    enc(fw, s, 0, 0, 0)
    out = enc(fw, s, 0, 0, 6 * DT_US + 1)     # the timer never ran (a blocked node)
    assert status(out)["FAULT"] == ctl.FAULT_STALE_ENCODER


def test_reference_underrun_fault():
    fw, s = make(), Sender()
    arm(fw, s, segments=((5, 0.5, 0.0),))        # 5 ms
    for k in range(6):
        out = enc(fw, s, 0, 0, k * DT_US)
        assert fw.state == ctl.STATE_ARMED, k       # t = 0..5 ms are inside the segment
    out = enc(fw, s, 0, 0, 6 * DT_US)
    assert status(out)["FAULT"] == ctl.FAULT_REF_UNDERRUN and fw.state == ctl.STATE_FAULT
    assert fw.trace_row()[3] == ctl.FAULT_REF_UNDERRUN


def test_a_segment_arriving_in_time_prevents_the_underrun():
    fw, s = make(), Sender()
    arm(fw, s, segments=((3, 0.5, 0.0),))
    for k in range(4):
        enc(fw, s, 0, 0, k * DT_US)
    feed(fw, segment_frames(s, 1, 10, 0.5, 0.25))
    enc(fw, s, 0, 0, 4 * DT_US)
    assert fw.state == ctl.STATE_ARMED
    assert fw.trace_row()[ctl.TRACE_COLUMNS.index("wc")] != 0


@pytest.mark.parametrize("policy,v_after", [("hold", 0.75), ("stop", 0.0)])
def test_reference_end_policies(policy, v_after):
    fw, s = make(ctl.FirmwareConfig(ref_end=policy)), Sender()
    arm(fw, s, segments=((500, 0.5, 0.0, 0.5, 0.0),))   # v_r ramps 0.5 -> 0.75 in 0.5 s
    for k in range(600):
        enc(fw, s, 0, 0, k * DT_US)
    assert fw.state == ctl.STATE_ARMED
    assert fw.ref_v[0] * LSB == pytest.approx(v_after, abs=1e-4)


def test_overflow_fault():
    fw, s = make(ctl.FirmwareConfig(pose_gate_mm=0)), Sender()     # no outlier gate
    arm(fw, s, segments=((60000, 0.5, 0.0),))
    enc(fw, s, 0, 0, 0)
    enc(fw, s, 0, 0, DT_US)
    # a pose fix 120 m away: e_x jumps, v_c jumps by ~2400 m/s in one tick, dv_c/dt is
    # beyond int32: saturation before the drive limit, counted, full torque, no fault
    fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(-120.0, 12)), 2 * DT_US)
    out = enc(fw, s, 0, 0, 2 * DT_US)
    assert fw.state == ctl.STATE_ARMED and fw.sat.count >= 1
    torques = [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD]
    assert len(torques) == 1 and all(abs(t) == 15.0 for t in torques[0])
    # an encoder glitch is not a speed: the plausibility check faults before any law
    out = enc(fw, s, 5000, 0, 3 * DT_US)
    assert fw.state == ctl.STATE_FAULT and fw.fault == ctl.FAULT_ENCODER_JUMP, fw.summary()
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]


def test_pose_outlier_is_rejected_and_a_run_of_them_is_a_fault():
    fw, s = make(ctl.FirmwareConfig(pose_gate_mm=200, pose_gate_limit=3, pose_spread_ticks=1)), Sender()
    arm(fw, s, segments=((60000, 0.5, 0.0),))
    enc(fw, s, 0, 0, 0)
    enc(fw, s, 0, 0, DT_US)
    x_before = fw.x
    fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(0.25, 12)), 2 * DT_US)   # 25 cm: out
    assert fw.pose_rejected == 1 and fw.x == x_before and fw.state == ctl.STATE_ARMED
    fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(0.15, 12)), 3 * DT_US)   # 15 cm: in
    assert fw.pose_rejected == 1 and fw.x != x_before
    for k in range(3):                                  # three outliers in a row: lost
        fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, Y=q(-5.0, 12)), (4 + k) * DT_US)
    assert fw.state == ctl.STATE_FAULT and fw.fault == ctl.FAULT_POSE_LOST
    out = enc(fw, s, 0, 0, 8 * DT_US)
    assert [decode_torque(d)[1:] for i, d in out if i == wire.TORQUE_CMD] == [(0.0, 0.0)]


# --- counters, garbage ----------------------------------------------------------------------

def test_counter_rules():
    fw, s = make(), Sender()
    a = wire.pack(wire.REF_ORIGIN, 4, X=1)
    fw.on_frame(wire.REF_ORIGIN, a, 0)
    fw.on_frame(wire.REF_ORIGIN, a, 10)                                  # repeat: dropped
    assert fw.drops == 1 and fw.drop_reasons["duplicate"] == 1
    fw.on_frame(wire.REF_ORIGIN, wire.pack(wire.REF_ORIGIN, 7, X=2), 20)  # jump: accepted
    assert fw.origin[0] == 2 and fw.lost == 2
    fw.on_frame(wire.REF_ORIGIN, wire.pack(wire.REF_ORIGIN, 7, X=3), 2000000)  # after silence
    assert fw.origin[0] == 3 and fw.drops == 1


def test_bad_length_and_crc_are_dropped_and_counted():
    fw, s = make(), Sender()
    good = wire.pack(wire.REF_ORIGIN, 0, X=5)
    fw.on_frame(wire.REF_ORIGIN, good[:5], 0)
    fw.on_frame(wire.REF_ORIGIN, bytes([good[0] ^ 1]) + good[1:], 0)
    assert fw.drop_reasons == {"length": 1, "crc": 1, "duplicate": 0, "counter": 0,
                               "content": 0}
    assert fw.origin == (0, 0, 0)
    assert status(fw.on_timer(0))["DROPS"] == 2
    fw.on_frame(wire.PLANT_STATUS, b"\x00" * 8, 0)        # not for the firmware: ignored
    assert fw.ignored == 1 and fw.drops == 2 and fw.foreign == 0
    for arb_id in (0x7FF, 0x001, 0x111):                  # no node of the protocol's: foreign
        fw.on_frame(arb_id, b"\x00" * 8, 0)
    assert fw.foreign == 3 and fw.ignored == 1 and fw.drops == 2


def test_garbage_never_raises():
    rng = random.Random(1234)
    ids = list(wire.FRAMES) + [0, 1, 0x7FF, 0x111, 0x20F]
    for armed in (False, True):
        fw, s = make(ctl.FirmwareConfig(stale_ticks=1000000)), Sender()
        if armed:
            arm(fw, s, segments=((60000, 0.5, 0.0),))
        for n in range(3000):
            arb_id = rng.choice(ids)
            data = bytearray(rng.randbytes(rng.randint(0, 8)))
            if data and rng.random() < 0.5 and arb_id in wire.FRAMES:
                data = bytearray(rng.randbytes(wire.FRAMES[arb_id][1]))   # right length,
                data[0] = wire.frame_crc(arb_id, data)                   # valid CRC
            out = fw.on_frame(arb_id, bytes(data), n * DT_US)
            out += fw.on_timer(n * DT_US)
            for i, d in out:
                wire.unpack(i, d)                 # everything the node sends is well formed
        assert fw.drops > 0
        assert fw.drop_reasons["crc"] > 0 and fw.drop_reasons["length"] > 0


# --- reference queue ----------------------------------------------------------------------

def test_segment_flow_control():
    fw, s = make(ctl.FirmwareConfig(queue_depth=2)), Sender()
    out = feed(fw, segment_frames(s, 0, 100, 0.5, 0.0))
    assert frames_of(out, wire.REF_ACK)[-1] == {"NEXT_SEQ": 1, "FREE": 1, "QUEUED": 1}
    out = feed(fw, segment_frames(s, 5, 100, 0.5, 0.0))             # wrong SEQ
    assert frames_of(out, wire.REF_ACK)[-1] == {"NEXT_SEQ": 1, "FREE": 1, "QUEUED": 1}
    feed(fw, segment_frames(s, 1, 100, 0.5, 0.0))
    out = feed(fw, segment_frames(s, 2, 100, 0.5, 0.0))             # full
    assert frames_of(out, wire.REF_ACK)[-1] == {"NEXT_SEQ": 2, "FREE": 0, "QUEUED": 2}
    out = fw.on_frame(wire.REF_SEG_B, s.frame(wire.REF_SEG_B, SEQ=2), 0)   # B without A
    assert fw.drop_reasons["content"] == 3
    out = cmd(fw, s, ctl.CMD_RESET_REF)
    assert frames_of(out, wire.REF_ACK)[-1] == {"NEXT_SEQ": 0, "FREE": 2, "QUEUED": 0}


def test_reference_matches_the_analytic_reference():
    from specfmt.reference import Reference, Segment   # the harness's ground truth
    segs = [(500, 0.0, 0.0, 1.0, 0.0), (1000, 0.5, 0.0, 0.0, 0.5), (1500, 0.5, 0.5, 0.2, -0.4),
            (1000, 0.8, -0.1, -0.3, 0.1)]
    origin = (1.5, -2.0, 3.0)
    segs = [tuple([d] + [q(x, 12) / 4096 for x in rest]) for d, *rest in segs]  # as sent
    fw, s = make(ctl.FirmwareConfig(pose_gain_q16=0, pose_gain_theta_q16=0,
                                    tracking_window_mm=0)), Sender()
    arm(fw, s, segments=segs, origin=origin)
    o = (q(origin[0], 12) / 4096, q(origin[1], 12) / 4096,
         round(origin[2] * 4096 / (2 * math.pi)) * 2 * math.pi / 4096)
    ref = Reference([Segment(d / 1000, v, w, a, al) for d, v, w, a, al in segs], origin=o)
    worst = 0.0
    for k in range(4000):
        enc(fw, s, 0, 0, k * DT_US)
        want = ref.at(k * DT_US / 1e6)
        err = max(abs(fw.xr / 2 ** 32 - want.x), abs(fw.yr / 2 ** 32 - want.y),
                  abs(math.remainder(fw.thr / 2 ** 48 * 2 * math.pi - want.theta, 2 * math.pi)))
        worst = max(worst, err)
        assert fw.ref_v[0] * LSB == pytest.approx(want.v, abs=2 * LSB)
        assert fw.ref_v[1] * LSB == pytest.approx(want.omega, abs=2 * LSB)
    assert worst < 1e-6, worst


# --- odometry, wrap-around ---------------------------------------------------------------

@pytest.mark.parametrize("bits", [24, 16])
def test_encoder_wrap_around(bits):
    fw, s = make(counter_bits=bits), Sender()
    arm(fw, s, segments=((60000, 0.0, 0.0),))
    top = (1 << bits) - 5
    enc(fw, s, top, top, 0)
    for k in range(1, 11):                   # both wheels +1 count per tick, through the wrap
        c = (top + k) & ((1 << bits) - 1)
        enc(fw, s, c, c, k * DT_US)
    mpc = 2 * math.pi * 0.1 / 65536
    # Q32 m: each tick's increment is rounded to 2**-32 m (2.3e-10)
    assert fw.x / 2 ** 32 == pytest.approx(10 * mpc, abs=10 * 2 ** -32)
    assert fw.y == 0 and fw.th == 0
    assert fw.vw[0] * LSB == pytest.approx(mpc / 1e-3, abs=2 * LSB)    # 1 count per ms


def test_heading_wraps_across_pi():
    fw, s = make(), Sender()
    # robot at +pi - 1 step, reference at -pi: the error is one step, not a full turn
    fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, TH=2047), 0)
    arm(fw, s, segments=((60000, 0.0, 0.0),), origin=(0.0, 0.0, -math.pi))
    enc(fw, s, 0, 0, 0)
    eth = fw.trace_row()[ctl.TRACE_COLUMNS.index("eth")] * LSB
    assert eth == pytest.approx(2 * math.pi / 4096, abs=1e-4)
    th = fw.trace_row()[ctl.TRACE_COLUMNS.index("th")] * LSB
    assert th == pytest.approx(math.pi - 2 * math.pi / 4096, abs=1e-4)
    # spinning in place by one full turn and a bit, the heading comes back around
    big_r, r = 0.4, 0.1
    counts_per_turn = 65536 * big_r / r         # wheel counts for 2*pi of heading (each wheel)
    n = int(counts_per_turn * 1.25)
    for k in range(1, 1001):
        c = n * k // 1000
        enc(fw, s, c & 0xFFFFFF, (-c) & 0xFFFFFF, k * DT_US)
    th = fw.trace_row()[ctl.TRACE_COLUMNS.index("th")] * LSB
    want = math.remainder(math.pi - 2 * math.pi / 4096 + 2 * math.pi * n / counts_per_turn,
                          2 * math.pi)
    assert th == pytest.approx(want, abs=1e-4)


# --- closed loop --------------------------------------------------------------------------

def fuzzy_fake(ex, ey, eth):
    """Smooth stand-in gains: classical at zero error, rising with the error."""
    assert ex >= 0 and ey >= 0                  # the table takes magnitudes
    e = (ex + ey + abs(eth)) * 10
    return (20 * 65536 + e, 20 * 65536 + e, 5 * 65536 + e // 4, 30 * 65536 + e)


@pytest.mark.parametrize("mode", [ctl.MODE_CLASSICAL, ctl.MODE_FUZZY])
def test_closed_loop_converges_from_an_offset(mode):
    art = FakeArtifact(gain_fn=fuzzy_fake)
    fw, s = ctl.Firmware(None, artifact=art), Sender()
    arm(fw, s, segments=((1000, 0.0, 0.0, 0.5, 0.0), (3000, 0.5, 0.0, 0.0, 0.2)), mode=mode,
        origin=(0.05, 0.1, 0.1))
    rows = run_closed_loop(fw, FloatPlant(), s, 4000)
    assert fw.state == ctl.STATE_ARMED and fw.overflows == 0
    col = {c: i for i, c in enumerate(ctl.TRACE_COLUMNS)}
    assert rows[0][col["ey"]] * LSB == pytest.approx(0.1, abs=1e-3)
    tail = rows[-500:]
    assert max(abs(r[col["ex"]]) for r in tail) * LSB < 2e-3
    assert max(abs(r[col["ey"]]) for r in tail) * LSB < 2e-3
    assert max(abs(r[col["eth"]]) for r in rows[-100:]) * LSB < 5e-3   # slowest mode
    assert bool(art.calls) == (mode == ctl.MODE_FUZZY)


@pytest.mark.parametrize("gain,expect_corrected", [(16384, True), (0, False)])
def test_pose_fix_sees_a_push_odometry_cannot(gain, expect_corrected):
    cfg = ctl.FirmwareConfig(pose_gain_q16=gain)
    fw, s = make(cfg), Sender()
    arm(fw, s, segments=((3000, 0.3, 0.0),))
    plant = FloatPlant()
    run_closed_loop(fw, plant, s, 3000, push=lambda k: 0.05 if k == 1000 else 0.0)
    # the plant's true position against the reference at the end
    true_err = abs(plant.s[0] - fw.xr / 2 ** 32)
    if expect_corrected:
        assert true_err < 3e-3
    else:
        assert true_err > 0.04


def test_same_inputs_same_bytes():
    def run():
        fw, s = make(), Sender()
        out = arm(fw, s, segments=((1000, 0.0, 0.0, 0.5, 0.0), (1000, 0.5, 0.0, 0.0, 0.3)))
        plant = FloatPlant()
        sent = list(out)
        for k in range(1500):
            er, el = plant.counts()
            o = enc(fw, s, er, el, k * DT_US)
            sent += o
            _, tr, tl = decode_torque([d for i, d in o if i == wire.TORQUE_CMD][0])
            plant.step(tr, tl)
        return sent
    assert run() == run()


def test_telemetry_values_match_the_trace():
    import cantools
    from pathlib import Path
    db = cantools.database.load_file(str(Path(__file__).resolve().parent.parent / "protocol" /
                                         "robot.dbc"))
    fw, s = make(), Sender()
    arm(fw, s, segments=((60000, 0.5, 0.3),), origin=(0.1, -0.2, 0.4))
    out = enc(fw, s, 0, 0, 0)
    row = dict(zip(ctl.TRACE_COLUMNS, fw.trace_row()))
    e = db.decode_message(wire.FW_TELEM_E, [d for i, d in out if i == wire.FW_TELEM_E][0])
    k = db.decode_message(wire.FW_TELEM_K, [d for i, d in out if i == wire.FW_TELEM_K][0])
    assert e["EX"] == pytest.approx(row["ex"] * LSB, abs=1e-4)
    assert e["EY"] == pytest.approx(row["ey"] * LSB, abs=1e-4)
    assert e["ETH"] == pytest.approx(row["eth"] * LSB, abs=1e-4)
    assert (k["KX"], k["KY"], k["KTH"], k["KD"]) == (20, 20, 5, 30)


def test_starting_a_segment_frees_a_slot_and_says_so():
    fw, s = make(), Sender()
    arm(fw, s, segments=((2, 0.5, 0.0), (2, 0.5, 0.0), (50, 0.5, 0.0)))
    acks = []
    for k in range(6):
        acks += frames_of(enc(fw, s, 0, 0, k * DT_US), wire.REF_ACK)
    # tick 0 (with the status) shows 2 waiting; at t = 2 ms and 4 ms a segment starts
    assert [a["QUEUED"] for a in acks] == [2, 1, 0]
    assert acks[-1]["FREE"] == 8


def test_pose_correction_spread_over_ticks():
    def run(spread):
        fw, s = make(ctl.FirmwareConfig(pose_spread_ticks=spread)), Sender()
        arm(fw, s, segments=((60000, 0.0, 0.0),))
        enc(fw, s, 0, 0, 0)
        fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(0.1, 12), TH=100), 500)
        xs = []
        for k in range(1, 13):
            enc(fw, s, 0, 0, k * DT_US)
            xs.append((fw.x, fw.th))
        return xs
    at_once, spread = run(1), run(10)
    assert at_once[0] == at_once[-1] != (0, 0)              # the whole step on receipt
    assert spread[9] == spread[-1] == at_once[-1]           # the same total, after 10 ticks
    steps = [b[0] - a[0] for a, b in zip(spread, spread[1:10])]
    assert len(set(steps)) <= 2 and all(st > 0 for st in steps)   # equal shares


def test_spreading_the_fix_removes_torque_spikes():
    def largest_tick_to_tick_torque_step(spread):
        fw, s = make(ctl.FirmwareConfig(pose_spread_ticks=spread)), Sender()
        arm(fw, s, segments=((3000, 0.3, 0.0),))
        # a 2 mm push in X every 100 ticks: the next fix sees it, odometry cannot
        rows = run_closed_loop(fw, FloatPlant(), s, 2000,
                               push=lambda k: 0.002 if k % 100 == 50 else 0.0)
        i = ctl.TRACE_COLUMNS.index("tau_r")
        return max(abs(b[i] - a[i]) for a, b in zip(rows[500:], rows[501:])) * LSB
    at_once, spread = largest_tick_to_tick_torque_step(1), largest_tick_to_tick_torque_step(10)
    assert spread < at_once / 3, (at_once, spread)


def test_armed_status_repeats_until_tick_0():
    fw, s = make(ctl.FirmwareConfig(stale_ticks=200)), Sender()
    arm(fw, s, now_us=0)
    again = fw.on_timer(100000)
    assert status(again)["STATE"] == ctl.STATE_ARMED           # a peer that missed it
    enc(fw, s, 0, 0, 150000)
    assert not frames_of(fw.on_timer(160000), wire.FW_STATUS)   # running: telemetry's job


def test_lost_encoder_frames_count_as_elapsed_periods():
    fw, s = make(), Sender()
    arm(fw, s, segments=((60000, 0.5, 0.0),))
    fw.on_frame(wire.WHEEL_ENC, wire.pack(wire.WHEEL_ENC, 0), 0)
    # CNT 0 -> 3: two frames lost; both wheels moved 30 counts over the 3 periods
    fw.on_frame(wire.WHEEL_ENC, wire.pack(wire.WHEEL_ENC, 3, ENC_R=30, ENC_L=30), 3 * DT_US)
    assert fw.lost == 2
    assert fw.trace_row()[0] == 3                                  # the trace tick is time
    assert fw.xr / 2 ** 32 == pytest.approx(0.5 * 3e-3, abs=1e-9)  # reference: 3 periods
    mpc = 2 * math.pi * 0.1 / 65536
    # window of 4: three slots of 10 counts, one of 0 (tick 0) -> v = 30 mpc / 4 ms
    assert fw.vw[0] * LSB == pytest.approx(30 * mpc / 4e-3, abs=2 * LSB)


def test_closed_loop_survives_losing_every_other_encoder_frame():
    fw, s = make(), Sender()
    arm(fw, s, segments=((1000, 0.0, 0.0, 0.5, 0.0), (2000, 0.5, 0.0, 0.0, 0.3)),
        origin=(0.0, 0.05, 0.0))
    plant = FloatPlant()
    col = {c: i for i, c in enumerate(ctl.TRACE_COLUMNS)}
    tau = (0.0, 0.0)
    rows = []
    for k in range(3000):
        if k % 10 == 0:
            x, y, th = plant.s[:3]
            fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(x, 12), Y=q(y, 12),
                                               TH=round(th * 4096 / (2 * math.pi))), k * DT_US)
        er, el = plant.counts()
        data = s.frame(wire.WHEEL_ENC, ENC_R=er, ENC_L=el)
        if k % 2 == 0 or k < 2:                  # odd frames are lost (the drive keeps tau)
            out = fw.on_frame(wire.WHEEL_ENC, data, k * DT_US)
            tau = decode_torque([d for i, d in out if i == wire.TORQUE_CMD][0])[1:]
            rows.append(fw.trace_row())
        plant.step(*tau)
    assert fw.state == ctl.STATE_ARMED and fw.lost > 1000
    assert rows[-1][col["tick"]] == 2998
    assert max(abs(r[col["ex"]]) + abs(r[col["ey"]]) for r in rows[-200:]) * LSB < 5e-3
