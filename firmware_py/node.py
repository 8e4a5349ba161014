"""fw-node: the controller node on a python-can bus (vcan0 for the simulated robot, can0 on
the real motor drives). Runs until SIGINT/SIGTERM, then prints a one-line summary.

Integer-only like the rest of the package: it waits with select.poll() on the bus's file
descriptor in integer milliseconds and reads with recv(timeout=0), and parses decimal
flags such as "0.25" into Q16 with integer string arithmetic.
"""
from __future__ import annotations

import argparse
import csv
import os
import signal
import sys
import time

from . import busio, cia402
from . import controller as ctl
from . import fx
from . import secoc
from . import wire

PROG = "fw-node"
VCAN_HINT = "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0"
POLL_MS = busio.POLL_MS         # longest wait for a frame before the timer work runs again
MAX_BATCH = 64                  # frames read before the native node answers
_DEFAULTS = ctl.FirmwareConfig()


class UsageError(Exception):
    """A mistake of the user's (flags, files, bus): reported in one line, exit status 2."""


def monotonic_us() -> int:
    return time.monotonic_ns() // 1000


def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v} is outside {lo}..{hi}")
        return v
    return parse


def _bounded(field: str):
    """A flag for a FirmwareConfig field, in the range the config itself declares."""
    lo, hi, _ = ctl.CONFIG_BOUNDS[field]
    return _int_in(lo, hi)


def _gain_q16(text: str) -> int:
    try:
        v = fx.parse_fixed(text, 16)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not 0 <= v <= fx.ONE_Q16:
        raise argparse.ArgumentTypeError(f"{text} is outside 0..1")
    return v


