"""hil's session (hil/run/session.py) against the firmware core on a bus with arbitration
(hil.bus.timing.TimedBus, simulated time): every node's pending frames go lowest id first,
as a CAN controller with several transmit mailboxes sends them. There the ARM (0x010) the
session sends after the last segment's acknowledgement overtakes the REF_ORIGIN (0x220)
still queued behind the segments and their acks; the firmware must not arm on the old
origin, and the session must still get the run armed."""
from __future__ import annotations

import collections
import math

import can
import pytest
from test_fw_support import FakeArtifact

from firmware_py import controller as ctl
from firmware_py import wire as fw_wire
from hil.bus import timing, wire
from hil.run import session
from hil.errors import UserError
from specfmt.reference import Segment

TIMER_NS = 2_000_000               # fw-node's timer work (firmware_py.busio.POLL_MS)
PLANT_STATUS_NS = 100_000_000      # an idle plant's PLANT_STATUS (10 Hz)


class ArbitratedBus:
    """The session's send/recv on a TimedBus shared with a firmware core and an idle plant
    (its PLANT_STATUS only). recv(timeout) lets simulated time pass until a frame for the
    harness has been received, or timeout (simulated) seconds went by."""

    def __init__(self, fw, bitrate=1_000_000):
        self.fw = fw
        self.bus = timing.TimedBus(bitrate)
        self.now = 0
        self.next_timer = 0
        self.next_plant = 0
        self.for_hil = collections.deque()
        self.fw_got = []               # ids the firmware received, in order
        self.hil_sent = []
        self.plant_cnt = 0

    def send(self, msg):
        self.hil_sent.append(msg.arbitration_id)
        self.bus.queue("hil", msg, self.now)

    def recv(self, timeout):
        end = self.now + int(timeout * 1e9)
        while not self.for_hil and self.now < end:
            self._step(end)
        return self.for_hil.popleft() if self.for_hil else None

    def _queue(self, src, frames):
        for arb, data in frames:
            self.bus.queue(src, can.Message(arbitration_id=arb, data=data, is_extended_id=False),
                           self.now)

    def _step(self, end):
        if self.now >= self.next_timer:
            self._queue("fw", self.fw.on_timer(self.now // 1000))
            self.next_timer += TIMER_NS
        if self.now >= self.next_plant:
            st = fw_wire.pack(fw_wire.PLANT_STATUS, self.plant_cnt, STATE=wire.PLANT_IDLE)
            self.plant_cnt += 1
            self._queue("plant", [(fw_wire.PLANT_STATUS, st)])
            self.next_plant += PLANT_STATUS_NS
        nxt = self.bus.next_ns()
        if self.bus._current is not None and nxt <= self.now:
            src, msg, _, _ = self.bus.complete(self.now)
            if src != "fw":
                self.fw_got.append(msg.arbitration_id)
                self._queue("fw", self.fw.on_frame(msg.arbitration_id, bytes(msg.data),
                                                   self.now // 1000))
            if src != "hil":
                self.for_hil.append(msg)
            return
        if self.bus._current is None and self.bus.start(self.now):
            return
        cands = [self.next_timer, self.next_plant, end]
        nxt = self.bus.next_ns()
        if nxt is not None:
            cands.append(nxt)
        self.now = max(self.now + 1, min(cands))


SEGMENTS = [Segment(1.0, 0.0, 0.0, 0.5, 0.0), Segment(2.0, 0.5, 0.0, 0.0, 0.0)]
ORIGIN = (1.5, -0.25, 0.5)


def _session(net, **kw):
    return session.Session(net.send, net.recv, SEGMENTS, ORIGIN, "classical",
                           startup_timeout_s=5.0, **kw)


def test_an_arm_that_overtakes_the_origin_is_refused_and_sent_again():
    fw = ctl.Firmware(None, artifact=FakeArtifact())
    net = ArbitratedBus(fw)
    s = _session(net)
    s.start()
    # the arbitration did reorder: the firmware got the first ARM before the REF_ORIGIN
    arm, origin = fw_wire.FW_CMD, fw_wire.REF_ORIGIN
    assert fw_wire.REF_SEG_A in net.fw_got[:net.fw_got.index(origin)]
    first_arm = [i for i, a in enumerate(net.fw_got) if a == arm][1]   # [0]: RESET_REF
    assert first_arm < net.fw_got.index(origin)
    # ... refused it, and armed on the ARM sent again, with the session's origin
    assert fw.state == ctl.STATE_ARMED and s.fw_state == wire.FW_ARMED
    x, y, th = ORIGIN
    assert fw.origin == (round(x * 4096), round(y * 4096), round(th * 4096 / (2 * math.pi)))
    assert net.hil_sent.count(arm) == 3                       # RESET_REF, ARM, ARM
    assert fw.drops == 0 and len(fw.queue) == len(SEGMENTS)


def test_a_firmware_that_cannot_arm_gets_a_bounded_number_of_arms():
    fw = ctl.Firmware(None)                                   # no table: BAD_TABLE
    net = ArbitratedBus(fw)
    s = _session(net, node_timeout_s=2.0)
    with pytest.raises(UserError, match="waiting for the firmware to arm"):
        # the segments are queued and acknowledged; each ARM is refused and answered
        s.start()
    assert net.hil_sent.count(fw_wire.FW_CMD) - 1 == session.Session.ARM_ATTEMPTS
