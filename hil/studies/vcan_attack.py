"""`hil attack --interface socketcan` (or udp_multicast): the attacks of hil/studies/attack.py
against an fw-node (or fw-node-c) process with a key, over a CAN socket (or python-can's
udp_multicast, in a network namespace), in real time. The firmware is watched
from the bus only: its state and mode (FW_STATUS), its queue (REF_ACK), its freshness floor
and failed authentications (SEC_STATUS); the counters it alone knows (refused, never
authenticated, lockouts) come from its summary when it is stopped. An attacker frame
accepted would raise the floor: `floor_moved` must stay 0.

The lockout is shortened for the run (--auth-lockout-ms LOCKOUT_MS) so that the patient
attacks wait out each one in a fraction of a second; so is the E2E counter timeout
(--counter-timeout-us COUNTER_TIMEOUT_US), which each attack waits out twice or three times
(hil/attack.py's quiet spells), so that the seven attacks take seconds, not a minute."""
from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from ..bus import wire
from .attack import ATTACKS, attack, totals
from ..errors import UserError
from ..run import stall

LOCKOUT_MS = 200
COUNTER_TIMEOUT_US = 250_000
FAIL_LIMIT = 8
SETTLE_S = 0.25                 # longer than the 10 Hz status period: a fresh SEC_STATUS
START_TIMEOUT_S = 60.0          # a firmware process silent (asleep) this long at start-up: hung
_SUMMARY = re.compile(r"auth: accepted=(\d+) failed=(\d+) refused=(\d+) "
                      r"unauthenticated=(\d+) lockouts=(\d+) floor=(\d+)")


