"""The two bus runs of `hil compare --sandbox`, wherever a bus can be had.

A comparison is two runs over a bus (fuzzy, classical: fw-node and plant-sim as processes)
and in-process work (the float oracle, the matched-effort and front runs). Only the bus runs
need CAN. So they go where CAN is: on the host when its kernel has vcan; else both at once
in one sandbox boot (fuzzy on vcan0, classical on vcan2), so that a guest with two CPUs runs
them side by side while the host does the in-process work; else, where no guest boots or
the only one is QEMU/TCG (an emulated CPU, unless asked for by name), as processes on
python-can's udp_multicast bus, each run in a private network namespace of its own (two
runs on one multicast port would hear each other). Each run writes its usual
folder (trace.csv, metrics.json, bus log); the comparison reads them back.

A run cut short (a node died, a stall) still leaves its folder with what ran, marked in its
metrics' `end` record (hil.run.partial): the comparison goes on with it over the common span and
the failure is named (cut_short); a run that left no results is an error naming that run,
and the other run's folder stays as it is.
"""
from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

from ..report import trace as trace_mod
from ..errors import UserError
from ..sandbox import choose, guest, netns
from .. import sandbox

MODES = ("fuzzy", "classical")
GUEST_CHANNELS = {"fuzzy": "vcan0", "classical": "vcan2"}


@dataclass
class Plan:
    where: str                       # "host", a sandbox backend name, "udp_multicast", "virtual"
    line: str                        # what to print first and last, and to put in compare.md
    backend: object = None
    results: dict = field(default_factory=dict)
    error: BaseException | None = None
    thread: threading.Thread | None = None
    statuses: dict = field(default_factory=dict)   # mode -> exit status, where known


def plan(backend: str = "auto", *, use_cache: bool = True, log=None,
         socketcan_only: bool = False) -> Plan:
    """Where the bus runs will go, and the one line that says so (and why). Where the only
    guest that boots is QEMU/TCG and the backend was not asked for by name, the runs go on
    udp_multicast on the host instead: the same processes and wire at native speed, where
    an emulated CPU takes several times as long (`--backend qemu-tcg` forces the guest).
    socketcan_only: the runs need SocketCAN (the CiA 402 profile), whatever the cost."""
    b, tried = choose.select(sandbox.candidates(backend), sandbox.DEFAULT_CHANNELS,
                             use_cache=use_cache, log=log)
    if (b is not None and b.name == "qemu-tcg" and backend == "auto" and not socketcan_only
            and netns.usable()[0]):
        skipped = choose.explain(tried)
        return Plan("udp_multicast", "bus: python-can udp_multicast between processes in "
                                     "private network namespaces, not SocketCAN: the only CAN "
                                     "socket here is a QEMU/TCG guest, whose emulated CPU runs "
                                     "the nodes many times slower than the host"
                                     + (f" ({skipped})" if skipped else "")
                                     + "; --backend qemu-tcg runs them there")
    if b is None:
        why = choose.explain(tried)
        ok, ns_why = netns.usable()
        if ok:
            return Plan("udp_multicast", f"bus: python-can udp_multicast between processes in "
                                         f"private network namespaces, not SocketCAN: no CAN "
                                         f"socket here ({why})")
        return Plan("virtual", f"bus: python-can virtual, in process, not SocketCAN: no CAN socket "
                               f"here ({why}) and no network namespace for udp_multicast "
                               f"({ns_why})")
    skipped = choose.explain(tried)
    if b.name == "host":
        return Plan("host", "bus: SocketCAN on the host's vcan0", b)
    return Plan(b.name, f"bus: SocketCAN vcan0/vcan2 in a {b.name} guest (both runs at once)"
                        + (f"; skipped {skipped}" if skipped else ""), b)


def _run_argv(mode: str, args, out: Path, channel: str, interface: str) -> list[str]:
    argv = [sys.executable, "-m", "hil", "run", "--scenario", str(args.scenario),
            "--mode", mode, "--interface", interface, "--channel", channel,
            "--table", str(args.table), "--spec", str(args.spec), "--profile", args.profile,
            "--out", str(out / mode)]
    if getattr(args, "firmware", "py") != "py":
        argv += ["--firmware", args.firmware]
    if args.axes_per_node != 1:
        argv += ["--axes-per-node", str(args.axes_per_node)]
    if args.no_progress:
        argv.append("--no-progress")
    if args.transient_s is not None:
        argv += ["--transient-s", repr(args.transient_s)]
    return argv


