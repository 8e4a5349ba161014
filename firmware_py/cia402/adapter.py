"""The firmware node with the CiA 402 profile: the adapter between the controller core
and the drives (one control tick per complete SYNC cycle)."""
from __future__ import annotations

from .. import controller as ctl
from .. import wire
from .codec import (
    EMCY_NO_ERROR, FAULT, FAULT_DRIVE, NMT_ID, NMT_PRE_OPERATIONAL, SYNC_ID, nmt_frame
)
from .config import Cia402Config
from .master import Cia402Master

# --- the firmware node with the CiA 402 profile -----------------------------------------------

class Cia402Firmware:
    """The controller core behind the CiA 402 master; bus-agnostic (frames and microseconds).

        node = Cia402Firmware(core, Cia402Config.from_calibration(core.cal), lockstep=True)
        out = node.start(now_us)
        out = node.on_frame(arb_id, data, now_us)
        out = node.poll(now_us)            # call by node.next_deadline_us(now_us)
        node.trace_rows                    # core trace rows of the ticks run (if kept)
    """

    # fw-node's loop (busio.run): every frame that is there is read before the node answers,
    # and every one is handled (a cycle needs every drive's position PDO)
    max_batch = None
    latest_only = None

    def __init__(self, core, config: Cia402Config, *, lockstep: bool = False, trace=None):
        if core.cal is None:
            raise ValueError(f"the controller has no valid table: {core.table_error}")
        self.core = core
        self.master = Cia402Master(config)
        self.cfg = config
        self.lockstep = lockstep
        self.trace = trace
        self.want = False             # an ARM/REARM is pending or the core is ARMED
        self.held: list[tuple[int, bytes]] = []   # FW_CMD frames waiting for the cycle end
        self.waiting_since = None     # when a held ARM started waiting for the drives
        self.cycle_open = False
        self.cycle_started_us = 0
        self.next_sync_us = 0
        self.cycles = 0
        self.missed = 0               # cycles whose position PDOs did not all arrive in time
        self.drive_faults = 0
        self.emcy_seen = 0
        self.torque_permille = (0, 0)

    # --- public -----------------------------------------------------------------------------

    @property
    def error(self):
        return self.master.error

    def start(self, now_us: int) -> list[tuple[int, bytes]]:
        self.next_sync_us = now_us
        return self.master.start(now_us) + self.core.on_timer(now_us)

    def on_frame(self, arb_id: int, data, now_us: int) -> list[tuple[int, bytes]]:
        m = self.master
        if arb_id == SYNC_ID or arb_id == NMT_ID:
            return []
        if m.owns(arb_id):
            out = m.on_frame(arb_id, data, now_us)
            if len(m.emcy_events) > self.emcy_seen:
                out += self._on_emcy(now_us)
            if self.cycle_open and m.cycle_ready:
                out += self._finish_cycle(now_us)
            return out
        if self.held:
            # behind a held command everything for the core waits too: the core sees the
            # harness's frames in bus order (RESET_REF, then the segments, then ARM)
            self.held.append((arb_id, bytes(data)))
            return []
        if arb_id == wire.FW_CMD:
            try:
                wire.unpack(arb_id, data)
            except wire.WireError:
                return self.core.on_frame(arb_id, data, now_us)   # dropped and counted there
            self.held.append((arb_id, bytes(data)))
            return []
        return self.core.on_frame(arb_id, data, now_us)

    def poll(self, now_us: int) -> list[tuple[int, bytes]]:
        m = self.master
        out = m.poll(now_us)
        if m.phase == "operational":
            if self.cycle_open and now_us >= self._cycle_deadline_us():
                self.missed += 1
                out += self._finish_cycle(now_us)
            if not self.cycle_open and now_us >= self.next_sync_us:
                out += self._begin_cycle(now_us)
        elif self.held:
            out += self._deliver_held(now_us)     # no drives yet: DISARM etc. still work
        out += self.core.on_timer(now_us)
        self._watch_core()
        return out

    def next_deadline_us(self, now_us: int) -> int:
        if self.master.phase != "operational":
            return now_us + 10000
        if self.cycle_open:
            return self._cycle_deadline_us()
        return self.next_sync_us

    def _cycle_deadline_us(self) -> int:
        """When an incomplete cycle is given up: after tpdo_timeout_us in lockstep; on the
        clock, at the latest when the next SYNC is due."""
        t = self.cycle_started_us + self.cfg.tpdo_timeout_us
        if not self.lockstep:
            t = min(t, self.cycle_started_us + self.cfg.period_us)
        return t

    def shutdown_frames(self) -> list[tuple[int, bytes]]:
        """What the node sends when it stops: zero torque with quick stop (disable voltage
        for an axis not enabled), one SYNC so that the drives act on it, then NMT
        pre-operational so that no PDO is exchanged any more."""
        m = self.master
        if m.phase != "operational":
            return []
        out = m.rpdo_frames("stopped")
        out.append(m.begin_cycle())
        out += [nmt_frame(NMT_PRE_OPERATIONAL, d.node_id) for d in m.drives]
        return out

    def summary(self) -> str:
        m = self.master
        drives = " ".join(m.drive_summary(d) for d in m.drives)
        return (f"cia402: {m.phase}, syncs={m.syncs} cycles={self.cycles} missed={self.missed} "
                f"drive faults={self.drive_faults} {drives}")

    # --- the cycle --------------------------------------------------------------------------

    def _begin_cycle(self, now_us: int) -> list[tuple[int, bytes]]:
        self.cycle_open = True
        self.cycle_started_us = now_us
        return [self.master.begin_cycle()]

    def _finish_cycle(self, now_us: int) -> list[tuple[int, bytes]]:
        m = self.master
        core = self.core
        self.cycle_open = False
        self.cycles += 1
        frames = []
        if core.state == ctl.STATE_ARMED and not m.all_enabled:
            frames += self._drive_fault(now_us)
        if m.cycle_ready:
            enc_r, enc_l = m.encoder_counts()
            frames += self._core_tick(enc_r, enc_l, now_us)
        self._watch_core()
        armed = core.state == ctl.STATE_ARMED
        torques = core.tau if armed else (0, 0)
        target = "enabled" if self.want else (
            "stopped" if core.state == ctl.STATE_FAULT else "idle")
        rpdos = m.rpdo_frames(target, torques)
        self.torque_permille = m.torque_permille
        out = rpdos + frames + self._deliver_held(now_us)
        if self.lockstep:
            # answers pace the SYNCs (an emulation slower than real time is never flooded);
            # not ARMED, no faster than the control period either
            self.next_sync_us = now_us if core.state == ctl.STATE_ARMED else max(
                now_us, self.cycle_started_us + self.cfg.period_us)
        else:
            self.next_sync_us = self.cycle_started_us + self.cfg.period_us
            if self.next_sync_us < now_us - self.cfg.period_us:
                self.next_sync_us = now_us           # fell behind: no burst of SYNCs
        return out

    def _core_tick(self, enc_r: int, enc_l: int, now_us: int) -> list[tuple[int, bytes]]:
        """One control tick of the core on these counts: the frames it sends, minus its own
        TORQUE_CMD (the torques go out as RPDOs)."""
        # the counter counts SYNCs, not ticks: after a missed cycle it jumps, and the core
        # advances its reference by the periods that passed, as for lost WHEEL_ENC frames
        data = wire.pack(wire.WHEEL_ENC, self.master.syncs & 0xF, ENC_R=enc_r & 0xFFFFFF,
                         ENC_L=enc_l & 0xFFFFFF)
        out = self.core.on_frame(wire.WHEEL_ENC, data, now_us)
        row = self.core.trace_row()
        if row is not None and self.trace is not None:
            self.trace(row)
        return [f for f in out if f[0] != wire.TORQUE_CMD]

    def _deliver_held(self, now_us: int) -> list[tuple[int, bytes]]:
        """Hand FW_CMD frames (and what came after them) to the core at the end of a
        cycle; an ARM or REARM waits until the drives are configured, then (at most
        enable_timeout_us) until both are enabled."""
        out = []
        core = self.core
        while self.held:
            arb_id, data = self.held[0]
            cmd = None
            if arb_id == wire.FW_CMD:
                try:
                    cmd = wire.unpack(arb_id, data)[1]["CMD"]
                except wire.WireError:
                    pass                    # the core drops and counts it
            if cmd in (ctl.CMD_ARM, ctl.CMD_REARM):
                if self.master.phase != "operational":
                    return out          # drives not configured yet (booting): keep it
                if cmd == ctl.CMD_REARM or core.state != ctl.STATE_FAULT:
                    if not self.want:
                        self.want = True
                        self.waiting_since = now_us
                        for a in self.master.axes:
                            a.fault_reset = cmd == ctl.CMD_REARM and a.state == FAULT
                    if not self.master.all_enabled:
                        if now_us - self.waiting_since < self.cfg.enable_timeout_us:
                            return out
                        self.held.pop(0)
                        self.want = False
                        out += self._drive_fault(now_us)
                        continue
            self.held.pop(0)
            out += core.on_frame(arb_id, data, now_us)
            self._watch_core()
        return out

    def _on_emcy(self, now_us: int) -> list[tuple[int, bytes]]:
        events = self.master.emcy_events[self.emcy_seen:]
        self.emcy_seen = len(self.master.emcy_events)
        if any(code != EMCY_NO_ERROR for _, code, _ in events):
            return self._drive_fault(now_us)
        return []

    def _drive_fault(self, now_us: int) -> list[tuple[int, bytes]]:
        self.want = False
        core = self.core
        if core.state == ctl.STATE_FAULT:
            return []                       # already stopped; the first cause is kept
        self.drive_faults += 1
        return core.enter_fault(FAULT_DRIVE, now_us)

    def _watch_core(self) -> None:
        """The drives follow the core: enabled only while an ARM is pending or ARMED."""
        if self.core.state != ctl.STATE_ARMED and not self.held:
            self.want = False
