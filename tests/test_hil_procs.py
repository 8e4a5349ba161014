"""Child processes never outlive the harness: on an exception, on SIGTERM/Ctrl-C, and when
the harness itself is killed outright (the kernel's parent-death signal)."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hil.run import procs

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie has exited; only the reaping is left
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_children_are_stopped_when_the_block_raises(tmp_path):
    pids = []
    with pytest.raises(RuntimeError):
        with procs.Children(stop_timeout_s=2) as ch:
            pids.append(ch.start("a", SLEEPER, tmp_path / "a.out").pid)
            pids.append(ch.start("b", SLEEPER, tmp_path / "b.out").pid)
            raise RuntimeError("boom")
    assert not any(_alive(p) for p in pids)


def test_a_child_that_ignores_sigterm_is_killed(tmp_path):
    stubborn = [sys.executable, "-c",
                "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('ready', flush=True); time.sleep(60)"]
    with procs.Children(stop_timeout_s=0.5) as ch:
        p = ch.start("s", stubborn, tmp_path / "s.out")
        deadline = time.monotonic() + 10
        while b"ready" not in (tmp_path / "s.out").read_bytes() and time.monotonic() < deadline:
            time.sleep(0.05)
    assert p.returncode == -signal.SIGKILL


def test_child_that_dies_early_is_reported_with_its_output(tmp_path):
    with procs.Children() as ch:
        ch.start("bad", [sys.executable, "-c", "print('no table'); raise SystemExit(2)"],
                 tmp_path / "bad.out")
        ch.procs["bad"].wait(timeout=10)
        with pytest.raises(procs.ChildDied, match="no table"):
            ch.check_alive()


@pytest.mark.parametrize("how", ["sigterm", "sigkill"])
def test_children_die_with_a_killed_harness(tmp_path, how):
    # a harness process that starts a child, reports its pid and waits
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {os.getcwd()!r})
        from hil.run import procs
        # as hil run does: the signal asks to stop, the loop stops between its steps
        with procs.StopRequest() as stop, procs.Children() as ch:
            p = ch.start("child", {SLEEPER!r}, {str(tmp_path / 'c.out')!r})
            print(p.pid, flush=True)
            for _ in range(1200):
                stop.check()
                time.sleep(0.05)
    """)
    harness = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    child = int(harness.stdout.readline())
    assert _alive(child)
    harness.send_signal(signal.SIGTERM if how == "sigterm" else signal.SIGKILL)
    harness.wait(timeout=10)
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child)
