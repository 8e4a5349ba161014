"""Test-session rules for CAN access.

Tests marked `vcan` need a real SocketCAN vcan (their worker's own pair under pytest-xdist:
vcan_channels.py). `make test` runs them inside one `hil sandbox` boot (or on the host when
it has vcan). Outside CI a missing vcan0 skips
them; under CI=true it fails them, so a CI run can never pass with the vcan tests silently
skipped.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from vcan_channels import CHANNEL

from hil.bus.channel import can_available

_state: dict = {}

# pytest-xdist workers that `-n auto` starts in a one-CPU UML guest (see below)
UML_WORKERS = int(os.environ.get("HIL_UML_WORKERS", "0"))


def pytest_xdist_auto_num_workers(config):
    """`-n auto` inside `hil sandbox` (the vcan suite): one worker per guest CPU, at most one
    per vcan pair the sandbox made (vcan_channels.py); in the one-CPU UML guest
    UML_WORKERS ($HIL_UML_WORKERS; 0: the tests run in the one pytest process). Elsewhere
    xdist's own count (the host's cores)."""
    backend = os.environ.get("HIL_SANDBOX_BACKEND")
    if not backend:
        return None
    cpus = len(os.sched_getaffinity(0))
    pairs = len(list(Path("/sys/class/net").glob("vcan*"))) // 2
    n = min(UML_WORKERS if backend == "uml" else cpus, pairs)
    return n if n > 1 else 0       # one worker is the plain run with a process more


def _vcan():
    if "vcan" not in _state:
        _state["vcan"] = can_available(CHANNEL)
    return _state["vcan"]


def pytest_runtest_setup(item):
    if item.get_closest_marker("vcan") is None:
        return
    ok, why = _vcan()
    if ok:
        return
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI=true and no CAN socket: {why}", pytrace=False)
    pytest.skip(f"no CAN socket: {why}")


def pytest_configure(config):
    """A pytest started with SIGINT ignored (a background job of a non-interactive shell, and
    so its xdist workers) hands that on to every process a test starts, and a Ctrl-C test's
    SIGINT then does nothing: the child runs on to its end or the test's timeout. Ignored
    here, it is Python's KeyboardInterrupt again, and a child starts with the default."""
    import signal
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def paper_flut(tmp_path_factory) -> Path:
    """specs/paper_fis.toml compiled once per test run (a build takes ~10 s): under
    pytest-xdist the first worker that needs it builds it into the run's shared base
    directory, under a lock, and the others read the same file."""
    import fcntl

    from lut_gen.cli import main as lut_main
    spec = ROOT / "specs" / "paper_fis.toml"
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = tmp_path_factory.getbasetemp().parent / "paper_table"
    else:
        shared = tmp_path_factory.mktemp("paper_table")
    shared.mkdir(exist_ok=True)
    out = shared / "paper.flut"
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not out.is_file():
            tmp = shared / f"building-{os.getpid()}.flut"
            assert lut_main(["build", str(spec), "-o", str(tmp)]) == 0
            tmp.replace(out)
    return out


@pytest.fixture(scope="session")
def paper_artifact(paper_flut):
    from firmware_py.lut import load_artifact
    return load_artifact(paper_flut.read_bytes())
