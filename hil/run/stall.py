"""When a run over the bus has stalled, told apart from a run that is only starved of CPU.

A busy machine slows a run down; it does not stop it. Seconds of wall clock without a plant
tick say nothing by themselves: a one-CPU guest whose host is loaded, or a host with twice
as many busy processes as cores, can leave the nodes (and the harness) unscheduled for
seconds at a time while nothing is wrong. So the stall clock counts only the time in which
a stalled run shows itself as stalled:

- the harness was on time: its receive loop wakes every 0.1 s, and a step that took longer
  counts at most STEP_CAP_S (the rest of it the harness, and with it a guest frozen by its
  host, was not running, and a frozen run cannot progress);
- no node wanted a CPU: a node that is running or waiting for a CPU (state R in its own
  kernel's /proc, the guest's when the run is in a guest) is slow, not dead; so is one in
  uninterruptible wait (D): a write to its trace through a QEMU guest's 9p share waits
  for the host's I/O thread, which a loaded host leaves unscheduled as it leaves the
  guest's vCPU. A node that waits for a frame that will not come, a stopped one (SIGSTOP)
  and a deadlocked one all sleep (S, T).

A dead node is reported at once by its exit (procs.Children.check_alive), not by this
clock.

Whether a node wants a CPU is asked at most every BUSY_EVERY_S, not at every step: the
harness steps at every frame it reads, and reading three nodes' /proc files costs ~10 ms
in a loaded User-Mode Linux guest (each system call goes through the host). Asked at every
frame, that put the harness tens of seconds behind the bus by the end of a run, so that it
disarmed a finished firmware that long after FINISHED (a stale-encoder zero torque more in
the log, a CiA 402 cycle timed out)."""
from __future__ import annotations

import time

STEP_CAP_S = 0.25
BUSY_EVERY_S = 0.2


BUSY_STATES = (b"R", b"D")


def runnable(pids, proc: str = "/proc") -> bool:
    """True if any of pids is running or waiting for a CPU (R) or for its I/O (D), as its
    kernel sees it."""
    for pid in pids:
        try:
            with open(f"{proc}/{pid}/stat", "rb") as f:
                state = f.read().rsplit(b")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if state in BUSY_STATES:
            return True
    return False


def busy_check(reader, pids):
    """busy() of a run over the bus: a node is running or waiting for a CPU, or the harness
    has frames it has not handled yet (reader: a python-can BufferedReader). The second is
    the harness's own starvation: in a QEMU/TCG guest on a loaded host it handled the nodes'
    10 Hz status frames slower than they came, read segment 0's REF_ACK a minute after the
    firmware sent it, and counted that minute as the idle nodes' silence."""
    def busy() -> bool:
        return reader.buffer.qsize() > 0 or runnable(pids())
    return busy


class StallClock:
    """Seconds of stall since the last progress: `progress()` at every new plant tick,
    `advance()` at every step of the harness's loop (returns the stall seconds)."""

    def __init__(self, busy=lambda: False, *, clock=time.monotonic, step_cap_s=STEP_CAP_S,
                 busy_every_s=BUSY_EVERY_S):
        self.busy, self.clock, self.step_cap_s = busy, clock, step_cap_s
        self.busy_every_s = busy_every_s
        self.stalled_s = 0.0
        self.wall_s = 0.0              # wall seconds since the last progress, for the message
        self._last = clock()
        self._busy, self._busy_at = False, None   # the last answer of busy(), and when

    def progress(self) -> None:
        self.stalled_s = self.wall_s = 0.0
        self._last = self.clock()

    def advance(self) -> float:
        now = self.clock()
        dt, self._last = now - self._last, now
        self.wall_s += dt
        if self._busy_at is None or now - self._busy_at >= self.busy_every_s:
            self._busy, self._busy_at = bool(self.busy()), now
        if not self._busy:
            self.stalled_s += min(dt, self.step_cap_s)
        return self.stalled_s


# A wait for a node ends after this many times its timeout of wall clock even if the node
# seemed busy all along (a node spinning without answering)
WAIT_WALL_FACTOR = 10


class Patience:
    """The timeout of a wait for a node (its first answer, its READY line), counted as the
    stall clock counts: a node that wants a CPU is slow to start, not dead, and a harness
    that was not scheduled saw nothing; within WAIT_WALL_FACTOR times the timeout of wall
    clock whatever happens. `expired()` at every step of the wait."""

    def __init__(self, timeout_s: float, busy=lambda: False, *, clock=time.monotonic):
        self.timeout_s = timeout_s
        self.clock = StallClock(busy, clock=clock)

    def expired(self) -> bool:
        c = self.clock
        return c.advance() > self.timeout_s or c.wall_s > WAIT_WALL_FACTOR * self.timeout_s

    def why(self) -> str:
        """What ran out, for the timeout's message: a failure on a loaded machine must say
        whether the nodes sat idle (a lost or refused frame) or the wall-clock limit hit."""
        c = self.clock
        if c.stalled_s > self.timeout_s:
            return (f"{c.stalled_s:.1f} s with no node wanting a CPU, of {c.wall_s:.1f} s "
                    "of wall clock")
        return f"the wall-clock limit, {c.wall_s:.1f} s ({c.stalled_s:.1f} s idle)"
