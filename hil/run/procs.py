"""Child processes that never outlive the harness: terminate, wait, kill on timeout, in a
finally; and on Linux the kernel sends them SIGTERM if the harness itself dies."""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..errors import interrupt_for

_PR_SET_PDEATHSIG = 1
# Where the packages this process runs live: a child (python -P -m NAME) gets it first on its
# PYTHONPATH and not the current directory, so it runs the same code as the harness, never
# a hil/ or lut_gen/ that happens to sit in the directory the user runs from.
PROJECT_ROOT = str(Path(__file__).resolve().parent.parent)


def project_env(env=None) -> dict:
    e = dict(os.environ if env is None else env)
    e["PYTHONPATH"] = os.pathsep.join([PROJECT_ROOT, *filter(None, [e.get("PYTHONPATH")])])
    return e


def _die_with_parent():  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


class Children:
    """`with Children() as ch: ch.start(name, argv, log_path)`; everything started is
    stopped on exit, whatever the exit is."""

    def __init__(self, stop_timeout_s: float = 3.0):
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = {}
        self.stop_timeout_s = stop_timeout_s

    def start(self, name: str, argv, log_path, env=None) -> subprocess.Popen:
        log = open(log_path, "wb")
        self.logs[name] = (log, log_path)
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                             env=project_env(env), preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        self.procs[name] = p
        return p

    def check_alive(self, normal_exit=()) -> None:
        """ChildDied naming a child that exited early, with the tail of its output; the
        children named in normal_exit may exit with status 0 (they end on their own)."""
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is not None and not (rc == 0 and name in normal_exit):
                raise ChildDied(name, rc, self.tail(name))

    def wait_exit(self, name: str, timeout_s: float, give_up=lambda: False) -> int | None:
        """Wait up to timeout_s for one child to end on its own (or give_up() to be true);
        its exit status, or None if it still runs."""
        p = self.procs[name]
        deadline = time.monotonic() + timeout_s
        while p.poll() is None and time.monotonic() < deadline and not give_up():
            time.sleep(0.05)
        return p.poll()

    def tail(self, name: str, n: int = 15) -> str:
        log, path = self.logs[name]
        log.flush()
        try:
            with open(path, "rb") as f:
                lines = f.read().decode("utf-8", "replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def stop(self) -> dict[str, int | None]:
        """Terminate all, wait, kill what is left; returns the exit codes."""
        codes = {}
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        for log, _ in self.logs.values():
            log.close()
        return codes

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False


def exit_text(rc: int) -> str:
    """A child's exit status in words: "exit status 5", "killed by SIGKILL"."""
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit status {rc}"


_NOTE = re.compile(r"[\w.-]+: note: ")


class ChildDied(RuntimeError):
    def __init__(self, name, rc, tail):
        self.name, self.rc, self.tail = name, rc, tail
        super().__init__(f"{name} exited early with status {rc}" + (f":\n{tail}" if tail else ""))

    @property
    def last_line(self) -> str:
        """The child's last line of output (a crash's exception, an error message), or "";
        a node's start-up notes ("fw-node: note: ...") are no reason it died."""
        lines = [ln.strip() for ln in self.tail.splitlines()
                 if ln.strip() and not _NOTE.match(ln.strip())]
        return lines[-1] if lines else ""

    def one_line(self) -> str:
        """ "fw-node died, killed by SIGKILL" ("... exited early, exit status 0" for a node
        stopped from outside), with its last line of output when it said any."""
        return (f"{self.name} {'exited early' if self.rc == 0 else 'died'}, {exit_text(self.rc)}"
                + (f": {self.last_line}" if self.last_line else ""))


class StopRequest:
    """Ctrl-C (SIGINT) and SIGTERM inside the block ask the run to stop instead of raising
    wherever the main thread happens to be (half-way through a log record, say): `requested`
    names the first signal, and check() raises KeyboardInterrupt (hil.errors.Terminated for
    SIGTERM) where the caller can stop cleanly (between frames). A second signal raises at once. Outside the main thread the
    signals stay as they were."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self):
        self.requested = None
        self._old = {}

    def __enter__(self):
        self.requested = None
        for name in self.SIGNALS:
            sig = getattr(signal, name, None)
            if sig is None:
                continue
            try:
                self._old[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread
                pass
        return self

    def _on_signal(self, signum, frame):
        if self.requested is not None:
            raise interrupt_for(self.requested)
        self.requested = signal.Signals(signum).name

    def check(self) -> None:
        if self.requested is not None:
            raise interrupt_for(self.requested)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False
