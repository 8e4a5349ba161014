"""An attacker on the bus of a firmware with a key (docs/safety.md): each attack sends its
frames into the firmware core (firmware_py or the C twin) in process, on simulated time,
beside the owner's authenticated session, and counts what the firmware accepted (must be
nothing) and how it saw the attack (failed authentications, authenticators refused while
locked out, secured frames never authenticated, lockouts).

The attacker knows everything but the key: the protocol, the CRC (so every frame it sends
passes the end-to-end checks when it wants), the owner's recorded frames. "Patient"
attacks wait out each lockout on simulated time, so that every authenticator they send is
verified; the flood does not wait.

    from hil.studies.attack import run_attacks
    res = run_attacks(table_bytes, key, frames=1000)       # every attack, firmware_py

`hil attack --scenario S` runs them from the command line (hil/commands/attack.py);
hil/studies/vcan_attack.py sends the same frames to fw-node processes over a CAN socket.
"""
from __future__ import annotations

import random

from firmware_py import secoc as fw_secoc
from firmware_py.config import FirmwareConfig

from ..bus import wire
from ..bus.secoc import SEC_AUTH, SECURED, Signer

ATTACKS = ("replay", "random_mac", "bitflip_mac", "forged_arm", "forged_segment", "flood",
           "restart_replay")
FRAME_GAP_US = 135                # one 8-byte frame at 1 Mbit/s, worst-case stuffing
SEC_STATUS_ID = 816
COUNTER_TIMEOUT_US = FirmwareConfig.counter_timeout_us    # the E2E counter timeout's default
MARGIN_US = 100_000               # past a timeout by this much, for sure


class Victim:
    """A firmware core with a key, on a simulated clock (microseconds)."""

    def __init__(self, table: bytes | None, key: bytes, *, firmware: str = "py", config=None,
                 floor: int = 0, reserved: int = fw_secoc.FV_MAX, **auth):
        from ..run.fw_twin import make_firmware
        self.fw = make_firmware(firmware, table, config)
        self.fw.set_key(key, floor, reserved, **auth)
        self.firmware = firmware
        self.auth_params = auth
        self.t = 0
        self.sec_status: dict | None = None       # the last SEC_STATUS seen
        self.counter_timeout_us = (config.counter_timeout_us if config is not None
                                   else COUNTER_TIMEOUT_US)

    def counters(self) -> dict:
        a = self.fw.auth
        return a.counters() if isinstance(a, fw_secoc.Auth) else self.fw.auth_counters()

    def send(self, frames, gap_us: int = FRAME_GAP_US) -> None:
        for arb, data in frames:
            self.t += gap_us
            self._seen(self.fw.on_frame(arb, data, self.t))

    def wait(self, us: int) -> None:
        self.t += us
        self._seen(self.fw.on_timer(self.t))

    def _seen(self, out) -> None:
        for arb, data in out:
            if arb == SEC_STATUS_ID:
                self.sec_status = wire.decode(_msg(arb, data))[1]

    def settle(self, until) -> None:
        """In process every answer is there when send() returns: nothing to wait for."""

    def snapshot(self) -> tuple:
        """What an attack must not change: state, mode, queue, next SEQ, accepted count."""
        fw = self.fw
        queued = fw.counters()["queued"] if self.firmware == "c" else len(fw.queue)
        return (fw.state, fw.mode, queued, fw.next_seq, self.counters()["auth_accepted"])


def _msg(arb, data):
    import can
    return can.Message(arbitration_id=arb, data=bytes(data), is_extended_id=False)


class Owner:
    """The harness: its frames, each secured one followed by its authenticator."""

    def __init__(self, key: bytes, fv: int = 0):
        self.enc = wire.Encoder()
        self.signer = Signer(key, fv)

    def secured(self, name: str, **sig) -> list[tuple[int, bytes]]:
        msg = self.enc.encode(name, **sig)
        auth = self.signer.authenticator(self.enc, msg)
        return [(msg.arbitration_id, bytes(msg.data)), (auth.arbitration_id, bytes(auth.data))]

    def arm_sequence(self, mode: int = 0) -> list[tuple[int, bytes]]:
        out = self.secured(wire.FW_CMD, CMD=wire.CMD_DISARM, MODE=mode)
        out += self.secured(wire.FW_CMD, CMD=wire.CMD_RESET_REF, MODE=mode)
        out += self.secured(wire.REF_ORIGIN, X=0.0, Y=0.0, TH=0.0)
        out += self.secured(wire.REF_SEG_A, SEQ=0, DUR=60000, V_R=0.5, W_R=0.0)
        out += self.secured(wire.REF_SEG_B, SEQ=0, A_R=0.0, ALPHA_R=0.0)
        out += self.secured(wire.FW_CMD, CMD=wire.CMD_ARM, MODE=mode)
        return out

    def disarm(self) -> list[tuple[int, bytes]]:
        return self.secured(wire.FW_CMD, CMD=wire.CMD_DISARM, MODE=0)


