"""The dual-axis CiA 402 profile (--axes-per-node 2) without vcan: whole runs of the firmware
against the emulated dual-axis drive on the in-order bus and over python-can's virtual bus
with both nodes on their real I/O loops, the device-control PDOs that only come on a
change, faults, the configuration and the command lines, and hil's bus-log figures."""
from __future__ import annotations

import random
import uuid

import can
import pytest
from test_cia402_support import SMOKE, NodeRig, Pump
from test_fw_support import FakeArtifact

from firmware_py import cia402 as p
from firmware_py import controller as ctl
from firmware_py import node as fw_node
from firmware_py import wire
from hil.report import buslog
from hil import cli as hil_cli
from plant_sim import cia402_profile as dp
from plant_sim import cli as plant_cli

NODE = 2
SYNC, RPDO1, RPDO2, TPDO1, TPDO2, EMCY = (0x080, 0x200 + NODE, 0x300 + NODE, 0x180 + NODE,
                                          0x280 + NODE, 0x080 + NODE)


def dual(**kw):
    return Pump("cia402", axes_per_node=2, **kw)


def words(data):
    return data[0] | data[1] << 8, data[2] | data[3] << 8


def torques(data):
    return (int.from_bytes(data[0:2], "little", signed=True),
            int.from_bytes(data[2:4], "little", signed=True))


def states(frames):
    return [tuple(p.STATE_NAMES[p.decode_statusword(w)] for w in words(d)) for d, _ in frames]


@pytest.fixture(scope="module")
def smoke_runs():
    a = Pump("cia402")
    a.start()
    a.run()
    b = dual()
    b.start()
    b.run()
    return a, b


# --- whole runs on the in-order bus -------------------------------------------------------

def test_dual_axis_drive_tracks_exactly_like_two_single_axis_drives(smoke_runs):
    """The same torques tick for tick: the statusword PDO comes ahead of the positions, so
    the firmware sees every state change in the same cycle as with one axis per node."""
    a, b = smoke_runs
    assert a.plant.done and b.plant.done
    assert len(b.rows) == b.sc.n_ticks and b.core.fault_history == []
    assert [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in a.rows] == \
        [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in b.rows]
    assert any(r.tau_r != r.tau_l for r in b.rows)    # two axes, not one torque twice


def test_each_cycle_is_sync_one_tpdo_and_one_rpdo(smoke_runs):
    _, b = smoke_runs
    running = next(i for i, (s, c, d, _) in enumerate(b.bus)
                   if s == "pl" and c == wire.PLANT_STATUS and d[1] >> 4 == 1)
    cycles = []
    for s, c, d, _ in b.bus[running:]:
        if c == SYNC:
            cycles.append([])
        elif cycles and (c >> 7) in (3, 4, 5, 6) and c & 0x7F == NODE:   # 0x180..0x37F + node
            cycles[-1].append((c, len(d)))
    assert len(cycles) >= b.sc.n_ticks
    # positions (8 bytes) in, both torques (4 bytes) out; no device control while running
    assert all(cy == [(TPDO2, 8), (RPDO1, 4)] for cy in cycles[:-1]), cycles[:3]
    assert cycles[-1] in ([(TPDO2, 8), (RPDO1, 4)], [(TPDO2, 8)], [])
    sent = [torques(d) for d, _ in b.frames(RPDO1)]
    assert any(r != l for r, l in sent) and max(abs(t) for tt in sent for t in tt) <= 1500


