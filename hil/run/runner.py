"""`hil run`: one scenario, one controller mode, fw-node and plant-sim as separate processes
on a CAN socket, the harness on the same bus recording every frame.

    DIR/bus.log       every frame, candump log format (canplayer / cantools readable)
    DIR/bus.blf       the same, Vector BLF
    DIR/fw_trace.csv  fw-node's own trace (integers, docs/contracts.md)
    DIR/plant_trace.csv
    DIR/trace.csv     the merged per-tick trace (hil.report.trace.COLUMNS)
    DIR/metrics.json  docs/metrics.md
    DIR/fw-node.out, DIR/plant-sim.out   what the nodes printed

With --interface virtual the nodes cannot be processes (python-can's virtual bus does not
cross processes): the run is then the in-process lockstep loop (hil.run.inprocess) on a virtual
bus, same outputs."""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import can
import numpy as np

from ..bus import wire
from ..report import analysis, buslog, lyapunov, metrics, trace as trace_mod
from . import fw_config, partial, procs, session, stall
from ..errors import UserError
# runner.load_scenario: the harness's one reader
from ..scenarios import load_scenario  # noqa: F401
from .fw_config import LOCKSTEP_TIMEOUT_MS
from .fw_config import needs_own_clock as clocked  # noqa: F401 (runner.clocked)
from .setup import FAULTY_LOCKSTEP_TIMEOUT_MS
from .setup import c_firmware, check_table, load_artifact  # noqa: F401 (runner's names)

DEFAULT_TABLE = Path("build/paper.flut")
CLOCKS = ("lockstep", "realtime")
FIRMWARES = ("py", "c")         # fw-node (firmware_py) or fw-node-c (firmware_c)


def fw_node_c() -> Path:
    """fw-node-c's path, built when missing or stale; a UserError where it cannot be."""
    from firmware_c.node_c import NodeCError, executable
    try:
        return executable()
    except NodeCError as exc:
        raise UserError(f"--firmware c: {exc}") from None


# Lockstep: the plant waits LOCKSTEP_TIMEOUT_MS for a tick's TORQUE_CMD (hil.run.fw_config)
# seconds without a plant tick, counted by hil.run.stall (not the wall clock), before a run over
# the bus is stopped as stalled
STALL_TIMEOUT_S = 10.0


def firmware_flags(sc, clock: str = "lockstep",
                   lockstep_timeout_ms: float = LOCKSTEP_TIMEOUT_MS) -> list[str]:
    """The scenario's [firmware] table and run settings as fw-node flags."""
    flags = []
    for key, val in fw_config.settings(sc, clock, lockstep_timeout_ms).items():
        flags += [f"--{key.replace('_', '-')}", str(val)]
    return flags


DEFAULT_SPEC = Path("specs/paper_fis.toml")


def gain_bounds(spec_path=DEFAULT_SPEC) -> lyapunov.GainBounds:
    """k_max of Theorem III.1: the top of each output's range in the FIS spec the table was
    built from. A spec that is missing or does not load is the user's to fix (a UserError
    naming the file and field), not a bound check silently reported as held."""
    from specfmt.fis_spec import load_spec
    from specfmt.specfile import SpecError
    p = Path(spec_path)
    if not p.is_file():
        raise UserError(f"FIS spec {p} not found (it gives k_max for the Lyapunov monitor; "
                        "give --spec, e.g. specs/paper_fis.toml from the repository root)")
    try:
        spec = load_spec(p)
    except SpecError as exc:
        raise UserError(str(exc)) from None
    hi = {o.name: o.hi for o in spec.outputs}
    missing = [n for n in ("kx", "ky", "kth") if n not in hi]
    if missing:
        raise UserError(f"FIS spec {p} is not the controller's (no output {', '.join(missing)}): "
                        "k_max of the Lyapunov monitor needs kx, ky, kth; give --spec with the "
                        "spec the table was built from")
    return lyapunov.GainBounds(hi["kx"], hi["ky"], hi["kth"])


