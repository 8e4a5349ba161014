"""`hil compare`: the argparse side (the work is in compare.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from specfmt.outputs import output_dir

from .common import (check_axes, check_firmware, check_transient, common_flags, live_flags,
                     profile_name, with_live)
from ..errors import RunCut, UserError

COMPARE_EPILOG = """\
Runs the fuzzy and the classical firmware in lockstep (and the float oracle in a worker
process), then writes compare.md (every metric, the fuzzy/classical ratio with the effort ratio beside
it), metrics.json and eight figures into --out: fig6_reference.png, fig7_noise.png,
fig8_ex.png, fig9_ey.png, fig10_trajectories.png, gains.png, lyapunov.png and pareto.png
(RMS position error vs effort of the classical controller at its gains x s, s = 0.25 ... 4,
with the fuzzy and matched-effort runs), and prints the table.
"""


def add_parser(sub, help_line: str) -> None:
    c = sub.add_parser("compare", help=help_line,
                       description="Reproduce the paper's comparison on one scenario.",
                       epilog=COMPARE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    common_flags(c)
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
    from ..engine import add_flag
    add_flag(c)     # the matched-effort and front runs (the two compared runs: the bus's)
    live_flags(c)
    c.set_defaults(func=with_live(_compare_with))


def _compare_with(args, live) -> int:
    from ..bus import channel as bus
    from ..report import live_forward
    from ..run import runner
    from ..studies import bus_runs, compare
    check_transient(args)
    sc = runner.load_scenario(args.scenario)
    out = output_dir(args.out or Path("out") / sc.name, "--out")
    channel, interface = bus.resolve(args.channel, args.interface)
    kw = {} if args.transient_s is None else {"transient_s": args.transient_s}
    runner.gain_bounds(args.spec)       # the spec checked before any run (the oracle reads it too)
    check_axes(args)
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
                check_firmware(args, plan.where)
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
        check_firmware(args, interface)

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
                if not (sub / "metrics.json").is_file():     # no tick in both traces
                    raise RunCut(f"the {mode} run: {exc}") from None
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
          + (f", drive profile {profile_name(args)} (the float oracle and the matched-effort "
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
        from ..report import mcap_export
        path = mcap_export.export_compare(out, scenario=sc, table=args.table, spec=args.spec)
        print(f"hil compare: wrote {path}")
    if cut:
        raise RunCut("; ".join(f"the {mode} run was cut short: {how}" for mode, how in cut.items())
                     + f"; {out}/compare.md compares what ran (the common span)")
    return 0
