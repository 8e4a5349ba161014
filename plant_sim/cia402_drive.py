"""Two emulated CiA 402 wheel drives (cyclic synchronous torque) around the simulated robot.

`plant-sim --profile cia402` runs this instead of the native WHEEL_ENC/TORQUE_CMD node.
Each drive is a python `canopen` LocalNode built from protocol/wheel_drive.eds: the
library gives the object dictionary, the SDO server (the firmware's configuration writes
and reads) and the NMT slave state. What it does not give is written here: the CiA 402
device-control state machine, SYNC-driven PDOs (canopen's LocalNode has no SYNC-triggered
TPDO transmission nor a way to act on RPDO data at the SYNC), the SYNC watchdog and EMCY
on a drive fault. canopen is used single-threaded: no Notifier, frames are fed to
`Network.notify` from this node's `handle`, and what the library sends is collected from a
stand-in bus, so the node is bus-agnostic and a run is deterministic.

The clock is the firmware's SYNC. On each SYNC (both drives NMT OPERATIONAL):
  1. each drive applies the RPDO1 (controlword 0x6040, target torque 0x6071) received
     since the previous SYNC (synchronous RPDO, transmission type 1);
  2. if the scenario runs, the plant integrates one control period with the drives'
     torques (a drive gives torque only in OPERATION ENABLED with 0x6060 = 10; in QUICK
     STOP ACTIVE and FAULT REACTION ACTIVE it brakes its wheel, 0x2001 mN*m per rad/s,
     up to the max torque, then goes to SWITCH ON DISABLED / FAULT once the wheel is
     still);
  3. POSE_FIX when due, then per drive TPDO2 (velocity actual, every 0x1801:02-th SYNC)
     and TPDO1 (statusword, position actual), right drive first.
The scenario clock starts (tick 0: sample only) on the first SYNC after FW_STATUS(ARMED)
at which both drives are OPERATION ENABLED, so the firmware's tick 0 and the plant's tick
0 are the same SYNC. The torque of the RPDO answering SYNC k drives [t_k, t_k+1], which
is exactly the native lockstep, so the two profiles track alike up to the torque
quantization (per mille of 0x6076 instead of 1 mN*m).

SYNC watchdog: a drive in OPERATION ENABLED (or stopping) that sees no SYNC for 0x2000 ms
of wall time (--sync-timeout-ms; default drive.watchdog_ms of the vehicle) enters FAULT
REACTION ACTIVE (no commanded torque from then on), sends EMCY 0x8100 and ends in FAULT.
Time in the plant only passes with SYNCs, so the braking happens when SYNCs resume.
Injected faults (`faults={tick: (axis, code)}`, --drive-fault) do the same with their code.
"""
from __future__ import annotations

import math
from pathlib import Path

import canopen
from canopen.sdo import SdoAbortedError

from . import cia402_profile as p402
from . import wire
from .model import Plant, TickRecord
from specfmt.scenario import Scenario

DEFAULT_EDS = Path(__file__).resolve().parent.parent / "protocol" / "wheel_drive.eds"
STATUS_PERIOD_S = 0.1
STATUS_EVERY_TICKS = 100
STILL_RAD_S = 0.01            # a braking wheel slower than this is taken as stopped
SYNC_LOSS_TIMEOUT = 0x2000
STOP_GAIN = 0x2001


class _Outbox:
    """Stands in for the bus canopen sends on: collects its frames for `handle` to return."""

    def __init__(self):
        self.frames: list[tuple[int, bytes]] = []

    def send(self, msg, timeout=None):
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


