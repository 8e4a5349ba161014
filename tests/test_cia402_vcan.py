"""The CiA 402 profile over a real SocketCAN vcan0 (run inside `hil sandbox`): the firmware
node loop and the emulated drives each on their own socket, the harness on a third, a
recorder on a fourth. Same plant trajectory as the in-process run, byte for byte."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from short_runs import smoke_copy
from test_cia402_support import NodeRig, Pump, node_bus
from two_buses import BUSES, hil_run, run
from vcan_channels import CHANNEL

from firmware_py import cia402 as p
from firmware_py import controller as ctl
from firmware_py import wire
from plant_sim import cia402_profile as dp
from specfmt.scenario import load_scenario

vcan = pytest.mark.vcan

# Four threads share one GIL here (in use the nodes are separate processes): generous
# timeouts, so that only the missing-SYNC test sees the 20 ms SYNC watchdog; in lockstep the
# answers pace the SYNCs, so no encoder-lag guard (as hil passes --lag-ticks 0), and no stale
# guard either: the nodes run on the wall clock of a machine that may starve them for seconds.
SLACK = dict(plant_kw={"sync_timeout_ms": 2000}, tpdo_timeout_us=2000000,
             core_config=ctl.FirmwareConfig(stale_ticks=1_000_000, lag_ticks=0))
N = 500              # ticks compared: the machine may be loaded, keep the runs short
# the runs of fw-node and plant-sim as processes: 1000 ticks of short_smoke's straight start
# (its 2000 took half a minute each in a one-CPU guest); enabling the drives, every SYNC
# answered, the bus load per tick and the tracking show in those
PROCESS_RUN_S = 1.0
# hil run of both processes: those 1000 ticks over udp_multicast in a network namespace on
# the host (tests/two_buses.py); over vcan, where a tick costs a one-CPU guest dearly, 500
HIL_RUN_S = {"udp": PROCESS_RUN_S, "vcan": 0.5}


def bus():
    return node_bus("socketcan", CHANNEL)


def Rig(**kw):
    """Pump's two nodes on this worker's vcan, each on its real I/O loop and socket."""
    return NodeRig("socketcan", CHANNEL, **kw)


@vcan
def test_run_over_vcan_enables_the_drives_commands_every_sync_and_matches_in_process():
    with Rig(**SLACK) as rig:
        assert rig.record_until(lambda: len(rig.p.rows) >= N, 240)
        rig.record_until(lambda: False, 0.3)
    cws = [d[0] for d in rig.frames(0x202)]
    first = next(i for i, c in enumerate(cws) if c)
    # before the ARM SYNC is on the clock: on a loaded machine a drive's answer may come a
    # cycle late and a command is repeated, so compare the runs of equal controlwords
    runs = [c for k, c in enumerate(cws[first:first + 50]) if k == 0 or c != cws[first + k - 1]]
    assert first > 0 and runs[:3] == [0x06, 0x07, 0x0F] and set(runs) == {6, 7, 15}, runs
    armed = next(i for i, (c, d) in enumerate(rig.log)
                 if c == wire.FW_STATUS and (d[1] >> 4) & 3 == ctl.STATE_ARMED)
    syncs = [i for i, (c, _) in enumerate(rig.log) if c == p.SYNC_ID and i > armed]
    # every SYNC of the run is answered by one TPDO1 of each axis and commanded by one RPDO1
    # of each axis. Counted over the run, not per SYNC window: two drives answer
    # independently, and with several CPUs a recorder on vcan sees frames of different
    # senders in an order of its own (vcan queues them per CPU), so a TPDO can show up after
    # the RPDOs it caused or after the next SYNC; that the firmware waited for both TPDOs of
    # each cycle is what the torque comparison below shows.
    span = rig.log[syncs[0]:syncs[-1]]
    n = len(syncs) - 1
    for cob in (0x182, 0x183, 0x202, 0x203):
        got = sum(1 for c, _ in span if c == cob)
        assert abs(got - n) <= 1, (hex(cob), got, n)
    ref = Pump("cia402")
    ref.start()
    ref.run_until(lambda: len(ref.rows) >= N)
    assert [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in rig.p.rows[:N]] == \
        [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in ref.rows[:N]]


@vcan
def test_emcy_over_vcan_faults_the_firmware_with_zero_torque():
    with Rig(faults={300: (0, p.EMCY_OVERTEMPERATURE)}, **SLACK) as rig:
        assert rig.record_until(lambda: rig.frames(0x82), 240)
        assert rig.record_until(lambda: any(
            (d[1] >> 4) & 3 == ctl.STATE_FAULT and d[2] == p.FAULT_DRIVE
            for d in rig.frames(wire.FW_STATUS)), 10)
        rig.record_until(lambda: False, 0.3)
    i = next(k for k, (c, _) in enumerate(rig.log) if c == 0x82)
    assert rig.log[i][1][:2] == b"\x10\x43"
    after = [d for c, d in rig.log[i + 1:] if c in (0x202, 0x203)]
    assert after and all(d[2:4] == b"\0\0" for d in after)


@vcan
def test_missing_sync_over_vcan_is_caught_by_the_drive_emulation():
    # the drives' SYNC watchdog at 1 s: on an emulated guest the nodes' threads can leave a
    # gap of tens of ms between SYNCs anyway, which the 20 ms default would take for a loss
    with Rig(plant_kw={"sync_timeout_ms": 1000}, tpdo_timeout_us=2000000,
             core_config=ctl.FirmwareConfig(stale_ticks=1_000_000, lag_ticks=0)) as rig:
        assert rig.record_until(lambda: len(rig.p.rows) >= 100, 240)
        rig.fw_bus.send = lambda *a, **k: None     # its cable is cut: no SYNC any more
        assert rig.record_until(lambda: rig.frames(0x82) and rig.frames(0x83), 30)
    assert rig.frames(0x82)[0][:2] == rig.frames(0x83)[0][:2] == b"\x00\x81"
    assert all(d.state in (dp.FAULT_REACTION_ACTIVE, dp.FAULT) for d in rig.p.plant.drives)
    assert rig.p.plant.sync_losses == 2


@vcan
def test_plant_sim_process_with_the_cia402_profile(tmp_path):
    """plant-sim --profile cia402 as its own process against the firmware loop: its trace
    equals the in-process run's. (Lockstep: wall-clock gaps are not plant time, so the SYNC
    watchdog is set wide, as for any lockstep run on a shared machine.)"""
    import csv
    import subprocess
    import sys
    scenario = smoke_copy(tmp_path, PROCESS_RUN_S)
    n = load_scenario(scenario).n_ticks
    trace = tmp_path / "plant.csv"
    proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "--profile", "cia402",
                             "--scenario", str(scenario), "--channel", CHANNEL, "--trace", str(trace),
                             "--sync-timeout-ms", "1000"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(1.0)                            # its imports; it boots its drives then
        rig = Rig(scenario=scenario, core_config=SLACK["core_config"])
        rig.threads = rig.threads[:1] + rig.threads[2:]     # no in-process plant
        with rig:
            out, _ = proc.communicate(timeout=1200)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert f"finished, {n} ticks" in out and "0 SYNC losses" in out, out
    with open(trace) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == n
    ref = Pump("cia402", scenario=scenario)
    ref.start()
    ref.run()
    assert [(float(r["x"]), float(r["y"]), float(r["tau_r"])) for r in rows] == \
        [(r.x, r.y, r.tau_r) for r in ref.rows]


def hil_cia402_run(bus: str, tmp_path, table, axes_per_node: int = 1) -> tuple[dict, Path]:
    """`hil run --profile cia402` (classical) of short_smoke's first HIL_RUN_S[bus] seconds
    over `bus`: its metrics and its folder."""
    from hil.run import runner
    scenario = smoke_copy(tmp_path, HIL_RUN_S[bus])
    out = tmp_path / "run"
    if bus == "vcan":
        m = runner.run_processes(str(scenario), "classical", profile="cia402", channel=CHANNEL,
                                 axes_per_node=axes_per_node, out=out, table=table,
                                 progress=False)["metrics"]
    else:
        r = run(*hil_run("udp", scenario, out, table, "--mode", "classical", "--profile",
                         "cia402", "--axes-per-node", str(axes_per_node)), timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        m = json.loads((out / "metrics.json").read_text())
    assert m["ticks"] == load_scenario(scenario).n_ticks
    return m, out


@pytest.mark.parametrize("bus", BUSES)
def test_hil_run_with_the_cia402_profile(bus, tmp_path, paper_flut):
    """fw-node --profile cia402 and plant-sim --profile cia402 as processes under hil run:
    the whole run, no fault, no miss, a complete log and the bus load of the profile."""
    m, out = hil_cia402_run(bus, tmp_path, paper_flut)
    assert m["profile"] == "cia402"
    assert m["firmware_faults_seen"] == [] and m["timing"]["deadline_misses"] == 0
    assert m["bus_log"]["complete"]
    # SYNC + 2 TPDO1 + 2 RPDO1 = 475 bits a tick at least, plus TPDO2 and the harness frames
    assert 0.50 < m["bus"]["bus_load"] < 0.60
    assert m["tracking"]["e_y"]["peak"] < 0.01
    log = (out / "fw-node.out").read_text()
    assert "cia402: operational" in log and "missed=0" in log