def warn_spec_mismatch(table, spec_path=DEFAULT_SPEC, prog: str = "hil") -> bool:
    """A table built from another spec than --spec (SHA-256 of the spec file, as lut-gen
    eval and verify compare them): one warning line, since k_max and the float oracle
    come from --spec. True when they differ."""
    import hashlib
    art = load_artifact(table)
    try:
        want = hashlib.sha256(Path(spec_path).read_bytes()).digest()
    except OSError:
        return False                    # gain_bounds says what is wrong with it
    if want == bytes(art.spec_sha256):
        return False
    print(f"{prog}: warning: table {table} was not built from {spec_path} (SHA-256 differs): "
          "k_max and the float oracle come from that spec; give --spec with the table's own "
          "spec", file=sys.stderr)
    return True


def finish(out: Path, sc, fw: dict, plant: dict, messages, extra: dict, spec=DEFAULT_SPEC,
           transient_s: float = analysis.TRANSIENT_S, cut: dict | None = None) -> dict:
    """Merge the traces, compute the metrics, write trace.csv and metrics.json. cut: why
    the run was cut short (hil.run.partial), None for a run that ended by itself."""
    dt = sc.control_period_s
    if len(fw.get("tick", ())) == 0 or len(plant.get("tick", ())) == 0:
        raise UserError(f"the run produced no ticks (see {out}/fw-node.out and {out}/plant-sim.out)")
    # a fault the firmware reported without a trace row (its timer's guard, between ticks):
    # the trace ends at its last row, as at a traced fault
    seen = list(extra.get("firmware_faults_seen") or ())
    untraced = bool(seen) and not np.any(np.asarray(fw["fault"], dtype=float) != 0)
    tr = trace_mod.merge(fw, plant, sc.reference(), dt, through_plant_end=cut is None,
                         faults_seen=seen)
    trace_mod.write_csv(tr, out / "trace.csv")
    m = analysis.run_metrics(tr, dt, sc.vehicle.torque_limit_nm, messages,
                             bounds=gain_bounds(spec), transient_s=transient_s)
    # The merged trace holds the ticks both nodes traced; a firmware that faulted (e.g. a
    # real-time run it could not keep up with) stops tracing, the plant runs on. Count the
    # plant's misses over all its ticks, and say how many ticks each node ran.
    m["timing"]["deadline_misses"] = int(np.nansum(plant["missed"]))
    m["plant_ticks"] = int(len(plant["tick"]))
    m["firmware_ticks"] = int(len(fw["tick"]))
    m["end"] = analysis.run_end(tr, sc.n_ticks, dt, plant=plant, cut=cut,
                                faults_seen=seen if untraced else ())
    if messages is not None:
        # cut short, the plant may have ticked on without its peer (and, the firmware
        # gone, run its drive watchdog's ticks off the bus): the merged ticks must be there
        m["bus_log"] = log_completeness(messages, m["plant_ticks"],
                                        at_least=m["ticks"] if cut is not None else None)
        if extra.get("runner") == "processes" and "bus_faults" in extra:
            # the recorder is on the firmware's side of the faulty gateway: the frames the
            # faults took never reach it, a shortfall that is the faults', not the log's
            m["bus_log"]["complete"] = None
            m["bus_log"]["note"] = ("recorded on the firmware's side of the faulty gateway: "
                                    "frames the faults took are not in it")
        elif not m["bus_log"]["complete"]:
            print(f"hil: warning: the bus log misses frames ({m['bus_log']['wheel_enc_recorded']} "
                  f"of {m['plant_ticks']} WHEEL_ENC recorded): bus load and latencies are from "
                  "an incomplete log; the traces are complete", file=sys.stderr)
    m = {"scenario": sc.name, **extra, **m}
    (out / "metrics.json").write_text(json.dumps(metrics.clean_json(m), indent=2, sort_keys=True,
                                                 allow_nan=False) + "\n")
    return {"trace": tr, "metrics": m, "messages": messages}


def finish_cut(out: Path, sc, fw: dict, plant: dict, messages, extra: dict, cut: dict,
               spec=DEFAULT_SPEC, transient_s: float = analysis.TRANSIENT_S):
    """A run cut short (hil.run.partial): write what ran as finish() does, marked with `cut`,
    then raise what ends it (KeyboardInterrupt, RunCut, or UserError when nothing ran)."""
    try:
        res = finish(out, sc, fw, plant, messages, extra, spec, transient_s, cut=cut)
    except Exception as exc:    # noqa: BLE001 - too little ran to merge: the raw files stay
        partial.conclude(cut, None, out, str(exc), plant_ticks=len(plant.get("tick", ())))
    partial.conclude(cut, res["metrics"], out)


