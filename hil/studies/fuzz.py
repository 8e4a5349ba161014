"""Seeded frame fuzzing of the two frame handlers (firmware and plant) and the file loaders.

Frames come from four sources, mixed: pure noise (any id, any length, any bytes), valid
frames of every DBC message with random signal values (correct CRC and counter: they test
the content checks), mutations of valid frames (bit flips, truncation, extension, a foreign
id, a repeated or jumping counter, and bit flips with the CRC recomputed so only the
content is wrong), and the harness's own arm/reference sequence so the firmware spends time
ARMED, where most of its code is. After every frame the handler must not have raised and
its state machine must be in a legal state; every torque it emits while not ARMED is zero.

`python -m hil.studies.fuzz --frames 200000` (also `make fuzz`) runs the long version.
"""
from __future__ import annotations

import argparse
import random
import sys
import time

from ..bus import wire

_DBC_IDS = None


def _ids():
    global _DBC_IDS
    if _DBC_IDS is None:
        _DBC_IDS = [m.frame_id for m in wire.database().messages]
    return _DBC_IDS


def _random_valid(rng: random.Random, enc: wire.Encoder, name: str | None = None):
    db = wire.database()
    m = db.get_message_by_name(name) if name else rng.choice(db.messages)
    values = {}
    for s in m.signals:
        if s.name in ("CRC", "CNT"):
            continue
        lo = s.minimum if s.minimum is not None else 0
        hi = s.maximum if s.maximum is not None else 0
        raw = rng.uniform(lo, hi)
        values[s.name] = round(raw / s.scale) * s.scale if s.scale != 1 else int(raw)
    msg = enc.encode(m.name, **values)
    return msg.arbitration_id, bytes(msg.data)


