"""The node loop of fw-node, one for both drive profiles, and its bus side: a select.poll()
on the bus's descriptor, waited on in whole milliseconds (integer-only), and a send that
counts frames and TX errors instead of stopping the controller.

A node (node.NativeNode around the controller core, cia402.Cia402Firmware) offers what the
plant's two nodes offer plant_sim.node.run: start(now) and poll(now) (its timer work) ->
frames, next_deadline_us(now), on_frame(id, data, now) -> frames, shutdown_frames(),
`error` (set: the loop ends), and two reading rules: `max_batch` (frames read before the
node answers, None = all that are there) and `latest_only` (an id of which only the newest
frame of a batch is handled, the older counted as superseded; None = every frame)."""
from __future__ import annotations

import select


class BusIO:
    def __init__(self, bus):
        # the module of the bus's frames and errors: python-can's, or for fw-node's own
        # SocketCAN bus (socketcan.py) that one, so that the node never imports python-can
        self._can = getattr(bus, "api", None)
        if self._can is None:
            import can
            self._can = can
        self.bus = bus
        self.poller = select.poll()
        try:
            fd = bus.fileno()
        except Exception:        # the virtual bus has no descriptor: poll() then just waits
            fd = -1
        if isinstance(fd, int) and fd >= 0:
            self.poller.register(fd, select.POLLIN)
        self.stats = {"rx": 0, "tx": 0, "tx_errors": 0, "skipped": 0, "superseded": 0,
                      "bus_error": None}

    def send(self, frames) -> None:
        for arb_id, data in frames:
            try:
                self.bus.send(self._can.Message(arbitration_id=arb_id, data=data,
                                                is_extended_id=False))
                self.stats["tx"] += 1
            except self._can.CanError:
                self.stats["tx_errors"] += 1   # a full TX queue must not stop the controller


POLL_MS = 2                   # longest wait before the timer work runs again


# plant_sim.node.not_a_frame is the same test (the firmware imports no other package)
def not_a_frame(can, exc) -> bool:
    """True for what python-can's udp_multicast bus raises on a datagram that is no frame
    (CanOperationError caused by its unpacker's error): one such datagram on the group must
    not stop the node, as fw-node-c skips it. A failing socket's cause is an OSError."""
    return (isinstance(exc, can.CanOperationError) and exc.__cause__ is not None
            and not isinstance(exc.__cause__, OSError))


def run(bus, node, should_stop, clock_us) -> dict:
    """Frames from `bus` into `node`, its answers back onto `bus`, its timer work at least
    every POLL_MS and never later than its next deadline, until should_stop() (or the
    node's error, or a failing bus). Returns the counters."""
    io = BusIO(bus)
    poller, stats, send = io.poller, io.stats, io.send
    limit, latest = node.max_batch, node.latest_only

    send(node.start(clock_us()))
    while not should_stop() and node.error is None and stats["bus_error"] is None:
        now = clock_us()
        send(node.poll(now))
        wait_us = node.next_deadline_us(now) - clock_us()
        if wait_us > 0:
            poller.poll(min(POLL_MS, (wait_us + 999) // 1000))
        batch = []
        while limit is None or len(batch) < limit:
            try:
                msg = bus.recv(timeout=0)
            except io._can.CanError as exc:
                if not_a_frame(io._can, exc):
                    stats["skipped"] += 1
                    continue
                stats["bus_error"] = str(exc)   # the interface went away (link down, adapter gone)
                break
            if msg is None:
                break
            batch.append(msg)
        if stats["bus_error"] is not None:
            break
        stats["rx"] += len(batch)
        newest = -1
        if latest is not None:
            for i, msg in enumerate(batch):
                if msg.arbitration_id == latest and not msg.is_extended_id:
                    newest = i
        for i, msg in enumerate(batch):
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                stats["skipped"] += 1
                continue
            if msg.arbitration_id == latest and i != newest:
                stats["superseded"] += 1
                continue
            send(node.on_frame(msg.arbitration_id, bytes(msg.data), clock_us()))
    if stats["bus_error"] is None:
        send(node.shutdown_frames())
    return stats
