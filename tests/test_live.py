"""The live view (hil.report.live) reached over loopback by a Foxglove WebSocket client: the
schema advertisement and the messages of a short run, their values those of trace.csv;
in process, and following a run folder as it is written (what the host sees of a run in
a sandbox guest)."""
from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hil.report import live
from hil.run import runner
from hil.cli import main

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "short_smoke.toml"
SPEC = ROOT / "specs" / "paper_fis.toml"


class Client(threading.Thread):
    """A Foxglove WebSocket client: subscribes to every channel as it is advertised and
    keeps what it receives, until the server closes or stop is set."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.port = port
        self.server_info = None
        self.channels: dict[int, dict] = {}
        self.by_sub: dict[int, int] = {}
        self.messages: dict[str, list] = {}
        self.stop = threading.Event()
        self.error = None

    def run(self):
        try:
            asyncio.run(self._run())
        except Exception as exc:  # noqa: BLE001 - the test reports it
            self.error = exc

    async def _run(self):
        import websockets
        async with websockets.connect(f"ws://127.0.0.1:{self.port}", max_size=None,
                                      subprotocols=["foxglove.sdk.v1"]) as ws:
            sub = 0
            while not self.stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["op"] == "serverInfo":
                        self.server_info = d
                    elif d["op"] == "advertise":
                        subs = []
                        for c in d["channels"]:
                            sub += 1
                            self.channels[c["id"]] = c
                            self.by_sub[sub] = c["id"]
                            subs.append({"id": sub, "channelId": c["id"]})
                        try:
                            await ws.send(json.dumps({"op": "subscribe",
                                                      "subscriptions": subs}))
                        except websockets.ConnectionClosed:
                            return      # the server is gone: what came is what it sent
                elif m[0] == 1:         # messageData: sub id u32, log time u64, payload
                    sid = int.from_bytes(m[1:5], "little")
                    t = int.from_bytes(m[5:13], "little")
                    topic = self.channels[self.by_sub[sid]]["topic"]
                    self.messages.setdefault(topic, []).append((t, bytes(m[13:])))

    def json(self, topic):
        return [(t, json.loads(d)) for t, d in self.messages.get(topic, [])]


def _serve(feed_of, run, port_wait_s=20.0, server=None):
    """Start a server (unless given: a LiveProcess), a client, wait for the client's
    subscription, run, drain, stop."""
    server = server or live.LiveServer(0)
    client = Client(server.port)
    try:
        feed = feed_of(server)
        client.start()
        assert feed.wait_for_viewer(port_wait_s), "the client did not subscribe"
        run(feed)
        if isinstance(server, live.LiveProcess):
            server.close()          # sends the last batch, then stops
        seen, deadline = -1, time.monotonic() + 30
        while time.monotonic() < deadline:     # until the client has had it all
            n = sum(len(v) for v in client.messages.values())
            if n == seen:
                break
            seen = n
            time.sleep(1.0)
    finally:
        client.stop.set()
        client.join(10)
        server.stop()
    assert client.error is None, client.error
    return client


@pytest.fixture(scope="module")
def sc():
    return runner.load_scenario(SMOKE)


@pytest.mark.parametrize("where", ["own process", "this process"])
def test_live_in_process_run_over_loopback(tmp_path, paper_flut, sc, where):
    """`hil run --interface virtual --live`: the server and the messages in a process of
    their own (LiveProcess, what the command uses), or in the loop's (InProcessFeed on a
    LiveServer); the same stream either way."""
    out = tmp_path / "run"
    if where == "own process":
        server = live.LiveProcess(sc, "/fuzzy", 100.0, port=0)
        feed_of = lambda s: live.InProcessFeed(s)  # noqa: E731
    else:
        server = None
        feed_of = lambda s: live.InProcessFeed(s, sc, "/fuzzy", rate_hz=100.0)  # noqa: E731
    client = _serve(feed_of, lambda feed: runner.run_inprocess(
        SMOKE, "fuzzy", table=paper_flut, out=out, spec=SPEC, live=feed), server=server)
    assert client.server_info["capabilities"] == ["time"]
    adv = {c["topic"]: c for c in client.channels.values()}
    assert adv["/fuzzy/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert adv["/fuzzy/tf"]["encoding"] == "protobuf"
    assert adv["/fuzzy/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert adv["/fuzzy/errors"]["encoding"] == "json"
    assert "e_theta" in json.loads(adv["/fuzzy/errors"]["schema"])["properties"]
    assert adv["/fuzzy/can/TORQUE_CMD"]["schemaName"] == "robot_dbc.TORQUE_CMD"
    tr = runner.trace_mod.read_csv(out / "trace.csv")
    got = client.json("/fuzzy/errors")
    ticks = [m["tick"] for _, m in got]
    assert ticks == list(range(0, 2000, 10))        # 100 Hz of a 1 kHz run, from tick 0
    assert [m["e_x"] for _, m in got] == tr["ex"][::10].tolist()
    assert [t for t, _ in got] == np.round(tr["t"][::10] * 1e9).astype(np.int64).tolist()
    assert [m["k_y"] for _, m in client.json("/fuzzy/gains")] == tr["ky"][::10].tolist()
    assert len(client.messages["/fuzzy/tf"]) == 200
    assert client.messages["/fuzzy/scene"] and client.messages["/fuzzy/trail"]
    # the per-tick frames at the live rate, the others every one
    assert len(client.messages["/fuzzy/can/TORQUE_CMD"]) == pytest.approx(200, abs=45)
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(client.messages["/fuzzy/can/FW_TELEM_E"]) == metrics["bus"]["frames"]["FW_TELEM_E"]


def _replay(src: Path, dst: Path, chunks: int = 8):
    """Write a finished run's node traces and bus log into dst a piece at a time, as nodes
    in a guest would (the host sees the shared folder grow)."""
    dst.mkdir(parents=True, exist_ok=True)
    parts = {}
    for name in ("fw_trace.csv", "plant_trace.csv", "bus.log"):
        lines = (src / name).read_text().splitlines(keepends=True)
        parts[name] = lines
    for k in range(chunks + 1):
        for name, lines in parts.items():
            n = len(lines) * k // chunks
            m = len(lines) * (k + 1) // chunks
            with (dst / name).open("a") as f:
                f.write("".join(lines[n:m]))
        time.sleep(0.15)


def test_live_follows_a_folder_being_written(tmp_path, paper_flut, sc):
    src = tmp_path / "done"
    runner.run_inprocess(SMOKE, "fuzzy", table=paper_flut, out=src, spec=SPEC)
    dst = tmp_path / "growing"

    def feed_of(server):
        f = live.FolderFeed(server, sc, dst, "/fuzzy", rate_hz=0, poll_s=0.05)
        f.start()
        return f

    def run(feed):
        _replay(src, dst)
        feed.stop()

    client = _serve(feed_of, run)
    tr = runner.trace_mod.read_csv(src / "trace.csv")
    got = client.json("/fuzzy/errors")
    assert [m["tick"] for _, m in got] == tr["tick"].astype(int).tolist()     # every tick
    assert [m["e_y"] for _, m in got] == tr["ey"].tolist()
    sup = client.json("/fuzzy/supervision")
    assert [m["V0dot"] for _, m in sup] == tr["V0dot"].tolist()   # across the batches too
    n_frames = len((src / "bus.log").read_text().splitlines())
    assert len(client.messages["/fuzzy/can/raw"]) == n_frames


def test_live_flags_are_checked(capsys):
    assert main(["run", "--scenario", str(SMOKE), "--interface", "virtual", "--live", "70000",
                 "--no-progress"]) == 2
    assert "port 70000" in capsys.readouterr().err
    assert main(["run", "--scenario", str(SMOKE), "--interface", "virtual", "--live", "0",
                 "--live-rate", "-1", "--no-progress"]) == 2
    assert "--live-rate" in capsys.readouterr().err



def _uml_boots() -> bool:
    from hil import sandbox
    from hil.sandbox import choose
    if sandbox.host_can_socket()[0]:
        return True             # hil sandbox runs the command on the host itself
    b, _ = choose.select(("uml",), sandbox.DEFAULT_CHANNELS)
    return b is not None


@pytest.mark.timeout(900)
def test_live_view_of_a_run_in_a_sandbox_guest_is_served_on_the_host(tmp_path, paper_flut):
    """`hil sandbox -- hil run --interface socketcan --live 0`: the guest's loopback is its
    own, so the host's hil sandbox serves the run (following the folder the guest's nodes
    write) and a client on the host's loopback gets every tick and every frame; after the
    run the server stays while the client is subscribed (--live-linger), until it has all."""
    if not _uml_boots():
        pytest.skip("no User-Mode Linux guest boots here (`hil sandbox --check`)")
    scen = tmp_path / "half.toml"       # 500 ticks: a guest's run is slow
    scen.write_text(SMOKE.read_text().replace("duration_s = 2.0", "duration_s = 0.5", 1))
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "hil", "sandbox", "--backend", "auto", "--",
            sys.executable, "-m", "hil", "run", "--scenario", str(scen), "--interface",
            "socketcan", "--table", str(paper_flut), "--out", str(out), "--no-progress",
            "--live", "0", "--live-rate", "0", "--live-wait", "300", "--live-linger", "300"]
    got_all = {}

    def wanted():
        assert (out / "metrics.json").exists(), "the run left no metrics"
        got_all["tr"] = runner.trace_mod.read_csv(out / "trace.csv")
        got_all["frames"] = len((out / "bus.log").read_text().splitlines())
        return {"/fuzzy/supervision": len(got_all["tr"]["tick"]),
                "/fuzzy/can/raw": got_all["frames"]}
    summary = re.compile(r"hil run: \S+ fuzzy \(processes\): ")
    client, lines, rc = _watch(argv, summary.match, wanted)
    tr, n_frames = got_all["tr"], got_all["frames"]
    assert rc == 0, "".join(lines)
    assert client.error is None, client.error
    got = client.json("/fuzzy/errors")
    assert [m["tick"] for _, m in got] == tr["tick"].astype(int).tolist()
    assert [m["e_x"] for _, m in got] == tr["ex"].tolist()
    assert [m["V0dot"] for _, m in client.json("/fuzzy/supervision")] == tr["V0dot"].tolist()
    assert len(client.messages["/fuzzy/can/raw"]) == n_frames
    assert len(client.messages["/fuzzy/tf"]) == len(tr["tick"])


def _watch(argv, finished, wanted, timeout_s: float = 300):
    """Run a hil command that announces a live view (--live 0, --live-wait, a long
    --live-linger); a client on the announced port until the command prints a line that
    finished(line) accepts (its files are whole) and the client has wanted()'s count of
    messages on each topic; then the client leaves and the command ends (its linger
    with it). -> the client, the command's output lines, its exit status."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=ROOT)
    client, lines = None, []
    try:
        for line in p.stdout:
            lines.append(line)
            m = re.search(r"live view\b.* on ws://127\.0\.0\.1:(\d+)", line)
            if m:
                break
        assert m, "no live view announced:\n" + "".join(lines)
        client = Client(int(m.group(1)))
        client.start()
        for line in p.stdout:
            lines.append(line)
            if finished(line) or "Traceback" in line:
                break
        counts = wanted()
        deadline = time.monotonic() + timeout_s
        while any(len(client.messages.get(t, ())) < n for t, n in counts.items()):
            assert client.is_alive() and time.monotonic() < deadline, (
                client.error, {k: len(v) for k, v in client.messages.items()}, "".join(lines))
            time.sleep(0.2)
    finally:
        if client is not None:
            client.stop.set()
            client.join(10)
        try:
            lines.append(p.communicate(timeout=120)[0])    # unsubscribed: the linger ends
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert client.error is None, client.error
    return client, lines, p.returncode