def test_device_control_pdos_come_only_with_a_change(smoke_runs):
    _, b = smoke_runs
    cws = [words(d) for d, _ in b.frames(RPDO2)]
    # idle, then the three steps to OPERATION ENABLED: one RPDO2 each, none repeated
    assert cws == [(0x00, 0x00), (0x06, 0x06), (0x07, 0x07), (0x0F, 0x0F)]
    assert states(b.frames(TPDO1)) == [(s, s) for s in (
        "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED")]
    # idle (0x00) on the first state seen, the ARM's shutdown (0x06), then each step
    # answers the state the drive reported for the one before
    order = [c for _, c, _, _ in b.bus if c in (RPDO2, TPDO1)]
    assert order == [TPDO1, RPDO2, RPDO2, TPDO1, RPDO2, TPDO1, RPDO2, TPDO1]
    # and the firmware knew the state from its SDO read before the first TPDO1
    assert b.fw.master.drives[0].tpdo1_count == 4


def test_the_bus_bits_of_a_cycle_from_the_log(smoke_runs, tmp_path):
    """SYNC + RPDO1 (4 bytes) + TPDO2 (8 bytes): 55 + 95 + 135 = 285 bits worst case,
    read back from a recorded candump log by hil's own bus-load code."""
    from hil.report import metrics
    _, b = smoke_runs
    log = tmp_path / "bus.log"
    with can.Logger(str(log)) as w:
        for _, cid, data, t in b.bus:
            w.on_message_received(can.Message(timestamp=t / 1e6, arbitration_id=cid, data=data,
                                              is_extended_id=False))
    msgs = buslog.read_log(log)
    cycle = [m for m in msgs if m.arbitration_id in (SYNC, RPDO1, TPDO2)]
    worst = sum(metrics.can_frame_bits_worst(m.dlc, False) for m in cycle)
    n = len([m for m in cycle if m.arbitration_id == SYNC])
    assert worst == n * 55 + len(b.frames(RPDO1)) * 95 + len(b.frames(TPDO2)) * 135
    assert abs(worst / n - 285) < 1                    # one RPDO1 and one TPDO2 per SYNC
    load = buslog.bus_load_per_tick(msgs, len(b.rows), b.sc.control_period_s)
    harness = load["bits_per_tick"] - 285
    assert 0 < harness < 100                           # telemetry, pose fix, status
    assert load["bus_load_exact"] < load["bus_load"]
    lat = buslog.round_trip_latencies(msgs)
    assert len(lat) >= len(b.rows) and (lat >= 0).all()


def test_same_run_same_bytes():
    runs = []
    for _ in range(2):
        r = dual()
        r.start()
        r.run_until(lambda r=r: len(r.rows) >= 300)
        runs.append([(s, c, d) for s, c, d, _ in r.bus])
    assert runs[0] == runs[1]


# --- faults -------------------------------------------------------------------------------

def test_a_fault_of_axis_b_stops_both_wheels():
    run = dual(faults={400: (1, p.EMCY_OVERTEMPERATURE)})
    run.start()
    run.run_until(lambda: len(run.rows) >= 1400)
    emcy = run.frames(EMCY, "pl")
    assert emcy and emcy[0][0][:4] == bytes((0x10, 0x43, 0x11, 1))    # 0x4310, axis B
    i = next(k for k, f in enumerate(run.bus) if f[1] == EMCY)
    assert run.core.state == ctl.STATE_FAULT and run.core.fault == p.FAULT_DRIVE
    after = [torques(d) for d, _ in run.frames(RPDO1, since=i)]
    assert after and all(tt == (0, 0) for tt in after)          # zero torque on both axes
    cws = [words(d) for d, _ in run.frames(RPDO2, since=i)]
    assert cws[0] == (p.CW_QUICK_STOP, p.CW_DISABLE_VOLTAGE)     # A stops, B is in fault
    assert run.rows[400].v > 0.3
    assert abs(run.rows[-1].v) < 0.01 and abs(run.rows[-1].omega) < 0.02
    assert [ax.state for ax in run.plant.axes] == [dp.SWITCH_ON_DISABLED, dp.FAULT]
    assert "last 0x4310 (axis B)" in run.fw.summary()