class EmulatedDrive:
    """One CiA 402 drive: a canopen LocalNode for the dictionary, SDO and NMT; the device
    control state machine and the PDOs here."""

    def __init__(self, network: canopen.Network, node_id: int, eds_path, counts_per_rev: int):
        od = canopen.import_od(str(eds_path), node_id)
        self._cache: dict = {}
        self.node = canopen.LocalNode(node_id, od)
        network.add_node(self.node)
        self.node_id = node_id
        self.node.add_write_callback(self._on_write)
        # the emulated drive measures in the plant's encoder counts
        self.node.set_data(p402.ENCODER_RESOLUTION, 1, counts_per_rev.to_bytes(4, "little"))
        self.counts_per_rev = counts_per_rev
        self.sync_timeout_ms = self._u(SYNC_LOSS_TIMEOUT)
        self.state = p402.SWITCH_ON_DISABLED    # NOT READY passes by itself at power-up
        self.rx_cw = None            # RPDO1 received since the last SYNC
        self.rx_torque = 0
        self.cw = 0                  # the controlword in effect
        self.target = 0              # 0x6071 in effect (per mille)
        self.syncs = 0               # SYNCs since NMT start (TPDO2 timing)
        self.last_sync = None        # wall time of the last SYNC
        self.emcy_sent: list[int] = []
        self.fault_code = 0
        self.bad_rpdo = 0
        self.torque = 0.0            # N*m given to the wheel over the current period

    # --- the dictionary ------------------------------------------------------------------

    def _on_write(self, index, subindex, od, data):
        self._cache.clear()                  # stored after this returns; read again then
        if index == p402.MODES_OF_OPERATION:
            mode = int.from_bytes(data, "little", signed=True)
            if mode not in (0, p402.MODE_CST):
                raise SdoAbortedError(0x06090030)     # value range: only CST is supported
            self.node.data_store.setdefault(p402.MODES_DISPLAY, {})[0] = bytes(data)
        elif index == p402.TPDO2_COMM and subindex == 2:
            if not 1 <= data[0] <= 240:
                raise SdoAbortedError(0x06090030)     # only synchronous cyclic types

    def _u(self, index: int, sub: int = 0, signed: bool = False) -> int:
        """A dictionary value, cached until the next write (canopen's lookup costs ~20 us,
        and the SYNC path reads a handful of values every period)."""
        key = (index, sub, signed)
        v = self._cache.get(key)
        if v is None:
            v = int.from_bytes(self.node.get_data(index, sub), "little", signed=signed)
            self._cache[key] = v
        return v

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    @property
    def mode(self) -> int:
        return self._u(p402.MODES_OF_OPERATION, signed=True)

    @property
    def rated_mnm(self) -> int:
        return self._u(p402.RATED_TORQUE)

    @property
    def statusword(self) -> int:
        return p402.STATUSWORD_OF[self.state]

    # --- PDOs and the state machine ---------------------------------------------------------

    def on_rpdo(self, data) -> None:
        if not self.operational:
            return
        if len(data) != 4:
            self.bad_rpdo += 1
            return
        self.rx_cw = data[0] | (data[1] << 8)
        self.rx_torque = int.from_bytes(bytes(data[2:4]), "little", signed=True)

    def apply_rpdo(self) -> None:
        """At the SYNC: the controlword and target torque received since the last one."""
        if self.rx_cw is None:
            return
        cw, self.rx_cw = self.rx_cw, None
        self.target = self.rx_torque
        prev, self.cw = self.cw, cw
        st = self.state
        if st == p402.FAULT:
            if cw & p402.CW_FAULT_RESET and not prev & p402.CW_FAULT_RESET:
                self.state = p402.SWITCH_ON_DISABLED
                self.fault_code = 0
                self.emcy(0)                       # error reset
            return
        if st == p402.FAULT_REACTION_ACTIVE or cw & p402.CW_FAULT_RESET:
            return
        if not cw & 0x02:                          # disable voltage
            self.state = p402.SWITCH_ON_DISABLED
        elif cw & 0x06 == p402.CW_QUICK_STOP:
            if st == p402.OPERATION_ENABLED:
                self.state = p402.QUICK_STOP_ACTIVE
            elif st in (p402.READY_TO_SWITCH_ON, p402.SWITCHED_ON):
                self.state = p402.SWITCH_ON_DISABLED
        elif cw & 0x0F == p402.CW_SHUTDOWN:
            if st in (p402.SWITCH_ON_DISABLED, p402.SWITCHED_ON, p402.OPERATION_ENABLED):
                self.state = p402.READY_TO_SWITCH_ON
        elif cw & 0x0F == p402.CW_SWITCH_ON:       # also disable operation
            if st in (p402.READY_TO_SWITCH_ON, p402.OPERATION_ENABLED):
                self.state = p402.SWITCHED_ON
        elif cw & 0x0F == p402.CW_ENABLE_OPERATION:
            if st == p402.SWITCHED_ON:
                self.state = p402.OPERATION_ENABLED
            elif st == p402.READY_TO_SWITCH_ON:
                self.state = p402.SWITCHED_ON

    def left_operational(self) -> None:
        """NMT took the drive out of OPERATIONAL (no more PDOs): power stage off, as with
        abort connection option code 2 (disable voltage); after a reset command, boot."""
        self.syncs = 0
        self.rx_cw = None
        self.last_sync = None
        if self.state not in (p402.FAULT, p402.FAULT_REACTION_ACTIVE):
            self.state = p402.SWITCH_ON_DISABLED
        if self.node.nmt.state == "INITIALISING":           # reset node / communication
            self.state = p402.SWITCH_ON_DISABLED
            self.fault_code = 0
            self.node.data_store.clear()
            self._cache.clear()
            self.node.set_data(p402.ENCODER_RESOLUTION, 1, self.counts_per_rev.to_bytes(4, "little"))
            self.node.set_data(SYNC_LOSS_TIMEOUT, 0, self.sync_timeout_ms.to_bytes(2, "little"))
            self.node.nmt.state = "PRE-OPERATIONAL"
            self.node.network.send_message(p402.HEARTBEAT_BASE + self.node_id, b"\x00")

    def fault(self, code: int) -> None:
        if self.state in (p402.FAULT, p402.FAULT_REACTION_ACTIVE):
            return
        self.state = p402.FAULT_REACTION_ACTIVE
        self.fault_code = code
        self.emcy(code)

    def emcy(self, code: int) -> None:
        register = 0x11 if code else 0           # generic + communication/current bits
        self.node.set_data(0x1001, 0, bytes((register,)), check_writable=False)
        self.node.emcy.send(code, register)
        self.emcy_sent.append(code)

    def wheel_torque(self, wheel_speed: float) -> float:
        """The torque over the coming period (N*m) for the state in effect."""
        rated = self.rated_mnm
        max_nm = self._u(p402.MAX_TORQUE) * rated / 1e6
        if self.state == p402.OPERATION_ENABLED and self.mode == p402.MODE_CST:
            return max(-max_nm, min(max_nm, self.target * rated / 1e6))
        if self.state in (p402.QUICK_STOP_ACTIVE, p402.FAULT_REACTION_ACTIVE):
            if abs(wheel_speed) < STILL_RAD_S:
                self.state = (p402.SWITCH_ON_DISABLED if self.state == p402.QUICK_STOP_ACTIVE
                              else p402.FAULT)
                return 0.0
            brake = -self._u(STOP_GAIN) / 1000.0 * wheel_speed
            return max(-max_nm, min(max_nm, brake))
        return 0.0

    def tpdo_frames(self, position: int, velocity: int) -> list[tuple[int, bytes]]:
        """TPDO2 when due, then TPDO1, for the sample just taken."""
        out = []
        every = self._u(p402.TPDO2_COMM, 2)
        if self.syncs % every == 0:
            out.append((p402.TPDO2_BASE + self.node_id, _i32(velocity)))
        out.append((p402.TPDO1_BASE + self.node_id,
                    self.statusword.to_bytes(2, "little") + _i32(position)))
        return out