@pytest.mark.timeout(600)
def test_compare_live_serves_both_runs_under_their_prefixes(tmp_path, paper_flut):
    """`hil compare --live` (in process): the fuzzy and the classical run on one server,
    each under its own prefix, every tick of each equal to its trace.csv."""
    scen = tmp_path / "half.toml"
    scen.write_text(SMOKE.read_text().replace("duration_s = 2.0", "duration_s = 0.5", 1))
    out = tmp_path / "cmp"
    argv = [sys.executable, "-m", "hil", "compare", "--scenario", str(scen),
            "--interface", "virtual", "--table", str(paper_flut), "--out", str(out),
            "--no-progress", "--no-oracle", "--no-matched", "--live", "0",
            "--live-rate", "0", "--live-wait", "300", "--live-linger", "300"]
    tr = {}

    def wanted():
        for m in ("fuzzy", "classical"):
            tr[m] = runner.trace_mod.read_csv(out / m / "trace.csv")
        return {f"/{m}/supervision": len(t["tick"]) for m, t in tr.items()}
    client, lines, rc = _watch(argv, lambda ln: ln.startswith("wrote "), wanted)
    assert rc == 0, "".join(lines)
    assert client.error is None, client.error
    for mode, t in tr.items():
        got = client.json(f"/{mode}/errors")
        assert [m["tick"] for _, m in got] == t["tick"].astype(int).tolist()
        assert [m["e_y"] for _, m in got] == t["ey"].tolist()
        assert [m["k_x"] for _, m in client.json(f"/{mode}/gains")] == t["kx"].tolist()
    assert tr["fuzzy"]["kx"].tolist() != tr["classical"]["kx"].tolist()
    assert "/oracle/errors" not in client.messages


