"""`hil run`: the argparse side (the work is in runner.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from specfmt.outputs import output_dir

from ..bus import faults
from .common import (check_axes, check_firmware, check_transient, common_flags, live_flags,
                     with_live)
from ..errors import RunCut, UserError

RUN_EPILOG = """\
The run: fw-node and plant-sim start as separate processes on the CAN channel; the harness
sends REF_ORIGIN and the reference segments (flow-controlled by REF_ACK), arms the firmware
(FW_CMD with the mode), keeps the segment queue topped up, waits for PLANT_STATUS(FINISHED),
disarms and stops both processes. Outputs in --out: trace.csv, bus.log (candump),
bus.blf, metrics.json (docs/metrics.md), the two node traces and their console output.

A run cut short still writes trace.csv and metrics.json for the ticks both nodes ran, with
the `end` record marked interrupted and saying why (docs/safety.md). Exit status: 0 the run
ended by itself (completed, or with a firmware fault it reported); 2 a mistake to fix
before a run (flags, files, channel, a node that fails to start); 3 the run was cut short
by a node that died mid-run (the message names it, its exit status and last line of
output) or by a stall; 130 interrupted by Ctrl-C (SIGINT), 143 by SIGTERM.

Where the kernel has no CAN (containers), run inside the sandbox:
  hil sandbox -- hil run --scenario scenarios/short_smoke.toml
