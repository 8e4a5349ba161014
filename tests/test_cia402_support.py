"""Shared helpers of the tests/test_cia402_*.py files (no tests here): the CiA 402 firmware
node and the emulated drives joined by an in-process, in-order bus on a simulated clock,
with the harness frames (origin, segments, ARM) sent the way hil does (Pump); and the same
two nodes each on its real I/O loop and its own python-can bus (NodeRig)."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from firmware_py import cia402 as p402
from firmware_py import controller as ctl
from firmware_py import wire
from firmware_py.node import monotonic_us
from plant_sim import node as plant_node
from plant_sim.cia402_drive import Cia402PlantNode
from plant_sim.node import PlantNode
from specfmt.scenario import load_scenario
from test_fw_support import FakeArtifact, Sender, segment_frames

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "short_smoke.toml"
STEP_US = 50                  # simulated time that passes while the bus is quiet


class Pump:
    """One run: firmware (profile "cia402" or "native") + plant, frames delivered in the order
    sent, every node seeing every frame but its own (as on CAN). Keywords beyond these are
    Cia402Config fields (axes_per_node=2: one dual-axis drive)."""

    def __init__(self, profile="cia402", scenario=SMOKE, *, faults=None, plant_kw=None,
                 mode=ctl.MODE_CLASSICAL, core_config=None, artifact=None, lockstep=True,
                 **cfg_overrides):
        self.sc = load_scenario(scenario)
        self.core = ctl.Firmware(None, core_config, artifact=artifact or FakeArtifact())
        self.rows = []            # plant TickRecords
        self.fw_rows = []         # firmware trace rows
        self.profile = profile
        if profile == "cia402":
            cfg = p402.Cia402Config.from_calibration(self.core.cal, **cfg_overrides)
            self.fw = p402.Cia402Firmware(self.core, cfg, lockstep=lockstep,
                                          trace=self.fw_rows.append)
            self.plant = Cia402PlantNode(self.sc, trace=self.rows.append, faults=faults,
                                         node_ids=cfg.node_ids, axes_per_node=cfg.axes_per_node,
                                         **(plant_kw or {}))
        else:
            self.fw = None
            self.plant = PlantNode(self.sc, trace=self.rows.append)
        self.mode = mode
        self.s = Sender()
        self.bus = []             # (src, id, data, now_us)
        self.i = 0
        self.now = 0
        self.fw_alive = True
        self.plant_alive = True

    # the firmware's three entry points, whichever profile
    def _fw_start(self):
        return self.fw.start(self.now) if self.fw else self.core.on_timer(self.now)

    def _fw_rx(self, cid, data):
        if self.fw:
            return self.fw.on_frame(cid, data, self.now)
        out = self.core.on_frame(cid, data, self.now)
        row = self.core.trace_row()
        if row is not None:
            self.fw_rows.append(row)
        return out

    def _fw_poll(self):
        return self.fw.poll(self.now) if self.fw else self.core.on_timer(self.now)

    def put(self, src, frames):
        for cid, data in frames:
            self.bus.append((src, cid, bytes(data), self.now))

    def start(self, arm=True):
        self.put("fw", self._fw_start())
        if self.plant_alive:
            self.put("pl", self.plant.start(self.now / 1e6))
        s = self.s
        self.command(ctl.CMD_RESET_REF)          # hil's session starts every run with it
        self.put("hil", [(wire.REF_ORIGIN, s.frame(wire.REF_ORIGIN, X=0, Y=0, TH=0))])
        self.next_seg = 0
        while self.next_seg < min(4, len(self.sc.segments)):
            self._send_segment()
        if arm:
            self.command(ctl.CMD_ARM)

    def _send_segment(self):
        seg = self.sc.segments[self.next_seg]
        self.put("hil", segment_frames(self.s, self.next_seg & 0xF, round(seg.duration_s * 1000),
                                       seg.v_r, seg.omega_r, seg.a_r, seg.alpha_r))
        self.next_seg += 1

    def _harness_rx(self, cid, data):
        """Keep the firmware's segment queue topped up, as hil's session does."""
        if cid != wire.REF_ACK or self.next_seg >= len(self.sc.segments):
            return
        _, sig = wire.unpack(cid, data)
        if sig["FREE"] > 0 and sig["NEXT_SEQ"] == self.next_seg & 0xF:
            self._send_segment()

    def command(self, cmd):
        self.put("hil", [(wire.FW_CMD, self.s.frame(wire.FW_CMD, CMD=cmd, MODE=self.mode))])

    def step(self):
        while self.i < len(self.bus):
            src, cid, data, _ = self.bus[self.i]
            self.i += 1
            if src != "fw" and self.fw_alive:
                self.put("fw", self._fw_rx(cid, data))
            if src != "pl" and self.plant_alive:
                self.put("pl", self.plant.handle(cid, data, self.now / 1e6))
            if src == "fw":
                self._harness_rx(cid, data)
        if self.fw_alive:
            self.put("fw", self._fw_poll())
        if self.plant_alive:
            self.put("pl", self.plant.poll(self.now / 1e6))
        if self.i == len(self.bus):
            self.now += STEP_US

    def run_until(self, cond, max_us=60_000_000):
        end = self.now + max_us
        while not cond() and self.now < end and not self.plant.done:
            self.step()
        return cond()

    def run(self, max_us=60_000_000):
        self.run_until(lambda: False, max_us)

    def frames(self, cid, src=None, since=0):
        return [(d, t) for s, c, d, t in self.bus[since:] if c == cid and (src is None or s == src)]


def node_bus(interface: str, channel: str):
    b = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
    if interface == "socketcan":
        import socket
        # a loaded machine may leave a socket unread for a while: room for ~100k frames
        b.socket.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 16 << 20)
    return b


class NodeRig:
    """Pump's two nodes, each driven by its real I/O loop on its own bus of `interface`
    (socketcan vcan0, or python-can's virtual bus on the host), with a harness and a
    recorder on two more."""

    def __init__(self, interface: str, channel: str, **kw):
        self.p = Pump("cia402", **kw)
        self.rec = node_bus(interface, channel)
        self.hil = node_bus(interface, channel)
        self.fw_bus, self.pl_bus = node_bus(interface, channel), node_bus(interface, channel)
        self.fw_stop = threading.Event()
        self.pl_stop = threading.Event()
        self.threads = [
            threading.Thread(target=p402.run, args=(self.fw_bus, self.p.fw, self.fw_stop.is_set,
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
