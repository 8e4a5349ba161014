"""Emulated CiA 402 wheel drives (cyclic synchronous torque) around the simulated robot.

`plant-sim --profile cia402` runs this instead of the native WHEEL_ENC/TORQUE_CMD node:
two single-axis drives (`EmulatedDrive`, protocol/wheel_drive.eds), or with
`--axes-per-node 2` one dual-axis drive (`DualAxisDrive`, plant_sim/cia402_dual.py,
protocol/dual_wheel_drive.eds). Each drive is a python `canopen` LocalNode built from its
EDS: the library gives the object dictionary, the SDO server (the firmware's configuration
writes and reads) and the NMT slave state. What it does not give is written here and in
plant_sim/cia402_device.py: the CiA 402 device-control state machine, SYNC-driven PDOs
(canopen's LocalNode has no SYNC-triggered TPDO transmission nor a way to act on RPDO data
at the SYNC), the SYNC watchdog and EMCY on a drive fault. canopen is used
single-threaded: no Notifier, frames are fed to `Network.notify` from this node's
`handle`, and what the library sends is collected from a stand-in bus, so the node is
bus-agnostic and a run is deterministic.

The clock is the firmware's SYNC. On each SYNC (every drive NMT OPERATIONAL):
  1. each drive applies the RPDOs received since the previous SYNC (synchronous RPDOs,
     transmission type 1);
  2. if the scenario runs, the plant integrates one control period with the axes'
     torques (an axis gives torque only in OPERATION ENABLED with 0x6060 = 10; in QUICK
     STOP ACTIVE and FAULT REACTION ACTIVE it brakes its wheel, 0x2001 mN*m per rad/s,
     up to the max torque, then goes to SWITCH ON DISABLED / FAULT once the wheel is
     still);
  3. POSE_FIX when due, then each drive's TPDOs, right drive first. One axis per node:
     TPDO2 (velocity actual, every 0x1801:02-th SYNC) and TPDO1 (statusword, position
     actual). Two axes: TPDO1 (both statuswords) when either changed, TPDO2 (both
     positions).
The scenario clock starts (tick 0: sample only) on the first SYNC after FW_STATUS(ARMED)
at which both axes are OPERATION ENABLED, so the firmware's tick 0 and the plant's tick
0 are the same SYNC. The torque of the RPDO answering SYNC k drives [t_k, t_k+1], which
is exactly the native lockstep, so the profiles track alike up to the torque
quantization (per mille of 0x6076 instead of 1 mN*m).

SYNC watchdog: a drive with an axis in OPERATION ENABLED (or stopping) that sees no SYNC
for 0x2000 ms of wall time (--sync-timeout-ms; default drive.watchdog_ms of the vehicle)
puts those axes into FAULT REACTION ACTIVE (no commanded torque from then on), sends EMCY
0x8100 for each and ends in FAULT. Time in the plant only passes with SYNCs, so the
braking happens when SYNCs resume. Injected faults (`faults={tick: (axis, code)}`,
--drive-fault; axis 0 right, 1 left, whichever drive it is on) do the same with their code.
"""
from __future__ import annotations

import math
from pathlib import Path

import canopen
from canopen.sdo import SdoAbortedError

from . import cia402_profile as p402
from . import wire
from .cia402_device import SYNC_LOSS_TIMEOUT, DriveNode
from .cia402_dual import DUAL_EDS, DualAxisDrive
from .model import Plant, TickRecord
from specfmt.scenario import Scenario

DEFAULT_EDS = Path(__file__).resolve().parent.parent / "protocol" / "wheel_drive.eds"
STATUS_PERIOD_S = 0.1
STATUS_EVERY_TICKS = 100


class _Outbox:
    """Stands in for the bus canopen sends on: collects its frames for `handle` to return."""

    def __init__(self):
        self.frames: list[tuple[int, bytes]] = []

    def send(self, msg, timeout=None):
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


class EmulatedDrive(DriveNode):
    """One single-axis CiA 402 drive (protocol/wheel_drive.eds): RPDO1 controlword and
    target torque, TPDO1 statusword and position, TPDO2 velocity. `state`, `statusword`,
    `mode`, `fault`, `wheel_torque` are its axis'."""

    rpdo_bases = (p402.RPDO1_BASE,)

    def __init__(self, network: canopen.Network, node_id: int, eds_path, counts_per_rev: int):
        super().__init__(network, node_id, eds_path, counts_per_rev, 1)
        self.axis = self.axes[0]
        self.rx_cw = None            # RPDO1 received since the last SYNC
        self.rx_torque = 0

    # the axis, for a drive that has only one
    state = property(lambda self: self.axis.state,
                     lambda self, v: setattr(self.axis, "state", v))
    statusword = property(lambda self: self.axis.statusword)
    mode = property(lambda self: self.axis.mode)
    rated_mnm = property(lambda self: self.axis.rated_mnm)

    def fault(self, code: int) -> None:
        self.axis.fault(code)

    def wheel_torque(self, wheel_speed: float) -> float:
        return self.axis.wheel_torque(wheel_speed)

    def _check_write(self, index, subindex, data) -> None:
        if index == p402.TPDO2_COMM and subindex == 2:
            if not 1 <= data[0] <= 240:
                raise SdoAbortedError(0x06090030)     # only synchronous cyclic types

    # --- PDOs ---------------------------------------------------------------------------

    def on_rpdo(self, data, base: int = p402.RPDO1_BASE) -> None:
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
        self.axis.target = self.rx_torque
        self.axis.apply(cw)

    def _forget_pdos(self) -> None:
        self.rx_cw = None

    def tpdo_frames(self, samples) -> list[tuple[int, bytes]]:
        """TPDO2 when due, then TPDO1, for the sample just taken ((position, velocity))."""
        (position, velocity), = samples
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