or use --interface virtual (the same lockstep run in one process, on python-can's
virtual bus).
"""

def add_parser(sub, help_line: str) -> None:
    p = sub.add_parser("run", help=help_line,
                       description="Run fw-node against plant-sim over CAN and measure.",
                       epilog=RUN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    common_flags(p)
    p.add_argument("--mode", default="fuzzy", choices=("fuzzy", "classical"),
                   help="gain mode of the firmware (default: fuzzy)")
    p.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"),
                   help="lockstep: the plant waits for each torque (deterministic, default); "
                        "realtime: the plant ticks on the wall clock, misses are counted")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: out/<scenario name>/<mode>)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE",
                   help="inject a fault, repeatable (adds to the scenario's [faults]): bus "
                        "faults drop=P delay_ms=D dup=P reorder=P corrupt=P silence=T0:DT "
                        "babble=ID:HZ ids=ID,.. seed=N between firmware and plant (over "
                        "socketcan the plant moves to --plant-channel behind a `hil gateway`); "
                        "kill_fw_at_s=T / kill_plant_at_s=T kill fw-node / plant-sim at T "
                        "(processes only). See docs/safety.md")
    p.add_argument("--lockstep-timeout-ms", type=float, default=None, metavar="MS",
                   help="socketcan lockstep: how long the plant waits for a tick's torque "
                        "before it counts a miss (default 2000, or 50 with bus faults)")
    p.add_argument("--bus-bitrate", type=float, default=None, metavar="BIT/S",
                   help="--interface virtual: model the CAN bus at this bit rate (e.g. 1000000): "
                        "each frame takes its exact length in bits, the lowest id wins "
                        "arbitration, a frame waits while the bus is busy, and the plant ticks "
                        "on its own clock (a torque not arrived by the tick is a miss); the "
                        "recorder stamps each frame when it was received. Default: the "
                        "scenario's run.bus_bitrate; 0 = off, frames arrive when sent")
    p.add_argument("--plant-channel", default="vcan1",
                   help="with bus faults over socketcan: the plant's bus (default vcan1)")
    p.add_argument("--stall-timeout-s", type=float, default=None, metavar="S",
                   help="processes: stop the run as stalled after S s without a plant tick "
                        "in which the nodes slept and the harness was on time (a run starved "
                        "of CPU by a busy machine is not stalled; default 10)")
    p.add_argument("--no-record", action="store_true",
                   help="socketcan: no bus log, the harness takes only the frames it acts on "
                        "(for rate measurements; metrics then lack bus load and latencies)")
    live_flags(p)
    p.set_defaults(func=with_live(_run_with))


def _run_with(args, live) -> int:
    try:
        return _run_one(args, live)
    except (RunCut, KeyboardInterrupt):
        if args.mcap:           # what ran is written (hil.run.partial): its recording too
            _mcap_of_cut(args)
        raise


def _mcap_of_cut(args) -> None:
    from ..report import mcap_export
    from ..run import runner
    sc = runner.load_scenario(args.scenario)
    out = args.out or Path("out") / sc.name / args.mode
    if not (out / "trace.csv").is_file():
        return
    try:
        path = mcap_export.export_run(out, scenario=sc, table=args.table, spec=args.spec)
    except (UserError, OSError) as exc:
        print(f"hil run: no MCAP of what ran: {exc}", file=sys.stderr, flush=True)
        return
    print(f"hil run: wrote {path} (what ran)", file=sys.stderr, flush=True)


def _run_one(args, live) -> int:
    from ..bus import channel as bus
    from ..run import runner
    check_transient(args)
    sc = runner.load_scenario(args.scenario)
    out = output_dir(args.out or Path("out") / sc.name / args.mode, "--out")
    channel, interface = bus.resolve(args.channel, args.interface)
    kw = {} if args.transient_s is None else {"transient_s": args.transient_s}
    kw["spec"] = args.spec
    items, kills = fault_items(sc, args.fault)
    check_axes(args)
    check_firmware(args, interface)
    live.check()
    # the flags first, each a one-line mistake of its own; then the files they name
    if interface == "virtual" and args.profile != "native":
        raise UserError("--profile cia402 runs fw-node and plant-sim as processes: it needs "
                        "socketcan (e.g. inside `hil sandbox -- hil run ...`)")
    if interface == "virtual":
        if args.clock != "lockstep":
            raise UserError("--clock realtime needs socketcan (the in-process loop is lockstep)")
        for key, at in kills.items():
            if at is not None:
                raise UserError(f"{key} needs nodes as processes (--interface socketcan or "
                                "udp_multicast): in process there is no process to kill")
        bitrate = _bitrate(args.bus_bitrate)
        spec = faults.parse_bus_faults(items, seed=int(items.get("seed", 0) or 0))
    else:
        if args.bus_bitrate is not None:
            raise UserError("--bus-bitrate models the bus of the in-process run: it needs "
                            "--interface virtual (a socketcan bus has its own timing)")
        faults.parse_bus_faults(items)          # a bad value is a user error before any start
        stall_timeout_s = _stall_timeout(args)
    runner.gain_bounds(args.spec)
    runner.warn_spec_mismatch(args.table, args.spec)
    if interface == "socketcan":
        bus.check_socket(channel, "run")        # last of the checks, before anything starts
    if interface == "virtual":
        kw["live"] = live.open(sc, out, in_process=True)
        res = runner.run_inprocess(args.scenario, args.mode, table=args.table, out=out,
                                   link="virtual", faults=spec, bitrate=bitrate,
                                   firmware=args.firmware, **kw)
    else:
        kw["live"] = live.open(sc, out, in_process=False)
        res = runner.run_processes(args.scenario, args.mode, clock=args.clock, channel=channel,
                                   interface=interface, table=args.table, out=out,
                                   progress=not args.no_progress, record=not args.no_record,
                                   faults=items or None, plant_channel=args.plant_channel,
                                   kill_fw_at_s=kills["kill_fw_at_s"],
                                   kill_plant_at_s=kills["kill_plant_at_s"],
                                   lockstep_timeout_ms=args.lockstep_timeout_ms,
                                   profile=args.profile, axes_per_node=args.axes_per_node,
                                   stall_timeout_s=stall_timeout_s, firmware=args.firmware,
                                   **kw)
    print(runner.summary_line(res["metrics"], out))
    if args.mcap:
        from ..report import mcap_export
        path = mcap_export.export_run(out, scenario=sc, table=args.table, spec=args.spec,
                                      trace=res["trace"], messages=res.get("messages"))
        print(f"hil run: wrote {path}")
    return 0


def _stall_timeout(args) -> float:
    from ..run.runner import STALL_TIMEOUT_S
    if args.stall_timeout_s is None:
        return STALL_TIMEOUT_S
    if not args.stall_timeout_s > 0:
        raise UserError(f"--stall-timeout-s must be a positive number of seconds, not "
                        f"{args.stall_timeout_s:g}")
    return args.stall_timeout_s


def _bitrate(value):
    """--bus-bitrate: None = the scenario's, 0 = off (instant delivery), else 10k..1M."""
    if value is None:
        return None
    if value == 0:
        return 0
    if not 10_000 <= value <= 1_000_000:
        raise UserError(f"--bus-bitrate: {value:g} is not a classic CAN bit rate "
                        "(10000 to 1000000 bit/s, or 0 for off)")
    return value


KILLS = ("kill_fw_at_s", "kill_plant_at_s")


def fault_items(sc, cli_faults) -> tuple[dict, dict]:
    """The scenario's bus faults, then the command line's on top; the kills apart
    ({kill_fw_at_s: seconds or None, kill_plant_at_s: ...})."""
    items = dict(sc.bus_faults)     # checked by the scenario loader, naming file and field
    items.update(faults.parse_fault_args(cli_faults))
    kills = {}
    for key in KILLS:
        kill = items.pop(key, None)
        if kill is None:
            kill = getattr(sc, key, None)
        if kill is not None:
            try:
                kill = float(kill)
            except (TypeError, ValueError):
                raise UserError(f"{key}: {kill!r} is not a number") from None
            if not 0 <= kill <= sc.run.duration_s:
                raise UserError(f"{key}: {kill:g} s is not within the run "
                                f"(0 to {sc.run.duration_s:g} s)")
        kills[key] = kill
    faults.check_names(items, hint=f"; {', '.join(KILLS)}; plant faults go in the scenario's "
                                   "[faults], see docs/safety.md")
    return {k: v for k, v in items.items() if k != "seed"} | (
        {"seed": items["seed"]} if "seed" in items else {}), kills
