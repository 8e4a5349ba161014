"""The live view: `hil run --live [PORT]` serves a run's Foxglove topics
(hil.report.fox_topics, the same messages as its MCAP recording) over the Foxglove WebSocket
protocol (foxglove-sdk's server, bound to 127.0.0.1 only) while the run goes; `hil live
RUN_DIR` does the same for a run that another process writes, e.g. one inside `hil sandbox`,
whose folder the host shares: the host streams what it sees of it, the node traces and bus
log as they grow.

Feeds, both batching a few ticks at a time and merging them with hil.report.trace.merge (so the
series are trace.csv's values):
  InProcessFeed  the in-process loop's own rows and frames (a listener on its bus)
  FolderFeed     a run folder's fw_trace.csv, plant_trace.csv and bus.log, followed
`hil run --live` puts the server and the message building in a process of its own
(LiveProcess): the loop hands over its rows, or that process follows the folder itself.

Cost: publishing every tick of a 1 kHz run costs tens of microseconds a tick; the live
stream therefore carries the per-tick series and the per-tick frames (the ids seen about
once a tick) at --live-rate (default 100 Hz: every 10th), everything else as it comes.
--live-rate 0: every tick. Nothing is built at all while no viewer is subscribed."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from . import trace as trace_mod
from ..errors import UserError

DEFAULT_PORT = 8765
HOST = "127.0.0.1"
BATCH_S = 0.1            # ticks are merged and published this much run time at a time
DEFAULT_RATE_HZ = 100.0
CLOSE_TIMEOUT_S = 60.0    # for the live process to send what it still has after the run
DEFAULT_LINGER_S = 2.0    # after the run, while a viewer is subscribed (see _linger)
BACKLOG = 16384           # messages queued per viewer before the oldest go (a batch is ~100)


class LiveServer:
    """A Foxglove WebSocket server on 127.0.0.1 with a Context of its own."""

    def __init__(self, port: int = DEFAULT_PORT, name: str = "hil"):
        import foxglove
        from foxglove.websocket import Capability
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=HOST, port=port,
                                                context=self.ctx,
                                                capabilities=[Capability.Time],
                                                message_backlog_size=BACKLOG)
        except Exception as exc:  # noqa: BLE001 - a port in use is the user's to change
            raise UserError(f"--live: cannot listen on {HOST}:{port}: {exc}") from None
        self.port = self.server.port

    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    def time(self, ns: int) -> None:
        self.server.broadcast_time(int(ns))

    def stop(self) -> None:
        self.server.stop()


class _Batcher:
    """Rows and frames in, merged and published a batch at a time."""

    def __init__(self, server: LiveServer, sc, prefix: str, rate_hz: float):
        from .fox_topics import RunTopics
        self.server, self.sc = server, sc
        self.dt = sc.control_period_s
        self.ref = sc.reference()
        self.topics = RunTopics(server.ctx, prefix, dt=self.dt,
                                wheel_radius_m=sc.vehicle.wheel_radius_m,
                                half_track_m=sc.vehicle.half_track_m)
        from specfmt.dbc import database
        for m in database().messages:      # advertised before the run: a viewer subscribes
            self.topics.frame_channel(m.name)   # to them all before their first frame
        self.stride = 1 if not rate_hz else max(1, int(round(1.0 / (rate_hz * self.dt))))
        self.batch_ticks = max(1, int(round(BATCH_S / self.dt)))
        self.prev = None          # the last merged row's node rows (V0dot's backward step)
        self.fw, self.plant = {}, {}    # rows of ticks the other node has not traced yet
        self.published_ticks = 0
        self.published_frames = 0

    def subscribed(self) -> bool:
        t = self.topics
        return any(ch.has_sinks() for ch in (t.tf, t.scene, t.raw, *t.series.values()))

    def frames_subscribed(self) -> bool:
        t = self.topics
        return t.raw.has_sinks() or any(ch.has_sinks() for ch in t.frame_channels.values())

    def wait_for_viewer(self, timeout_s: float) -> bool:
        """Until a viewer subscribes to any of the run's topics, at most timeout_s."""
        deadline = time.monotonic() + timeout_s
        while not self.subscribed():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        return True

    def publish(self, fw: dict, plant: dict, frames, n_ticks: int | None = None) -> None:
        """fw, plant: node trace columns of new ticks; frames: (t_ns, id, data, t_rec).
        A tick goes out once both nodes have traced it (a node a tick ahead waits).
        n_ticks: the plant ticks the frames span (default: those in `plant`)."""
        if frames:
            self._frames(frames, len(plant.get("tick", ())) if n_ticks is None else n_ticks)
        self.fw, self.plant = _cat(self.fw, fw), _cat(self.plant, plant)
        if not len(self.fw.get("tick", ())) or not len(self.plant.get("tick", ())):
            return
        upto = min(self.fw["tick"][-1], self.plant["tick"][-1])
        fw, self.fw = _split(self.fw, upto)
        plant, self.plant = _split(self.plant, upto)
        if self.stride > 1:     # the ticks sent and the one before each (V0dot's step)
            fw, plant = self.sample(fw), self.sample(plant)
        tr = self._merge(fw, plant)
        if not len(tr["tick"]):
            return
        if self.stride > 1:
            keep = np.flatnonzero(tr["tick"].astype(np.int64) % self.stride == 0)
            tr = {k: v[keep] for k, v in tr.items()}
        self.published_ticks += self.topics.publish_ticks(tr)
        if len(tr["t"]):
            self.server.time(int(round(tr["t"][-1] * 1e9)))

    def wanted(self, tick: int) -> bool:
        """Is this tick sent, or the one before a tick sent? (every tick at stride 1)"""
        return self.stride == 1 or (tick + 1) % self.stride <= 1

    def sample(self, cols: dict) -> dict:
        if not cols or not len(cols.get("tick", ())):
            return cols
        keep = np.flatnonzero((cols["tick"].astype(np.int64) + 1) % self.stride <= 1)
        return {k: v[keep] for k, v in cols.items()}

    def _merge(self, fw: dict, plant: dict) -> dict:
        """hil.report.trace.merge of the batch, with the last merged row in front (V0dot is a
        backward difference) and taken off again."""
        if self.prev is not None:
            pf, pp = self.prev
            fw = {k: np.concatenate(([pf[k]], v)) for k, v in fw.items()}
            plant = {k: np.concatenate(([pp[k]], v)) for k, v in plant.items()}
        tr = trace_mod.merge(fw, plant, self.ref, self.dt)
        if self.prev is not None and len(tr["tick"]) and tr["tick"][0] == self.prev[0]["tick"]:
            tr = {k: v[1:] for k, v in tr.items()}
        common = np.intersect1d(fw["tick"], plant["tick"])
        if common.size:
            last = common[-1]
            i = int(np.flatnonzero(fw["tick"] == last)[0])
            j = int(np.flatnonzero(plant["tick"] == last)[0])
            self.prev = ({k: v[i] for k, v in fw.items()}, {k: v[j] for k, v in plant.items()})
        return tr

    def _frames(self, frames, n_ticks: int) -> None:
        frames = decimate(frames, n_ticks, self.stride, lambda f: f[1])
        if frames:
            t_ns, ids, datas, rec = zip(*frames)
            self.topics.publish_frames(t_ns, ids, datas, rec)
            self.published_frames += len(frames)


