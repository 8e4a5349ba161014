"""`hil attack`: an attacker on the bus of a firmware with a key (hil/studies/attack.py: replay,
random and bit-flipped MACs, forged ARM, forged segments, a flood, a replay across a
restart), in process against firmware_py or the C twin, or over a CAN socket (or python-can's
udp_multicast) against fw-node / fw-node-c processes (hil/studies/vcan_attack.py). Writes attacks.json; exit status 1
when the firmware accepted any attacker frame, 130 on Ctrl-C and 143 on SIGTERM (attacks.json
then holds the attacks that ended, with an `interrupted` record naming the one cut short)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..errors import UserError, stop_signal

EPILOG = """\
The scenario must name the firmware's key (key_file = "robot.key", 32 hex digits, relative
to the scenario); its [firmware] fields configure the firmware attacked. Example:
  hil attack --scenario scenarios/secured_smoke.toml --frames 2000
  hil sandbox -- hil attack --scenario scenarios/secured_smoke.toml --interface socketcan
"""


def add_parser(sub, help_line: str) -> None:
    from ..studies.attack import ATTACKS
    p = sub.add_parser("attack", help=help_line,
                       description=__doc__, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, help="a scenario with key_file")
    p.add_argument("--table", default="build/paper.flut",
                   help="the firmware's table (default: %(default)s)")
    p.add_argument("--firmware", choices=("py", "c"), default="py",
                   help="firmware_py or the C twin (default: %(default)s)")
    p.add_argument("--interface", choices=("virtual", "socketcan", "udp_multicast"),
                   default="virtual",
                   help="virtual: the firmware core in process on simulated time (default); "
                        "socketcan: fw-node processes on --channel, real time; udp_multicast: "
                        "the same over python-can's multicast group --channel (run it in a "
                        "network namespace of its own, e.g. under unshare --net)")
    p.add_argument("--channel", default=None,
                   help="CAN channel for socketcan (default: vcan0), multicast group for "
                        "udp_multicast (default: python-can's, 239.74.163.2)")
    p.add_argument("--attack", action="append", choices=ATTACKS, default=None,
                   help="one attack, repeatable (default: all)")
    p.add_argument("--frames", type=int, default=2000,
                   help="attacker frames per attack (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path("out/attack"),
                   help="folder of attacks.json (default: %(default)s)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..run import fw_config
    from ..scenarios import load_scenario
    from ..studies.attack import ATTACKS, run_attacks, totals
    from ..bus.secoc import read_key_file
    sc = load_scenario(args.scenario)
    if sc.key_file is None:
        raise UserError(f"{args.scenario}: no key_file: the firmware attacked needs a key")
    if args.frames < 1:
        raise UserError("--frames must be at least 1")
    key = read_key_file(sc.key_file)
    try:
        table = Path(args.table).read_bytes()
    except OSError as exc:
        raise UserError(f"table {args.table}: cannot read: {exc.strerror} (build it with "
                        "`lut-gen build specs/paper_fis.toml -o build/paper.flut`)") from None
    attacks = tuple(args.attack) if args.attack else ATTACKS
    t0 = time.monotonic()
    done: dict = {}
    cut = None
    try:
        if args.interface == "virtual":
            run_attacks(table, key, frames=args.frames, firmware=args.firmware,
                        config=fw_config.firmware_config(sc, "fuzzy", "lockstep"),
                        attacks=attacks, seed=args.seed, done=done)
        else:
            from ..sandbox import netns
            from ..studies.vcan_attack import run_over_can
            channel = args.channel or (netns.GROUP if args.interface == "udp_multicast"
                                       else "vcan0")
            run_over_can(sc, args.table, key, channel=channel, frames=args.frames,
                         firmware=args.firmware, attacks=attacks, seed=args.seed,
                         out=args.out, done=done, interface=args.interface)
    except KeyboardInterrupt as exc:
        # the attacks that ended are kept; the one under way when Ctrl-C (or SIGTERM) came
        # is not
        stopped_by = exc
        during = attacks[len(done)] if len(done) < len(attacks) else None
        cut = {"signal": stop_signal(exc), "during": during, "not_run": list(attacks[len(done) + 1:])}
    res = totals(args.firmware, done)
    if cut is not None:
        res["interrupted"] = cut
    res["interface"] = args.interface
    res["wall_time_s"] = round(time.monotonic() - t0, 2)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "attacks.json"
    path.write_text(json.dumps(res, indent=2) + "\n")
    for name, a in res["attacks"].items():
        det = ", ".join(f"{k.removeprefix('auth_')} {v}" for k, v in a["detected"].items())
        print(f"{name:15s} tried {a['tried']:7d}  accepted {a['accepted']}  ({det})")
    print(f"hil attack: {res['tried']} attacker frames, {res['accepted']} accepted "
          f"({args.firmware}, {args.interface}) -> {path}")
    if cut is not None:
        print(f"hil attack: interrupted{' during ' + during if during else ''} ({cut['signal']}): "
              f"{path} holds the {len(done)} attacks that ended, marked interrupted",
              file=sys.stderr, flush=True)
        raise stopped_by
    return 1 if res["accepted"] or res["state_changed"] else 0
