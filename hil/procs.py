"""Child processes that never outlive the harness: terminate, wait, kill on timeout, in a
finally; and on Linux the kernel sends them SIGTERM if the harness itself dies."""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
from pathlib import Path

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

    def check_alive(self) -> None:
        """RuntimeError naming a child that exited early, with the tail of its output."""
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is not None:
                raise ChildDied(name, rc, self.tail(name))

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


class ChildDied(RuntimeError):
    def __init__(self, name, rc, tail):
        self.name, self.rc, self.tail = name, rc, tail
        super().__init__(f"{name} exited early with status {rc}" + (f":\n{tail}" if tail else ""))


class TerminateAsInterrupt:
    """SIGTERM raises KeyboardInterrupt inside the block, so finally clauses run (a killed
    harness must still stop its children)."""

    def __enter__(self):
        self._old = None
        if os.name == "posix":
            try:
                self._old = signal.signal(signal.SIGTERM, self._raise)
            except ValueError:  # not the main thread
                self._old = None
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
        return False