def decimate(frames: list, n_ticks: int, stride: int, id_of) -> list:
    """The frames of ids seen about once a tick (at least every other tick of the n_ticks
    the frames span) at every stride-th, the others all. Once decimated, a batch passes
    through again unchanged (its per-tick ids are then rarer than that)."""
    if stride <= 1 or not n_ticks:
        return frames
    counts = {}
    for f in frames:
        i = id_of(f)
        counts[i] = counts.get(i, 0) + 1
    per_tick = {i for i, c in counts.items() if c * 2 >= n_ticks}
    seen, kept = {}, []
    for f in frames:
        i = id_of(f)
        if i in per_tick:
            k = seen.get(i, 0)
            seen[i] = k + 1
            if k % stride:
                continue
        kept.append(f)
    return kept


def _cat(a: dict, b: dict) -> dict:
    if not a or not len(a.get("tick", ())):
        return dict(b)
    if not b or not len(b.get("tick", ())):
        return a
    return {k: np.concatenate((a[k], b[k])) for k in a}


def _split(cols: dict, upto) -> tuple[dict, dict]:
    """(rows of ticks <= upto, the rest)."""
    n = int(np.searchsorted(cols["tick"], upto, side="right"))
    return {k: v[:n] for k, v in cols.items()}, {k: v[n:] for k, v in cols.items()}