def build_parser() -> argparse.ArgumentParser:
    d = _DEFAULTS
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Run the integer-only fuzzy Lyapunov controller on a CAN bus. It answers "
                    "every WHEEL_ENC frame with one TORQUE_CMD, takes its reference segments, "
                    "origin and ARM/DISARM/REARM commands from the bus (protocol/robot.dbc, "
                    "docs/protocol.md) and reports its state in FW_STATUS. It starts DISARMED "
                    "and runs until SIGINT or SIGTERM.",
        epilog="Example: fw-node --channel vcan0 --table build/paper.flut --trace out/fw.csv\n"
               "A missing vcan0 is created with: " + VCAN_HINT + "\n"
               "(on a kernel without CAN, run the node inside `hil sandbox -- fw-node ...`).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    bus = p.add_argument_group("bus")
    bus.add_argument("--profile", choices=("native", "cia402"), default="native",
                     help="drive profile: native = WHEEL_ENC in, TORQUE_CMD out "
                          "(protocol/robot.dbc); cia402 = CANopen master of CiA 402 drives in "
                          "cyclic synchronous torque, two single-axis drives or one dual-axis "
                          "drive (--axes-per-node 2; docs/deploy.md; default: %(default)s)")
    bus.add_argument("--channel", default="vcan0",
                     help="CAN channel, e.g. vcan0 or can0 (default: %(default)s)")
    bus.add_argument("--interface", default="socketcan",
                     help="socketcan (the kernel's CAN socket, opened as fw-node-c opens it) "
                          "or another python-can interface: virtual, udp_multicast, ... "
                          "(default: %(default)s)")
    bus.add_argument("--bitrate", type=_int_in(10000, 8000000), default=None,
                     help="bit rate for interfaces that set it themselves (socketcan takes it "
                          "from `ip link`; default: the interface's own)")
    tab = p.add_argument_group("table")
    tab.add_argument("--table", default=None,
                     help="the gain table artifact (.flut) built by "
                          "`lut-gen build specs/paper_fis.toml -o build/paper.flut`; it also "
                          "holds the vehicle calibration, so the node cannot arm without it")
    tab.add_argument("--expect-spec-sha256", default=None, metavar="HEX",
                     help="refuse a table not built from the spec with this SHA-256 (as "
                          "`lut-gen inspect` prints it, or `sha256sum specs/paper_fis.toml`)")
    tab.add_argument("--allow-no-table", action="store_true",
                     help="start even without a usable table: the node then stays DISARMED and "
                          "reports fault BAD_TABLE (for bring-up of the bus)")
    ctrl = p.add_argument_group("controller")
    ctrl.add_argument("--mode", choices=ctl.MODE_NAMES, default=ctl.MODE_NAMES[d.mode],
                      help="gain mode reported until an ARM command selects one (FW_CMD.MODE "
                           "wins): fuzzy = gains from the table, classical = the fixed gains of "
                           "the calibration (default: %(default)s)")
    ctrl.add_argument("--stale-ticks", type=_bounded("stale_ticks"), default=d.stale_ticks,
                      help="ARMED and no WHEEL_ENC for this many control periods -> fault "
                           "STALE_ENCODER (default: %(default)s; raise it for lockstep runs on "
                           "a slow or loaded machine)")
    ctrl.add_argument("--lag-ticks", type=_bounded("lag_ticks"), default=d.lag_ticks,
                      help="ARMED and the WHEEL_ENC frames this many control periods behind "
                           "the node's own clock (each frame later than the periods it stands "
                           "for, added up since tick 0; a constant delay is no lag) -> fault "
                           "ENCODER_LAG, zero torque: a bus that cannot carry the loop delivers "
                           "them ever later (0 = off, as in lockstep runs, where the plant is "
                           "the clock; default: %(default)s)")
    ctrl.add_argument("--lag-tolerance-pct", type=_bounded("lag_tolerance_pct"),
                      default=d.lag_tolerance_pct,
                      help="a control period may take this much longer than the table's "
                           "without adding lag: the tolerance between the sender's clock and "
                           "the node's (default: %(default)s)")
    ctrl.add_argument("--telemetry-every", type=_bounded("telemetry_every"), default=d.telemetry_every,
                      help="send FW_STATUS, FW_TELEM_E, FW_TELEM_K, REF_ACK every N ticks "
                           "while ARMED (default: %(default)s)")
    g = ctrl.add_mutually_exclusive_group()
    g.add_argument("--pose-gain", type=_gain_q16, dest="pose_gain_q16", metavar="G",
                   help="x/y correction gain per POSE_FIX, 0..1: q += G (fix - q) "
                        f"(default: {d.pose_gain_q16}/65536 = 0.25)")
    g.add_argument("--pose-gain-q16", type=_bounded("pose_gain_q16"), dest="pose_gain_q16",
                   metavar="N", help="the same gain as an integer N/65536")
    g = ctrl.add_mutually_exclusive_group()
    g.add_argument("--pose-gain-theta", type=_gain_q16, dest="pose_gain_theta_q16",
                   metavar="G", help="heading correction gain per POSE_FIX, 0..1 "
                                     f"(default: {d.pose_gain_theta_q16}/65536 = 0.0625)")
    g.add_argument("--pose-gain-theta-q16", type=_bounded("pose_gain_theta_q16"), dest="pose_gain_theta_q16",
                   metavar="N", help="the same gain as an integer N/65536")
    ctrl.add_argument("--pose-spread-ticks", type=_bounded("pose_spread_ticks"), default=d.pose_spread_ticks,
                      help="apply each POSE_FIX correction in equal parts over N ticks (1 = at "
                           "once); spreading keeps the pose step out of the one-tick dv_c/dt of "
                           "law (19), which turns it into a torque spike (default: %(default)s)")
    ctrl.add_argument("--pose-gate-mm", type=_bounded("pose_gate_mm"), default=d.pose_gate_mm,
                      help="reject a POSE_FIX farther than this from the estimate in x or y as "
                           "an outlier (0 = accept all; default: %(default)s)")
    ctrl.add_argument("--pose-gate-limit", type=_bounded("pose_gate_limit"), default=d.pose_gate_limit,
                      help="this many rejected fixes in a row mean the estimate is lost: FAULT "
                           "POSE_LOST, zero torque (default: %(default)s)")
    ctrl.add_argument("--max-counter-jump", type=_bounded("max_counter_jump"), default=d.max_counter_jump,
                      help="a frame whose 4-bit counter steps by more than this is out of order "
                           "(reordered, replayed) and dropped; up to this, the frames between "
                           "count as lost (default: %(default)s)")
    ctrl.add_argument("--max-counts-per-tick", type=_bounded("max_counts_per_tick"),
                      default=d.max_counts_per_tick,
                      help="an encoder step larger than this per control period is a glitch: "
                           "FAULT ENCODER_JUMP, zero torque (default: %(default)s, 10 m/s with "
                           "the default encoder at 1 kHz)")
    sup = p.add_argument_group("supervision (docs/safety.md)")
    sup.add_argument("--tracking-window-mm", type=_bounded("tracking_window_mm"),
                     default=d.tracking_window_mm,
                     help="following-error window: |position error| above this for longer than "
                          "--tracking-time-ms is FAULT TRACKING_LOST with a controlled stop "
                          "(0 = no window; default: %(default)s)")
    sup.add_argument("--tracking-time-ms", type=_bounded("tracking_time_ms"),
                     default=d.tracking_time_ms,
                     help="how long the error may stay outside the window (default: %(default)s)")
    sup.add_argument("--speed-band-pct", type=_bounded("speed_band_pct"), default=d.speed_band_pct,
                     help="the torque is shaped over this top share of the table's wheel-speed "
                          "limit (max_wheel_speed_rad_s of the vehicle spec), falling to zero at "
                          "the limit (default: %(default)s)")
    sup.add_argument("--overspeed-margin-pct", type=_bounded("overspeed_margin_pct"),
                     default=d.overspeed_margin_pct,
                     help="a wheel this far above the limit is FAULT OVERSPEED with a controlled "
                          "stop (default: %(default)s)")
    sup.add_argument("--stop-full-torque-mrad-s", type=_bounded("stop_full_torque_mrad_s"),
                     default=d.stop_full_torque_mrad_s,
                     help="controlled stop: each wheel is braked at the full torque limit above "
                          "this wheel speed, proportionally below (default: %(default)s)")
    sup.add_argument("--stop-timeout-ms", type=_bounded("stop_timeout_ms"),
                     default=d.stop_timeout_ms,
                     help="a controlled stop not at standstill after this long ends with zero "
                          "torque (default: %(default)s)")
    ctrl.add_argument("--speed-window", type=_bounded("speed_window"), default=d.speed_window,
                      help="measured v, omega are the mean encoder speed over this many ticks "
                           "(1 = one-tick difference, quantized to 9.6 mm/s with the default "
                           "encoder; default: %(default)s)")
    ctrl.add_argument("--queue-depth", type=_bounded("queue_depth"), default=d.queue_depth,
                      help="reference segments held (default: %(default)s)")
    ctrl.add_argument("--ref-end", choices=ctl.REF_END_POLICIES, default=d.ref_end,
                      help="what happens when the last queued segment ends: fault = "
                           "REF_UNDERRUN (safe stop), hold = keep its final velocities, stop = "
                           "v_r = w_r = 0 at its last pose (default: %(default)s)")
    ctrl.add_argument("--status-period-us", type=_bounded("status_period_us"),
                      default=d.status_period_us,
                      help="FW_STATUS period while not ARMED, microseconds "
                           "(default: %(default)s = 10 Hz)")
    ctrl.add_argument("--counter-timeout-us", type=_bounded("counter_timeout_us"),
                      default=d.counter_timeout_us,
                      help="after this much silence of a frame id its next counter is accepted "
                           "whatever it is (a restarted sender; default: %(default)s)")
    sec = p.add_argument_group("authenticated commands (docs/protocol.md, docs/safety.md)")
    sec.add_argument("--key-file", default=None, metavar="F",
                     help="the node's 128-bit key, 32 hexadecimal digits: FW_CMD, REF_ORIGIN "
                          "and the reference segments must then be authenticated (SEC_AUTH) "
                          "and are refused otherwise, except DISARM. Without it commands are "
                          "not authenticated (the node says so at start-up)")
    sec.add_argument("--freshness-file", default=None, metavar="F",
                     help="with --key-file: where the node keeps its freshness ceiling across "
                          "restarts (a decimal number; created when missing), so that no frame "
                          "sent before a restart is accepted after it")
    sec.add_argument("--auth-fail-limit", type=_int_in(1, 65535), default=secoc.FAIL_LIMIT,
                     help="this many failed authentications within --auth-window-ms lock the "
                          "node out (default: %(default)s)")
    sec.add_argument("--auth-window-ms", type=_int_in(0, 4_000_000),
                     default=secoc.WINDOW_US // 1000,
                     help="the window the failures are counted in (default: %(default)s)")
    sec.add_argument("--auth-lockout-ms", type=_int_in(0, 4_000_000),
                     default=secoc.LOCKOUT_US // 1000,
                     help="how long a lockout lasts: nothing is verified, every secured frame "
                          "but DISARM is refused (default: %(default)s)")
    cia402.add_arguments(p)
    out = p.add_argument_group("output")
    out.add_argument("--trace", default=None, metavar="F.csv",
                     help="write one CSV row per control tick (integers, docs/contracts.md)")
    return p