def _clear_results(out: Path) -> None:
    """A run's results from an earlier run in the same folder go before this one starts:
    a run that fails must not leave them looking like its own."""
    for name in ("trace.csv", "metrics.json", "fw_trace.csv", "plant_trace.csv"):
        (out / name).unlink(missing_ok=True)


class _Progress:
    """A tqdm bar on stderr (when enabled) that also counts ticks for an on_tick hook. Where
    stderr is no terminal (a log file, a CI job, a sandbox guest's output) a bar is a stream
    of carriage returns: there a plain line every tenth of the run says how far it is."""

    def __init__(self, total, enabled, desc):
        self.bar = None
        self.ticks = 0
        self.on_tick = None
        self.total, self.desc, self.lines, self.next_line = total, desc, False, 0
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit="tick", file=sys.stderr,
                            mininterval=0.5, leave=False)
        elif enabled and total:
            self.lines, self.next_line, self.t0 = True, total // 10, time.monotonic()

    def update(self, n):
        self.ticks += n
        if self.on_tick is not None:
            self.on_tick(self.ticks)
        if self.bar is not None:
            self.bar.update(n)
        elif self.lines and self.ticks >= self.next_line:
            print(f"{self.desc}: tick {self.ticks}/{self.total} "
                  f"({time.monotonic() - self.t0:.0f} s)", file=sys.stderr, flush=True)
            self.next_line += max(1, self.total // 10)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_processes(scenario_path, mode: str, *, clock="lockstep", channel="vcan0",
                  interface="socketcan", table=DEFAULT_TABLE, out="out/run", progress=True,
                  node_timeout_s=10.0, startup_timeout_s: float | None = None,
                  transient_s: float = analysis.TRANSIENT_S,
                  lockstep_timeout_ms: float | None = None, spec=DEFAULT_SPEC,
                  record: bool = True, faults: dict | None = None,
                  plant_channel: str = "vcan1", kill_fw_at_s: float | None = None,
                  kill_plant_at_s: float | None = None, profile: str = "native",
                  axes_per_node: int = 1, live=None, firmware: str = "py",
                  stall_timeout_s: float = STALL_TIMEOUT_S) -> dict:
    """record=False: no bus log, and the harness's socket takes only the frames it acts on
    (a kernel filter), so the harness costs the loop nothing: for rate measurements. The
    metrics then lack bus load and latencies.

    faults ({name: value}, hil/bus/faults.py; None: the scenario's own [faults], so that every
    command that runs the scenario applies them): the plant goes on `plant_channel` and a
    `hil gateway` forwards between the two buses through the faults; the recorder stays on
    the firmware's side. kill_fw_at_s / kill_plant_at_s: SIGKILL fw-node / plant-sim when
    the plant's clock passes it.
    lockstep_timeout_ms: how long the plant waits for a tick's torque (default 2000 ms, a
    loaded machine is no fault; 50 ms with bus faults, where frames are lost on purpose).

    A run cut short (Ctrl-C or SIGTERM, a node that dies, a stall) still writes trace.csv
    and metrics.json for the ticks both nodes traced, marked interrupted with the cause
    (hil.run.partial), then raises: KeyboardInterrupt, RunCut, or UserError if nothing ran.

    axes_per_node (cia402): 2 = one dual-axis drive for both wheels.
    live: a hil.report.live.FolderFeed on `out`, started once the bus log is open, stopped at
    the end (it follows the node traces and the log as they are written).

    firmware: "py" = fw-node (firmware_py), "c" = fw-node-c (firmware_c; SocketCAN and the
    native profile only), with the same flags.

    stall_timeout_s: a run with no plant tick for this long, while its nodes sleep and the
    harness is on time (hil.run.stall: a starved run is not cut), is stopped as stalled."""
    from ..bus.channel import open_bus
    sc = load_scenario(scenario_path)
    if faults is None:
        faults = dict(sc.bus_faults) if sc.bus_fault_spec.active else None
    if lockstep_timeout_ms is None:
        lockstep_timeout_ms = FAULTY_LOCKSTEP_TIMEOUT_MS if faults else LOCKSTEP_TIMEOUT_MS
    if clock not in CLOCKS:
        raise UserError(f"unknown clock {clock!r} (use lockstep or realtime)")
    if firmware not in FIRMWARES:
        raise UserError(f"unknown firmware {firmware!r} (use py or c)")
    if firmware == "c" and profile != "native":
        raise UserError("fw-node-c (--firmware c) runs the native profile only")
    load_artifact(table)            # a bad table or spec: an error before anything is written
    gain_bounds(spec)
    table = check_table(table)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fw_trace, plant_trace = out / "fw_trace.csv", out / "plant_trace.csv"
    _clear_results(out)

    # the recorder hears the harness's own frames back: socketcan when asked to, and
    # udp_multicast always (python-can cannot be asked, but the kernel loops a multicast
    # datagram back to every member socket of the group, the sender's own among them)
    bus = open_bus(channel, interface, record_all=True,
                   receive_own_messages=record and interface != "udp_multicast")
    reader = can.BufferedReader()
    writers = []
    if record:
        writers = [_Serialized(can.Logger(str(out / "bus.log"))),
                   _Serialized(can.Logger(str(out / "bus.blf")))]
    else:
        bus.set_filters([{"can_id": wire.frame_id(n), "can_mask": 0x7FF, "extended": False}
                         for n in (wire.REF_ACK, wire.FW_STATUS, wire.PLANT_STATUS,
                                   "SEC_STATUS")])
    notifier = can.Notifier(bus, [reader, *writers])
    if live is not None:
        live.start()
    bar = _Progress(sc.n_ticks, progress, f"{sc.name} {mode}")
    py = sys.executable
    fw_cmd = [py, "-P", "-m", "firmware_py"] if firmware == "py" else [str(fw_node_c())]
    fw_argv = [*fw_cmd, "--channel", channel, "--interface", interface,
               "--table", str(table), "--trace", str(fw_trace),
               *firmware_flags(sc, clock)]   # stale: the generous default
    key = None
    if sc.key_file is not None:
        from ..bus.secoc import read_key_file
        key = read_key_file(sc.key_file)
        # the firmware's freshness ceiling lives beside the run's results: a second run
        # into the same folder goes on above the first one's
        fw_argv += ["--key-file", sc.key_file, "--freshness-file", str(out / "fw.freshness")]
    plant_ch = plant_channel if faults else channel
    plant_argv = [py, "-P", "-m", "plant_sim", "--channel", plant_ch, "--interface", interface,
                  "--scenario", str(scenario_path), "--mode", clock, "--trace", str(plant_trace),
                  "--lockstep-timeout-ms", f"{lockstep_timeout_ms:g}",
                  "--give-up-s", f"{PLANT_GIVE_UP_S:g}"]
    if profile == "cia402":
        fw_extra, plant_extra = cia402_flags(sc, clock, lockstep_timeout_ms, axes_per_node)
        fw_argv += fw_extra
        plant_argv += plant_extra
    elif profile != "native":
        raise UserError(f"unknown drive profile {profile!r} (use native or cia402)")
    elif axes_per_node != 1:
        raise UserError("axes per node is a cia402 setting: it needs --profile cia402")
    children_box = {}

    def plant_done() -> bool:
        """plant-sim exits 0 right after FINISHED: if that frame was lost, this says it."""
        ch = children_box.get("c")
        p = ch.procs.get("plant-sim") if ch else None
        return p is not None and p.poll() == 0

    stop = procs.StopRequest()
    polled = [0.0]

    def alive() -> None:
        """Between frames: a stop asked for, or a node that died (plant-sim exits 0 when
        it has finished). The children are polled every 50 ms, not at every frame."""
        stop.check()
        ch, now = children_box.get("c"), time.monotonic()
        if ch is not None and now - polled[0] >= 0.05:
            polled[0] = now
            ch.check_alive(normal_exit=("plant-sim",))

    def node_pids():
        ch = children_box.get("c")
        return [p.pid for p in ch.procs.values() if p.poll() is None] if ch is not None else []

    busy = stall.busy_check(reader, node_pids)

    sess = session.Session(bus.send, reader.get_message, sc.segments, sc.reference_origin(), mode,
                           node_timeout_s=node_timeout_s, progress=bar, n_ticks=sc.n_ticks,
                           plant_done=plant_done, alive=alive, busy=busy,
                           stall_timeout_s=stall_timeout_s,
                           startup_timeout_s=startup_timeout() if startup_timeout_s is None
                           else startup_timeout_s, key=key)

    def start_children(children):
        if faults:
            children.start("gateway", [py, "-P", "-m", "hil", "gateway", "--left", channel,
                                       "--right", plant_ch, "--interface", interface,
                                       *[f"--fault={k}={v}" for k, v in faults.items()]],
                           out / "gateway.out")
            _wait_ready(children, "gateway", out / "gateway.out", check=alive)
        children.start("fw-node", fw_argv, out / "fw-node.out")
        children.start("plant-sim", plant_argv, out / "plant-sim.out")

    # a stop asked for while the results are written waits for them (a second one does not)
    with stop:
        t_wall = time.monotonic()
        try:
            with procs.Children() as children:
                children_box["c"] = children
                kills = {"fw-node": kill_fw_at_s, "plant-sim": kill_plant_at_s}
                bar.on_tick = _killer(children, {name: int(at / sc.control_period_s)
                                                 for name, at in kills.items() if at is not None})
                cut = _run_session(sess, lambda: start_children(children), stop)
                # a run cut before it was armed has no tick to record: no plant reaction to
                # wait for, and only what is already queued to read
                armed = sess.t_armed is not None
                if (armed and cut is not None and cut.get("node") == "fw-node"
                        and "plant-sim" in children.procs):
                    # the plant's own reaction to a lost controller belongs to the record:
                    # its drive watchdog zeroes the torque, then it gives up (PLANT_GIVE_UP_S)
                    children.wait_exit("plant-sim",
                                       PLANT_GIVE_UP_S + lockstep_timeout_ms / 1e3 + 2.0,
                                       give_up=lambda: stop.requested is not None)
                if record:
                    sess.drain(echoed=True, timeout_s=30.0 if armed else 1.0)
        finally:
            bar.close()
            notifier.stop()     # also stops (flushes and closes) the log writers
            bus.shutdown()
            if live is not None:
                live.stop()
        wall = time.monotonic() - t_wall
        fw, plant = _node_trace(fw_trace), _node_trace(plant_trace)
        messages = buslog.read_log(out / "bus.log") if record else None
        gateway = _gateway_counters(out / "gateway.out") if faults else None
        extra = {"mode": mode, "clock": clock, "can_bus": f"{interface} {channel}", "runner": "processes",
                 "profile": profile,
                 **({"axes_per_node": axes_per_node} if profile == "cia402" else {}),
                 "wall_time_s": wall, "firmware_faults_seen": sess.faults_seen,
                 "loop_wall_s": sess.loop_wall_s(),
                 **({"bus_faults": gateway} if gateway is not None else {})}
        if cut is not None:
            finish_cut(out, sc, fw, plant, messages, extra, cut, spec, transient_s)
        res = finish(out, sc, fw, plant, messages, extra, spec, transient_s)
    if stop.requested is not None:
        raise KeyboardInterrupt         # asked to stop as the run ended: written, complete
    return res


