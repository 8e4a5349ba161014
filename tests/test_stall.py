"""The stall watchdog of runs over a bus tells a starved run (a busy machine, a guest whose
host is loaded) from a stalled one (a node that sleeps for good): it counts neither the time
the harness itself was not scheduled nor the time a node wanted a CPU."""
import os
import signal
import subprocess
import sys
import time

import pytest

from hil.bus import wire
from hil.run import session, stall


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_steps_on_time_with_the_nodes_asleep_count_in_full():
    clock = FakeClock()
    sc = stall.StallClock(lambda: False, clock=clock)
    for _ in range(100):
        clock.t += 0.1
        sc.advance()
    assert abs(sc.stalled_s - 10.0) < 1e-9 and abs(sc.wall_s - 10.0) < 1e-9
    sc.progress()
    assert sc.stalled_s == 0.0


def test_a_frozen_harness_counts_one_capped_step_and_a_busy_node_none():
    clock = FakeClock()
    sc = stall.StallClock(lambda: False, clock=clock)
    clock.t += 30.0                 # the guest was not scheduled for 30 s
    assert sc.advance() == stall.STEP_CAP_S and sc.wall_s == 30.0
    busy = [True]
    sc = stall.StallClock(lambda: busy[0], clock=clock)
    for _ in range(1000):           # 100 s of a node waiting for a CPU
        clock.t += 0.1
        sc.advance()
    assert sc.stalled_s == 0.0
    busy[0] = False                 # seen at the next step once BUSY_EVERY_S has passed
    clock.t += stall.BUSY_EVERY_S
    assert abs(sc.advance() - stall.BUSY_EVERY_S) < 1e-9


def test_the_nodes_are_asked_whether_busy_at_most_every_busy_every_s():
    """The harness steps at every frame it reads (thousands a second); asking the nodes'
    /proc each time cost ~10 ms a step in a loaded UML guest and put the harness tens of
    seconds behind the bus. Asked at most every BUSY_EVERY_S, a change is still seen
    within that, and the stall counts as before."""
    clock, asked, busy = FakeClock(), [], [False]

    def is_busy():
        asked.append(clock.t)
        return busy[0]

    sc = stall.StallClock(is_busy, clock=clock)
    for _ in range(2000):               # 2 s of frames, one a millisecond
        clock.t += 0.001
        sc.advance()
    assert len(asked) <= 2 / stall.BUSY_EVERY_S + 1
    assert abs(sc.stalled_s - 2.0) < 1e-6
    busy[0] = True
    for _ in range(1000):
        clock.t += 0.001
        sc.advance()
    assert 2.0 <= sc.stalled_s <= 2.0 + stall.BUSY_EVERY_S + 1e-6   # seen within BUSY_EVERY_S


def test_runnable_sees_a_spinning_process_and_not_a_sleeping_or_stopped_one():
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    sleep = subprocess.Popen(["sleep", "60"])
    stopped = subprocess.Popen(["sleep", "60"])
    try:
        os.kill(stopped.pid, signal.SIGSTOP)
        time.sleep(0.3)
        # a spinning process on a machine with other work may be between slices (R either way)
        assert stall.runnable([spin.pid])
        assert not stall.runnable([sleep.pid, stopped.pid])
        assert not stall.runnable([999999999])       # gone: not busy
    finally:
        for p in (spin, sleep, stopped):
            p.kill()
            p.wait()


def test_runnable_counts_a_node_in_uninterruptible_wait_as_busy(tmp_path):
    """A node blocked in D (its trace's write through a guest's 9p share, the host's I/O
    thread starved) is slow, not stalled; a sleeping (S) or stopped (T) one is idle. The
    states as /proc/PID/stat gives them, the command name with a ") " of its own."""
    for pid, state in ((11, "D"), (12, "S"), (13, "T"), (14, "R")):
        (tmp_path / str(pid)).mkdir()
        (tmp_path / str(pid) / "stat").write_text(f"{pid} (fw-node) x) {state} 1 1 1 0 -1\n")
    assert stall.runnable([11], proc=str(tmp_path))
    assert stall.runnable([12, 14], proc=str(tmp_path))
    assert not stall.runnable([12, 13, 15], proc=str(tmp_path))


def _session(recv, busy, stall_timeout_s):
    s = session.Session(lambda m: None, recv, [], (0.0, 0.0, 0.0), "fuzzy",
                        stall_timeout_s=stall_timeout_s, busy=busy)
    return s


