"""The UML sandbox: exit status, output, environment, and no guest left behind."""
import os
import signal
import subprocess
import sys
import time

import pytest

from hil.sandbox import check_report, uml_binary, uml_module_dir

HIL = [sys.executable, "-m", "hil"]
CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")

needs_uml = pytest.mark.skipif(
    not CI and not (uml_binary() and uml_module_dir()),
    reason="user-mode-linux not installed (apt-get install user-mode-linux kmod)")


def _uml_pids():
    out = subprocess.run(["pgrep", "-f", "linux.uml"], capture_output=True, text=True).stdout
    return set(out.split())


@needs_uml
def test_exit_status_output_and_cwd_come_back(tmp_path):
    before = _uml_pids()
    marker = tmp_path / "seen"
    r = subprocess.run(HIL + ["sandbox", "--", "sh", "-c",
                              f"echo out-$HIL_SANDBOX; echo err >&2; pwd > {marker}; "
                              "ip link show vcan1 >/dev/null && exit 7"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 7, r.stderr
    assert "out-1" in r.stdout
    assert "err" in r.stderr
    assert marker.read_text().strip() == str(tmp_path)
    assert _uml_pids() <= before


@needs_uml
def test_interrupt_leaves_no_guest(tmp_path):
    before = _uml_pids()
    started = tmp_path / "started"
    p = subprocess.Popen(HIL + ["sandbox", "--", "sh", "-c", f"touch {started}; sleep 60"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not started.exists():
            assert time.monotonic() < deadline, "guest never started the command"
            time.sleep(0.1)
        assert _uml_pids() - before, "no UML process while the command runs"
        p.send_signal(signal.SIGINT)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode != 0
    time.sleep(0.5)
    assert _uml_pids() <= before, "a UML process outlived the sandbox"


def test_check_reports_each_requirement():
    ok, lines = check_report()
    text = "\n".join(lines)
    for what in ("host AF_CAN", "host vcan0", "UML kernel", "UML CAN modules", "sandbox"):
        assert what in text
    r = subprocess.run(HIL + ["sandbox", "--check"], capture_output=True, text=True)
    assert r.returncode == (0 if ok else 1)


def test_missing_command_is_a_clean_error():
    r = subprocess.run(HIL + ["sandbox"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "no command given" in r.stderr


def test_missing_uml_names_the_package(monkeypatch):
    from hil import sandbox
    from hil.errors import UserError
    monkeypatch.setattr(sandbox, "uml_binary", lambda: None)
    with pytest.raises(UserError, match="user-mode-linux"):
        sandbox.run_in_sandbox(["true"])


def test_bus_factory_names_the_fix_for_a_missing_channel(monkeypatch):
    from hil import bus
    from hil.errors import UserError
    monkeypatch.setattr(bus, "host_can_socket", lambda: (True, "ok"))
    with pytest.raises(UserError, match=r"ip link add dev vcan9 type vcan"):
        bus.open_bus("vcan9", "socketcan")
    with pytest.raises(UserError, match="unknown CAN interface"):
        bus.open_bus("x", "pcan-nonexistent")


@needs_uml
def test_guest_has_shared_memory_for_multiprocessing(tmp_path):
    r = subprocess.run(HIL + ["sandbox", "--", sys.executable, "-c",
                              "import multiprocessing as m; m.Queue(); print('shm-ok')"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "shm-ok" in r.stdout
