"""`hil gateway`: a faulty CAN segment between two buses.

The firmware sits on one bus (vcan0), the plant on the other (vcan1); this process forwards
every frame both ways through a `BusFaults` per direction, so the nodes meet drops, delays,
duplicates, reordering, bit flips, silence and a babbling node exactly as they would on a
bad harness, without either node's code knowing. Counters go to stdout as one JSON line at
exit (SIGTERM/SIGINT), {"fw_to_plant": ..., "plant_to_fw": ...} (left is the firmware's
side), which `hil run` puts in metrics.json as `bus_faults`, named as in process.
"""
from __future__ import annotations

import argparse
import json
import select
import signal
import time

import can

from .channel import open_bus
from ..errors import UserError
from .faults import BusFaults, check_names, parse_bus_faults, parse_fault_args


def forward(left: can.BusABC, right: can.BusABC, to_right: BusFaults, to_left: BusFaults,
            stop, clock=time.monotonic) -> None:
    """Run until stop() is true. Uses the sockets' file descriptors (socketcan)."""
    t0 = clock()
    fds = {left.fileno(): (left, to_right, right), right.fileno(): (right, to_left, left)}
    while not stop():
        now = clock() - t0
        nxt = [r for r in (to_right.next_release(), to_left.next_release()) if r is not None]
        wait = 0.05 if not nxt else max(0.0, min(nxt) - now)
        if to_right.spec.babble or to_left.spec.babble:
            wait = min(wait, 0.001)
        ready, _, _ = select.select(list(fds), [], [], wait)
        now = clock() - t0
        for fd in ready:
            src, faults, _ = fds[fd]
            msg = src.recv(timeout=0)
            while msg is not None:
                if not msg.is_error_frame and not msg.is_remote_frame:
                    faults.offer(now, msg.arbitration_id, bytes(msg.data))
                msg = src.recv(timeout=0)
        for faults, dst in ((to_right, right), (to_left, left)):
            for arb_id, data in faults.due(now):
                try:
                    dst.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
                except can.CanError:
                    faults.count.dropped += 1   # tx queue full: a real segment loses it too


def add_parser(sub, help_line: str) -> None:
    p = sub.add_parser(
        "gateway", help=help_line,
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left", default="vcan0", help="firmware side (default vcan0)")
    p.add_argument("--right", default="vcan1", help="plant side (default vcan1)")
    p.add_argument("--interface", default="socketcan", choices=("socketcan", "udp_multicast"),
                   help="the two buses' interface (default socketcan); python-can's virtual "
                        "bus does not cross processes: in process, `hil run --interface virtual "
                        "--fault ...` puts the faults on its own path")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE",
                   help="a bus fault, repeatable: drop=P delay_ms=D dup=P reorder=P corrupt=P "
                        "silence=T0:DT babble=ID:HZ ids=ID,ID (see hil/bus/faults.py)")
    p.add_argument("--seed", type=int, default=0, help="fault RNG seed (default 0)")
    p.add_argument("--direction", choices=("both", "to-right", "to-left"), default="both",
                   help="which way the faults apply (default both); the other way is clean")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    items = parse_fault_args(args.fault)
    check_names(items)
    clean = parse_bus_faults({}, seed=args.seed)
    lr = parse_bus_faults(items, seed=args.seed) if args.direction != "to-left" else clean
    rl = parse_bus_faults(items, seed=args.seed + 1) if args.direction != "to-right" else clean
    if lr.babble and rl.babble:
        rl = parse_bus_faults({k: v for k, v in items.items() if k != "babble"}, seed=args.seed + 1)
    left = open_bus(args.left, args.interface, record_all=True)
    try:
        right = open_bus(args.right, args.interface, record_all=True)
    except UserError:
        left.shutdown()
        raise
    stopping = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopping.append(1))
    to_right, to_left = BusFaults(lr), BusFaults(rl)
    print("READY", flush=True)
    try:
        forward(left, right, to_right, to_left, stop=lambda: bool(stopping))
    finally:
        left.shutdown()
        right.shutdown()
        print(json.dumps({"fw_to_plant": vars(to_right.count), "plant_to_fw": vars(to_left.count)}),
              flush=True)
    return 0
