"""The CiA 402 profile over a real SocketCAN vcan0 (run inside `hil sandbox`): the firmware
node loop and the emulated drives each on their own socket, the harness on a third, a
recorder on a fourth. Same plant trajectory as the in-process run, byte for byte."""
from __future__ import annotations

import threading
import time

import can
import pytest

from firmware_py import cia402 as p
from firmware_py import controller as ctl
from firmware_py import wire
from firmware_py.node import monotonic_us
from plant_sim import node as plant_node
from test_cia402_support import Pump

pytestmark = pytest.mark.vcan

# Four threads share one GIL here (in use the nodes are separate processes): generous
# timeouts, so that only the missing-SYNC test sees the 20 ms SYNC watchdog.
SLACK = dict(plant_kw={"sync_timeout_ms": 2000}, tpdo_timeout_us=2000000,
             core_config=ctl.FirmwareConfig(stale_ticks=5000))


def bus():
    return can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False)


class Rig:
    """Pump's two nodes, each driven by its real I/O loop on its own vcan0 socket."""

    def __init__(self, **kw):
        self.p = Pump("cia402", **kw)
        self.rec = bus()
        self.hil = bus()
        self.fw_bus, self.pl_bus = bus(), bus()
        self.fw_stop = threading.Event()
        self.pl_stop = threading.Event()
        self.threads = [
            threading.Thread(target=p.run, args=(self.fw_bus, self.p.fw, self.fw_stop.is_set,
                                                 monotonic_us), daemon=True),
            threading.Thread(target=plant_node.run, args=(self.p.plant, self.pl_bus,
                                                          time.monotonic, self.pl_stop.is_set),
                             daemon=True)]
        self.log = []
        self.threads.append(threading.Thread(target=self._record, daemon=True))

    def _record(self):
        # a thread of its own: a socket left unread overflows while the nodes run
        while not self.pl_stop.is_set():
            m = self.rec.recv(timeout=0.05)
            if m is not None:
                self.log.append((m.arbitration_id, bytes(m.data)))

    def __enter__(self):
        for t in self.threads:
            t.start()
        time.sleep(0.2)
        s = self.p.s
        frames = [(wire.REF_ORIGIN, s.frame(wire.REF_ORIGIN, X=0, Y=0, TH=0))]
        from test_fw_support import segment_frames
        for seq, seg in enumerate(self.p.sc.segments):
            frames += segment_frames(s, seq, round(seg.duration_s * 1000), seg.v_r,
                                     seg.omega_r, seg.a_r, seg.alpha_r)
        frames.append((wire.FW_CMD, s.frame(wire.FW_CMD, CMD=ctl.CMD_ARM, MODE=ctl.MODE_CLASSICAL)))
        for cid, data in frames:
            self.hil.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        return self

    def record_until(self, cond, timeout_s=60.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.01)
        return False

    def __exit__(self, *exc):
        self.fw_stop.set()
        self.pl_stop.set()
        for t in self.threads:
            t.join(timeout=5)
        for b in (self.rec, self.hil, self.fw_bus, self.pl_bus):
            b.shutdown()

    def frames(self, cid):
        return [d for c, d in self.log if c == cid]


def test_run_over_vcan_enables_the_drives_commands_every_sync_and_matches_in_process():
    with Rig(**SLACK) as rig:
        assert rig.record_until(lambda: rig.p.plant.done, 120)
        rig.record_until(lambda: False, 0.3)
    cws = [d[0] for d in rig.frames(0x202)]
    first = next(i for i, c in enumerate(cws) if c)
    assert first > 0 and cws[first:first + 3] == [0x06, 0x07, 0x0F]   # idle until the ARM
    syncs = [i for i, (c, _) in enumerate(rig.log) if c == p.SYNC_ID]
    # between consecutive SYNCs of the run: TPDO1 of both axes, then RPDO1 of both axes
    for a, b in zip(syncs[10:-2], syncs[11:-1]):
        ids = [c for c, _ in rig.log[a + 1:b] if c in (0x182, 0x183, 0x202, 0x203)]
        assert ids == [0x182, 0x183, 0x202, 0x203]
    ref = Pump("cia402")
    ref.start()
    ref.run()
    assert [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in rig.p.rows] == \
        [(r.x, r.y, r.theta, r.tau_r, r.tau_l) for r in ref.rows]


def test_emcy_over_vcan_faults_the_firmware_with_zero_torque():
    with Rig(faults={300: (0, p.EMCY_OVERTEMPERATURE)}, **SLACK) as rig:
        assert rig.record_until(lambda: rig.frames(0x82), 60)
        assert rig.record_until(lambda: any(
            (d[1] >> 4) & 3 == ctl.STATE_FAULT and d[2] == p.FAULT_DRIVE
            for d in rig.frames(wire.FW_STATUS)), 10)
        rig.record_until(lambda: False, 0.3)
    i = next(k for k, (c, _) in enumerate(rig.log) if c == 0x82)
    assert rig.log[i][1][:2] == b"\x10\x43"
    after = [d for c, d in rig.log[i + 1:] if c in (0x202, 0x203)]
    assert after and all(d[2:4] == b"\0\0" for d in after)


def test_missing_sync_over_vcan_is_caught_by_the_drive_emulation():
    with Rig() as rig:
        assert rig.record_until(lambda: len(rig.p.rows) >= 300, 60)
        rig.fw_stop.set()                          # the firmware dies: no SYNC any more
        assert rig.record_until(lambda: rig.frames(0x82) and rig.frames(0x83), 5)
    assert rig.frames(0x82)[0][:2] == rig.frames(0x83)[0][:2] == b"\x00\x81"
    assert all(d.state in (p.FAULT_REACTION_ACTIVE, p.FAULT) for d in rig.p.plant.drives)
    assert rig.p.plant.sync_losses == 2