def publish_rows(b: "_Batcher", fw_rows, pl_rows, frames, n_ticks: int) -> None:
    """The in-process loop's rows (fw tuples in firmware_py's TRACE_COLUMNS order, plant
    TickRecords) and frames (t_ns, id, data, t_rec) through a batcher."""
    from firmware_py.controller import TRACE_COLUMNS
    fw = {c: np.array([row[i] for row in fw_rows], dtype=float)
          for i, c in enumerate(TRACE_COLUMNS)} if fw_rows else {}
    plant = {c: np.array([getattr(rec, c) for rec in pl_rows], dtype=float)
             for c in trace_mod.PLANT_COLUMNS} if pl_rows else {}
    b.publish(fw, plant, frames, n_ticks)


def _linger(b: _Batcher, linger_s: float) -> None:
    """After the last publish, keep the server up while a viewer is subscribed, at most
    linger_s: a stopped server drops what its viewers' queues still hold, and a slow viewer
    (in a one-CPU guest, every message is a few syscalls) can be thousands behind. The SDK
    tells nothing of those queues; a viewer that has it all may leave sooner."""
    deadline = time.monotonic() + max(linger_s, 0.1)
    time.sleep(0.1)
    while b.subscribed() and time.monotonic() < deadline:
        time.sleep(0.05)


def _child(conn, scenario_path, prefix, rate_hz, port, flags, folder=None,
           linger_s=DEFAULT_LINGER_S) -> None:
    """The live server's own process: it builds and sends the messages, on a core of its
    own, so that the loop only hands over its rows. flags[0]: a viewer takes any of the
    run's topics, flags[1]: any of its frame topics (the loop skips what nobody takes)."""
    try:
        from ..scenarios import load_scenario
        sc = load_scenario(scenario_path)
        server = LiveServer(port)
    except UserError as exc:
        conn.send(("error", str(exc)))
        return
    now, batchers = {}, {}   # the run being served: its batcher "b" and folder follower

    def serve(prefix, folder):
        """The next run (hil compare: each under its own prefix, on the same server)."""
        old = now.get("follower")
        if old is not None and old.is_alive():
            old.stop()          # its last step reads the folder to its end
        b = batchers.get(prefix)
        if b is None:
            b = batchers[prefix] = _Batcher(server, sc, prefix, rate_hz)
        b.prev, b.fw, b.plant = None, {}, {}
        now["b"], now["follower"] = b, None
        if folder is not None:  # follow the folder the nodes write (FolderFeed) here,
            now["follower"] = FolderFeed(server, sc, folder, prefix, rate_hz, batcher=b)
            # started by a "start": the run has cleared the folder
        flags[0], flags[1] = int(b.subscribed()), int(b.frames_subscribed())
    serve(prefix, folder)
    conn.send(("port", server.port))
    done = threading.Event()

    def watch():
        while not done.is_set():
            b = now["b"]
            flags[0], flags[1] = int(b.subscribed()), int(b.frames_subscribed())
            done.wait(0.05)
    threading.Thread(target=watch, daemon=True).start()
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            b, follower = now["b"], now["follower"]
            if msg == "reset":
                b.prev, b.fw, b.plant = None, {}, {}
            elif msg == "start":
                if follower is not None and not follower.is_alive():
                    follower.start()
            elif msg[0] == "run":
                serve(msg[1], msg[2])
                conn.send(("serving", msg[1]))      # its flags are the new run's now
            else:
                publish_rows(b, *msg)
    except EOFError:
        pass
    finally:
        follower = now["follower"]
        if follower is not None and follower.is_alive():
            follower.stop()         # its last step reads the folder to its end
        _linger(now["b"], linger_s)     # the last batches on their way to the viewers
        done.set()
        server.stop()