def cia402_flags(sc, clock: str, lockstep_timeout_ms: float,
                 axes_per_node: int = 1) -> tuple[list[str], list[str]]:
    """(fw-node flags, plant-sim flags) of the CiA 402 profile. The firmware is the SYNC
    producer; in lockstep the drives' answers pace it, and a wall-clock gap is no plant
    time, so every wall-clock guard of the profile gets the lockstep's slack
    (docs/deploy.md): the drives' SYNC watchdog, the firmware's wait for a cycle's TPDOs
    (a firmware-side miss costs the lockstep one period: TPDOs carry no SYNC number), its
    wait for the drives to enable at ARM (one controlword a cycle: on a loaded one-CPU
    guest a cycle takes 100 ms, and a few of them outlast the 500 ms default) and, longer,
    its stale check."""
    fw = ["--profile", "cia402", "--sync", "lockstep" if clock == "lockstep" else "clock"]
    plant = ["--profile", "cia402"]
    if axes_per_node != 1:
        fw += ["--axes-per-node", str(axes_per_node)]
        plant += ["--axes-per-node", str(axes_per_node)]
    if clock == "lockstep":
        slack_ms = max(1000.0, 10 * lockstep_timeout_ms)
        plant += ["--sync-timeout-ms", f"{slack_ms:g}"]
        fw += ["--tpdo-timeout-us", str(int(slack_ms * 1000)),
               "--enable-timeout-us", str(int(slack_ms * 1000))]
        if "stale_ticks" not in sc.firmware:
            fw += ["--stale-ticks", str(int(math.ceil(2 * slack_ms / (sc.control_period_s * 1e3))))]
    return fw, plant