def test_an_axis_that_leaves_operation_enabled_by_itself_is_seen_in_the_same_cycle():
    """No EMCY (a drive's own disable input, say): the statusword PDO of the change comes
    ahead of the positions, so both layouts fault at the same tick."""
    seen = {}
    for axes in (1, 2):
        run = Pump("cia402", axes_per_node=axes)
        run.start()
        run.run_until(lambda run=run: len(run.rows) >= 300)
        run.plant.axes[1].state = dp.SWITCH_ON_DISABLED
        k = len(run.rows)
        assert run.run_until(lambda run=run: run.core.state == ctl.STATE_FAULT, 100_000)
        assert run.core.fault == p.FAULT_DRIVE and not run.frames(0x080 + NODE, "pl")
        seen[axes] = len(run.rows) - k
    assert seen[2] == seen[1] <= 1


def test_rearm_resets_the_faulted_axis_and_runs_again():
    run = dual(faults={200: (0, p.EMCY_OVERTEMPERATURE)})
    run.start()
    run.run_until(lambda: run.core.state == ctl.STATE_FAULT)
    run.run(300_000)
    mark = len(run.bus)
    run.command(ctl.CMD_REARM)
    assert run.run_until(lambda: run.core.state == ctl.STATE_ARMED, 2_000_000)
    cws = [words(d) for d, _ in run.frames(RPDO2, since=mark)]
    assert cws[0] == (p.CW_FAULT_RESET, p.CW_SHUTDOWN)          # reset A, B on its way
    assert all(ax.state == dp.OPERATION_ENABLED for ax in run.plant.axes)
    reset = [d for d, _ in run.frames(EMCY, "pl", since=mark)]
    assert reset and reset[0][:2] == b"\0\0" and reset[0][3] == 0   # error reset of axis A


def test_missing_sync_faults_both_axes_of_the_drive():
    run = dual()
    run.start()
    run.run_until(lambda: len(run.rows) >= 200)
    run.fw_alive = False                          # no SYNC, no RPDO any more
    mark, t0 = len(run.bus), run.now
    run.run_until(lambda: len(run.frames(EMCY, since=mark)) >= 2, 200_000)
    emcy = run.frames(EMCY, since=mark)
    assert [d[:2] for d, _ in emcy] == [b"\x00\x81"] * 2 and [d[3] for d, _ in emcy] == [0, 1]
    assert all(20_000 <= t - t0 <= 21_000 for _, t in emcy)    # 0x2000 = 20 ms
    assert run.plant.sync_losses == 1                          # one node, one watchdog
    assert all(ax.state == dp.FAULT_REACTION_ACTIVE for ax in run.plant.axes)
    run.fw_alive = True
    run.run(50_000)
    assert run.core.state == ctl.STATE_FAULT and run.core.fault == p.FAULT_DRIVE


def test_a_drive_reset_is_configured_and_given_its_controlwords_again():
    run = dual()
    run.start(arm=False)
    run.run_until(lambda: run.fw.master.phase == "operational" and len(run.frames(SYNC)) > 5)
    assert [words(d) for d, _ in run.frames(RPDO2)] == [(0, 0)]
    mark = len(run.bus)
    run.put("hil", [p.nmt_frame(p.NMT_RESET_NODE, NODE)])
    run.run(100_000)
    assert run.frames(p.HEARTBEAT_BASE + NODE, "pl", since=mark)[0][0] == b"\x00"
    d = run.fw.master.drives[0]
    assert d.boots >= 2 and d.configured
    assert [f[0] for f in run.frames(p.NMT_ID, "fw", since=mark)] == [bytes((1, NODE))]
    # the drive forgot the controlwords in effect: the firmware sends them again
    assert [words(f) for f, _ in run.frames(RPDO2, since=mark)] == [(0, 0)]
    assert all(ax.mode == p.MODE_CST for ax in run.plant.axes) and run.plant.drives[0].operational