def _watched_axes(d: DriveNode):
    """The axes of a drive its SYNC watchdog guards: those enabled or stopping."""
    return [ax for ax in d.axes if ax.state in (p402.OPERATION_ENABLED, p402.QUICK_STOP_ACTIVE)]


class Cia402PlantNode:
    """The robot with its emulated drives as a bus-agnostic CAN node (same interface as
    plant_sim.node.PlantNode: start/handle/poll/next_deadline/done/summary), driven by
    plant_sim.node.run on a python-can bus. `drives` are the nodes (two single-axis
    drives, or with axes_per_node=2 one dual-axis drive), `axes` the wheels (right, left).
    eds_path: default the layout's EDS in protocol/."""

    def __init__(self, scenario: Scenario, *, node_ids=None, axes_per_node: int = 1,
                 eds_path=None, sync_timeout_ms: float | None = None, faults=None,
                 linger: bool = False, trace=None, vehicle=None):
        self.sc = scenario
        self.plant = Plant(vehicle, scenario)
        v = self.plant.vehicle
        self.r, self.R = v.wheel_radius_m, v.half_track_m
        self.cpr = v.counts_per_rev
        self.outbox = _Outbox()
        self.network = canopen.Network(self.outbox)
        if axes_per_node == 2:
            node_ids = (2,) if node_ids is None else node_ids
            self.drives = [DualAxisDrive(self.network, n, eds_path or DUAL_EDS, self.cpr)
                           for n in node_ids]
        else:
            node_ids = (2, 3) if node_ids is None else node_ids
            self.drives = [EmulatedDrive(self.network, n, eds_path or DEFAULT_EDS, self.cpr)
                           for n in node_ids]
        self.axes_per_node = axes_per_node
        self.axes = [ax for d in self.drives for ax in d.axes]
        if len(self.axes) != 2:
            raise ValueError(f"{len(node_ids)} node(s) with {axes_per_node} axes each are "
                             f"not two wheels")
        timeout = v.watchdog_ms if sync_timeout_ms is None else sync_timeout_ms
        for d in self.drives:
            d.sync_timeout_ms = int(round(timeout))
            d.node.set_data(SYNC_LOSS_TIMEOUT, 0, d.sync_timeout_ms.to_bytes(2, "little"))
        self.rpdo_of = {base + d.node_id: (d, base) for d in self.drives for base in d.rpdo_bases}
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
            ids += [base + d.node_id for base in d.rpdo_bases] + [p402.SDO_RX_BASE + d.node_id]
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
        hit = self.rpdo_of.get(can_id)
        if hit is not None:
            hit[0].on_rpdo(data, hit[1])
            return []
        self.network.notify(can_id, bytearray(data), now)     # SDO requests, NMT
        for d in self.drives:
            if not d.operational:
                d.left_operational()
        return self._take()

    def poll(self, now: float):
        out = []
        for d in self.drives:
            live = _watched_axes(d)
            if d.last_sync is None or not live:
                continue
            limit = d._u(SYNC_LOSS_TIMEOUT) / 1000.0
            if limit > 0 and now - d.last_sync > limit:
                self.sync_losses += 1
                for ax in live:
                    ax.fault(p402.EMCY_SYNC_LOSS)
        if self.state != wire.PLANT_RUNNING and now >= self.next_status and (
                self.state == wire.PLANT_IDLE or self.linger):
            self.next_status = now + STATUS_PERIOD_S
            out.append(self._status())
        return out + self._take()

    def next_deadline(self, now: float) -> float:
        t = self.next_status if self.state != wire.PLANT_RUNNING else now + 0.05
        for d in self.drives:
            if d.last_sync is not None and _watched_axes(d):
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
              and all(ax.state == p402.OPERATION_ENABLED for ax in self.axes)):
            self.state = wire.PLANT_RUNNING
            out.append(self._status())
        if self.state == wire.PLANT_RUNNING:
            out += self._inject_faults()
            fix = self.plant.pose_fix()
            if fix is not None:
                out.append((wire.POSE_FIX, self.tx.pose_fix(fix.x_raw, fix.y_raw, fix.th_raw)))
        out += self._take()
        samples = iter(self._sample())
        for d in self.drives:
            mine = [next(samples) for _ in d.axes]
            if d.operational:
                out += d.tpdo_frames(mine)
                d.syncs += 1
        if self.state == wire.PLANT_RUNNING and self.plant.tick % STATUS_EVERY_TICKS == 0 \
                and self.plant.tick:
            out.append(self._status())
        return out

    def _integrate(self, now: float):
        speeds = self._wheel_speeds()
        tau = [ax.wheel_torque(w) for ax, w in zip(self.axes, speeds)]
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
            self.axes[axis].fault(code)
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
        """A drive's "state" is its axis' (one axis per node) or "A state / B state"."""
        return {
            "profile": "cia402",
            "axes_per_node": self.axes_per_node,
            "state": ("idle", "running", "finished")[self.state],
            "ticks": self.plant.tick,
            "syncs": self.sync_count,
            "sync_losses": self.sync_losses,
            "drives": {d.node_id: {"state": d.axes[0].state if len(d.axes) == 1 else " / ".join(
                                       f"{name} {ax.state}" for name, ax in zip("AB", d.axes)),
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
