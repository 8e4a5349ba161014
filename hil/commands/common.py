"""What `hil run` and `hil compare` share on the command line: the flags of a run over the
bus, the live view (--live), and the checks of the firmware and profile flags."""
from __future__ import annotations

from pathlib import Path

from ..errors import UserError


def common_flags(p, default_interface=None):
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


def live_flags(p) -> None:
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


def check_transient(args):
    if args.transient_s is not None and not args.transient_s > 0:
        raise UserError("--transient-s must be > 0")


def check_firmware(args, interface) -> None:
    """--firmware c: fw-node-c is a process of the native profile on SocketCAN or
    udp_multicast (in process, --interface virtual, the C core runs through its binding)."""
    if args.firmware != "c":
        return
    if args.profile != "native":
        raise UserError("--firmware c has the native profile only: the CiA 402 profile runs "
                        "on fw-node (--firmware py)")


def with_live(verb):
    """The verb's func: verb(args, live) with its Live, the server stopped however it ends."""
    def func(args) -> int:
        live = Live(args)
        try:
            return verb(args, live)
        finally:
            live.close()
    return func


class Live:
    """--live: open() starts the server and returns the feed for the run (None without
    --live); close() stops the server."""

    def __init__(self, args):
        self.args, self.server = args, None

    def check(self) -> None:
        """The --live flags, before anything else is read or started."""
        if self.args.live is not None:
            from ..report import live
            live.check_port(self.args.live)
            live.check_rate(self.args.live_rate)

    def open(self, sc, out, in_process: bool):
        a = self.args
        if a.live is None:
            return None
        from ..report import live, live_forward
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
        from ..report import live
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


def check_axes(args):
    if args.axes_per_node != 1 and args.profile != "cia402":
        raise UserError("--axes-per-node is a setting of the cia402 profile: add --profile cia402")


def profile_name(args) -> str:
    return "cia402" + (f" ({args.axes_per_node} axes per node)" if args.axes_per_node != 1 else "")
