"""The I/O loop of the CiA 402 node."""
from __future__ import annotations

from .adapter import Cia402Firmware

# --- the I/O loop -----------------------------------------------------------------------------

POLL_MS = 2                   # longest wait before the timer work runs again


def run(bus, node: Cia402Firmware, should_stop, clock_us, trace=None) -> dict:
    """Frames from `bus` into `node`, its answers back onto `bus`, until should_stop().

    Waits with select.poll() on the bus's descriptor in whole milliseconds (integer-only,
    like firmware_py.node.run_node), never past the node's next deadline."""
    import can

    from ..busio import BusIO
    io = BusIO(bus)          # run_node's counters (no WHEEL_ENC is ever superseded here)
    poller, stats, send = io.poller, io.stats, io.send

    send(node.start(clock_us()))
    while not should_stop() and node.error is None and stats["bus_error"] is None:
        now = clock_us()
        send(node.poll(now))
        wait_us = node.next_deadline_us(now) - clock_us()
        if wait_us > 0:
            poller.poll(min(POLL_MS, (wait_us + 999) // 1000))
        while True:
            try:
                msg = bus.recv(timeout=0)
            except can.CanError as exc:     # the interface went away (link down, adapter gone)
                stats["bus_error"] = str(exc)
                break
            if msg is None:
                break
            stats["rx"] += 1
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                stats["skipped"] += 1
                continue
            send(node.on_frame(msg.arbitration_id, bytes(msg.data), clock_us()))
    if stats["bus_error"] is None:
        send(node.shutdown_frames())
    return stats