def _gateway_counters(path: Path) -> dict | None:
    """The gateway's fault counters (its last output line, at exit), None if it wrote none."""
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
        return json.loads(lines[-1]) if lines else None
    except (OSError, ValueError):
        return None


def _run_session(sess, start_children, stop) -> dict | None:
    """Start the nodes and run the session to FINISHED, then DISARM whatever happened (with
    the plant gone, the firmware stops at once). None when the run finished, else why it
    was cut short (hil.run.partial)."""
    try:
        start_children()
        sess.start()
        sess.wait_finished()
        return None
    except KeyboardInterrupt:
        return partial.interrupted(stop.requested)
    except procs.ChildDied as exc:
        return partial.died(exc)
    except UserError as exc:
        return partial.failed(exc)
    finally:
        try:
            sess.stop()
        except can.CanError:
            pass


class _Serialized(can.Listener):
    """A log writer fed from two threads (the notifier's and the harness's own sends)."""

    def __init__(self, inner):
        import threading
        self.inner, self.lock = inner, threading.Lock()

    def on_message_received(self, msg):
        with self.lock:
            self.inner.on_message_received(msg)

    def stop(self):
        with self.lock:
            self.inner.stop()


def startup_timeout() -> float:
    """How long a node may take to come up: $HIL_STARTUP_TIMEOUT_S, else 120 s (an emulated
    guest imports python-can and numpy for tens of seconds; a node that dies is seen at
    once, so the bound only matters for a node that hangs)."""
    try:
        return float(os.environ.get("HIL_STARTUP_TIMEOUT_S", "") or STARTUP_TIMEOUT_S)
    except ValueError:
        raise UserError("HIL_STARTUP_TIMEOUT_S must be a number of seconds") from None


