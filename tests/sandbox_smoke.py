"""The guest's half of the QEMU fallback smoke test (tests/test_sandbox.py): run inside
`hil sandbox`, it does the CAN work and writes what it saw; the host test judges it.

    python tests/sandbox_smoke.py OUT TABLE SCENARIO

0. OUT/facts.json: its cwd, environment, /dev/shm and vcan channels;
1. a second process (hil.bus.vcan_peer) sends N frames on vcan0 and this one receives them
   into OUT/frames.txt ("ID DATA" per frame, in arrival order);
2. one lockstep run over vcan0 (fw-node and plant-sim as processes) into OUT/run, with the
   table built on the host.
OUT/phases.json: the guest's wall seconds of each phase (an emulated guest is slow; the
report says where the time went). One interpreter does both, so that an emulated CPU
imports python-can and numpy once."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

STARTED = time.time()       # before any project import: the host subtracts its launch time
N_FRAMES = 1000


def exchange_frames(out: Path, channel: str = "vcan0") -> None:
    from hil.bus.channel import open_bus
    from hil.bus.vcan_peer import SEND_ID
    rx = open_bus(channel, "socketcan", record_all=True)
    rx.set_filters([{"can_id": SEND_ID, "can_mask": 0x7FF}])
    sender = subprocess.Popen([sys.executable, "-m", "hil.bus.vcan_peer", "send", "--count",
                               str(N_FRAMES), "--channel", channel, "--interface", "socketcan"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    lines = []
    try:
        if sender.stdout.readline().strip() != "READY":
            raise SystemExit("vcan_peer did not start")
        sender.stdin.write("go\n")
        sender.stdin.flush()
        while len(lines) < N_FRAMES:
            msg = rx.recv(timeout=30)
            if msg is None:
                break                  # the host test names how many came
            lines.append(f"{msg.arbitration_id:03X} {bytes(msg.data).hex()}")
        extra = rx.recv(timeout=0.2)
        if extra is not None:
            lines.append(f"{extra.arbitration_id:03X} {bytes(extra.data).hex()}")
        sender.wait(timeout=30)
    finally:
        if sender.poll() is None:
            sender.kill()
            sender.wait()
        rx.shutdown()
    (out / "frames.txt").write_text("".join(f"{ln}\n" for ln in lines))


def lockstep_run(out: Path, table: str, scenario: str, channel: str = "vcan0") -> None:
    from hil.run import runner
    runner.run_processes(scenario, "fuzzy", channel=channel, interface="socketcan",
                         table=table, out=out / "run", progress=False,
                         spec=Path(__file__).resolve().parent.parent / "specs" / "paper_fis.toml")


def guest_facts(out: Path) -> None:
    """What every backend must give a command (tests/test_sandbox.py checks it for the
    others): the caller's cwd and environment, /dev/shm for multiprocessing, every vcan."""
    import multiprocessing
    import os
    multiprocessing.Queue()
    links = sorted(os.listdir("/sys/class/net"))
    (out / "facts.json").write_text(json.dumps({
        "cwd": os.getcwd(), "backend": os.environ.get("HIL_SANDBOX_BACKEND"),
        "marker": os.environ.get("SANDBOX_SMOKE_MARKER"), "shm": True,
        "links": [n for n in links if n.startswith("vcan")]}))


def main(argv) -> int:
    out, table, scenario = Path(argv[0]), argv[1], argv[2]
    out.mkdir(parents=True, exist_ok=True)
    guest_facts(out)
    phases, t = {"started_at": STARTED}, time.monotonic()
    exchange_frames(out)
    phases["frames_s"], t = time.monotonic() - t, time.monotonic()
    lockstep_run(out, table, scenario)
    phases["lockstep_run_s"] = time.monotonic() - t
    (out / "phases.json").write_text(json.dumps(phases))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