def _seal(arb: int, data: bytearray) -> bytes:
    data[0] = wire.frame_crc(arb, bytes(data))
    return bytes(data)


class Attacker:
    """Frames without the key: forged with valid CRCs, or recorded and sent again."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.enc = wire.Encoder()

    def forged_secured(self, name: str | None = None) -> tuple[int, bytes]:
        rng = self.rng
        name = name or rng.choice(SECURED)
        if name == wire.FW_CMD:
            msg = self.enc.encode(name, CMD=rng.choice((wire.CMD_ARM, wire.CMD_REARM,
                                                        wire.CMD_RESET_REF)),
                                  MODE=rng.randrange(2))
        elif name == wire.REF_ORIGIN:
            msg = self.enc.encode(name, X=rng.uniform(-100, 100), Y=rng.uniform(-100, 100),
                                  TH=rng.uniform(-3, 3))
        elif name == wire.REF_SEG_A:
            msg = self.enc.encode(name, SEQ=rng.randrange(16), DUR=rng.randrange(65536),
                                  V_R=rng.uniform(-7.9, 7.9), W_R=rng.uniform(-7.9, 7.9))
        else:
            msg = self.enc.encode(name, SEQ=rng.randrange(16), A_R=rng.uniform(-7.9, 7.9),
                                  ALPHA_R=rng.uniform(-7.9, 7.9))
        return msg.arbitration_id, bytes(msg.data)

    def random_auth(self, name: str | None = None) -> tuple[int, bytes]:
        pdu = SECURED.index(name) if name else self.rng.randrange(len(SECURED))
        msg = self.enc.encode(SEC_AUTH, PDU=pdu, FV=self.rng.randrange(256),
                              MAC=self.rng.randrange(1 << 24))
        return msg.arbitration_id, bytes(msg.data)

    def flip(self, frame: tuple[int, bytes], lo_bit: int, hi_bit: int) -> tuple[int, bytes]:
        """1 to 3 distinct bits flipped in bits lo_bit..hi_bit-1, the CRC made valid again."""
        arb, data = frame
        buf = bytearray(data)
        for b in self.rng.sample(range(lo_bit, hi_bit), self.rng.randint(1, 3)):
            buf[b // 8] ^= 1 << (b % 8)
        return arb, _seal(arb, buf)


class Result:
    def __init__(self, name: str):
        self.name = name
        self.tried = 0            # attacker frames sent
        self.accepted = 0         # attacker frames the firmware acted on
        self.changed = False      # an attack changed what it must not
        self.owner_ok = None      # the owner could still arm afterwards

    def as_dict(self, before: dict, after: dict) -> dict:
        det = {k: after[k] - before[k] for k in ("auth_failed", "auth_refused",
                                                 "auth_unauthenticated", "auth_lockouts")}
        return {"tried": self.tried, "accepted": self.accepted, "state_changed": self.changed,
                "detected": det, "owner_arms_after": self.owner_ok}


def _quiet_us(v: Victim) -> int:
    """A silence after which the firmware takes any E2E counter of an id as new (twice its
    counter timeout): what follows is judged by its authenticator alone. Derived from the
    victim's timeout, so that a victim on real time (hil/vcan_attack.py) can be given a
    short one and wait a fraction of a second instead of seconds."""
    return 2 * v.counter_timeout_us


def _round_us(v: Victim) -> int:
    """Between two replays of the recorded session: past the counter timeout."""
    return v.counter_timeout_us + MARGIN_US


def _patient(v: Victim, fails: int, since: list) -> None:
    """After a try of `fails` authenticators: wait out the lockout the failures so far
    have brought (or may have), so that the next try is verified."""
    limit = v.auth_params.get("fail_limit", fw_secoc.FAIL_LIMIT)
    since[0] += fails
    if since[0] + fails > limit:
        since[0] = 0
        v.wait(v.auth_params.get("lockout_us", fw_secoc.LOCKOUT_US) + 1)


def _guarded(v: Victim, res: Result, frames) -> None:
    """Send attacker frames and count what they made the firmware accept or change."""
    before = v.snapshot()
    v.send(frames)
    res.tried += len(frames)
    after = v.snapshot()
    res.accepted += after[4] - before[4]
    if after[:4] != before[:4]:
        res.changed = True


def _owner_arms(v: Victim, owner: Owner) -> bool:
    v.wait(v.auth_params.get("lockout_us", fw_secoc.LOCKOUT_US) + _quiet_us(v))
    if v.sec_status is not None:
        owner.signer.resync(int(v.sec_status["FV"]))
    v.send(owner.arm_sequence())
    v.settle(lambda: v.fw.state == 1)
    ok = v.fw.state == 1
    v.send(owner.disarm())
    v.settle(lambda: v.fw.state == 0)
    v.wait(_quiet_us(v))        # past the E2E counters' timeout before the next attack
    return ok and v.fw.state == 0


def attack(name: str, victim_factory, key: bytes, n: int, seed: int = 1) -> dict:
    """One attack of about n attacker frames on a fresh victim; its figures."""
    v = victim_factory()
    owner = Owner(key)
    att = Attacker(seed)
    res = Result(name)
    # the owner's session first: what a recording attacker has heard
    recorded = owner.arm_sequence()
    v.send(recorded)
    recorded += owner.disarm()
    v.send(recorded[-2:])
    v.wait(_quiet_us(v))
    before = v.counters()
    since = [0]
    if name == "replay":
        while res.tried < n:
            # the owner's frames again, each pair as recorded, after the E2E timeout
            for i in range(0, len(recorded), 2):
                _guarded(v, res, recorded[i:i + 2])
                _patient(v, 1, since)
            v.wait(_round_us(v))
    elif name == "random_mac":
        while res.tried < n:
            f = att.forged_secured()
            _guarded(v, res, [f, att.random_auth(wire.frame_name(f[0]))])
            _patient(v, 1, since)
    elif name == "bitflip_mac":
        while res.tried < n:
            pair = owner.secured(wire.FW_CMD, CMD=wire.CMD_ARM, MODE=0)   # never delivered
            if att.rng.random() < 0.5:
                bad = [pair[0], att.flip(pair[1], 16, 48)]    # FV and MAC bits
            else:
                bad = [att.flip(pair[0], 12, 24), pair[1]]    # the command's bits
            _guarded(v, res, bad)
            _patient(v, 1, since)
    elif name == "forged_arm":
        while res.tried < n:
            _guarded(v, res, [att.forged_secured(wire.FW_CMD)])
    elif name == "forged_segment":
        while res.tried < n:
            a, b = att.forged_secured(wire.REF_SEG_A), att.forged_secured(wire.REF_SEG_B)
            _guarded(v, res, [a, att.random_auth(wire.REF_SEG_A),
                              b, att.random_auth(wire.REF_SEG_B)])
            _patient(v, 2, since)
    elif name == "flood":
        # authenticators back to back at bus speed, nothing else on the bus
        while res.tried < n:
            _guarded(v, res, [att.random_auth() for _ in range(100)])
    elif name == "restart_replay":
        # the firmware restarts from its durable ceiling; every recorded frame again
        ceiling = v.counters()["auth_floor"] + fw_secoc.RESERVE_STEP
        v = victim_factory(floor=ceiling, reserved=ceiling + fw_secoc.RESERVE_STEP)
        before = v.counters()
        while res.tried < n:
            for i in range(0, len(recorded), 2):
                _guarded(v, res, recorded[i:i + 2])
                _patient(v, 1, since)
            v.wait(_round_us(v))
    else:
        raise ValueError(f"unknown attack {name!r} (one of {', '.join(ATTACKS)})")
    after = v.counters()
    out = res.as_dict(before, after)
    out["floor_moved"] = after["auth_floor"] - before["auth_floor"]   # 0: nothing accepted
    if name == "restart_replay":
        out["resync_round_trips"] = _resync_round_trips(v, owner)
    res.owner_ok = _owner_arms(v, owner)
    out["owner_arms_after"] = res.owner_ok
    return out


def _resync_round_trips(v: Victim, owner: Owner) -> int:
    """After the restart the owner, who did not see it, sends a command: the round trips
    (a failed command and the SEC_STATUS that answers it) spent before one is accepted
    (-1: none within three)."""
    v.wait(v.auth_params.get("lockout_us", fw_secoc.LOCKOUT_US) + _quiet_us(v))
    for trip in range(3):
        before = v.counters()["auth_accepted"]
        v.sec_status = None
        v.send(owner.secured(wire.FW_CMD, CMD=wire.CMD_RESET_REF, MODE=0))
        v.settle(lambda: v.sec_status is not None)
        if v.counters()["auth_accepted"] > before:
            return trip
        if v.sec_status is None:
            return -1                   # no answer: nothing to resynchronise from
        owner.signer.resync(int(v.sec_status["FV"]))
    return -1


def run_attacks(table: bytes | None, key: bytes, *, frames: int = 1000, firmware: str = "py",
                config=None, attacks=ATTACKS, seed: int = 1, done: dict | None = None,
                **auth) -> dict:
    """Every attack in `attacks`, about `frames` attacker frames each, on fresh victims.
    `done` (name -> result) fills as each attack ends: what an interrupt leaves."""
    def factory(**kw):
        return Victim(table, key, firmware=firmware, config=config, **{**auth, **kw})
    done = {} if done is None else done
    for i, name in enumerate(attacks):
        done[name] = attack(name, factory, key, frames, seed + i)
    return totals(firmware, done)


def totals(firmware: str, done: dict) -> dict:
    """attacks.json's body: each attack's result and the sums over them."""
    return {"firmware": firmware, "attacks": done,
            "tried": sum(a["tried"] for a in done.values()),
            "accepted": sum(a["accepted"] for a in done.values()),
            "state_changed": any(a["state_changed"] for a in done.values())}
