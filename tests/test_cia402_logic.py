"""The CiA 402 profile without a bus: state machine, scaling, SDO frames, configuration
checks, and whole runs of the firmware against the emulated drives on an in-order bus."""
from __future__ import annotations

import math
from fractions import Fraction

import canopen
import pytest

from firmware_py import cia402 as p
from firmware_py import controller as ctl
from firmware_py import wire
from plant_sim import cia402_profile as dp
from plant_sim.cia402_drive import DEFAULT_EDS, EmulatedDrive, _Outbox
from test_cia402_support import Pump


def drive(node_id=2):
    net = canopen.Network(_Outbox())
    d = EmulatedDrive(net, node_id, DEFAULT_EDS, 65536)
    d.node.nmt.state = "OPERATIONAL"
    return d


def send_cw(d, cw, torque=0):
    d.on_rpdo(cw.to_bytes(2, "little") + (torque & 0xFFFF).to_bytes(2, "little"))
    d.apply_rpdo()


# --- state machine ------------------------------------------------------------------------

def test_every_statusword_decodes_to_its_state_also_with_unrelated_bits():
    for state, sw in p.STATUSWORD_OF.items():
        assert p.decode_statusword(sw) == state
        # warning (7), remote (9), target reached (10), op-mode bits (12, 13) do not matter
        assert p.decode_statusword(sw | 0x3680) == state
    assert p.decode_statusword(0x0027) == p.OPERATION_ENABLED
    assert p.decode_statusword(0x0007) == p.QUICK_STOP_ACTIVE
    assert p.decode_statusword(0x0008) == p.FAULT


def test_master_controlwords_walk_a_drive_to_operation_enabled_in_three_cycles():
    d = drive()
    seen = []
    for _ in range(5):
        st = p.decode_statusword(d.statusword)
        cw = p.controlword(st, "enabled")
        seen.append((p.STATE_NAMES[st], cw))
        send_cw(d, cw)
    assert seen[:4] == [("SWITCH ON DISABLED", 0x06), ("READY TO SWITCH ON", 0x07),
                        ("SWITCHED ON", 0x0F), ("OPERATION ENABLED", 0x0F)]
    assert d.state == dp.OPERATION_ENABLED


def test_idle_stop_and_fault_reset_commands():
    assert p.controlword(p.OPERATION_ENABLED, "idle") == p.CW_SWITCH_ON        # disable operation
    assert p.controlword(p.OPERATION_ENABLED, "stopped") == p.CW_QUICK_STOP
    assert p.controlword(p.SWITCHED_ON, "stopped") == p.CW_DISABLE_VOLTAGE
    assert p.controlword(p.FAULT, "enabled") == p.CW_DISABLE_VOLTAGE           # no auto-reset
    assert p.controlword(p.FAULT, "enabled", fault_reset=True) == p.CW_FAULT_RESET


def test_emulated_drive_needs_a_rising_edge_of_bit_7_to_leave_fault():
    d = drive()
    d.fault(p.EMCY_OVERTEMPERATURE)
    d.wheel_torque(0.0)                              # still wheel: reaction ends at once
    assert d.state == dp.FAULT
    send_cw(d, 0x80)
    assert d.state == dp.SWITCH_ON_DISABLED
    d.fault(p.EMCY_OVERTEMPERATURE)
    d.wheel_torque(0.0)
    send_cw(d, 0x80)                                 # bit 7 still high: no edge, no reset
    assert d.state == dp.FAULT
    send_cw(d, 0x00)
    send_cw(d, 0x80)
    assert d.state == dp.SWITCH_ON_DISABLED
    assert d.emcy_sent == [p.EMCY_OVERTEMPERATURE, 0, p.EMCY_OVERTEMPERATURE, 0]