def test_compare_live_is_refused_for_sandbox_runs(capsys):
    assert main(["compare", "--scenario", str(SMOKE), "--sandbox", "--live", "0",
                 "--no-progress"]) == 2
    assert "not its runs in a sandbox guest" in capsys.readouterr().err


def test_one_live_process_follows_two_run_folders_in_turn(tmp_path, paper_flut, sc):
    """What hil compare --live does for runs of processes: one server, each run's folder
    followed under its own prefix (RunView), the first read to its end before the next."""
    src = tmp_path / "done"
    runner.run_inprocess(SMOKE, "fuzzy", table=paper_flut, out=src, spec=SPEC)
    lp = live.LiveProcess(sc, "/fuzzy", 0, port=0)

    def run(_):
        for mode in ("fuzzy", "classical"):
            view = live.RunView(lp, f"/{mode}", tmp_path / mode)
            assert lp.wait_for_viewer(30), f"no subscription to /{mode}'s topics"
            view.start()
            _replay(src, tmp_path / mode, chunks=3)
            view.stop()

    client = _serve(lambda s: s, run, server=lp)
    tr = runner.trace_mod.read_csv(src / "trace.csv")
    n_frames = len((src / "bus.log").read_text().splitlines())
    for mode in ("fuzzy", "classical"):
        got = client.json(f"/{mode}/errors")
        assert [m["tick"] for _, m in got] == tr["tick"].astype(int).tolist(), {
            k: len(v) for k, v in client.messages.items()}.__repr__()
        assert [m["V0dot"] for _, m in client.json(f"/{mode}/supervision")] == tr["V0dot"].tolist()
        assert len(client.messages[f"/{mode}/can/raw"]) == n_frames
