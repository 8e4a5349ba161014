"""`hil run` and `hil compare`: the argparse side (the work is in runner.py / compare.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from specfmt.outputs import output_dir

from . import faults
from .errors import RunCut, UserError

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
output) or by a stall; 130 interrupted by Ctrl-C (SIGINT) or SIGTERM.

Where the kernel has no CAN (containers), run inside the sandbox:
  hil sandbox -- hil run --scenario scenarios/short_smoke.toml
or use --interface virtual (the same lockstep run in one process, on python-can's
virtual bus).
"""

COMPARE_EPILOG = """\
Runs the fuzzy and the classical firmware in lockstep (and the float oracle in a worker
process), then writes compare.md (every metric, the fuzzy/classical ratio with the effort ratio beside
it), metrics.json and eight figures into --out: fig6_reference.png, fig7_noise.png,
fig8_ex.png, fig9_ey.png, fig10_trajectories.png, gains.png, lyapunov.png and pareto.png
(RMS position error vs effort of the classical controller at its gains x s, s = 0.25 ... 4,
with the fuzzy and matched-effort runs), and prints the table.
"""


def _common(p, default_interface=None):
    p.add_argument("--scenario", required=True, type=Path,
                   help="scenario file, e.g. scenarios/paper_mixed.toml (docs/scenarios.md)")
    p.add_argument("--channel", default=None,
                   help="CAN channel (default: $HIL_CAN_CHANNEL or vcan0)")
    p.add_argument("--interface", default=default_interface,
                   choices=("socketcan", "virtual", "udp_multicast"),
                   help="socketcan: nodes as processes on a real socket (default, or "
                        "$HIL_CAN_INTERFACE); virtual: the in-process lockstep loop; "
                        "udp_multicast: nodes as processes on python-can's UDP multicast bus "
                        "(no kernel CAN needed; run it in a private network namespace, as "
                        "`hil sandbox --fallback udp` does, so nothing leaves the machine)")
    p.add_argument("--table", type=Path, default=Path("build/paper.flut"),
                   help="gain tables for fw-node (default: build/paper.flut, from "
                        "`lut-gen build specs/paper_fis.toml -o build/paper.flut`)")
    p.add_argument("--spec", type=Path, default=Path("specs/paper_fis.toml"),
                   help="the FIS spec the table was built from: k_max for the Lyapunov "
                        "monitor, and the float oracle's FIS; checked before the run, an "
                        "error if it does not load (default: specs/paper_fis.toml)")
    p.add_argument("--transient-s", type=float, default=None,
                   help="length of the start-up window for delay and settling time "
                        "(default: 5 s, see docs/metrics.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--mcap", action="store_true",
                   help="also write an MCAP recording for Foxglove into --out (run.mcap; a "
                        "comparison: compare.mcap with every run under its own topic prefix); "
                        "docs/foxglove.md")
    p.add_argument("--profile", default="native", choices=("native", "cia402"),
                   help="drive profile of fw-node and plant-sim: native (WHEEL_ENC/TORQUE_CMD) "
                        "or cia402 (emulated CiA 402 drives in cyclic synchronous torque, "
                        "docs/deploy.md); cia402 needs socketcan processes (default: native)")
    p.add_argument("--firmware", default="py", choices=("py", "c"),
                   help="the firmware: py = firmware_py (fw-node; default), c = firmware_c, "
                        "its C twin: fw-node-c over socketcan or udp_multicast (built with gcc "
                        "when missing), the C core through its binding with --interface "
                        "virtual; the native profile only (docs/deploy.md)")
    p.add_argument("--axes-per-node", type=int, choices=(1, 2), default=1,
                   help="cia402: 1 = a single-axis drive per wheel (default); 2 = one dual-axis "
                        "drive for both wheels: SYNC + 1 RPDO + 1 TPDO a cycle, the bus load "
                        "within 35 %% at 1 kHz (docs/protocol.md)")


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="one scenario, one controller, over CAN",
                       description="Run fw-node against plant-sim over CAN and measure.",
                       epilog=RUN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(p)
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
    _live_flags(p)
    p.set_defaults(func=_run)
    _compare_parser(sub)