def test_quick_stop_brakes_the_wheel_then_disables():
    d = drive()
    for cw in (0x06, 0x07, 0x0F):
        send_cw(d, cw)
    send_cw(d, 0x0F, torque=500)
    assert d.wheel_torque(3.0) == 0.0                         # 0x6060 is not CST yet
    d.node.set_data(p.MODES_OF_OPERATION, 0, bytes((p.MODE_CST,)))
    assert d.wheel_torque(3.0) == pytest.approx(5.0)          # 500 per mille of 10 N*m
    send_cw(d, 0x02)
    assert d.state == dp.QUICK_STOP_ACTIVE
    assert d.wheel_torque(3.0) == pytest.approx(-15.0)        # 5 N*m/(rad/s) capped at max
    assert d.wheel_torque(-1.0) == pytest.approx(5.0)
    assert d.wheel_torque(0.001) == 0.0
    assert d.state == dp.SWITCH_ON_DISABLED


# --- scaling ------------------------------------------------------------------------------

def test_torque_per_mille_rounds_to_nearest_and_saturates():
    sc = p.TorqueScale(10000, 1500)
    for tau in list(range(-20 * 65536, 20 * 65536, 997)) + [655, 656, -655, -656]:
        exact = Fraction(tau * 1000 * 1000, 10000 * 65536)
        want = int(abs(exact) + Fraction(1, 2)) * (1 if exact >= 0 else -1)
        want = max(-1500, min(1500, want))
        assert sc.permille(tau) == want, tau
    assert sc.permille(-5 * 65536) == -sc.permille(5 * 65536) == -500
    assert sc.q16(1500) == 15 * 65536


def test_scale_of_an_odd_rated_torque():
    sc = p.TorqueScale(7300, 4000)                   # 7.3 N*m rated
    for tau_nm in (0.0073, 1.0, 7.3, -3.65, 12.345):
        tau = round(tau_nm * 65536)
        assert abs(sc.permille(tau) - tau / 65536 * 1000 / 7.3) <= 0.5 + 1e-9


def test_positions_become_wrapping_encoder_counts_with_polarity():
    m = p.Cia402Master(p.Cia402Config(polarity=(1, -1)))
    r, l = m.axes
    r.position, l.position = -1, 5
    assert m.encoder_counts() == ((1 << 24) - 1, (1 << 24) - 5)
    r.position = (1 << 31) - 1                        # int32 wrap keeps the difference
    assert m.encoder_counts()[0] == ((1 << 31) - 1) & 0xFFFFFF
    r.velocity = 65536                                # one revolution per second
    assert m.wheel_speeds_q16()[0] == round(2 * math.pi * 65536)


def test_torque_of_a_mirrored_axis_is_negated():
    m = p.Cia402Master(p.Cia402Config(polarity=(1, -1)))
    for a in m.axes:
        a.state = p.OPERATION_ENABLED
    (_, right), (_, left) = m.rpdo_frames("enabled", (2 * 65536, 2 * 65536))
    assert int.from_bytes(right[2:4], "little", signed=True) == 200
    assert int.from_bytes(left[2:4], "little", signed=True) == -200


# --- configuration ------------------------------------------------------------------------

def test_node_ids_that_collide_with_the_harness_frames_are_refused():
    bad = p.Cia402Config(node_ids=(1, 2)).problems()
    assert any("0x201" in b and "REF_SEG_B" in b for b in bad), bad
    assert any("REF_ACK" in b for b in p.Cia402Config(node_ids=(16, 2)).problems())
    assert p.Cia402Config(node_ids=(2, 3)).problems() == []
    assert "differ" in p.Cia402Config(node_ids=(4, 4)).problems()[0]
    with pytest.raises(ValueError, match="REF_SEG_B"):
        p.Cia402Master(p.Cia402Config(node_ids=(1, 2)))


def test_sdo_frames_have_the_cia301_layout():
    assert p.sdo_download(2, 0x6060, 0, 10, 1) == (0x602, bytes.fromhex("2f6060000a000000"))
    assert p.sdo_download(3, 0x1006, 0, 1000, 4) == (0x603, bytes.fromhex("23061000e8030000"))
    assert p.sdo_upload(2, 0x6076, 0) == (0x602, bytes.fromhex("4076600000000000"))
    assert p.parse_sdo_response(bytes.fromhex("4b76600010270000")) == ("upload", 0x6076, 0, 10000)
    assert p.parse_sdo_response(bytes.fromhex("8060600030000906")) == \
        ("abort", 0x6060, 0, 0x06090030)