STARTUP_TIMEOUT_S = 120.0
# plant-sim's --give-up-s under the harness: after this long without a TORQUE_CMD it lets
# its drive watchdog zero the torque and exits (5). The harness waits that long (and a
# lockstep timeout more) for it when fw-node has died mid-run.
PLANT_GIVE_UP_S = 5.0


def _node_trace(path: Path) -> dict:
    """A node's trace as far as it got ({} if it wrote none or not even its header)."""
    try:
        return trace_mod.read_csv(path)
    except (OSError, ValueError):
        return {}


def _wait_ready(children, name, log_path, timeout_s: float | None = None, check=None) -> None:
    """Until the child prints READY. A child that exits is reported at once; the timeout
    counts only while it sleeps (stall.Patience): a start slowed by a loaded machine is
    not taken for a hung one."""
    timeout_s = startup_timeout() if timeout_s is None else timeout_s
    pid = children.procs[name].pid
    patience = stall.Patience(timeout_s, lambda: stall.runnable([pid]))
    while b"READY" not in Path(log_path).read_bytes():
        children.check_alive()
        if check is not None:
            check()
        if patience.expired():
            raise UserError(f"{name} did not start: no READY within {timeout_s:g} s in which "
                            "it was not busy")
        time.sleep(0.05)


def _killer(children, at_ticks: dict):
    """A progress hook that kills children (SIGKILL: no clean exit) once the plant's tick
    passes each one's tick ({name: tick}); None when there is nothing to kill."""
    if not at_ticks:
        return None

    def hook(tick: int) -> None:
        for name, at_tick in at_ticks.items():
            p = children.procs.get(name)
            if tick >= at_tick and p is not None and p.poll() is None:
                p.kill()
    return hook


def log_completeness(messages, plant_ticks: int, at_least: int | None = None) -> dict:
    """Did the recorder see every tick? (WHEEL_ENC frames in the log vs the plant's ticks;
    with the cia402 profile, the SYNCs the plant integrated on.) at_least: for a run cut
    short, the ticks that must be in the log (the merged ones), not every plant tick."""
    eid = wire.frame_id(wire.WHEEL_ENC)
    seen = sum(1 for m in messages if m.arbitration_id == eid)
    if seen == 0:
        seen = len(buslog.cia402_loop_syncs(messages))
    return {"wheel_enc_recorded": seen, "plant_ticks": plant_ticks,
            "complete": seen == plant_ticks if at_least is None else seen >= at_least}