class LiveProcess:
    """The live server and its batcher in a child process (spawned: the SDK's threads are
    not forked; it reads the scenario from its file); send() hands over a batch of rows."""

    def __init__(self, sc, prefix: str, rate_hz: float = DEFAULT_RATE_HZ,
                 port: int = DEFAULT_PORT, start_timeout_s: float = 60.0, folder=None,
                 linger_s: float = DEFAULT_LINGER_S):
        """folder: follow that run folder in the child (a run of processes) instead of
        taking batches from send(). linger_s: see _linger."""
        import multiprocessing as mp
        ctx = mp.get_context("spawn")
        self.conn, child_conn = ctx.Pipe()
        self.linger_s = linger_s
        self.flags = ctx.Array("b", 2, lock=False)
        self.proc = ctx.Process(target=_child, name="hil-live",
                                args=(child_conn, str(sc.path), prefix, rate_hz, port,
                                      self.flags, None if folder is None else str(folder),
                                      linger_s),
                                daemon=True)
        self.proc.start()
        child_conn.close()
        if not self.conn.poll(start_timeout_s):
            self.close()
            raise UserError(f"--live: the live server did not start within {start_timeout_s:g} s")
        try:
            what, value = self.conn.recv()
        except EOFError:
            what, value = "error", f"--live: the live server's process ended (exit {self.proc.exitcode})"
        if what == "error":
            self.close()
            raise UserError(value)
        self.port = int(value)
        self.stride = 1 if not rate_hz else max(1, int(round(1.0 / (rate_hz * sc.control_period_s))))
        self.batch_ticks = max(1, int(round(BATCH_S / sc.control_period_s)))

    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    def subscribed(self) -> bool:
        return bool(self.flags[0])

    def frames_subscribed(self) -> bool:
        return bool(self.flags[1])

    def wanted(self, tick: int) -> bool:
        return self.stride == 1 or (tick + 1) % self.stride <= 1

    def wait_for_viewer(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.subscribed():
            if time.monotonic() >= deadline or not self.proc.is_alive():
                return False
            time.sleep(0.05)
        return True

    def send(self, batch) -> None:
        try:
            self.conn.send(batch)
        except (BrokenPipeError, EOFError, OSError):
            pass                    # the viewer side is gone: the run goes on

    def close(self) -> None:
        """The last batch out, then the server down (once)."""
        if self.conn.closed:
            return
        if self.proc.is_alive():
            self.send(None)     # what it still has to send (a folder it is behind on: the
            self.proc.join(CLOSE_TIMEOUT_S + self.linger_s)   # rest of it) goes out first
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)
        self.conn.close()

    def start(self) -> None:
        """Follow the folder from now on (run_processes: once it has cleared the last
        run's files and opened the bus log)."""
        self.send("start")

    def stop(self) -> None:
        self.close()

    def next_run(self, prefix: str, folder=None) -> None:
        """Serve the next run under `prefix` on the same server (hil compare): the last
        one's folder read to its end; folder: follow it (from start()), else send()."""
        self.send(("run", prefix, None if folder is None else str(folder)))
        try:                # once it answers, subscribed() is of the new run's topics
            if self.conn.poll(CLOSE_TIMEOUT_S):
                self.conn.recv()
        except (EOFError, OSError):
            pass


class RunView:
    """One run of several on a LiveProcess (hil compare), as run_processes takes its live:
    start() follows the run's folder, stop() leaves the server to the next run."""

    def __init__(self, lp: LiveProcess, prefix: str, folder=None):
        self.lp = lp
        lp.next_run(prefix, folder)

    def start(self) -> None:
        self.lp.start()

    def stop(self) -> None:
        pass