def config_from_args(args) -> ctl.FirmwareConfig:
    d = _DEFAULTS
    return ctl.FirmwareConfig(
        mode=ctl.MODE_NAMES.index(args.mode), stale_ticks=args.stale_ticks,
        lag_ticks=args.lag_ticks, lag_tolerance_pct=args.lag_tolerance_pct,
        telemetry_every=args.telemetry_every,
        pose_gain_q16=d.pose_gain_q16 if args.pose_gain_q16 is None else args.pose_gain_q16,
        pose_gain_theta_q16=(d.pose_gain_theta_q16 if args.pose_gain_theta_q16 is None
                             else args.pose_gain_theta_q16),
        pose_spread_ticks=args.pose_spread_ticks, pose_gate_mm=args.pose_gate_mm,
        pose_gate_limit=args.pose_gate_limit, speed_window=args.speed_window,
        queue_depth=args.queue_depth, ref_end=args.ref_end,
        status_period_us=args.status_period_us, counter_timeout_us=args.counter_timeout_us,
        max_counter_jump=args.max_counter_jump, max_counts_per_tick=args.max_counts_per_tick,
        tracking_window_mm=args.tracking_window_mm, tracking_time_ms=args.tracking_time_ms,
        speed_band_pct=args.speed_band_pct, overspeed_margin_pct=args.overspeed_margin_pct,
        stop_full_torque_mrad_s=args.stop_full_torque_mrad_s,
        stop_timeout_ms=args.stop_timeout_ms)