def start(p: Plan, args, out: Path, log) -> None:
    """Start both runs in the background (a thread that waits on the guest or the two
    network namespaces); results() waits for them."""
    out = Path(out)
    for m in MODES:     # results left from an earlier compare must not pass for this one's
        (out / m / "metrics.json").unlink(missing_ok=True)

    def in_guest():
        a, b = (shlex.join(_run_argv(m, args, out, GUEST_CHANNELS[m], "socketcan"))
                for m in MODES)
        # both at once; each failing run says so, the guest's status is the first one's
        fa, fb = MODES
        script = (f"{a} & pa=$!; {b} & pb=$!; wait $pa; ra=$?; wait $pb; rb=$?; "
                  f"[ $ra -ne 0 ] && echo \"hil compare: the {fa} run exited $ra\" >&2; "
                  f"[ $rb -ne 0 ] && echo \"hil compare: the {fb} run exited $rb\" >&2; "
                  "[ $ra -ne 0 ] && exit $ra; exit $rb")
        out.mkdir(parents=True, exist_ok=True)
        rc = sandbox.run_in_sandbox(["sh", "-c", script], chosen=p.backend, log=log,
                                    rwdirs=[str(out.resolve())])
        if rc == 0:
            p.statuses.update({m: 0 for m in MODES})
        p.error = None if rc == 0 else UserError(f"the bus runs in the {p.where} guest "
                                                 f"ended with exit {rc}")

    def over_udp():
        env = dict(os.environ, **netns.env(p.line))
        procs = {m: subprocess.Popen(netns.argv(_run_argv(m, args, out, netns.GROUP,
                                                          netns.INTERFACE)), env=env,
                                     start_new_session=True)
                 for m in MODES}
        guest._LIVE.update(procs.values())       # ended at exit if the harness is stopped
        try:
            p.statuses.update({m: pr.wait() for m, pr in procs.items()})
        finally:
            for pr in procs.values():
                guest.kill_group(pr)
                guest._LIVE.discard(pr)

    work = in_guest if p.backend is not None and p.where != "host" else over_udp

    def body():
        try:
            work()
        except BaseException as exc:      # handed to the waiting thread
            p.error = exc

    p.thread = threading.Thread(target=body, daemon=True, name="bus runs")
    p.thread.start()


def result(p: Plan, mode: str, out: Path) -> dict:
    """The run of `mode`, read back from its folder (each run prints its own progress lines
    meanwhile): finished, or cut short with what ran (cut_short() names it). A run that
    left no results is a UserError naming it and where the other run's results are."""
    p.thread.join()
    if mode in p.results:
        return p.results[mode]
    folder = Path(out) / mode
    if not (folder / "metrics.json").is_file():
        rc = p.statuses.get(mode)
        how = (f"exit {rc}" if rc is not None else str(p.error) if p.error is not None
               else "no exit status")
        others = [m for m in MODES if m != mode and (Path(out) / m / "metrics.json").is_file()]
        raise UserError(f"the {mode} run over {p.where} left no results ({how}); its output "
                        f"is in {folder}" + "".join(f"; the {m} run's results are in "
                                                    f"{Path(out) / m}" for m in others))
    p.results[mode] = load_run(folder)
    return p.results[mode]


def cut_short(res: dict) -> str | None:
    """Why a run's metrics say it was cut short (analysis.run_end's `cut`), or None."""
    end = res["metrics"].get("end") or {}
    return end["summary"] if end.get("cut") else None


def load_run(folder: Path) -> dict:
    """A run folder as run_processes returns it: the merged trace and the metrics."""
    try:
        tr = trace_mod.read_csv(folder / "trace.csv", trace_mod.COLUMNS)
        m = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot read the run in {folder}: {exc}") from None
    return {"trace": tr, "metrics": m}