def summary_line(m: dict, out) -> str:
    tm = m["tracking"]
    return (f"hil run: {m['scenario']} {m.get('mode')} ({m.get('runner')}): {m['ticks']} ticks, "
            f"peak |e_x| {tm['e_x']['peak'] * 1e3:.2f} mm, peak |e_y| {tm['e_y']['peak'] * 1e3:.2f} mm, "
            f"effort {m['effort']['effort_int_tau2']:.4g} N^2m^2s, "
            f"misses {m['timing']['deadline_misses']}, faults seen {_fault_names(m)}"
            + (f"; {m['end']['summary']}" if "end" in m else "")
            + f" -> {out}/metrics.json")


def _fault_names(m: dict) -> str:
    """The firmware faults a run saw, by name ("none" if none)."""
    codes = m.get("firmware_faults_seen") or []
    return ", ".join(wire.FAULT_NAMES[c] if 0 < c < len(wire.FAULT_NAMES) else f"fault {c}"
                     for c in codes) or "none"


# --- the in-process lockstep loop ---------------------------------------------------------

def firmware_config(sc, mode: str, clock: str = "lockstep",
                    lockstep_timeout_ms: float = LOCKSTEP_TIMEOUT_MS):
    """firmware_py's FirmwareConfig for the scenario: the one the fw-node process given
    firmware_flags(sc, clock, lockstep_timeout_ms) runs with (hil.run.fw_config). (clock
    "realtime": the in-process run with the plant on its own clock, where the firmware's
    stale guard is its own default, not the lockstep's generous one.)"""
    return fw_config.firmware_config(sc, mode, clock, lockstep_timeout_ms)


def simulate(sc, mode: str, *, artifact=None, table=DEFAULT_TABLE, link: str = "direct",
             listeners=(), faults=None, keep_partial: bool = False, bitrate=None,
             firmware: str = "py", live=None, engine: str = "reference"):
    """One in-process run; returns (the run, fw trace dict, plant trace dict). Lockstep
    (hil.run.inprocess) unless clocked(sc, faults, bitrate): then the plant ticks on its own
    clock (hil.run.clocked), over a bus of `bitrate` bit/s (None: the scenario's
    run.bus_bitrate; 0 there: instant delivery). faults: a hil.bus.faults.BusFaultSpec; None =
    the scenario's [faults] (sc.bus_fault_spec), so every run of a scenario (hil run,
    compare, sweep, tune) sees its bus faults. firmware "c": the C core (firmware_c)
    through its binding, from the table file's bytes. live: a hil.report.live.InProcessFeed,
    given the run before it starts and every frame as a listener.
    engine "fast": the run on hil.engine's fast engine where it can carry it (then the run
    returned has no bus messages), else on this one (said once on stderr)."""
    from firmware_py.controller import TRACE_COLUMNS

    from . import setup
    from .core import NeverStarted
    if faults is None:
        faults = sc.bus_fault_spec
    if artifact is None:
        artifact = load_artifact(table)
    if engine == "fast":
        from .. import engine as engine_mod
        why = engine_mod.why_not(sc, artifact, faults=faults, bitrate=bitrate, link=link,
                                 listeners=listeners, live=live)
        if not why:
            return engine_mod.simulate(sc, mode, artifact)
        engine_mod.note_fallback(why)
    own_clock, config = setup.run_config(sc, mode, faults, bitrate)
    fw, key = setup.make_firmware(sc, config, artifact, table=table, firmware=firmware)
    if live is not None:
        listeners = (*listeners, live)
    r = setup.make_run(sc, fw, mode, own_clock=own_clock, link=link, listeners=listeners,
                           faults=faults, bitrate=bitrate, key=key)
    if live is not None:
        live.attach(r)
    try:
        r.run()
        if live is not None:
            live.stop()
    except NeverStarted as exc:
        if live is not None:
            live.stop()
        raise UserError(str(exc)) from None
    except KeyboardInterrupt:
        r.link.close()
        if not keep_partial:
            raise
        r.interrupted = True          # the caller writes what ran, then re-raises
    import numpy as np
    fw_tr = {c: np.array([row[i] for row in r.fw_rows], dtype=float)
             for i, c in enumerate(TRACE_COLUMNS)}
    pl_tr = {c: np.array([getattr(rec, c) for rec in r.plant_rows], dtype=float)
             for c in trace_mod.PLANT_COLUMNS}
    return r, fw_tr, pl_tr