class ProcVictim:
    """The firmware as a process on `channel`, with the interface of attack.Victim."""

    def __init__(self, argv, bus, log_path: Path):
        self.argv, self.bus, self.log_path = argv, bus, log_path
        self.auth_params = {"fail_limit": FAIL_LIMIT, "lockout_us": LOCKOUT_MS * 1000}
        self.counter_timeout_us = COUNTER_TIMEOUT_US
        self.fw = self
        self.state = self.mode = None
        self.queued = self.next_seq = None
        self.sec_status = None
        self.proc = None
        self.summaries: list[dict] = []
        self.start()

    # -- the process --------------------------------------------------------------------
    def start(self) -> None:
        # what the process before this one (a restart, the last attack's victim) sent is
        # still queued on the harness's socket: its last SEC_STATUS would pass for this
        # one's, and the attack would begin before this process hears the bus (a Python
        # start in a loaded one-CPU guest takes seconds). It has exited: all of it is here.
        while self.bus.recv(0) is not None:
            pass
        self.state = self.mode = self.queued = self.next_seq = None
        self.log = open(self.log_path, "a")
        self.proc = subprocess.Popen(self.argv, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
        self.sec_status = None
        pid = self.proc.pid
        patience = stall.Patience(START_TIMEOUT_S, lambda: stall.runnable([pid]))
        while self.sec_status is None or self.state is None:
            if self.proc.poll() is not None:
                raise UserError(f"the firmware exited at start-up: see {self.log_path}")
            if patience.expired():
                self.stop()
                raise UserError(f"no SEC_STATUS from the firmware within {START_TIMEOUT_S:g} s "
                                "in which it was not busy")
            self._read(0.05)

    def stop(self) -> dict | None:
        """SIGTERM, the summary's authentication counters."""
        if self.proc is None:
            return None
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc = None
        self.log.close()
        found = _SUMMARY.findall(self.log_path.read_text())
        if not found:
            return None
        names = ("auth_accepted", "auth_failed", "auth_refused", "auth_unauthenticated",
                 "auth_lockouts", "auth_floor")
        s = dict(zip(names, map(int, found[-1])))
        self.summaries.append(s)
        return s

    def restart(self) -> "ProcVictim":
        self.stop()
        self.start()
        return self

    # -- the bus ------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while True:
            msg = self.bus.recv(max(0.0, end - time.monotonic()))
            if msg is None:
                return
            name = wire.frame_name(msg.arbitration_id)
            if name in (wire.FW_STATUS, wire.REF_ACK, "SEC_STATUS"):
                try:
                    _, sig = wire.decode(msg)
                except wire.BadFrame:
                    continue
                if name == wire.FW_STATUS:
                    self.state, self.mode = int(sig["STATE"]), int(sig["MODE"])
                elif name == wire.REF_ACK:
                    self.queued, self.next_seq = int(sig["QUEUED"]), int(sig["NEXT_SEQ"])
                else:
                    self.sec_status = sig
            if time.monotonic() >= end:
                return

    def send(self, frames, gap_us: int = 0) -> None:
        for i, (arb, data) in enumerate(frames):
            msg = can.Message(arbitration_id=arb, data=data, is_extended_id=False)
            for _ in range(100):
                try:
                    self.bus.send(msg, timeout=0.5)
                    break
                except can.CanError:          # a full transmit queue: let it drain
                    time.sleep(0.002)
            if i % 16 == 15:
                self._read(0.001)
        self._read(0.005)

    def settle(self, until, timeout_s: float = 2.0) -> None:
        end = time.monotonic() + timeout_s
        while not until() and time.monotonic() < end:
            self._read(0.01)

    def wait(self, us: int) -> None:
        self._read(us / 1e6)

    def counters(self) -> dict:
        """What the bus says: the floor and the failures of a fresh SEC_STATUS."""
        self._read(SETTLE_S)
        s = self.sec_status
        return {"auth_accepted": int(s["FV"]), "auth_failed": int(s["FAILS"]),
                "auth_refused": 0, "auth_unauthenticated": 0, "auth_lockouts": 0,
                "auth_floor": int(s["FV"])}

    def snapshot(self) -> tuple:
        s = self.sec_status
        return (self.state, self.mode, self.queued, self.next_seq, int(s["FV"]))


def run_over_can(sc, table, key: bytes, *, channel: str, frames: int, firmware: str,
                 attacks=ATTACKS, seed: int = 1, out: Path, done: dict | None = None,
                 interface: str = "socketcan") -> dict:
    """Every attack on a fresh firmware process (its own freshness file), over `channel` of
    `interface` (socketcan, or udp_multicast: what the firmware's defences do does not
    depend on the bus, only how fast the attack runs). `done` (name -> result) fills as
    each attack ends: what an interrupt leaves."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if firmware == "c":
        from firmware_c.node_c import NodeCError, executable
        try:
            cmd = [str(executable())]
        except NodeCError as exc:
            raise UserError(str(exc)) from None
    else:
        cmd = [sys.executable, "-P", "-m", "firmware_py"]
    try:
        bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
    except Exception as exc:
        raise UserError(f"cannot open {interface} channel {channel!r}: {exc} (a kernel without "
                        "CAN needs `hil sandbox -- hil attack ...`)") from None
    results = {} if done is None else done
    try:
        for i, name in enumerate(attacks):
            fresh = out / f"{name}.freshness"
            fresh.unlink(missing_ok=True)
            argv = [*cmd, "--channel", channel, "--interface", interface, "--table",
                    str(table), "--key-file", sc.key_file, "--freshness-file", str(fresh),
                    "--auth-fail-limit", str(FAIL_LIMIT), "--auth-lockout-ms",
                    str(LOCKOUT_MS), "--counter-timeout-us", str(COUNTER_TIMEOUT_US),
                    "--stale-ticks", "100000"]
            log = out / f"{name}.fw.log"
            log.unlink(missing_ok=True)
            victims: list[ProcVictim] = []

            def factory(**restart):
                if restart and victims:
                    return victims[0].restart()     # the same freshness file
                v = ProcVictim(argv, bus, log)
                victims.append(v)
                return v

            try:
                res = attack(name, factory, key, frames, seed + i)
            finally:
                summary = victims[0].stop() if victims else None
            res["firmware_summary"] = summary
            if summary is not None:
                # what the firmware itself counted (the bus shows only the failures): the
                # owner's sessions fail nothing, so all of it is the attack's (after a
                # restart, the second process's, with the owner's one resync failure)
                res["detected"] = {k: summary[k] for k in res["detected"]}
            if victims and len(victims[0].summaries) > 1:
                res["firmware_summary_before_restart"] = victims[0].summaries[0]
            results[name] = res
    finally:
        bus.shutdown()
    return totals(firmware, results)
