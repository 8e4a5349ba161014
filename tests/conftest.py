"""Test-session rules for CAN access.

Tests marked `vcan` need a real SocketCAN vcan (their worker's own pair under pytest-xdist:
vcan_channels.py). `make test` runs them inside one `hil sandbox` boot (or on the host when
it has vcan). Outside CI a missing vcan0 skips
them; under CI=true it fails them, so a CI run can never pass with the vcan tests silently
skipped.
"""
from __future__ import annotations

import os
import re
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


def pytest_ignore_collect(collection_path, config):
    """`-m vcan` alone (the vcan suite) imports only the test files that can hold a vcan
    test: importing the other ~80 (numpy, scipy, skfuzzy, matplotlib) would cost every
    xdist worker of an emulated guest minutes. A file can when it names vcan, or imports a
    module of tests/ that can (tests/two_buses.py's parameters carry the mark)."""
    if config.getoption("markexpr", "") != "vcan" or not collection_path.is_file():
        return None
    if not (collection_path.name.startswith("test_") and collection_path.suffix == ".py"):
        return None
    return None if _may_hold_vcan_tests(Path(collection_path)) else True


_IMPORT = re.compile(r"^\s*(?:from\s+(\w+)|import\s+(\w+))", re.MULTILINE)


def _may_hold_vcan_tests(path: Path, seen=None) -> bool:
    seen = set() if seen is None else seen
    seen.add(path)
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return True
    if "vcan" in text:
        return True
    for m in _IMPORT.finditer(text):
        helper = path.parent / f"{m.group(1) or m.group(2)}.py"
        if helper not in seen and helper.is_file() and _may_hold_vcan_tests(helper, seen):
            return True
    return False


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
            if not _prebuilt_table(spec, tmp):
                assert lut_main(["build", str(spec), "-o", str(tmp)]) == 0
            tmp.replace(out)
    return out


PREBUILT_TABLE = "HIL_TEST_PAPER_TABLE"


def _prebuilt_table(spec: Path, dest: Path) -> bool:
    """Copy $HIL_TEST_PAPER_TABLE to dest when it is a table of this spec: `make test-vcan`
    builds it on the host just before the boot, so that a guest (an emulated CPU builds it
    in minutes) does not. A table of another spec is not taken: the fixture builds anew."""
    import hashlib

    from firmware_py.lut import TableError, load_artifact
    given = os.environ.get(PREBUILT_TABLE)
    if not given:
        return False
    try:
        data = Path(given).read_bytes()
        ok = load_artifact(data).spec_sha256 == hashlib.sha256(spec.read_bytes()).digest()
    except (OSError, TableError):
        ok = False
    if ok:
        dest.write_bytes(data)
    return ok


@pytest.fixture(scope="session")
def paper_artifact(paper_flut):
    from firmware_py.lut import load_artifact
    return load_artifact(paper_flut.read_bytes())