def test_the_emulated_drive_answers_the_firmware_sdo_sequence():
    d = drive()
    d.node.nmt.state = "PRE-OPERATIONAL"
    m = p.Cia402Master(p.Cia402Config())
    out = m.start(0)[:1]                              # the right axis only
    for _ in range(20):
        replies = []
        for cid, data in out:
            d.node.network.notify(cid, bytearray(data), 0)
        replies, d.node.network.bus.frames = d.node.network.bus.frames, []
        out = []
        for cid, data in replies:
            out += m.on_frame(cid, data, 0)
        if m.drives[0].configured:
            break
    assert m.drives[0].configured and m.error is None
    assert d.mode == p.MODE_CST and d._u(p.MAX_TORQUE) == 1500 and d._u(p.TPDO2_COMM, 2) == 10


def test_a_drive_with_another_rated_torque_is_refused_with_the_object_named():
    run = Pump(rated_torque_mnm=12000)
    run.start()
    run.run(200_000)
    assert run.fw.master.phase == "failed"
    assert "0x6076:00 is 10000" in run.fw.error and "12000" in run.fw.error
    assert not run.frames(p.SYNC_ID)                  # never started the drives


def test_a_mode_the_drive_does_not_support_is_an_sdo_abort():
    d = drive()
    d.node.network.notify(0x602, bytearray(p.sdo_download(2, 0x6060, 0, 8, 1)[1]), 0)
    kind, index, _, code = p.parse_sdo_response(d.node.network.bus.frames[-1][1])
    assert (kind, index, code) == ("abort", 0x6060, 0x06090030)


# --- whole runs on the in-order bus -------------------------------------------------------

@pytest.fixture(scope="module")
def smoke_runs():
    a = Pump("native")
    a.start()
    a.run()
    b = Pump("cia402")
    b.start()
    b.run()
    return a, b


def test_cia402_tracks_like_the_native_profile(smoke_runs):
    a, b = smoke_runs
    assert a.plant.done and b.plant.done
    assert len(a.rows) == len(b.rows) == b.sc.n_ticks
    dev = max(math.hypot(x.x - y.x, x.y - y.y) for x, y in zip(a.rows, b.rows))
    assert dev < 1e-3                                 # measured 0.03 mm: torque per mille
    assert b.core.fault_history == [] and b.core.state == ctl.STATE_ARMED


def test_drives_reach_operation_enabled_only_for_the_arm(smoke_runs):
    _, b = smoke_runs
    first_sync = next(i for i, f in enumerate(b.bus) if f[1] == p.SYNC_ID)
    armed = next(i for i, (s, c, d, _) in enumerate(b.bus)
                 if s == "fw" and c == wire.FW_STATUS and (d[1] >> 4) & 3 == ctl.STATE_ARMED)
    cws = [d[0] for d, t in b.frames(p.RPDO1_BASE + 2)]
    assert cws[:4] == [0x00, 0x06, 0x07, 0x0F]       # idle until the ARM, then enable
    assert armed > first_sync                         # ARM held until both were enabled
    for node in (2, 3):
        sw = [d[0] | d[1] << 8 for s, c, d, _ in b.bus[:armed] if c == p.TPDO1_BASE + node]
        assert p.decode_statusword(sw[-1]) == p.OPERATION_ENABLED


def test_one_target_torque_per_axis_answers_every_sync(smoke_runs):
    _, b = smoke_runs
    seq = [(s, c) for s, c, _, _ in b.bus if c in (p.SYNC_ID, 0x182, 0x183, 0x202, 0x203)]
    cycles = []
    for s, c in seq:
        if c == p.SYNC_ID:
            cycles.append([])
        elif cycles:
            cycles[-1].append(c)
    assert len(cycles) > b.sc.n_ticks
    # the drives answer, then the firmware commands both axes: in that order, every cycle
    assert all(cy == [0x182, 0x183, 0x202, 0x203] for cy in cycles[:-1])
    torques = [int.from_bytes(d[2:4], "little", signed=True) for d, _ in b.frames(0x202)]
    assert any(t != 0 for t in torques) and max(abs(t) for t in torques) <= 1500