def test_a_run_whose_harness_was_frozen_goes_on_and_a_silent_one_stalls():
    """The harness's receive stops for 2 s (its guest frozen) with a 1 s stall timeout: the
    run goes on to FINISHED. The same silence with the harness on time is a stall."""
    enc = wire.Encoder()
    frames = [enc.encode(wire.WHEEL_ENC, ENC_R=1, ENC_L=1), "freeze",
              enc.encode(wire.WHEEL_ENC, ENC_R=2, ENC_L=2),
              enc.encode(wire.PLANT_STATUS, STATE=wire.PLANT_FINISHED, TICK=2)]

    def recv(timeout):
        item = frames.pop(0) if frames else None
        if item == "freeze":
            time.sleep(2.0)
            return None
        if item is None:
            time.sleep(timeout)
        return item

    s = _session(recv, lambda: False, 1.0)
    s.wait_finished()
    assert s.plant_state == wire.PLANT_FINISHED and s.plant_tick == 2

    frames[:] = [enc.encode(wire.WHEEL_ENC, ENC_R=1, ENC_L=1)]
    s = _session(recv, lambda: False, 1.0)
    t0 = time.monotonic()
    try:
        s.wait_finished()
        raise AssertionError("a silent run did not stall")
    except session.UserError as exc:
        assert "stalled at plant tick 1" in str(exc) and "nodes idle" in str(exc)
    assert 1.0 <= time.monotonic() - t0 < 10


def test_a_busy_node_keeps_a_silent_run_going():
    enc = wire.Encoder()
    n = [0]

    def recv(timeout):
        n[0] += 1
        time.sleep(timeout)
        if n[0] == 1:
            return enc.encode(wire.WHEEL_ENC, ENC_R=1, ENC_L=1)
        if n[0] == 30:              # 3 s later, with a 1 s timeout: the node was busy
            return enc.encode(wire.PLANT_STATUS, STATE=wire.PLANT_FINISHED, TICK=2)
        return None

    s = _session(recv, lambda: True, 1.0)
    s.wait_finished()
    assert s.plant_state == wire.PLANT_FINISHED


# -- real runs: fw-node and plant-sim as processes on udp_multicast in a network namespace --