class InProcessFeed:
    """Listener on the in-process loop's bus: attach(run) before it runs, then every frame
    comes through on_message_received; every BATCH_S of run time the new rows go to the
    target: a _Batcher on a LiveServer here, or a LiveProcess (hil run --live: the
    messages are built in a process of its own, the loop only hands over its rows)."""

    def __init__(self, target, sc=None, prefix: str = "/fuzzy",
                 rate_hz: float = DEFAULT_RATE_HZ):
        if isinstance(target, LiveServer):
            target = _Batcher(target, sc, prefix, rate_hz)
        self.b = target
        self.run = None
        self.frames = []
        self.done_fw = self.done_plant = 0
        self.next_flush_tick = self.b.batch_ticks
        self.dropped = False
        self.sent = True        # rows went out since the last reset (the first: reset it)

    def attach(self, run) -> None:
        self.run = run

    def wait_for_viewer(self, timeout_s: float) -> bool:
        return self.b.wait_for_viewer(timeout_s)

    def on_message_received(self, msg) -> None:
        self.frames.append(msg)
        r = self.run
        if r is not None and len(r.plant_rows) >= self.next_flush_tick:
            self.next_flush_tick = len(r.plant_rows) + self.b.batch_ticks
            self.flush()

    def flush(self) -> None:
        r = self.run
        frames, self.frames = self.frames, []
        fw_rows, pl_rows = r.fw_rows[self.done_fw:], r.plant_rows[self.done_plant:]
        self.done_fw += len(fw_rows)
        self.done_plant += len(pl_rows)
        if not self.b.subscribed():     # no viewer: nothing to build
            if self.sent:
                self._reset()           # (once: the pipe's write is a syscall a batch)
                self.sent = False
            return
        self.sent = True
        stride, n_ticks = self.b.stride, len(pl_rows)
        if stride > 1:      # the ticks sent and the one before each (tick: fw's first column)
            fw_rows = [row for row in fw_rows if (row[0] + 1) % stride <= 1]
            pl_rows = [rec for rec in pl_rows if (rec.tick + 1) % stride <= 1]
        if not self.b.frames_subscribed():
            frames = []
        # decimated here, not in the live process: what is not sent costs the loop nothing
        frames = decimate([m for m in frames if not m.is_error_frame], n_ticks, stride,
                          lambda m: m.arbitration_id)
        frames = [(int(round(m.timestamp * 1e9)), m.arbitration_id, bytes(m.data),
                   float("%.6f" % m.timestamp)) for m in frames]
        if isinstance(self.b, LiveProcess):
            self.b.send((fw_rows, pl_rows, frames, n_ticks))
        else:
            publish_rows(self.b, fw_rows, pl_rows, frames, n_ticks)

    def _reset(self) -> None:
        if isinstance(self.b, LiveProcess):
            self.b.send("reset")
        else:
            self.b.prev, self.b.fw, self.b.plant = None, {}, {}

    def stop(self) -> None:
        if self.run is not None:
            self.flush()


class FolderFeed(threading.Thread):
    """Follows a run folder as its nodes write it (both flush every row) and publishes what
    is new every poll. Frames on the wall clock are put on the run's by the WHEEL_ENC seen
    so far: k x dt plus the time since the k-th, at most one period."""

    def __init__(self, server: LiveServer, sc, run_dir, prefix: str,
                 rate_hz: float = DEFAULT_RATE_HZ, poll_s: float = 0.05, batcher=None):
        super().__init__(daemon=True, name="hil-live")
        self.b = batcher or _Batcher(server, sc, prefix, rate_hz)
        self.dir = Path(run_dir)
        self.poll_s = poll_s
        self.files = {n: _Tail(self.dir / n) for n in ("fw_trace.csv", "plant_trace.csv", "bus.log")}
        self.stopping = threading.Event()
        self.k_enc, self.wall_enc = -1, None
        self.in_process_clock = False
        from ..bus import wire
        self.enc_id = wire.frame_id(wire.WHEEL_ENC)

    def wait_for_viewer(self, timeout_s: float) -> bool:
        return self.b.wait_for_viewer(timeout_s)

    def run(self) -> None:
        while not self.stopping.is_set():
            self.step()
            self.stopping.wait(self.poll_s)
        self.step()

    def stop(self) -> None:
        self.stopping.set()
        if self.is_alive():
            self.join(timeout=10)

    def step(self) -> None:
        fw = _columns(self.files["fw_trace.csv"])
        plant = _columns(self.files["plant_trace.csv"])
        frames = [self._on_run_clock(f) for f in _frames(self.files["bus.log"])]
        if fw or plant or frames:
            self.b.publish(fw, plant, frames)

    def _on_run_clock(self, f):
        ts, can_id, data = f
        if can_id == self.enc_id:
            self.k_enc, self.wall_enc = self.k_enc + 1, ts
        if self.wall_enc is None:
            t = 0.0
        else:
            t = self.k_enc * self.b.dt + min(max(ts - self.wall_enc, 0.0), self.b.dt)
        return int(round(t * 1e9)), can_id, data, ts