def load_firmware(args, config) -> ctl.Firmware:
    data = None
    if args.table is None:
        if not args.allow_no_table:
            raise UsageError("--table is required (build one with `lut-gen build "
                             "specs/paper_fis.toml -o build/paper.flut`), or pass "
                             "--allow-no-table to start DISARMED with fault BAD_TABLE")
    else:
        try:
            with open(args.table, "rb") as f:
                data = f.read()
        except FileNotFoundError:
            if not args.allow_no_table:
                raise UsageError(f"table {args.table}: file not found (build it with `lut-gen "
                                 "build specs/paper_fis.toml -o build/paper.flut`)") from None
        except OSError as exc:
            if not args.allow_no_table:
                raise UsageError(f"table {args.table}: cannot read: {exc.strerror}") from None
    expect = None
    if args.expect_spec_sha256 is not None:
        try:
            expect = bytes.fromhex(args.expect_spec_sha256)
        except ValueError:
            expect = b""
        if len(expect) != 32:
            raise UsageError("--expect-spec-sha256 needs 64 hex digits")
    fw = ctl.Firmware(data, config, expect_spec_sha256=expect)
    if fw.table_error and not args.allow_no_table:
        raise UsageError(f"table {args.table} is unusable: {fw.table_error} "
                         "(--allow-no-table starts the node DISARMED with fault BAD_TABLE)")
    return fw


