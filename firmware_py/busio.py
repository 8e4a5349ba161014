"""The bus side shared by the node loops (native and CiA 402): a select.poll() on the bus's
descriptor, waited on in whole milliseconds (integer-only), and a send that counts frames
and TX errors instead of stopping the controller."""
from __future__ import annotations

import select


class BusIO:
    def __init__(self, bus):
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