def frames(seed: int, n: int, arm_every: int = 500, signer=None):
    """Yield (arb_id, data) n times, deterministically from seed. signer (hil.bus.secoc.Signer):
    each secured frame of the arm bursts is followed by its authenticator (beside the n)."""
    rng = random.Random(seed)
    enc = wire.Encoder()
    recent: list[tuple[int, bytes]] = []
    enc_r = enc_l = 0
    for i in range(n):
        if i % arm_every == 0:
            # a burst of what a harness sends to arm, so the firmware reaches ARMED
            for name, sig in (("REF_ORIGIN", {}), ("REF_SEG_A", {"SEQ": 0, "DUR": 60000, "V_R": 0.5}),
                              ("REF_SEG_B", {"SEQ": 0}), ("FW_CMD", {"CMD": wire.CMD_REARM}),
                              ("FW_CMD", {"CMD": wire.CMD_ARM, "MODE": rng.randrange(2)})):
                msg = enc.encode(name, **sig)
                yield msg.arbitration_id, bytes(msg.data)
                if signer is not None:
                    auth = signer.authenticator(enc, msg)
                    yield auth.arbitration_id, bytes(auth.data)
        kind = rng.random()
        if kind < 0.25:
            arb = rng.choice(_ids()) if rng.random() < 0.7 else rng.randrange(0x800)
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
        elif kind < 0.45:
            # wheels that turn as wheels do (a few counts a tick), so control ticks run
            enc_r = (enc_r + rng.randint(-3, 3)) % (1 << 24)
            enc_l = (enc_l + rng.randint(-3, 3)) % (1 << 24)
            msg = enc.encode("WHEEL_ENC", ENC_R=enc_r, ENC_L=enc_l)
            arb, data = msg.arbitration_id, bytes(msg.data)
        elif kind < 0.5:
            # pose fixes near the estimate (far ones are the outlier case, below)
            msg = enc.encode("POSE_FIX", X=round(rng.uniform(-0.05, 0.05) * 4096) / 4096,
                             Y=round(rng.uniform(-0.05, 0.05) * 4096) / 4096)
            arb, data = msg.arbitration_id, bytes(msg.data)
        elif kind < 0.55:
            arb, data = _random_valid(rng, enc, rng.choice(("WHEEL_ENC", "POSE_FIX", None)))
        elif kind < 0.9 and recent:
            arb, data = rng.choice(recent)
            buf = bytearray(data)
            op = rng.randrange(6)
            if op == 0 and buf:
                for _ in range(rng.randint(1, 3)):
                    b = rng.randrange(len(buf) * 8)
                    buf[b // 8] ^= 1 << (b % 8)
            elif op == 1:
                buf = buf[:rng.randrange(len(buf) + 1)]
            elif op == 2:
                buf += bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
                buf = buf[:8]
            elif op == 3:
                arb = rng.choice(_ids())
            elif op == 4 and len(buf) > 1:   # wrong content, right CRC
                b = 8 + rng.randrange((len(buf) - 1) * 8)
                buf[b // 8] ^= 1 << (b % 8)
                buf[0] = wire.frame_crc(arb, bytes(buf))
            # op 5: replay unchanged (a repeated counter)
            data = bytes(buf)
        else:
            arb, data = _random_valid(rng, enc)
        recent.append((arb, data))
        if len(recent) > 64:
            recent.pop(0)
        yield arb, data


def _check_out(out, where: str, zero_torque: bool):
    for arb, data in out:
        if not (0 <= arb <= 0x7FF and isinstance(data, (bytes, bytearray)) and len(data) <= 8):
            raise AssertionError(f"{where}: malformed output frame {arb!r} {data!r}")
        if zero_torque and arb == wire.frame_id(wire.TORQUE_CMD) and any(data[2:6]):
            raise AssertionError(f"{where}: non-zero torque while not ARMED: {data.hex()}")


def schedule(seed: int, n: int, signer=None):
    """(i, id, data, now_us, timer) of the firmware's fuzz run: each frame at its time, and
    on every 17th frame the timer work at the same time."""
    now = 0
    for i, (arb, data) in enumerate(frames(seed, n, signer=signer)):
        now += random.Random(seed * 7919 + i).randrange(0, 1500)
        yield i, arb, data, now, i % 17 == 0


def fuzz_firmware(seed: int, n: int, table_bytes: bytes | None, firmware: str = "py") -> dict:
    """firmware "c": the C core (firmware_c) through its binding."""
    from firmware_py.controller import FAULT_NAMES, STATE_ARMED, STATE_NAMES

    from ..run.fw_twin import make_firmware
    fw = make_firmware(firmware, table_bytes, None)
    armed_frames = 0
    for i, arb, data, now, timer in schedule(seed, n):
        was_armed = fw.state == STATE_ARMED
        try:
            out = fw.on_frame(arb, data, now)
            if timer:
                out = out + fw.on_timer(now)
        except Exception as exc:   # the finding the fuzzer is for
            raise AssertionError(f"firmware raised on frame {i} id=0x{arb:X} data={data.hex()}: "
                                 f"{type(exc).__name__}: {exc}") from exc
        if fw.state not in range(len(STATE_NAMES)) or fw.fault not in range(len(FAULT_NAMES)):
            raise AssertionError(f"frame {i}: illegal state {fw.state}/{fw.fault}")
        _check_out(out, f"firmware frame {i}", zero_torque=not was_armed and fw.state != STATE_ARMED)
        armed_frames += was_armed
    return {"frames": n, "armed_frames": armed_frames, "drops": fw.drops,
            "drop_reasons": dict(fw.drop_reasons), "faults": fw.faults, "ticks": fw.ticks}


def fuzz_twins(seed: int, n: int, table_bytes: bytes | None, config=None, *,
               limit: int = 5, counters_every: int = 97, key: bytes | None = None,
               auth: dict | None = None) -> dict:
    """The fuzzer's frames (hil.studies.fuzz.schedule) into firmware_py and the C core side by
    side: every answer, every trace row, the counters every `counters_every` frames and at
    the end, and the fault codes entered. Returns the run's figures and the first `limit`
    differences (an empty list: identical). key: both twins authenticate the secured
    frames (auth: Firmware.set_key's other arguments), the arm bursts are signed, and the
    authentication counters are compared too."""
    from firmware_c.binding import CFirmware, firmware_counters
    from firmware_py.controller import STATE_ARMED, Firmware

    from ..run.fw_twin import frames_text
    py, c = Firmware(table_bytes, config), CFirmware(table_bytes, config)
    signer = None
    if key is not None:
        from ..bus.secoc import Signer
        py.set_key(key, **(auth or {}))
        c.set_key(key, **(auth or {}))
        signer = Signer(key)
    bad: list[str] = []
    armed = 0
    for i, arb, data, now, timer in schedule(seed, n, signer):
        armed += py.state == STATE_ARMED
        want, got = py.on_frame(arb, data, now), c.on_frame(arb, data, now)
        if want != got:
            bad.append(f"frame {i} id=0x{arb:X} data={data.hex()}: {frames_text(got)}, "
                       f"expected {frames_text(want)}")
        elif py.trace_row() != c.trace_row():
            bad.append(f"frame {i}: trace row {c.trace_row()}, expected {py.trace_row()}")
        if timer:
            want, got = py.on_timer(now), c.on_timer(now)
            if want != got:
                bad.append(f"timer after frame {i}: {frames_text(got)}, expected {frames_text(want)}")
        if i % counters_every == 0 or i == n - 1:
            cp, cc = firmware_counters(py), c.counters()
            if key is not None:
                cp.update(py.auth.counters())
                cc.update(c.auth_counters())
            if cp != cc:
                diff = {k: (cc[k], cp[k]) for k in cp if cp[k] != cc[k]}
                bad.append(f"frame {i}: counters (c, py) {diff}")
        if len(bad) >= limit:
            break
    if not bad and py.fault_history != c.fault_history:
        bad.append(f"fault codes {c.fault_history[:20]}, expected {py.fault_history[:20]}")
    out = {"frames": n, "armed_frames": armed, "ticks": py.ticks, "faults": py.faults,
           "drops": py.drops, "differences": bad}
    if key is not None:
        out.update(py.auth.counters())
    return out


def fuzz_plant(seed: int, n: int, scenario) -> dict:
    from plant_sim.node import PlantNode
    node = PlantNode(scenario, mode="lockstep", lockstep_timeout_s=0.01)
    now = 0.0
    node.start(now)
    legal = {wire.PLANT_IDLE, wire.PLANT_RUNNING, wire.PLANT_FINISHED}
    for i, (arb, data) in enumerate(frames(seed + 1, n)):
        now += random.Random(seed * 104729 + i).randrange(0, 3000) * 1e-6
        try:
            out = node.handle(arb, data, now)
            if i % 5 == 0:
                out = out + node.poll(now)
        except Exception as exc:
            raise AssertionError(f"plant raised on frame {i} id=0x{arb:X} data={data.hex()}: "
                                 f"{type(exc).__name__}: {exc}") from exc
        if node.state not in legal:
            raise AssertionError(f"frame {i}: illegal plant state {node.state}")
        _check_out(out, f"plant frame {i}", zero_torque=False)
    return {"frames": n, "rejected": node.rx.rejected if hasattr(node.rx, "rejected") else None,
            "ticks": node.plant.tick}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.studies.fuzz", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=200_000, help="frames per handler (default 200000)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--table", default="build/paper.flut")
    p.add_argument("--scenario", default="scenarios/short_smoke.toml")
    p.add_argument("--key-file", default=None,
                   help="with --firmware both: the twins also compared with this key (32 hex "
                        "digits), the arm bursts authenticated, every SEC_AUTH and "
                        "SEC_STATUS compared")
    p.add_argument("--firmware", choices=("py", "c", "both"), default="py",
                   help="the firmware fuzzed: py = firmware_py, c = the C core (firmware_c), "
                        "both = each, and the C core's every answer, counter and fault code "
                        "compared with firmware_py's (default: %(default)s)")
    args = p.parse_args(argv)
    if args.key_file and args.firmware != "both":
        p.error("--key-file needs --firmware both (the twins compared with the key)")
    from specfmt.scenario import load_scenario
    try:
        table = open(args.table, "rb").read()
    except OSError as exc:
        print(f"fuzz: cannot read table {args.table}: {exc.strerror}; build it with "
              "`lut-gen build specs/paper_fis.toml -o build/paper.flut`", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if args.firmware in ("c", "both"):
        from firmware_c.binding import available
        ok, why = available()
        if not ok:
            print(f"fuzz: {why}", file=sys.stderr)
            return 2
    for which in (("py", "c") if args.firmware == "both" else (args.firmware,)):
        print(f"firmware ({which}):", fuzz_firmware(args.seed, args.frames, table, which), flush=True)
    if args.firmware == "both":
        res = fuzz_twins(args.seed, args.frames, table)
        print("firmware c vs py:", res, flush=True)
        if res["differences"]:
            return 1
        if args.key_file:
            from ..errors import UserError
            from ..bus.secoc import read_key_file
            try:
                key = read_key_file(args.key_file)
            except UserError as exc:
                print(f"fuzz: {exc}", file=sys.stderr)
                return 2
            res = fuzz_twins(args.seed, args.frames, table, key=key)
            print("firmware c vs py, with a key:", res, flush=True)
            if res["differences"]:
                return 1
    print("plant:   ", fuzz_plant(args.seed, args.frames, load_scenario(args.scenario)), flush=True)
    print(f"fuzz: {2 * args.frames} frames, no exception, states legal "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


_TOKENS = ("nan", "inf", "-inf", "-1", "0", "1e999", "1e-320", '"x"', "[]", "{}", "true",
           "[1, 2]", '""', "-0.0", "99999999999999999999")


def mutate_toml(text: str, rng: random.Random) -> str:
    """One random edit of a TOML file: the kind of mistake a user makes by hand."""
    lines = text.splitlines()
    if not lines:
        return text
    op = rng.randrange(7)
    i = rng.randrange(len(lines))
    line = lines[i]
    if op == 0:
        del lines[i]
    elif op == 1:
        lines.insert(i, line)
    elif op == 2 and "=" in line:
        key, _, _ = line.partition("=")
        lines[i] = f"{key}= {rng.choice(_TOKENS)}"
    elif op == 3 and "=" in line:
        key, sep, val = line.partition("=")
        lines[i] = key.strip() + "_x " + sep + val      # a misspelt field
    elif op == 4:
        return text[:rng.randrange(len(text))]          # truncated save
    elif op == 5 and "[" in line:
        lines[i] = line.replace("[", "[x", 1)           # a misspelt table
    else:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n"


def fuzz_loader(load, source_path, seed: int, n: int, tmp_dir) -> dict:
    """Mutate a good file n times; `load` must accept it or raise SpecError, nothing else."""
    from pathlib import Path

    from specfmt.specfile import SpecError
    rng = random.Random(seed)
    src = Path(source_path)
    text = src.read_text()
    accepted = rejected = 0
    target = Path(tmp_dir) / src.name
    for i in range(n):
        mutated = mutate_toml(text, rng)
        target.write_text(mutated)
        try:
            load(target)
            accepted += 1
        except SpecError as exc:
            if str(target) not in str(exc):
                raise AssertionError(f"mutation {i}: error does not name the file: {exc}") from exc
            rejected += 1
        except Exception as exc:
            raise AssertionError(f"mutation {i} of {src.name} raised {type(exc).__name__}: {exc}\n"
                                 f"--- file ---\n{mutated}") from exc
    return {"mutations": n, "accepted": accepted, "rejected": rejected}