def test_a_firmware_started_against_an_enabled_drive_knows_its_state():
    """The statusword PDO comes only on a change: a firmware that restarts while the drive is
    still enabled reads the state over SDO, and disables the drive at once."""
    run = dual(plant_kw={"sync_timeout_ms": 10_000})
    run.start()
    run.run_until(lambda: len(run.rows) >= 100)
    core = ctl.Firmware(None, None, artifact=FakeArtifact())
    cfg = p.Cia402Config.from_calibration(core.cal, axes_per_node=2)
    run.fw, run.core = p.Cia402Firmware(core, cfg, lockstep=True), core
    mark = len(run.bus)
    run.put("fw", run.fw.start(run.now))
    run.run_until(lambda: run.fw.master.phase == "operational")
    m = run.fw.master
    assert [a.state for a in m.axes] == [p.OPERATION_ENABLED] * 2
    assert m.drives[0].tpdo1_count == 0
    run.run_until(lambda: len(run.frames(TPDO1, since=mark)) >= 1, 100_000)
    assert next(words(d) for d, _ in run.frames(RPDO2, since=mark)) == (p.CW_SWITCH_ON,) * 2
    assert states(run.frames(TPDO1, since=mark)) == [("SWITCHED ON", "SWITCHED ON")]


def test_no_byte_sequence_crashes_the_dual_profile():
    rnd = random.Random(11)
    run = dual()
    run.start()
    run.run_until(lambda: len(run.rows) >= 50)
    ids = [0x000, SYNC, EMCY, TPDO1, TPDO2, RPDO1, RPDO2, 0x582, 0x702, wire.FW_CMD,
           wire.POSE_FIX]
    for _ in range(3000):
        cid = rnd.choice(ids)
        data = bytes(rnd.randrange(256) for _ in range(rnd.randrange(9)))
        run.fw.on_frame(cid, data, run.now)
        run.fw.poll(run.now)
        run.now += 37
    assert run.core.state in (ctl.STATE_ARMED, ctl.STATE_DISARMED, ctl.STATE_FAULT)
    assert run.fw.master.drives[0].bad_pdo > 0


# --- the real node loops on python-can's virtual bus --------------------------------------

def test_both_nodes_on_their_loops_over_the_virtual_bus_match_the_in_order_run():
    n = 300
    with NodeRig("virtual", f"dual-{uuid.uuid4().hex}", axes_per_node=2,
                 plant_kw={"sync_timeout_ms": 2000}, tpdo_timeout_us=2_000_000,
                 core_config=ctl.FirmwareConfig(stale_ticks=1_000_000, lag_ticks=0)) as rig:
        # (the firmware's wall-clock guards off: its loop runs on a machine that may be starved)
        assert rig.record_until(lambda: len(rig.p.rows) >= n, 120)
    ref = dual()
    ref.start()
    ref.run_until(lambda: len(ref.rows) >= n)
    assert [(r.x, r.y, r.tau_r, r.tau_l) for r in rig.p.rows[:n]] == \
        [(r.x, r.y, r.tau_r, r.tau_l) for r in ref.rows[:n]]
    assert not rig.frames(0x182 + 1) and not rig.frames(0x203)   # one node only


# --- configuration and command lines ------------------------------------------------------

def test_configuration_of_a_dual_axis_drive():
    assert p.Cia402Config(axes_per_node=2).node_ids == (2,)
    assert p.Cia402Config(axes_per_node=2).problems() == []
    bad = p.Cia402Config(axes_per_node=2, node_ids=(2, 3)).problems()
    assert len(bad) == 1 and "one node id" in bad[0] and "2,3" in bad[0]
    # RPDO2 is 0x300 + id: node 16 would send its controlwords as FW_TELEM_E
    assert any("RPDO2" in b and "FW_TELEM_E" in b
               for b in p.Cia402Config(axes_per_node=2, node_ids=(16,)).problems())
    assert "1 or 2" in p.Cia402Config(axes_per_node=3).problems()[0]
    with pytest.raises(ValueError, match="one node id"):
        p.Cia402Master(p.Cia402Config(axes_per_node=2, node_ids=(2, 3)))


