"""The dual-axis CiA 402 profile (--axes-per-node 2) over a real SocketCAN vcan0 (run inside
`hil sandbox`): the firmware node loop and the emulated dual-axis drive each on their own
socket, the harness on a third, a recorder on a fourth; and fw-node and plant-sim as
processes under hil run. Same plant trajectory as the in-process run, byte for byte."""
from __future__ import annotations

import pytest
from test_cia402_support import NodeRig, Pump
from test_cia402_vcan import SLACK, hil_cia402_run
from two_buses import BUSES
from vcan_channels import CHANNEL

from firmware_py import cia402 as p
from firmware_py import controller as ctl
from firmware_py import wire
from plant_sim import cia402_profile as dp

vcan = pytest.mark.vcan

N = 500              # ticks compared: the machine may be loaded, keep the runs short
SYNC, RPDO1, RPDO2, TPDO1, TPDO2, EMCY = 0x080, 0x202, 0x302, 0x182, 0x282, 0x082


def Rig(**kw):
    return NodeRig("socketcan", CHANNEL, axes_per_node=2, **kw)


def words(d):
    return d[0] | d[1] << 8, d[2] | d[3] << 8


@vcan
def test_dual_axis_run_over_vcan_matches_in_process_with_one_pdo_each_way_per_sync():
    with Rig(**SLACK) as rig:
        assert rig.record_until(lambda: len(rig.p.rows) >= N, 240)
        rig.record_until(lambda: False, 0.3)
    # device control: each controlword pair once, each state pair once (on a change only)
    assert [words(d) for d in rig.frames(RPDO2)] == [(0, 0), (6, 6), (7, 7), (15, 15)]
    assert [tuple(p.decode_statusword(w) for w in words(d)) for d in rig.frames(TPDO1)] == \
        [(s, s) for s in (p.SWITCH_ON_DISABLED, p.READY_TO_SWITCH_ON, p.SWITCHED_ON,
                          p.OPERATION_ENABLED)]
    armed = next(i for i, (c, d) in enumerate(rig.log)
                 if c == wire.FW_STATUS and (d[1] >> 4) & 3 == ctl.STATE_ARMED)
    syncs = [i for i, (c, _) in enumerate(rig.log) if c == SYNC and i > armed]
    # every SYNC of the run: one TPDO2 (both positions) in, one RPDO1 (both torques) out,
    # counted over the run (a recorder on vcan may see senders' frames in its own order)
    span = rig.log[syncs[0]:syncs[-1]]
    n = len(syncs) - 1
    for cob, dlc in ((TPDO2, 8), (RPDO1, 4)):
        got = [d for c, d in span if c == cob]
        assert abs(len(got) - n) <= 1 and {len(d) for d in got} == {dlc}, (hex(cob), len(got), n)
    assert not any(c in (0x183, 0x203, 0x283) for c, _ in rig.log)    # no second node
    ref = Pump("cia402", axes_per_node=2)
    ref.start()
    ref.run_until(lambda: len(ref.rows) >= N)
    assert [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in rig.p.rows[:N]] == \
        [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in ref.rows[:N]]


@vcan
def test_emcy_of_axis_b_over_vcan_faults_the_firmware_with_zero_torque():
    with Rig(faults={300: (1, p.EMCY_OVERTEMPERATURE)}, **SLACK) as rig:
        assert rig.record_until(lambda: rig.frames(EMCY), 240)
        assert rig.record_until(lambda: any(
            (d[1] >> 4) & 3 == ctl.STATE_FAULT and d[2] == p.FAULT_DRIVE
            for d in rig.frames(wire.FW_STATUS)), 10)
        rig.record_until(lambda: False, 0.3)
    i = next(k for k, (c, _) in enumerate(rig.log) if c == EMCY)
    assert rig.log[i][1][:4] == b"\x10\x43\x11\x01"                 # 0x4310 on axis B
    after = [d for c, d in rig.log[i + 1:] if c == RPDO1]
    assert after and all(d == b"\0\0\0\0" for d in after)
    assert (p.CW_QUICK_STOP, p.CW_DISABLE_VOLTAGE) in [words(d) for c, d in rig.log[i + 1:]
                                                       if c == RPDO2]


@vcan
def test_missing_sync_over_vcan_faults_both_axes_of_the_drive():
    # the SYNC watchdog at 1 s: an emulated guest's threads leave gaps of tens of ms anyway
    with Rig(plant_kw={"sync_timeout_ms": 1000}, tpdo_timeout_us=2000000,
             core_config=SLACK["core_config"]) as rig:
        assert rig.record_until(lambda: len(rig.p.rows) >= 100, 240)
        rig.fw_bus.send = lambda *a, **k: None     # its cable is cut: no SYNC any more
        assert rig.record_until(lambda: len(rig.frames(EMCY)) >= 2, 30)
    assert [(d[:2], d[3]) for d in rig.frames(EMCY)[:2]] == [(b"\x00\x81", 0), (b"\x00\x81", 1)]
    assert all(ax.state in (dp.FAULT_REACTION_ACTIVE, dp.FAULT) for ax in rig.p.plant.axes)
    assert rig.p.plant.sync_losses == 1


@pytest.mark.parametrize("bus", BUSES)
def test_hil_run_with_a_dual_axis_drive(bus, tmp_path, paper_flut):
    """fw-node and plant-sim with --profile cia402 --axes-per-node 2 as processes under hil
    run: the whole run, no fault, no miss, a complete log, one RPDO and one TPDO a tick."""
    from hil.report import buslog
    m, out = hil_cia402_run(bus, tmp_path, paper_flut, axes_per_node=2)
    n = m["ticks"]
    assert (m["profile"], m["axes_per_node"]) == ("cia402", 2)
    assert m["firmware_faults_seen"] == [] and m["timing"]["deadline_misses"] == 0
    assert m["bus_log"]["complete"]
    # SYNC + RPDO1 + TPDO2 = 285 bits a tick, plus the harness frames
    assert 0.285 < m["bus"]["bus_load"] < 0.36
    assert m["tracking"]["e_y"]["peak"] < 0.01
    msgs = buslog.read_log(out / "bus.log")
    loop = buslog.cia402_loop_syncs(msgs)
    assert len(loop) == n
    counts = {c: sum(1 for x in msgs if x.arbitration_id == c) for c in (SYNC, RPDO1, TPDO2)}
    assert abs(counts[RPDO1] - counts[SYNC]) <= 2 and abs(counts[TPDO2] - counts[SYNC]) <= 2
    log = (out / "fw-node.out").read_text()
    assert "cia402: operational" in log and "missed=0" in log and "drive 3" not in log