def _live_flags(p) -> None:
    p.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve the run to Foxglove while it goes (Foxglove WebSocket on "
                        "127.0.0.1:PORT, default 8765, 0 = any free port): the topics of "
                        "--mcap; docs/foxglove.md")
    p.add_argument("--live-rate", type=float, default=100.0, metavar="HZ",
                   help="--live: the per-tick topics at this rate (default 100 Hz; 0 = every "
                        "tick, which costs the in-process loop more)")
    p.add_argument("--live-wait", type=float, default=0.0, metavar="S",
                   help="--live: wait up to S seconds for a viewer to subscribe before the "
                        "run starts (default 0: start at once)")
    p.add_argument("--live-linger", type=float, default=2.0, metavar="S",
                   help="--live: after the run, keep serving up to S seconds while a viewer "
                        "is subscribed, so that it gets what is still queued for it (default "
                        "2; a slow viewer can be thousands of messages behind)")


def _compare_parser(sub) -> None:
    c = sub.add_parser("compare", help="fuzzy vs classical on one scenario, report and figures",
                       description="Reproduce the paper's comparison on one scenario.",
                       epilog=COMPARE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(c)
    c.add_argument("--out", type=Path, default=None,
                   help="output folder (default: out/<scenario name>)")
    c.add_argument("--no-oracle", action="store_true",
                   help="skip the float oracle (it runs the FIS every tick, ~1 ms a tick)")
    c.add_argument("--sandbox", action="store_true",
                   help="run the two bus runs where a CAN socket can be had: on the host when "
                        "it has vcan0, else both at once in one `hil sandbox` guest (vcan0 and "
                        "vcan2) while the host does the in-process work; where no guest boots, "
                        "over python-can udp_multicast in private network namespaces (or in "
                        "process), saying so first, last and in compare.md")
    c.add_argument("--backend", default="auto",
                   help="with --sandbox: the sandbox backend (auto, host, uml, qemu, qemu-kvm, "
                        "qemu-tcg; default auto, see `hil sandbox --help`). With auto, where "
                        "the only guest that boots is QEMU/TCG (an emulated CPU), the bus runs "
                        "go over udp_multicast on the host instead; naming a backend forces it")
    c.add_argument("--no-matched", action="store_true",
                   help="skip the classical run at matched effort (a bracketing search of "
                        "in-process runs on the gain scale, ~2-4 runs)")
    from .engine import add_flag
    add_flag(c)     # the matched-effort and front runs (the two compared runs: the bus's)
    _live_flags(c)
    c.set_defaults(func=_compare)


def _check_transient(args):
    if args.transient_s is not None and not args.transient_s > 0:
        raise UserError("--transient-s must be > 0")


def _run(args) -> int:
    live = _Live(args)
    try:
        return _run_with(args, live)
    finally:
        live.close()


def _run_with(args, live) -> int:
    try:
        return _run_one(args, live)
    except (RunCut, KeyboardInterrupt):
        if args.mcap:           # what ran is written (hil.partial): its recording too
            _mcap_of_cut(args)
        raise


def _mcap_of_cut(args) -> None:
    from . import mcap_export, runner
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
    from . import bus, runner
    _check_transient(args)
    sc = runner.load_scenario(args.scenario)
    out = output_dir(args.out or Path("out") / sc.name / args.mode, "--out")
    channel, interface = bus.resolve(args.channel, args.interface)
    kw = {} if args.transient_s is None else {"transient_s": args.transient_s}
    kw["spec"] = args.spec
    items, kills = _fault_items(sc, args.fault)
    _check_axes(args)
    _check_firmware(args, interface)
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
        from . import mcap_export
        path = mcap_export.export_run(out, scenario=sc, table=args.table, spec=args.spec,
                                      trace=res["trace"], messages=res.get("messages"))
        print(f"hil run: wrote {path}")
    return 0


def _stall_timeout(args) -> float:
    from .runner import STALL_TIMEOUT_S
    if args.stall_timeout_s is None:
        return STALL_TIMEOUT_S
    if not args.stall_timeout_s > 0:
        raise UserError(f"--stall-timeout-s must be a positive number of seconds, not "
                        f"{args.stall_timeout_s:g}")
    return args.stall_timeout_s


def _check_firmware(args, interface) -> None:
    """--firmware c: fw-node-c is a process of the native profile on SocketCAN or
    udp_multicast (in process, --interface virtual, the C core runs through its binding)."""
    if args.firmware != "c":
        return
    if args.profile != "native":
        raise UserError("--firmware c has the native profile only: the CiA 402 profile runs "
                        "on fw-node (--firmware py)")


class _Live:
    """--live: open() starts the server and returns the feed for the run (None without
    --live); close() stops the server."""

    def __init__(self, args):
        self.args, self.server = args, None

    def check(self) -> None:
        """The --live flags, before anything else is read or started."""
        if self.args.live is not None:
            from . import live
            live.check_port(self.args.live)
            live.check_rate(self.args.live_rate)

    def open(self, sc, out, in_process: bool):
        a = self.args
        if a.live is None:
            return None
        from . import live, live_forward
        port, rate = live.check_port(a.live), live.check_rate(a.live_rate)
        linger = live.check_linger(a.live_linger)
        prefix = "/" + a.mode
        guest = live_forward.forwarding_dir()
        where = ""
        if guest is not None and not in_process:
            # a sandbox guest's loopback is its own: the host's hil sandbox serves the view,
            # following the folder (the host's) that the nodes write
            self.server = live_forward.GuestLive(guest, sc, prefix, rate, port, Path(out), linger)
            where = ", served on the host by hil sandbox"
        else:
            # the messages are built in a process of their own, off the loop's (and the
            # harness's) interpreter: in process it hands over its rows, else the child
            # follows the folder the nodes write
            self.server = live.LiveProcess(sc, prefix, rate, port, linger_s=linger,
                                           folder=None if in_process else Path(out))
            if guest is not None:
                where = (", inside the sandbox guest, out of the host's reach (run over "
                         "socketcan for a view served on the host)")
        feed = live.InProcessFeed(self.server) if in_process else self.server
        print(f"hil run: live view on {self.server.url()} (Foxglove: Open connection, "
              f"Foxglove WebSocket){where}", flush=True)
        if a.live_wait > 0 and not feed.wait_for_viewer(a.live_wait):
            print(f"hil run: no viewer within {a.live_wait:g} s, running", flush=True)
        return feed

    def open_run(self, sc, out, mode: str, in_process: bool):
        """hil compare: the feed of its `mode` run, each under its own prefix on one server
        (opened by the first); the oracle and the matched-effort runs are not served."""
        a = self.args
        if a.live is None:
            return None
        from . import live
        prefix = "/" + mode
        if self.server is None:
            port, rate = live.check_port(a.live), live.check_rate(a.live_rate)
            self.server = live.LiveProcess(sc, prefix, rate, port,
                                           linger_s=live.check_linger(a.live_linger))
            print(f"hil compare: live view on {self.server.url()} (Foxglove: Open connection, "
                  "Foxglove WebSocket): the fuzzy and classical runs as they go", flush=True)
        feed = live.RunView(self.server, prefix, None if in_process else Path(out))
        if a.live_wait > 0 and not self.server.wait_for_viewer(a.live_wait):
            print(f"hil compare: no viewer of {prefix} within {a.live_wait:g} s, running",
                  flush=True)
        return live.InProcessFeed(self.server) if in_process else feed

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None


def _check_axes(args):
    if args.axes_per_node != 1 and args.profile != "cia402":
        raise UserError("--axes-per-node is a setting of the cia402 profile: add --profile cia402")


def _profile_name(args) -> str:
    return "cia402" + (f" ({args.axes_per_node} axes per node)" if args.axes_per_node != 1 else "")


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


def _fault_items(sc, cli_faults) -> tuple[dict, dict]:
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


def _compare(args) -> int:
    live = _Live(args)
    try:
        return _compare_with(args, live)
    finally:
        live.close()


def _compare_with(args, live) -> int:
    from . import bus, bus_runs, compare, live_forward, runner
    _check_transient(args)
    sc = runner.load_scenario(args.scenario)
    out = output_dir(args.out or Path("out") / sc.name, "--out")
    channel, interface = bus.resolve(args.channel, args.interface)
    kw = {} if args.transient_s is None else {"transient_s": args.transient_s}
    runner.gain_bounds(args.spec)       # the spec checked before any run (the oracle reads it too)
    _check_axes(args)
    if interface == "virtual" and args.profile != "native":
        raise UserError("--profile cia402 runs fw-node and plant-sim as processes: it needs "
                        "socketcan (e.g. inside `hil sandbox -- hil compare ...`)")

    if args.live is not None and (args.sandbox or live_forward.forwarding_dir() is not None):
        raise UserError("hil compare --live serves runs on this machine's loopback: not its "
                        "runs in a sandbox guest yet (hil sandbox -- hil run --live serves one "
                        "run on the host)")
    if args.backend != "auto" and not args.sandbox:
        raise UserError(f"--backend {args.backend} chooses the sandbox of --sandbox: add --sandbox "
                        "(without it the runs go over --interface)")
    artifact = runner.load_artifact(args.table)   # the matched-effort runs use its calibration
    runner.warn_spec_mismatch(args.table, args.spec)
    if interface == "socketcan" and not args.sandbox:
        bus.check_socket(channel, "compare")    # before the oracle starts or a folder is made
    plan = None
    if args.sandbox:
        if args.interface == "virtual":
            raise UserError("--sandbox chooses the bus itself: leave out --interface virtual")
        log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
        plan = bus_runs.plan(args.backend, log=log,
                              socketcan_only=args.profile != "native")
        if plan.where in ("virtual", "udp_multicast"):
            try:
                _check_firmware(args, plan.where)
            except UserError as exc:
                raise UserError(f"{exc} ({plan.line})") from None
        if args.firmware == "c":
            runner.fw_node_c()          # built on the host, before a guest runs it
        if plan.where == "virtual":
            interface = "virtual"
            if args.profile != "native":
                raise UserError(f"--profile cia402 needs processes on a bus: {plan.line}")
        elif plan.where == "host":
            interface = "socketcan"
        else:
            bus_runs.start(plan, args, out, log)
    else:
        _check_firmware(args, interface)

    cut = {}        # mode -> how a run cut short ended: the comparison goes on with what ran

    def run_fn(mode):
        sub = out / mode
        if plan is not None and plan.thread is not None:
            res = bus_runs.result(plan, mode, out)
        elif interface == "virtual":
            return runner.run_inprocess(args.scenario, mode, table=args.table, out=sub,
                                        link="virtual", spec=args.spec,
                                        firmware=args.firmware,
                                        live=live.open_run(sc, sub, mode, True), **kw)
        else:
            try:
                res = runner.run_processes(args.scenario, mode, channel=channel,
                                           interface=interface, table=args.table, out=sub,
                                           progress=not args.no_progress, spec=args.spec,
                                           profile=args.profile,
                                           axes_per_node=args.axes_per_node,
                                           firmware=args.firmware,
                                           live=live.open_run(sc, sub, mode, False), **kw)
            except RunCut as exc:
                print(f"hil compare: the {mode} run: {exc}", file=sys.stderr, flush=True)
                res = bus_runs.load_run(sub)
            except UserError as exc:
                raise UserError(f"the {mode} run: {exc}") from None
        if bus_runs.cut_short(res):
            cut[mode] = bus_runs.cut_short(res)
        return res

    where = "in-process virtual bus" if interface == "virtual" else f"{interface} {channel}"
    if plan is not None:
        where = plan.line
    if args.firmware == "c":
        where += (", firmware_c (the float oracle, the classical front and matched effort: "
                  "firmware_py)")
    print(f"hil compare: {sc.name} over {where}"
          + (f", drive profile {_profile_name(args)} (the float oracle and the matched-effort "
             "classical run in-process, native)" if args.profile == "cia402" else ""))
    res = compare.compare(sc, run_fn, out, with_oracle=not args.no_oracle,
                          progress=not args.no_progress, artifact=artifact,
                          with_matched=not args.no_matched, fis_spec=str(args.spec),
                          bus_note=plan.line if plan is not None else None,
                          engine=args.engine, **kw)
    print(res["table"])
    print(f"wrote {out}/compare.md, metrics.json and {len(res['figures'])} figures "
          f"({', '.join(p.name for p in res['figures'])})")
    if plan is not None:
        print(f"hil compare: {plan.line}")
    if args.mcap:
        from . import mcap_export
        path = mcap_export.export_compare(out, scenario=sc, table=args.table, spec=args.spec)
        print(f"hil compare: wrote {path}")
    if cut:
        raise RunCut("; ".join(f"the {mode} run was cut short: {how}" for mode, how in cut.items())
                     + f"; {out}/compare.md compares what ran (the common span)")
    return 0
