"""The plant as a CAN node: a bus-agnostic core and the I/O loop that drives it.

`PlantNode` takes frames and the time and returns frames; it never touches a bus or a
clock itself, so tests drive it frame by frame and the loop (`run`) is thin.

    node = PlantNode(scenario, mode="lockstep", lockstep_timeout_s=0.1, trace=rows.append)
    out = node.start(now)              # [(can_id, data)]: PLANT_STATUS(IDLE)
    out = node.handle(can_id, data, now)
    out = node.poll(now)               # time-driven output; call by node.next_deadline()
    node.done, node.summary()

Roles (docs/contracts.md):
- IDLE: PLANT_STATUS(IDLE) at 10 Hz until a valid FW_STATUS with STATE = ARMED.
- lockstep: the plant is the clock. Tick k sends POSE_FIX (when due) then WHEEL_ENC with
  CNT = k mod 16, waits for the TORQUE_CMD whose ECHO = CNT, or the timeout (counted
  as a miss: the drive gets no command that tick), then integrates one period. Nothing
  depends on wall time except the timeout, so a run is deterministic.
- realtime: tick k starts at t0 + k*dt on the wall clock; whatever valid command arrived
  during the period drives it (the last one holds otherwise). A tick whose own command
  (ECHO = its CNT) did not arrive before the next tick is a deadline miss.
- After scenario.n_ticks ticks: PLANT_STATUS(FINISHED); then done, or with linger the
  status repeats at 10 Hz until the process is stopped.
PLANT_STATUS(RUNNING) goes out at the start and every 100 ticks.
"""
from __future__ import annotations

import math

from . import wire
from .model import Plant, TickRecord
from specfmt.scenario import Scenario

STATUS_PERIOD_S = 0.1
STATUS_EVERY_TICKS = 100


def percentiles(samples, ps=(50, 90, 99, 100)) -> dict:
    """Nearest-rank percentiles in ms ({} for no samples)."""
    if not samples:
        return {}
    s = sorted(samples)
    return {f"p{p}": round(s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))] * 1e3, 4)
            for p in ps}