def test_same_run_same_bytes():
    runs = []
    for _ in range(2):
        r = Pump("cia402")
        r.start()
        r.run_until(lambda: len(r.rows) >= 300)
        runs.append([(s, c, d) for s, c, d, _ in r.bus])
    assert runs[0] == runs[1]


def test_a_drive_fault_emcy_stops_the_vehicle():
    run = Pump("cia402", faults={400: (0, p.EMCY_OVERTEMPERATURE)})
    run.start()
    run.run_until(lambda: len(run.rows) >= 1400)
    emcy = run.frames(p.EMCY_BASE + 2, "pl")
    assert emcy and emcy[0][0][:2] == (0x4310).to_bytes(2, "little")
    t_emcy = emcy[0][1]
    assert run.core.state == ctl.STATE_FAULT and run.core.fault == p.FAULT_DRIVE
    after = [d for cid in (0x202, 0x203) for d, t in run.frames(cid) if t > t_emcy]
    assert after and all(d[2:4] == b"\0\0" for d in after)     # zero torque on both axes
    assert any(d[0] == p.CW_QUICK_STOP for d in after)         # the healthy axis stops
    v0 = run.rows[400].v
    assert v0 > 0.3
    last = run.rows[-1]
    assert abs(last.v) < 0.01 and abs(last.omega) < 0.02       # both wheels braked to rest
    states = {d.node_id: d.state for d in run.plant.drives}
    assert states == {2: dp.FAULT, 3: dp.SWITCH_ON_DISABLED}


def test_rearm_resets_the_drive_fault_and_runs_again():
    run = Pump("cia402", faults={200: (1, p.EMCY_OVERTEMPERATURE)})
    run.start()
    run.run_until(lambda: run.core.state == ctl.STATE_FAULT)
    run.run(300_000)
    run.command(ctl.CMD_REARM)
    assert run.run_until(lambda: run.core.state == ctl.STATE_ARMED, 2_000_000)
    assert 0x80 in [d[0] for d, _ in run.frames(0x203)]
    assert all(d.state == dp.OPERATION_ENABLED for d in run.plant.drives)


def test_missing_sync_trips_the_drive_watchdog():
    run = Pump("cia402")
    run.start()
    run.run_until(lambda: len(run.rows) >= 200)
    run.fw_alive = False                          # the firmware stops: no SYNC, no RPDO
    mark = len(run.bus)
    t0 = run.now
    run.run_until(lambda: len(run.frames(p.EMCY_BASE + 3, since=mark)) > 0, 200_000)
    emcy = run.frames(p.EMCY_BASE + 2, since=mark) + run.frames(p.EMCY_BASE + 3, since=mark)
    assert len(emcy) == 2 and all(d[:2] == b"\x00\x81" for d, _ in emcy)   # 0x8100
    assert all(20_000 <= t - t0 <= 21_000 for _, t in emcy)                # 0x2000 = 20 ms
    assert all(d.state == dp.FAULT_REACTION_ACTIVE for d in run.plant.drives)
    assert all(d.wheel_torque(0.0) == 0.0 for d in run.plant.drives)
    run.fw_alive = True                           # the firmware comes back: it sees the EMCY
    run.run(50_000)
    assert run.core.state == ctl.STATE_FAULT and run.core.fault == p.FAULT_DRIVE


def test_on_the_clock_sync_comes_every_control_period():
    run = Pump("cia402", lockstep=False)
    run.start()
    run.run_until(lambda: len(run.rows) >= 200)
    t = [t for _, t in run.frames(p.SYNC_ID)]
    steps = {b - a for a, b in zip(t[5:], t[6:])}
    assert steps == {1000}                            # the calibration's period, no faster
    assert run.core.state == ctl.STATE_ARMED