def test_polarity_applies_per_axis_of_the_one_drive():
    m = p.Cia402Master(p.Cia402Config(axes_per_node=2, polarity=(1, -1)))
    for a in m.axes:
        a.state = p.OPERATION_ENABLED
    (frame,) = [f for f in m.rpdo_frames("enabled", (2 * 65536, 2 * 65536)) if f[0] == RPDO1]
    assert torques(frame[1]) == (200, -200) and m.torque_permille == (200, -200)
    m.axes[0].position, m.axes[1].position = 10, 10
    assert m.encoder_counts() == (10, (1 << 24) - 10)


@pytest.mark.parametrize("flags,message", [
    (["--node-ids", "2,3"], "one node id"),
    (["--velocity-every", "5"], "no velocity PDO"),
    (["--node-ids", "16"], "FW_TELEM_E")])
def test_fw_node_refuses_what_a_dual_axis_drive_cannot_do(flags, message, capsys, paper_flut):
    rc = fw_node.main(["--profile", "cia402", "--axes-per-node", "2", *flags, "--table",
                       str(paper_flut), "--interface", "virtual", "--channel", "t-dual"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_plant_sim_with_a_dual_axis_drive(capsys):
    rc = plant_cli.main(["--scenario", str(SMOKE), "--interface", "virtual", "--channel",
                         f"plant-{uuid.uuid4().hex}", "--profile", "cia402", "--axes-per-node",
                         "2", "--idle-timeout-s", "0.2"])
    err = capsys.readouterr().err
    assert rc == 4
    assert "drive 2: A SWITCH ON DISABLED / B SWITCH ON DISABLED" in err and "drive 3" not in err
    for bad in (["--node-ids", "2,3"], ["--drive-fault", "10:2:0x2310"]):
        assert plant_cli.main(["--scenario", str(SMOKE), "--interface", "virtual", "--profile",
                               "cia402", "--axes-per-node", "2", *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0]


@pytest.mark.parametrize("cmd", ["run", "compare"])
def test_hil_axes_per_node_is_a_cia402_setting(cmd, capsys):
    rc = hil_cli.main([cmd, "--axes-per-node", "2", "--scenario", str(SMOKE),
                       "--interface", "virtual"])
    assert rc == 2 and "--profile cia402" in capsys.readouterr().err


def test_hil_passes_the_axes_to_the_guest_runs():
    import argparse
    from pathlib import Path

    from hil.studies import bus_runs
    args = argparse.Namespace(scenario=SMOKE, table=Path("t.flut"), spec=Path("s.toml"),
                              profile="cia402", axes_per_node=2, no_progress=True,
                              transient_s=None)
    argv = bus_runs._run_argv("fuzzy", args, Path("out"), "vcan0", "socketcan")
    assert argv[argv.index("--axes-per-node") + 1] == "2"
    args.axes_per_node = 1
    assert "--axes-per-node" not in bus_runs._run_argv("fuzzy", args, Path("out"), "vcan0",
                                                       "socketcan")


def test_round_trips_of_a_dual_axis_log():
    """One torque RPDO per SYNC: the round trip ends at it (REF_ACK 0x210 is not one)."""
    def msg(t, cid, n):
        return can.Message(timestamp=t, arbitration_id=cid, data=bytes(n), is_extended_id=False)
    log = [msg(0.0, SYNC, 0), msg(0.1, TPDO2, 8), msg(0.3, RPDO1, 4), msg(0.35, 0x210, 4),
           msg(1.0, SYNC, 0), msg(1.1, TPDO1, 4), msg(1.2, TPDO2, 8), msg(1.25, 0x210, 4),
           msg(1.4, RPDO1, 4), msg(1.45, RPDO2, 4)]
    assert list(buslog.round_trip_latencies(log).round(6)) == [0.3, 0.4]