class _Tail:
    """The complete lines a growing file gained since the last read (the header apart)."""

    def __init__(self, path: Path):
        self.path, self.pos, self.rest, self.head = path, 0, b"", None

    def lines(self) -> list[str]:
        try:
            with self.path.open("rb") as f:
                f.seek(self.pos)
                chunk = f.read()
        except OSError:
            return []
        self.pos += len(chunk)
        data = self.rest + chunk
        cut = data.rfind(b"\n") + 1
        self.rest = data[cut:]
        out = data[:cut].decode(errors="replace").splitlines()
        if self.head is None and out and self.path.suffix == ".csv":
            self.head = out.pop(0).strip().split(",")
        return [ln for ln in out if ln.strip()]


def _columns(tail: _Tail) -> dict:
    lines = tail.lines()
    if not lines or tail.head is None:
        return {}
    rows = [ln.split(",") for ln in lines]
    rows = [r for r in rows if len(r) == len(tail.head)]
    if not rows:
        return {}
    data = np.array(rows, dtype=float).reshape(-1, len(tail.head))
    return {name: data[:, i] for i, name in enumerate(tail.head)}


def _frames(tail: _Tail) -> list:
    out = []
    for line in tail.lines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2] or "##" in parts[2]:
            continue
        can_id, _, data = parts[2].partition("#")
        try:
            i = int(can_id, 16)
            if i & 0x20000000 or data.startswith("R"):
                continue
            out.append((float(parts[0][1:-1]), i, bytes.fromhex(data)))
        except ValueError:
            continue
    return out


def serve_folder(run_dir, scenario, *, port: int = DEFAULT_PORT, prefix: str | None = None,
                 rate_hz: float = DEFAULT_RATE_HZ, log=print, until=None) -> None:
    """`hil live`: follow `run_dir` and serve what it gains, until until() says so (Ctrl-C
    from the command line)."""
    run_dir = Path(run_dir)
    server = LiveServer(port)
    feed = FolderFeed(server, scenario, run_dir, prefix or "/run", rate_hz)
    log(f"hil live: {server.url()} (Foxglove: open connection, Foxglove WebSocket) following "
        f"{run_dir}")
    feed.start()
    try:
        while until is None or not until():
            time.sleep(0.2)
    finally:
        feed.stop()
        server.stop()


def add_parser(sub, help_line: str) -> None:
    import argparse
    p = sub.add_parser("live", help=help_line,
                       description="Follow a run folder as a run writes it (e.g. inside "
                                   "`hil sandbox`, whose folders the host shares) and serve "
                                   "its topics to Foxglove over WebSocket on 127.0.0.1.",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="Example, in two terminals:\n"
                              "  hil live out/run --scenario scenarios/paper_mixed.toml\n"
                              "  hil sandbox -- hil run --scenario scenarios/paper_mixed.toml "
                              "--out out/run\nThen in Foxglove: Open connection, "
                              "ws://127.0.0.1:8765. Ctrl-C ends it. docs/foxglove.md")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--scenario", type=Path, required=True,
                   help="the run's scenario (its reference, control period and robot)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port on 127.0.0.1 (default {DEFAULT_PORT}; 0 = any free one)")
    p.add_argument("--mode", default="fuzzy", choices=("fuzzy", "classical"),
                   help="the run's mode: its topic prefix (default fuzzy)")
    p.add_argument("--live-rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help="per-tick topics at this rate (default 100; 0 = every tick)")
    p.set_defaults(func=_cmd)


def check_port(port) -> int:
    if port is None or not 0 <= int(port) <= 65535:
        raise UserError(f"--live: port {port} is not 0..65535")
    return int(port)


def check_linger(s) -> float:
    if s is None or not s >= 0:
        raise UserError(f"--live-linger: {s} is not >= 0 s")
    return float(s)


def check_rate(rate) -> float:
    if rate is None or rate < 0:
        raise UserError(f"--live-rate: {rate} is not >= 0 Hz")
    return float(rate)


def _cmd(args) -> int:
    from ..scenarios import load_scenario
    sc = load_scenario(args.scenario)
    serve_folder(args.run_dir, sc, port=check_port(args.port), prefix=f"/{args.mode}",
                 rate_hz=check_rate(args.live_rate))
    return 0