def _i32(v: int) -> bytes:
    return (v & 0xFFFFFFFF).to_bytes(4, "little")


def _wrap_i32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v >> 31 else v


class Cia402PlantNode:
    """The robot with two emulated drives as a bus-agnostic CAN node (same interface as
    plant_sim.node.PlantNode: start/handle/poll/next_deadline/done/summary), driven by
    plant_sim.node.run on a python-can bus."""

    def __init__(self, scenario: Scenario, *, node_ids=(2, 3), eds_path=DEFAULT_EDS,
                 sync_timeout_ms: float | None = None, faults=None, linger: bool = False,
                 trace=None, vehicle=None):
        self.sc = scenario
        self.plant = Plant(vehicle, scenario)
        v = self.plant.vehicle
        self.r, self.R = v.wheel_radius_m, v.half_track_m
        self.cpr = v.counts_per_rev
        self.outbox = _Outbox()
        self.network = canopen.Network(self.outbox)
        self.drives = [EmulatedDrive(self.network, n, eds_path, self.cpr) for n in node_ids]
        timeout = v.watchdog_ms if sync_timeout_ms is None else sync_timeout_ms
        for d in self.drives:
            d.sync_timeout_ms = int(round(timeout))
            d.node.set_data(SYNC_LOSS_TIMEOUT, 0, d.sync_timeout_ms.to_bytes(2, "little"))
        self.rpdo_of = {p402.RPDO1_BASE + d.node_id: d for d in self.drives}
        self.faults = dict(faults or {})        # tick -> (axis index, EMCY code)
        self.linger = linger
        self.trace = trace
        self.tx = wire.Transmitter()
        self.state = wire.PLANT_IDLE
        self.armed_seen = False
        self.done = False
        self.next_status = 0.0
        self.sync_count = 0
        self.sync_losses = 0
        self.last_rx = 0.0

    def rx_ids(self) -> list[int]:
        """The ids this node listens to (for bus filters)."""
        ids = [p402.NMT_ID, p402.SYNC_ID, wire.FW_STATUS]
        for d in self.drives:
            ids += [p402.RPDO1_BASE + d.node_id, p402.SDO_RX_BASE + d.node_id]
        return ids

    # --- the core -----------------------------------------------------------------------

    def start(self, now: float):
        self.next_status = now + STATUS_PERIOD_S
        for d in self.drives:                  # power-up: NMT INITIALISING -> PRE-OPERATIONAL
            d.node.nmt.state = "PRE-OPERATIONAL"
            self.network.send_message(p402.HEARTBEAT_BASE + d.node_id, b"\x00")
        return [self._status()] + self._take()

    def handle(self, can_id: int, data: bytes, now: float):
        if can_id == wire.FW_STATUS:
            if wire.fw_status_state(data) == wire.FW_ARMED:
                self.armed_seen = True
            return []
        if can_id == p402.SYNC_ID:
            return self._on_sync(now)
        d = self.rpdo_of.get(can_id)
        if d is not None:
            d.on_rpdo(data)
            return []
        self.network.notify(can_id, bytearray(data), now)     # SDO requests, NMT
        for d in self.drives:
            if not d.operational:
                d.left_operational()
        return self._take()

    def poll(self, now: float):
        out = []
        for d in self.drives:
            if d.last_sync is None or d.state not in (
                    p402.OPERATION_ENABLED, p402.QUICK_STOP_ACTIVE):
                continue
            limit = d._u(SYNC_LOSS_TIMEOUT) / 1000.0
            if limit > 0 and now - d.last_sync > limit:
                self.sync_losses += 1
                d.fault(p402.EMCY_SYNC_LOSS)
        if self.state != wire.PLANT_RUNNING and now >= self.next_status and (
                self.state == wire.PLANT_IDLE or self.linger):
            self.next_status = now + STATUS_PERIOD_S
            out.append(self._status())
        return out + self._take()

    def next_deadline(self, now: float) -> float:
        t = self.next_status if self.state != wire.PLANT_RUNNING else now + 0.05
        for d in self.drives:
            if d.last_sync is not None and d.state in (p402.OPERATION_ENABLED,
                                                       p402.QUICK_STOP_ACTIVE):
                t = min(t, d.last_sync + d._u(SYNC_LOSS_TIMEOUT) / 1000.0 + 1e-4)
        return t

    # --- one SYNC -------------------------------------------------------------------------

    def _on_sync(self, now: float):
        drives = [d for d in self.drives if d.operational]
        if not drives:
            return []
        self.sync_count += 1
        self.last_rx = now                      # plant-sim --give-up-s: the firmware is alive
        for d in drives:
            d.last_sync = now
            d.apply_rpdo()
        out = []
        if self.state == wire.PLANT_RUNNING:
            out += self._integrate(now)
        elif (self.state == wire.PLANT_IDLE and self.armed_seen
              and all(d.state == p402.OPERATION_ENABLED for d in self.drives)):
            self.state = wire.PLANT_RUNNING
            out.append(self._status())
        if self.state == wire.PLANT_RUNNING:
            out += self._inject_faults()
            fix = self.plant.pose_fix()
            if fix is not None:
                out.append((wire.POSE_FIX, self.tx.pose_fix(fix.x_raw, fix.y_raw, fix.th_raw)))
        out += self._take()
        for d, (pos, vel) in zip(self.drives, self._sample()):
            if d.operational:
                out += d.tpdo_frames(pos, vel)
                d.syncs += 1
        if self.state == wire.PLANT_RUNNING and self.plant.tick % STATUS_EVERY_TICKS == 0 \
                and self.plant.tick:
            out.append(self._status())
        return out

    def _integrate(self, now: float):
        speeds = self._wheel_speeds()
        tau = [d.wheel_torque(w) for d, w in zip(self.drives, speeds)]
        rec: TickRecord = self.plant.step(tau[0], tau[1], missed=False)
        if self.trace is not None:
            self.trace(rec)
        if self.plant.finished:
            self.state = wire.PLANT_FINISHED
            self.done = not self.linger
            self.next_status = now + STATUS_PERIOD_S
            return [self._status()]
        return []

    def _inject_faults(self):
        hit = self.faults.pop(self.plant.tick, None)
        if hit is not None:
            axis, code = hit
            self.drives[axis].fault(code)
        return []

    def _wheel_speeds(self) -> tuple[float, float]:
        v, w = self.plant.velocity()
        return (v + self.R * w) / self.r, (v - self.R * w) / self.r

    def _sample(self):
        """(position actual, velocity actual) of each wheel: counts as the encoder counts
        them (floor, the plant's encoder rule), wrapped to int32; counts per second."""
        out = []
        for phi, w in zip(self.plant.wheel_angles(), self._wheel_speeds()):
            # the same float expression as sensors.encoder_count: the same count at a boundary
            out.append((_wrap_i32(math.floor(phi / (2 * math.pi) * self.cpr)),
                        int(round(w / (2 * math.pi) * self.cpr))))
        return out

    def _take(self):
        frames, self.outbox.frames = self.outbox.frames, []
        return frames

    def _status(self):
        trips = self.sync_losses
        return (wire.PLANT_STATUS, self.tx.plant_status(self.state, trips, self.plant.tick))

    def summary(self) -> dict:
        return {
            "profile": "cia402",
            "state": ("idle", "running", "finished")[self.state],
            "ticks": self.plant.tick,
            "syncs": self.sync_count,
            "sync_losses": self.sync_losses,
            "drives": {d.node_id: {"state": d.state,
                                   "nmt": d.node.nmt.state, "emcy": d.emcy_sent,
                                   "bad_rpdo": d.bad_rpdo} for d in self.drives},
        }

    def summary_line(self) -> str:
        s = self.summary()
        drives = ", ".join(f"drive {n}: {d['state']}" + (f" emcy {['0x%04X' % c for c in d['emcy']]}"
                                                         if d["emcy"] else "")
                           for n, d in s["drives"].items())
        return (f"plant-sim (cia402): {s['state']}, {s['ticks']} ticks, {s['syncs']} SYNCs, "
                f"{s['sync_losses']} SYNC losses; {drives}")
