"""The authenticated commands under attack, and what they cost. Writes
bench/results/attacks.json.

    .venv/bin/python bench/attacks.py [--frames 15000] [--scenario scenarios/paper_mixed.toml]

- attacks: every attack of hil/studies/attack.py (replay, random and bit-flipped MACs, a
  forged ARM, forged segments, a flood, a replay across a restart), --frames attacker frames
  each, in process against firmware_py and against the C twin: frames tried, accepted (must
  be 0), what the firmware counted (failed, refused while locked out, never authenticated,
  lockouts), whether the owner could still arm afterwards, the round trips of the resync
  after the restart.
- cost: the scenario's in-process lockstep run (fuzzy) with and without the key: the bus
  load at 1 kHz (worst-case stuffing and exact, hil/bus/timing.py), the frames each adds,
  the firmware's time per WHEEL_ENC (the control tick) and per authenticated frame, for
  each twin (the fastest of REPEAT interleaved runs). Times are this machine's, under
  whatever else runs on it: compare the ratios of one run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.bus import wire  # noqa: E402
from hil.run import inprocess, runner  # noqa: E402
from hil.studies.attack import run_attacks  # noqa: E402
from hil.run.fw_twin import make_firmware  # noqa: E402
from hil.report.buslog import bus_load_per_tick  # noqa: E402
from hil.bus.secoc import SEC_AUTH, SECURED  # noqa: E402
from specfmt.scenario import load_scenario  # noqa: E402

KEY_FILE = ROOT / "scenarios" / "secured_smoke.key"
REPEAT = 3


class Timed:
    """A firmware whose on_frame time is summed per kind of frame."""

    def __init__(self, fw):
        self.fw = fw
        self.enc_ns = self.enc_n = 0
        self.sec_ns = self.sec_n = 0
        self._enc = wire.frame_id(wire.WHEEL_ENC)
        self._sec = {wire.frame_id(n) for n in (*SECURED, SEC_AUTH)}

    def on_frame(self, arb_id, data, now_us):
        t0 = time.perf_counter_ns()
        out = self.fw.on_frame(arb_id, data, now_us)
        dt = time.perf_counter_ns() - t0
        if arb_id == self._enc:
            self.enc_ns += dt
            self.enc_n += 1
        elif arb_id in self._sec:
            self.sec_ns += dt
            self.sec_n += 1
        return out

    def __getattr__(self, name):
        return getattr(self.fw, name)


def cost(sc, table: bytes, firmware: str, key: bytes | None) -> dict:
    cfg = runner.firmware_config(sc, "fuzzy", "lockstep")
    fw = make_firmware(firmware, table, cfg)
    if key is not None:
        fw.set_key(key)
    timed = Timed(fw)
    r = inprocess.lockstep_run(sc, timed, "fuzzy", key=key)
    r.run()
    load = bus_load_per_tick(r.messages, sc.n_ticks, sc.control_period_s)
    counts = {}
    for m in r.messages:
        name = wire.frame_name(m.arbitration_id)
        counts[name] = counts.get(name, 0) + 1
    out = {"bus_load_worst": round(load["bus_load"], 5),
           "bus_load_exact": round(load["bus_load_exact"], 5),
           "frames": len(r.messages),
           "sec_auth_frames": counts.get(SEC_AUTH, 0),
           "sec_status_frames": counts.get("SEC_STATUS", 0),
           "tick_us_mean": round(timed.enc_ns / max(timed.enc_n, 1) / 1000, 3),
           "secured_frame_us_mean": round(timed.sec_ns / max(timed.sec_n, 1) / 1000, 3),
           "ticks": timed.enc_n}
    if key is not None:
        out["auth"] = fw.auth.counters() if firmware == "py" else fw.auth_counters()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=15000, help="attacker frames per attack")
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_mixed.toml"))
    p.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    p.add_argument("--firmware", action="append", choices=("py", "c"), default=None)
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "attacks.json"))
    args = p.parse_args(argv)
    table = Path(args.table).read_bytes()
    key = bytes.fromhex(KEY_FILE.read_text().strip())
    kinds = args.firmware or ["py", "c"]
    res = {"frames_per_attack": args.frames, "attacks": {}, "cost": {}}
    for kind in kinds:
        t0 = time.monotonic()
        a = run_attacks(table, key, frames=args.frames, firmware=kind)
        a["wall_time_s"] = round(time.monotonic() - t0, 1)
        res["attacks"][kind] = a
        print(f"{kind}: {a['tried']} attacker frames, {a['accepted']} accepted "
              f"({a['wall_time_s']} s)", flush=True)
    res["tried"] = sum(a["tried"] for a in res["attacks"].values())
    res["accepted"] = sum(a["accepted"] for a in res["attacks"].values())
    sc = load_scenario(args.scenario)
    sc = dataclasses.replace(sc, key_file=None)
    res["cost"]["scenario"] = sc.name
    for kind in kinds:
        # interleaved, REPEAT times each: the times are the fastest run's (the least
        # disturbed by the rest of the machine), the rest is the same every run
        runs = {"plain": [], "keyed": []}
        for _ in range(REPEAT):
            runs["plain"].append(cost(sc, table, kind, None))
            runs["keyed"].append(cost(sc, table, kind, key))
        plain, keyed = (min(r, key=lambda c: c["tick_us_mean"]) for r in runs.values())
        res["cost"][kind] = {"without_key": plain, "with_key": keyed,
                             "tick_time_ratio": round(keyed["tick_us_mean"]
                                                      / plain["tick_us_mean"], 3)}
        print(f"{kind}: bus load {plain['bus_load_worst']:.2%} -> {keyed['bus_load_worst']:.2%}"
              f", tick {plain['tick_us_mean']} -> {keyed['tick_us_mean']} us, "
              f"secured frame {keyed['secured_frame_us_mean']} us", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    print(f"-> {args.out}: {res['tried']} attacker frames, {res['accepted']} accepted")
    return 1 if res["accepted"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
