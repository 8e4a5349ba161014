"""plant-sim: the simulated robot and its wheel drives as a CAN node."""
from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from pathlib import Path

from specfmt.specfile import SpecError

EPILOG = """\
The plant waits IDLE (PLANT_STATUS at 10 Hz) until the firmware reports ARMED, runs the
scenario's duration, sends PLANT_STATUS(FINISHED) and exits (or stays with --linger).

  lockstep  the plant is the clock: each tick it sends POSE_FIX (when due) and WHEEL_ENC,
            waits for the TORQUE_CMD answering it (or --lockstep-timeout-ms, a counted
            miss), then integrates. Same scenario, same bytes.
  realtime  ticks on the wall clock; a command not in by the next tick is a deadline
            miss and the last torque holds. Latency percentiles in the summary.

Exit status: 0 the run finished (also when stopped while lingering), 2 bad scenario or
arguments, 3 the CAN channel cannot be opened, 4 no armed firmware within
--idle-timeout-s, 5 the firmware stopped answering (--give-up-s), 130/143 stopped by
SIGINT/SIGTERM before the run finished. The summary line goes to stderr.

Without kernel CAN support (containers), create a vcan inside the sandbox:
  hil sandbox -- plant-sim --channel vcan0 --scenario scenarios/paper_mixed.toml
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plant-sim", description=__doc__, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, type=Path,
                   help="scenario file, e.g. scenarios/paper_mixed.toml (docs/scenarios.md)")
    p.add_argument("--channel", default="vcan0", help="CAN channel (default: vcan0)")
    p.add_argument("--interface", default="socketcan",
                   choices=("socketcan", "virtual", "udp_multicast"),
                   help="python-can interface (default: socketcan; virtual = in-process only; "
                        "udp_multicast = processes on one machine without kernel CAN, the "
                        "channel a multicast group such as 239.74.163.2)")
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"),
                   help="clock role (default: lockstep)")
    p.add_argument("--trace", type=Path, help="write a per-tick CSV trace here (docs/contracts.md)")
    p.add_argument("--seed", type=int, help="pose-fix noise seed (overrides sensors.pose.seed)")
    p.add_argument("--lockstep-timeout-ms", type=float, default=100.0,
                   help="lockstep: how long to wait for a tick's TORQUE_CMD before counting a "
                        "miss and integrating without it (default: 100)")
    p.add_argument("--give-up-s", type=float, default=5.0,
                   help="while running, stop (exit 5) after this long without a valid "
                        "TORQUE_CMD: the firmware is gone (default: 5; 0 = never)")
    p.add_argument("--linger", action="store_true",
                   help="after FINISHED keep sending PLANT_STATUS at 10 Hz until stopped")
    p.add_argument("--idle-timeout-s", type=float, default=0.0,
                   help="give up (exit 4) if no armed firmware is seen within this time; 0 = wait forever")
    g = p.add_argument_group("drive profile")
    g.add_argument("--profile", default="native", choices=("native", "cia402"),
                   help="native: WHEEL_ENC/TORQUE_CMD frames (default); cia402: emulated "
                        "CiA 402 drives in cyclic synchronous torque, clocked by the firmware's SYNC "
                        "(plant_sim/cia402_drive.py; --mode is ignored)")
    g.add_argument("--axes-per-node", type=int, choices=(1, 2), default=1,
                   help="cia402: 1 = one single-axis drive per wheel (protocol/wheel_drive.eds, "
                        "default); 2 = one dual-axis drive for both wheels, axis A right, B left "
                        "(protocol/dual_wheel_drive.eds, plant_sim/cia402_dual.py)")
    g.add_argument("--node-ids", default=None, metavar="RIGHT,LEFT",
                   help="cia402: CANopen node ids of the right and left drive, or with "
                        "--axes-per-node 2 the one drive's id (default: 2,3, or 2)")
    g.add_argument("--sync-timeout-ms", type=float,
                   help="cia402: SYNC watchdog of the drives (default: the vehicle's drive.watchdog_ms)")
    g.add_argument("--drive-fault", action="append", default=[], metavar="TICK:AXIS:CODE",
                   help="cia402: inject a drive fault at TICK on AXIS (0 right, 1 left) with EMCY "
                        "CODE (e.g. 0x2310); repeatable")
    return p


def _cia402_options(args):
    """(node_ids, faults) from the cia402 flags; ValueError with a user message."""
    dual = args.axes_per_node == 2
    text = args.node_ids or ("2" if dual else "2,3")
    try:
        ids = tuple(int(x, 0) for x in text.split(","))
    except ValueError:
        ids = ()
    if dual:
        if len(ids) != 1 or not 1 <= ids[0] <= 127:
            raise ValueError(f"--node-ids: with --axes-per-node 2 both wheels are on one drive, "
                             f"give its one node id in 1..127 (e.g. 2), got {text!r}")
    elif len(ids) != 2 or not all(1 <= i <= 127 for i in ids) or ids[0] == ids[1]:
        raise ValueError(f"--node-ids must be two different node ids in 1..127 like 2,3, "
                         f"got {text!r}")
    faults = {}
    for spec in args.drive_fault:
        try:
            tick, axis, code = (int(x, 0) for x in spec.split(":"))
        except ValueError:
            raise ValueError(f"--drive-fault must be TICK:AXIS:CODE, got {spec!r}") from None
        if tick < 0 or axis not in (0, 1) or not 0 <= code <= 0xFFFF:
            raise ValueError(f"--drive-fault {spec!r}: TICK >= 0, AXIS 0 or 1, CODE 0..0xFFFF")
        faults[tick] = (axis, code)
    if args.sync_timeout_ms is not None and not (math.isfinite(args.sync_timeout_ms)
                                                 and args.sync_timeout_ms > 0):
        raise ValueError("--sync-timeout-ms must be > 0")
    return ids, faults


class TraceWriter:
    """One CSV row per tick, flushed as it is written: killed mid-run, the plant leaves
    every tick it ran on disk for the harness to merge."""

    def __init__(self, path: Path):
        from .model import TickRecord
        path.parent.mkdir(parents=True, exist_ok=True)
        self.f = open(path, "w", encoding="utf-8", newline="")
        self.f.write(",".join(TickRecord.COLUMNS) + "\n")

    def __call__(self, rec) -> None:
        # rec is a TickRecord (a named tuple in COLUMNS order); repr of an int is its str
        self.f.write(",".join(map(repr, rec)) + "\n")
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def open_bus(interface: str, channel: str, rx_ids):
    import can
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in rx_ids]
    return can.Bus(interface=interface, channel=channel, can_filters=filters,
                   receive_own_messages=False)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    # Handlers first: a harness may stop us while imports and bus setup are still running.
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _main(args, stop)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _main(args, stop) -> int:
    from specfmt.scenario import load_scenario
    try:
        sc = load_scenario(args.scenario)
    except SpecError as exc:
        print(f"plant-sim: {exc}", file=sys.stderr)
        return 2
    if args.seed is not None:
        if args.seed < 0:
            print("plant-sim: --seed must be >= 0", file=sys.stderr)
            return 2
        sc = sc.with_seed(args.seed)
    if not (math.isfinite(args.lockstep_timeout_ms) and args.lockstep_timeout_ms > 0):
        print("plant-sim: --lockstep-timeout-ms must be > 0", file=sys.stderr)
        return 2
    for flag, val in (("--give-up-s", args.give_up_s), ("--idle-timeout-s", args.idle_timeout_s)):
        if not (math.isfinite(val) and val >= 0):
            print(f"plant-sim: {flag} must be >= 0", file=sys.stderr)
            return 2
    if args.profile == "cia402":
        try:
            node_ids, faults = _cia402_options(args)
        except ValueError as exc:
            print(f"plant-sim: {exc}", file=sys.stderr)
            return 2

    import can
    can_log = logging.getLogger("can")
    level = can_log.level
    can_log.setLevel(logging.CRITICAL)     # python-can logs the same error we print
    from . import wire
    from .node import PlantNode, run
    if args.profile == "cia402":
        from .cia402_drive import Cia402PlantNode
        node = Cia402PlantNode(sc, node_ids=node_ids, axes_per_node=args.axes_per_node,
                               sync_timeout_ms=args.sync_timeout_ms, faults=faults,
                               linger=args.linger)
        rx_ids = node.rx_ids()
    else:
        node = PlantNode(sc, mode=args.mode, lockstep_timeout_s=args.lockstep_timeout_ms / 1000,
                         linger=args.linger)
        rx_ids = (wire.TORQUE_CMD, wire.FW_STATUS)
    try:
        bus = open_bus(args.interface, args.channel, rx_ids)
    except (OSError, can.CanError, ValueError) as exc:
        print(f"plant-sim: cannot open {args.interface} channel {args.channel!r}: {exc}\n"
              f"  create it with: sudo ip link add dev {args.channel} type vcan && "
              f"sudo ip link set up {args.channel}\n"
              "  (where the kernel has no CAN, run inside `hil sandbox -- ...`)", file=sys.stderr)
        return 3
    finally:
        can_log.setLevel(level)

    trace = None
    if args.trace:
        try:
            trace = TraceWriter(args.trace)
        except OSError as exc:
            print(f"plant-sim: cannot write trace {args.trace}: {exc}", file=sys.stderr)
            bus.shutdown()
            return 2
        node.trace = trace

    started = time.monotonic()
    idle_limit = args.idle_timeout_s

    def should_stop():
        if stop["sig"] is not None:
            return True
        now = time.monotonic()
        if idle_limit > 0 and node.state == 0 and now - started > idle_limit:
            stop["sig"] = "idle"
            return True
        if (args.give_up_s > 0 and node.state == 1 and hasattr(node, "last_rx")
                and now - node.last_rx > args.give_up_s):
            stop["sig"] = "gone"
            return True
        return False

    skipped = 0
    try:
        skipped = run(node, bus, time.monotonic, should_stop)
        if stop["sig"] == "gone":
            n = node.safe_stop()
            print(f"plant-sim: controller gone: the drive watchdog zeroed the torque after "
                  f"{n} ticks without commands", file=sys.stderr)
    finally:
        bus.shutdown()
        if trace:
            trace.close()
    print(node.summary_line() + (f", {skipped} datagrams skipped as no frame" if skipped else ""),
          file=sys.stderr)
    if node.state == 2:
        return 0
    if stop["sig"] == "idle":
        print(f"plant-sim: no armed firmware seen within {idle_limit:g} s", file=sys.stderr)
        return 4
    if stop["sig"] == "gone":
        print(f"plant-sim: no valid TORQUE_CMD for {args.give_up_s:g} s while running: "
              "is fw-node still up?", file=sys.stderr)
        return 5
    return 128 + int(stop["sig"]) if stop["sig"] is not None else 1


if __name__ == "__main__":
    sys.exit(main())