def test_a_drive_reset_is_configured_and_started_again():
    run = Pump("cia402")
    run.start(arm=False)
    run.run_until(lambda: run.fw.master.phase == "operational" and len(run.frames(p.SYNC_ID)) > 5)
    run.put("hil", [p.nmt_frame(p.NMT_RESET_NODE, 3)])
    mark = len(run.bus)
    run.run(100_000)
    boot = run.frames(p.HEARTBEAT_BASE + 3, "pl", since=mark)
    assert boot and boot[0][0] == b"\x00"
    assert run.fw.master.drives[1].boots >= 1 and run.fw.master.drives[1].configured
    assert run.frames(p.NMT_ID, "fw", since=mark) == [(bytes((1, 3)), run.frames(
        p.NMT_ID, "fw", since=mark)[0][1])]
    assert run.plant.drives[1].mode == p.MODE_CST and run.plant.drives[1].operational


def test_stopping_the_node_quick_stops_and_silences_the_drives():
    run = Pump("cia402")
    run.start()
    run.run_until(lambda: len(run.rows) >= 100)
    run.put("fw", run.fw.shutdown_frames())
    run.fw_alive = False
    run.run(10_000)
    assert all(d.state in (dp.QUICK_STOP_ACTIVE, dp.SWITCH_ON_DISABLED) for d in run.plant.drives)
    assert not any(d.operational for d in run.plant.drives)
    assert run.plant.sync_losses == 0                 # pre-operational: no watchdog


def test_no_byte_sequence_crashes_the_profile():
    import random
    rnd = random.Random(8)
    run = Pump("cia402")
    run.start()
    run.run_until(lambda: len(run.rows) >= 50)
    ids = [0x000, 0x080, 0x082, 0x083, 0x182, 0x183, 0x282, 0x283, 0x582, 0x583, 0x702, 0x703,
           wire.FW_CMD, wire.POSE_FIX, wire.REF_SEG_A]
    for _ in range(3000):
        cid = rnd.choice(ids)
        data = bytes(rnd.randrange(256) for _ in range(rnd.randrange(9)))
        run.fw.on_frame(cid, data, run.now)
        run.fw.poll(run.now)
        run.now += 37
    assert run.core.state in (ctl.STATE_ARMED, ctl.STATE_DISARMED, ctl.STATE_FAULT)


def test_an_arm_before_the_drives_boot_waits_for_them():
    run = Pump("cia402", sdo_timeout_us=20_000)
    run.plant_alive = False                       # the drives are still booting
    run.start()
    run.run(2_000_000)                            # 2 s: four times enable_timeout_us
    assert run.fw.master.phase == "config" and run.core.state == ctl.STATE_DISARMED
    assert run.fw.master.drives[0].sdo_retries > 50
    run.plant_alive = True                        # now they boot
    run.put("pl", run.plant.start(run.now / 1e6))
    assert run.run_until(lambda: len(run.rows) >= 10, 1_000_000)
    assert run.core.fault_history == []


def test_position_actual_is_the_native_encoder_count():
    from plant_sim.sensors import encoder_count
    run = Pump("cia402")
    run.start()
    run.run_until(lambda: len(run.rows) >= 300)
    plant = run.plant
    (pos_r, _), (pos_l, _) = plant._sample()
    assert (pos_r & 0xFFFFFF, pos_l & 0xFFFFFF) == plant.plant.encoder_counts()
    for phi in (-1e-9, -2 * math.pi, 1234.5678, 2 * math.pi * 300):   # past the 24-bit wrap
        raw = math.floor(phi / (2 * math.pi) * 65536)
        assert raw & 0xFFFFFF == encoder_count(phi, 65536, 24)


def test_a_missed_cycle_on_the_clock_advances_the_reference_by_the_periods_that_passed():
    run = Pump("cia402", lockstep=False)
    run.start()
    run.run_until(lambda: len(run.fw_rows) >= 100)
    assert run.core.run_period == run.core.run_tick - 1          # tick 0 is period 0
    run.plant_alive = False                       # the drives miss SYNCs
    syncs = run.fw.master.syncs
    run.run_until(lambda: run.fw.master.syncs >= syncs + 2)
    run.plant_alive = True
    n = len(run.fw_rows)
    run.run_until(lambda: len(run.fw_rows) >= n + 5)
    assert run.fw.missed >= 1
    # one tick fewer than periods for each missed cycle: the reference kept the time
    assert run.core.run_period == run.core.run_tick - 1 + run.fw.missed