def run_inprocess(scenario_path, mode: str, *, table=DEFAULT_TABLE, artifact=None,
                  out="out/run", link: str = "virtual",
                  transient_s: float = analysis.TRANSIENT_S, spec=DEFAULT_SPEC,
                  faults=None, bitrate=None, firmware: str = "py", live=None) -> dict:
    """`hil run --interface virtual`: the same outputs as run_processes, from one process.
    bitrate (or the scenario's run.bus_bitrate): the bus timing model, hil.run.clocked.
    firmware "c": the C core stepped in process (firmware_c's binding)."""
    sc = load_scenario(scenario_path) if not hasattr(scenario_path, "segments") else scenario_path
    if artifact is None:
        artifact = load_artifact(table)     # a bad table or spec: an error before anything
    gain_bounds(spec)                       # is written to `out`
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _clear_results(out)
    writers = [can.Logger(str(out / "bus.log")), can.Logger(str(out / "bus.blf"))]
    t_wall = time.monotonic()
    try:
        r, fw, plant = simulate(sc, mode, artifact=artifact, table=table, link=link,
                                listeners=writers, faults=faults, keep_partial=True,
                                bitrate=bitrate, firmware=firmware, live=live)
    finally:
        for w in writers:
            w.stop()
    trace_mod.write_csv(fw, out / "fw_trace.csv", columns=tuple(fw))
    trace_mod.write_csv(plant, out / "plant_trace.csv", columns=tuple(plant))
    extra = {"mode": mode, "clock": "plant clock" if r.own_clock else "lockstep",
             "can_bus": f"in-process {link}",
             "runner": "in-process", "wall_time_s": time.monotonic() - t_wall,
             "firmware": "firmware_c (in process)" if firmware == "c" else "firmware_py",
             "firmware_faults_seen": list(r.fw.fault_history),
             "firmware_counters": {"drops": r.fw.drops, "drop_reasons": dict(r.fw.drop_reasons),
                                   "lost": r.fw.lost, "pose_rejected": r.fw.pose_rejected,
                                   "foreign": r.fw.foreign, "max_lag_us": r.fw.max_lag_us},
             "plant_summary": r.plant.summary()}
    if r.counters():
        extra["bus_faults"] = r.counters()
    if r.own_clock:
        rep = r.bus_report()
        if rep:
            extra["bus_timing"] = rep
            if rep["overloaded"]:
                print(f"hil: warning: the bus did not carry the traffic at {rep['bitrate']:g} "
                      f"bit/s: {rep['still_queued']} frames still queued at the end, up to "
                      f"{rep['max_queue']} waiting (offered load over the whole run "
                      f"{rep['offered_load']:.0%}, bus busy {rep['busy_fraction']:.0%})",
                      file=sys.stderr)
    if r.interrupted:
        # Ctrl-C: the log and both node traces up to here are written; the merged trace and
        # metrics too where the partial run allows, marked as interrupted
        extra["interrupted_at_tick"] = r.plant.plant.tick
        finish_cut(out, sc, fw, plant, r.messages, extra, partial.interrupted("SIGINT"), spec,
                   transient_s)
    return finish(out, sc, fw, plant, r.messages, extra, spec, transient_s)


def simulate_trace(sc, gains=None, *, artifact=None, table=DEFAULT_TABLE, link="direct",
                   engine: str = "reference", mode: str | None = None):
    """The merged trace of one in-process lockstep run: gains None = fuzzy (the tables),
    (kc_x, kc_y, kc_th, kd) = classical at those gains. The callable hil.studies.sweep expects.
    mode "classical" with gains None: the artifact's own classical gains."""
    from .classical import ScaledClassical
    if artifact is None:
        artifact = load_artifact(table)
    if gains is not None:
        mode, artifact = "classical", ScaledClassical(artifact, gains)
    elif mode is None:
        mode = "fuzzy"
    _, fw, plant = simulate(sc, mode, artifact=artifact, link=link, engine=engine)
    return trace_mod.merge(fw, plant, sc.reference(), sc.control_period_s)