def _start_run(tmp_path, paper_flut, *extra):
    import pytest

    from hil.sandbox import netns
    ok, why = netns.usable()
    if not ok:
        pytest.skip(f"no network namespace here: {why}")
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "run"
    argv = netns.argv([sys.executable, "-m", "hil", "run", "--scenario",
                       str(root / "scenarios" / "short_smoke.toml"), "--table", str(paper_flut),
                       "--spec", str(root / "specs" / "paper_fis.toml"), "--out", str(out),
                       "--no-progress", "--interface", netns.INTERFACE, "--channel", netns.GROUP,
                       "--stall-timeout-s", "1", *extra])
    p = subprocess.Popen(argv, env=dict(os.environ, **netns.env("test")), cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    trace = out / "plant_trace.csv"
    deadline = time.monotonic() + 300
    while not (trace.exists() and trace.stat().st_size > 20_000):
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline, "the run never got going"
        time.sleep(0.02)
    return p, out


def _finish(p, timeout=300):
    try:
        return p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def test_a_run_frozen_whole_for_3_s_completes_under_a_1_s_stall_timeout(tmp_path, paper_flut):
    """The harness and both nodes stopped at once (what a host does to a guest it does not
    schedule): no progress for 3 s of wall clock, and none of it is a stall."""
    import json
    p, out = _start_run(tmp_path, paper_flut)
    os.killpg(p.pid, signal.SIGSTOP)
    time.sleep(3.0)
    os.killpg(p.pid, signal.SIGCONT)
    _, err = _finish(p)
    assert p.returncode == 0, err[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["ticks"] == m["plant_ticks"] == 2000


def test_a_stopped_node_is_a_stall_within_seconds(tmp_path, paper_flut):
    """plant-sim stopped for good, the firmware waiting for it and the harness on time: the
    run is stopped as stalled, exit 3, the cut run's results written."""
    import json
    p, out = _start_run(tmp_path, paper_flut)
    pids = subprocess.run(["pgrep", "-f", "--", f"--trace {out / 'plant_trace.csv'}"],
                          capture_output=True, text=True, check=False).stdout.split()
    assert len(pids) == 1
    os.kill(int(pids[0]), signal.SIGSTOP)
    t0 = time.monotonic()
    _, err = _finish(p)
    assert p.returncode == 3, err[-2000:]
    assert "stalled at plant tick" in err and "nodes idle" in err
    assert time.monotonic() - t0 < 60
    m = json.loads((out / "metrics.json").read_text())
    assert m["end"]["cut"] and 0 < m["ticks"] < 2000


def test_a_wait_for_a_busy_node_outlasts_its_timeout_and_a_sleeping_one_does_not():
    """Waiting for a node's answer (the start-up, a segment's REF_ACK) counts like the stall
    watchdog: a node that wants a CPU is slow, not gone; a silent sleeping one times out."""
    enc = wire.Encoder()
    n = [0]

    def recv(timeout):
        n[0] += 1
        time.sleep(timeout)
        return enc.encode(wire.PLANT_STATUS, STATE=0, TICK=0) if n[0] == 25 else None

    s = _session(recv, lambda: True, 1.0)
    s._pump(lambda: s.plant_state is not None, 1.0, "the plant")      # 2.5 s: no timeout
    assert s.plant_state == 0
    s = _session(lambda t: time.sleep(t), lambda: False, 1.0)
    t0 = time.monotonic()
    try:
        s._pump(lambda: False, 1.0, "the plant")
        raise AssertionError("no timeout")
    except session.UserError as exc:
        assert "timed out after 1 s waiting for the plant" in str(exc)
        assert "with no node wanting a CPU" in str(exc)     # idle nodes, not the wall limit
    assert time.monotonic() - t0 < 5
    s = _session(lambda t: time.sleep(t), lambda: True, 0.2)           # busy for ever
    t0 = time.monotonic()
    try:
        s._pump(lambda: False, 0.2, "the plant")
        raise AssertionError("no timeout")
    except session.UserError as exc:
        assert "the wall-clock limit" in str(exc)
    assert time.monotonic() - t0 < 10 * 0.2 + 2


# a node whose start-up keeps its CPU busy for 1.5 s (a loaded machine's slow start) before
# it says READY; and one that sleeps without a word (a hung one)
SLOW_START = ("import time\nt = time.monotonic()\nwhile time.monotonic() - t < 1.5:\n    pass\n"
              "print('READY', flush=True)\ntime.sleep(60)\n")
HUNG = "import time\ntime.sleep(60)\n"


def test_a_slow_start_is_waited_for_a_hung_one_is_not(tmp_path):
    import pytest

    from hil.errors import UserError
    from hil.run import procs, runner
    with procs.Children() as children:
        children.start("slow", [sys.executable, "-c", SLOW_START], tmp_path / "slow.out")
        runner._wait_ready(children, "slow", tmp_path / "slow.out", timeout_s=0.5)
        children.start("hung", [sys.executable, "-c", HUNG], tmp_path / "hung.out")
        with pytest.raises(UserError, match="hung did not start"):
            runner._wait_ready(children, "hung", tmp_path / "hung.out", timeout_s=0.5)


def test_a_harness_behind_its_frames_is_slow_not_facing_a_silent_node():
    """The REF_ACK the wait is for sits behind 30 status frames that the harness handles
    slower than its 1 s timeout allows (a starved guest: 0.05 s a frame), while both nodes
    sleep. The frames not yet handled are the harness's own backlog, not the nodes'
    silence: the wait ends with the ack. Counting only the nodes, it times out."""
    import can
    enc = wire.Encoder()

    def session_on_a_backlog(busy_of):
        reader = can.BufferedReader()
        for _ in range(30):
            reader.on_message_received(enc.encode(wire.PLANT_STATUS, STATE=0, TICK=0))
        reader.on_message_received(enc.encode(wire.FW_STATUS, STATE=0, MODE=0, FAULT=0))

        def recv(timeout):
            time.sleep(0.05)
            return reader.get_message(timeout)
        return session.Session(lambda m: None, recv, [], (0.0, 0.0, 0.0), "fuzzy",
                               busy=busy_of(reader))

    s = session_on_a_backlog(lambda reader: stall.busy_check(reader, lambda: []))
    s._pump(lambda: s.fw_state is not None, 1.0, "the firmware")
    assert s.fw_state == 0
    s = session_on_a_backlog(lambda reader: lambda: stall.runnable([]))
    with pytest.raises(session.UserError, match="no node wanting a CPU"):
        s._pump(lambda: s.fw_state is not None, 1.0, "the firmware")