def open_bus(args):
    kwargs = {"interface": args.interface, "channel": args.channel}
    if args.bitrate is not None:
        kwargs["bitrate"] = args.bitrate
    try:
        if args.interface == "socketcan":       # the kernel's socket, as fw-node-c's
            from .socketcan import SocketcanBus
            return SocketcanBus(args.channel)
        import can
        return can.Bus(**kwargs)
    except Exception as exc:     # python-can raises OSError, CanError, ValueError, ImportError
        msg = f"cannot open CAN channel {args.channel!r} on interface {args.interface!r}: {exc}"
        if args.interface == "socketcan":
            msg += (f". If the channel does not exist, create it: {VCAN_HINT} "
                    "(a kernel without CAN support needs `hil sandbox -- fw-node ...`)")
        raise UsageError(msg) from None


class FreshnessFile:
    """The durable freshness ceiling (secoc.py): a decimal number in a file, replaced
    atomically (written beside, synced, renamed) so that a crash leaves the old or the new
    value, never half of one."""

    def __init__(self, path):
        self.path = path

    def read(self) -> int:
        try:
            with open(self.path, encoding="ascii") as f:
                text = f.read().strip()
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"freshness file {self.path}: cannot read: "
                             f"{getattr(exc, 'strerror', None) or exc}") from None
        if not text.isdigit() or int(text) > secoc.FV_MAX:
            raise UsageError(f"freshness file {self.path}: not a number in 0..4294967295")
        return int(text)

    def write(self, value: int) -> None:
        tmp = f"{self.path}.tmp"
        try:
            with open(tmp, "w", encoding="ascii") as f:
                f.write(f"{value}\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            raise UsageError(f"freshness file {self.path}: cannot write: {exc.strerror}") from None


def read_key(path) -> bytes:
    """The key of --key-file, or UsageError in one line (never showing the key)."""
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            text = f.read()
    except OSError as exc:
        raise UsageError(f"key file {path}: cannot read: {exc.strerror}") from None
    try:
        return secoc.parse_key(text)
    except ValueError as exc:
        raise UsageError(f"key file {path}: {exc}") from None


def setup_auth(args, fw) -> tuple["FreshnessFile | None", str]:
    """--key-file and --freshness-file: the key set, the ceiling moved ahead and made
    durable before the bus opens. Returns the file and the start-up line that says whether
    commands are authenticated (printed once the bus is open: a user error stays one
    line)."""
    if args.key_file is None:
        if args.freshness_file is not None:
            raise UsageError("--freshness-file needs --key-file")
        return None, (f"{PROG}: note: commands are not authenticated (no --key-file): any "
                      "node on the bus can arm this robot")
    if args.freshness_file is None:
        raise UsageError("--key-file needs --freshness-file F (where the node keeps its "
                         "freshness ceiling across restarts)")
    key = read_key(args.key_file)
    store = FreshnessFile(args.freshness_file)
    floor = store.read()
    reserved = min(floor + secoc.RESERVE_STEP, secoc.FV_MAX)
    store.write(reserved)
    fw.set_key(key, floor, reserved, fail_limit=args.auth_fail_limit,
               window_us=args.auth_window_ms * 1000, lockout_us=args.auth_lockout_ms * 1000)
    return store, (f"{PROG}: note: commands are authenticated (AES-128-CMAC, freshness above "
                   f"{floor})")


class Reserving:
    """A node of the loop whose core has a key: after each frame, the freshness ceiling is
    moved ahead (and made durable first) when half of it is used."""

    def __init__(self, node, fw, store: FreshnessFile):
        self._node, self._fw, self._store = node, fw, store

    def __getattr__(self, name):
        return getattr(self._node, name)

    def __setattr__(self, name, value):
        if name.startswith("_"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._node, name, value)

    def on_frame(self, arb_id, data, now_us):
        out = self._node.on_frame(arb_id, data, now_us)
        nxt = self._fw.auth.next_reserve()
        if nxt is not None:
            self._store.write(nxt)
            self._fw.auth.reserve(nxt)
        return out


class TraceWriter:
    """One CSV row per control tick, flushed as it is written: a node killed mid-run
    (SIGKILL, a crash) leaves every tick it ran on disk, so the harness can still merge
    the run up to there."""

    def __init__(self, path):
        try:
            self.f = open(path, "w", newline="", encoding="ascii")
        except OSError as exc:
            raise UsageError(f"trace {path}: cannot write: {exc.strerror}") from None
        self.w = csv.writer(self.f)
        self.w.writerow(ctl.TRACE_COLUMNS)

    def write(self, row) -> None:
        self.w.writerow(row)
        self.f.flush()

    def close(self) -> None:
        self.f.close()


class NativeNode:
    """The controller core as a node of the one loop (busio.run), as cia402.Cia402Firmware
    is: no start or shutdown frames, its timer work every POLL_MS, a trace row per frame
    that ran a tick. When the node fell behind (real-time runs on a slow machine), only the
    newest WHEEL_ENC of a backlog is worth a tick: the older ones' torques would come too
    late (the firmware sees the counter jump and accounts for the elapsed periods)."""

    max_batch = MAX_BATCH
    latest_only = wire.WHEEL_ENC
    error = None

    def __init__(self, fw: ctl.Firmware, trace=None):
        self.fw = fw
        self.trace = trace            # callable(row) or None

    def start(self, now_us: int):
        return []

    def poll(self, now_us: int):
        return self.fw.on_timer(now_us)

    def next_deadline_us(self, now_us: int) -> int:
        return now_us + POLL_MS * 1000

    def on_frame(self, arb_id: int, data: bytes, now_us: int):
        out = self.fw.on_frame(arb_id, data, now_us)
        row = self.fw.trace_row()
        if row is not None and self.trace is not None:
            self.trace(row)
        return out

    def shutdown_frames(self):
        return []


def run_node(bus, fw: ctl.Firmware, should_stop, trace=None, clock_us=monotonic_us) -> dict:
    """The native node on the one loop: frames from `bus` into `fw`, its answers back onto
    `bus`, the timer work every POLL_MS at most, until should_stop() is true. Returns
    counters."""
    return busio.run(bus, NativeNode(fw, trace.write if trace is not None else None),
                     should_stop, clock_us)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    stop = []

    def on_signal(signum, frame):
        stop.append(signum)

    # handlers first: a signal during start-up (imports, opening the bus) still ends cleanly
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    bus = trace = None
    try:
        config = config_from_args(args)
        fw = load_firmware(args, config)
        if fw.table_error:
            print(f"{PROG}: warning: no usable table ({fw.table_error}); staying DISARMED with "
                  "fault BAD_TABLE", file=sys.stderr, flush=True)
        node = _cia402_node(args, fw) if args.profile == "cia402" else None
        store, auth_note = setup_auth(args, fw)
        trace = TraceWriter(args.trace) if args.trace else None
        bus = open_bus(args)
        print(auth_note, file=sys.stderr, flush=True)
        if node is None:
            node_ = NativeNode(fw)
        else:
            node_ = node
        if store is not None:
            node_ = Reserving(node_, fw, store)
        node_.trace = trace.write if trace is not None else None
        stats = busio.run(bus, node_, lambda: bool(stop), monotonic_us)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if trace is not None:
            trace.close()
        if bus is not None:
            bus.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    if stats["bus_error"]:
        print(f"{PROG}: error: CAN bus {args.channel!r} failed: {stats['bus_error']}",
              file=sys.stderr)
    if node is not None:
        print(f"{PROG}: {node.summary()}", flush=True)
        if node.error:
            print(f"{PROG}: error: the drives' configuration: {node.error}", file=sys.stderr)
            return 2
    # skipped: udp_multicast datagrams that were no frame (fw-node-c's summary alike)
    print(f"{PROG}: {fw.summary()} rx={stats['rx']} tx={stats['tx']} "
          f"tx_errors={stats['tx_errors']} superseded={stats['superseded']} "
          f"skipped={stats['skipped']}", flush=True)
    return 1 if stats["bus_error"] else 0


def _cia402_node(args, fw):
    """The CiA 402 adapter around the core, or UsageError."""
    if fw.cal is None:
        raise UsageError("--profile cia402 needs a usable table: the drives' scaling comes "
                         "from its calibration")
    try:
        cfg = cia402.config_from_args(args, fw.cal)
    except ValueError as exc:
        raise UsageError(f"--profile cia402: {exc}") from None
    return cia402.Cia402Firmware(fw, cfg, lockstep=args.sync == "lockstep")