class PlantNode:
    def __init__(self, scenario: Scenario, *, mode: str = "lockstep",
                 lockstep_timeout_s: float = 0.1, linger: bool = False, trace=None,
                 vehicle=None):
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
        self.sc = scenario
        self.mode = mode
        self.timeout = lockstep_timeout_s
        self.linger = linger
        self.trace = trace
        self.plant = Plant(vehicle, scenario)
        self.dt = scenario.control_period_s
        self.tx = wire.Transmitter()
        self.rx = wire.TorqueReceiver()
        self.state = wire.PLANT_IDLE
        self.done = False
        self.next_status = 0.0
        self.tick_sent_at = 0.0      # wall time the current tick's WHEEL_ENC went out
        self.t0 = 0.0                # realtime: wall time of tick 0
        self.pending = None          # realtime: latest valid command this period
        self.on_time = False         # realtime: this tick's own command arrived
        self.misses = 0              # lockstep timeouts or realtime deadline misses
        self.stale = 0               # valid TORQUE_CMD whose ECHO is not the current CNT
        self.overruns = 0            # realtime: the plant itself fell a period behind
        self.latencies: list[float] = []
        self.last_rx = 0.0           # wall time of the last valid TORQUE_CMD (or the start)

    # --- the core -------------------------------------------------------------------

    def start(self, now: float):
        self.next_status = now + STATUS_PERIOD_S
        return [self._status()]

    def handle(self, can_id: int, data: bytes, now: float):
        if can_id == wire.FW_STATUS and self.state == wire.PLANT_IDLE:
            if wire.fw_status_state(data) == wire.FW_ARMED:
                return self._run(now)
            return []
        if can_id != wire.TORQUE_CMD or self.state != wire.PLANT_RUNNING:
            return []
        cmd = self.rx.accept(data)
        if cmd is None:
            return []
        self.last_rx = now
        ours = cmd.echo == self.plant.tick & 0xF
        if self.mode == "lockstep":
            if not ours:
                self.stale += 1
                return []
            self.latencies.append(now - self.tick_sent_at)
            return self._advance((cmd.tau_r, cmd.tau_l), missed=False, now=now)
        self.pending = (cmd.tau_r, cmd.tau_l)
        if ours and not self.on_time:
            self.on_time = True
            self.latencies.append(now - self.tick_sent_at)
        elif not ours:
            self.stale += 1
        return []

    def poll(self, now: float):
        out = []
        if self.state != wire.PLANT_RUNNING:
            if now >= self.next_status and (self.state == wire.PLANT_IDLE or self.linger):
                self.next_status = now + STATUS_PERIOD_S
                out.append(self._status())
            return out
        if self.mode == "lockstep":
            if now - self.tick_sent_at >= self.timeout:
                self.misses += 1
                out += self._advance(None, missed=True, now=now)
            return out
        behind = 0
        while self.state == wire.PLANT_RUNNING and now >= self.t0 + (self.plant.tick + 1) * self.dt:
            behind += 1
            missed = not self.on_time
            self.misses += missed
            cmd, self.pending, self.on_time = self.pending, None, False
            out += self._advance(cmd, missed=missed, now=now)
        if behind > 1:
            self.overruns += behind - 1
        return out

    def next_deadline(self, now: float) -> float:
        if self.state != wire.PLANT_RUNNING:
            return self.next_status
        if self.mode == "lockstep":
            return self.tick_sent_at + self.timeout
        return self.t0 + (self.plant.tick + 1) * self.dt

    # --- internals --------------------------------------------------------------------

    def _status(self):
        return (wire.PLANT_STATUS, self.tx.plant_status(self.state, self.plant.drive.trips,
                                                        self.plant.tick))

    def _run(self, now: float):
        self.state = wire.PLANT_RUNNING
        self.t0 = self.last_rx = now
        return [self._status()] + self._tick_frames(now)

    def _tick_frames(self, now: float):
        out = []
        fix = self.plant.pose_fix()
        if fix is not None:
            out.append((wire.POSE_FIX, self.tx.pose_fix(fix.x_raw, fix.y_raw, fix.th_raw)))
        enc_r, enc_l = self.plant.encoder_counts()
        out.append((wire.WHEEL_ENC, self.tx.wheel_enc(enc_r, enc_l, self.plant.drive.take_flags())))
        self.tick_sent_at = now
        if self.plant.tick % STATUS_EVERY_TICKS == 0 and self.plant.tick:
            out.append(self._status())
        return out

    def _advance(self, cmd, *, missed: bool, now: float):
        tr, tl = cmd if cmd is not None else (None, None)
        rec: TickRecord = self.plant.step(tr, tl, missed=missed)
        if self.trace is not None:
            self.trace(rec)
        if self.plant.finished:
            self.state = wire.PLANT_FINISHED
            self.done = not self.linger
            self.next_status = now + STATUS_PERIOD_S
            return [self._status()]
        return self._tick_frames(now)

    def safe_stop(self) -> int:
        """The controller is gone (no command for --give-up-s): let the drives' watchdog do
        its job on the simulated clock, ticking without commands until it has zeroed the
        torque, so the trace ends with the vehicle unpowered. Returns the ticks run."""
        n = 0
        drive = self.plant.drive
        limit = drive.watchdog_periods + 2
        while self.state == wire.PLANT_RUNNING and not drive.tripped and n < limit:
            self.misses += 1
            self._advance(None, missed=True, now=self.last_rx)
            n += 1
        return n

    def summary(self) -> dict:
        return {
            "mode": self.mode,
            "state": ("idle", "running", "finished")[self.state],
            "ticks": self.plant.tick,
            "misses": self.misses,
            "watchdog_trips": self.plant.drive.trips,
            "rejected": {"length": self.rx.bad_length, "crc": self.rx.bad_crc,
                         "counter": self.rx.bad_counter},
            "stale": self.stale,
            "overruns": self.overruns,
            "latency_ms": percentiles(self.latencies),
            **self.plant.fault_counts(),   # encoder_jumps, pose_outliers, torque_limited_ticks
        }

    def summary_line(self) -> str:
        s = self.summary()
        lat = s["latency_ms"]
        lat_txt = (" latency ms p50/p99/max " + "/".join(f"{lat[k]:.3f}" for k in ("p50", "p99", "p100"))
                   if lat else "")
        return (f"plant-sim: {s['state']}, {s['ticks']} ticks, {s['misses']} misses, "
                f"{s['watchdog_trips']} watchdog trips, {self.rx.rejected} rejected, "
                f"{s['stale']} stale" + (f", {s['overruns']} overruns" if self.mode == "realtime" else "")
                + lat_txt)


# --- the I/O loop -----------------------------------------------------------------------

# firmware_py.busio.not_a_frame is the same test: the two sides of the bus keep their own
# copies, as they import nothing of each other
def not_a_frame(can, exc) -> bool:
    """True for what python-can's udp_multicast bus raises on a datagram that is no frame
    (CanOperationError caused by its unpacker's error), which the node skips as fw-node
    does; a failing socket's cause is an OSError."""
    return (isinstance(exc, can.CanOperationError) and exc.__cause__ is not None
            and not isinstance(exc.__cause__, OSError))


def run(node: PlantNode, bus, clock, should_stop=lambda: False, max_wait_s: float = 0.05) -> int:
    """Drive node on a python-can bus until it is done or should_stop() is true. Returns
    the number of datagrams skipped as no frame."""
    import can
    skipped = 0

    def send(frames):
        for can_id, data in frames:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    send(node.start(clock()))
    while not node.done and not should_stop():
        now = clock()
        wait = min(max_wait_s, max(0.0, node.next_deadline(now) - now))
        try:
            msg = bus.recv(timeout=wait)
        except can.CanError as exc:
            if not not_a_frame(can, exc):
                raise
            skipped += 1
            msg = None
        now = clock()
        if msg is not None and not msg.is_error_frame and not msg.is_remote_frame:
            send(node.handle(msg.arbitration_id, bytes(msg.data), now))
        send(node.poll(now))
    return skipped
