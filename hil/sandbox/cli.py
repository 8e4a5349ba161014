"""`hil sandbox`'s command line (the work is in the package's other modules)."""
from __future__ import annotations

import argparse
import subprocess
import sys

from ..errors import UserError
from . import DEFAULT_CHANNELS, backends, candidates, choose, default_cpus, netns, run_in_sandbox

DESCRIPTION = """\
Run CMD where vcan0 exists, in the current directory with the current environment, stream
its output and exit with its status. Where the host kernel has CAN, CMD runs on the host;
otherwise in a guest kernel that sees the host filesystem: User-Mode Linux (Debian
`user-mode-linux`, ~2 s boot, native speed), or Debian's own kernel under QEMU through
an init of our own (`qemu-system-x86 linux-image-amd64 busybox-static`), with KVM where
nested virtualization works, else TCG (a few seconds' boot, guest code ~14x slower).
The backend is chosen by booting each in that order under a timeout (not by looking for
binaries); the verdicts are cached per machine, and the chosen one is named on stderr with
the reason each earlier one was skipped. In a QEMU guest the root filesystem is read-only
except the current directory, /tmp (a guest-private overlay) and --rwdir directories; the
venv running hil stays read-only there even inside the current directory (it is read
through the guest's cache of the root: an emulated CPU pays dearly for each file access
that goes to the host). No guest process outlives the command."""

EPILOG = """\
examples:
  hil sandbox --check                      boot each backend, print what works
  hil sandbox -- ip link show vcan0
  hil sandbox --backend qemu -- .venv/bin/python -m pytest -m vcan
  hil sandbox --fallback udp -- hil compare --scenario scenarios/paper_mixed.toml

exit status: CMD's; 124 when --timeout stopped it; 125 when the guest gave no status;
2 when no backend works (it names each one tried and why)."""


def add_parser(sub, help_line: str) -> None:
    p = sub.add_parser("sandbox", help=help_line,
                       description=DESCRIPTION, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true",
                   help="boot each backend with a trivial command and print a table (backend, "
                        "works or why not, boot time); exit 0 when at least one works")
    p.add_argument("--backend", default="auto",
                   help="auto (default: host, uml, qemu-kvm, qemu-tcg, the first that boots), "
                        "host, uml, qemu (KVM, else TCG), qemu-kvm or qemu-tcg")
    p.add_argument("--auto", action="store_true",
                   help="the same as --backend auto (kept for older scripts)")
    p.add_argument("--reprobe", action="store_true",
                   help="ignore the cached verdicts of earlier probes on this machine")
    p.add_argument("--probe-timeout", type=float, default=None, metavar="S",
                   help="seconds a probe boot may take (default: host 15, uml 60, qemu-kvm 60, "
                        "qemu-tcg 300)")
    p.add_argument("--fallback", default="none", choices=("none", "udp", "host"),
                   help="udp: where no backend boots, run CMD on the host in a private network "
                        "namespace with HIL_CAN_INTERFACE=udp_multicast (python-can's UDP "
                        "multicast bus on loopback; the nodes stay separate processes) and say "
                        "so; for commands that take their bus from the environment "
                        "; host: run CMD on the host as it is, e.g. tests that then skip "
                        "(default: none, fail)")
    p.add_argument("--mem", default=None, help="guest memory (default: uml 1G, qemu 2G)")
    p.add_argument("--cpus", type=int, default=None,
                   help=f"guest CPUs for QEMU (default: {default_cpus()}; UML has one)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="stop the guest after S seconds (exit 124)")
    p.add_argument("--channels", default=",".join(DEFAULT_CHANNELS),
                   help=f"comma-separated vcan interfaces to create (default "
                        f"{','.join(DEFAULT_CHANNELS)})")
    p.add_argument("--rwdir", action="append", default=[], metavar="DIR",
                   help="QEMU: another host directory the guest may write (repeatable; the "
                        "current directory always is)")
    p.add_argument("--keep", action="store_true", help="keep the guest's work dir (for debugging)")
    p.add_argument("cmd", nargs="*", metavar="CMD", help="command to run (put it after --)")
    p.set_defaults(func=_cmd)


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def check(names, channels, timeout=None) -> tuple[bool, list[str]]:
    """Boot each backend now (no cache) and tabulate the verdicts."""
    rows = []
    for name in names:
        b = backends.make(name)
        v = choose.probe(b, channels, timeout=timeout)
        if b.is_guest and v.booted:
            choose._store(b, v)
        rows.append(v)
    w = max(len(v.backend) for v in rows)
    lines = [f"{'backend':<{w}}  {'boot s':>6}  verdict"]
    for v in rows:
        t = f"{v.boot_s:6.1f}" if v.boot_s is not None else f"{'-':>6}"
        lines.append(f"{v.backend:<{w}}  {t}  {'works' if v.ok else 'no: ' + v.why}")
    return any(v.ok for v in rows), lines


def _cmd(args) -> int:
    channels = [c for c in args.channels.split(",") if c]
    if not channels:
        raise UserError("--channels: give at least one interface name")
    names = candidates("auto" if args.auto else args.backend)
    if args.check:
        ok, lines = check(names, channels, args.probe_timeout)
        print("\n".join(lines))
        print("CAN socket: " + ("available" if ok else "NOT available"))
        return 0 if ok else 1
    if not args.cmd:
        raise UserError("no command given: hil sandbox -- CMD [ARGS...]")
    try:
        # with nothing to fall back to, the last candidate's own boot is its probe
        b, tried = choose.select(names, channels, use_cache=not args.reprobe,
                                 timeout=args.probe_timeout, log=_log,
                                 probe_last=args.fallback != "none")
    except KeyboardInterrupt:
        return 130
    if b is None:
        why = choose.explain(tried)
        if args.fallback == "udp":
            return _udp(args.cmd, why)
        if args.fallback == "host":
            _log(f"hil sandbox: no CAN sandbox works here ({why}): running on the host without vcan")
            return subprocess.call(list(args.cmd))
        raise UserError(f"no CAN sandbox works here: {why} (`hil sandbox --check` boots "
                        "each one and says more)")
    from . import announce
    _log(announce(b, tried))
    try:
        return run_in_sandbox(args.cmd, channels=channels, mem=args.mem, cpus=args.cpus,
                              timeout=args.timeout, keep=args.keep, rwdirs=args.rwdir,
                              log=_log, chosen=b, unprobed=tried[-1].unprobed)
    except KeyboardInterrupt:
        return 130


def _udp(cmd, why) -> int:
    import os
    note = f"no SocketCAN here ({why})"
    ok, ns_why = netns.usable()
    if not ok:
        raise UserError(f"{note}, and no private network namespace for the udp_multicast "
                        f"fallback: {ns_why}")
    _log(f"hil sandbox: {note}: running over python-can udp_multicast ({netns.GROUP}) in a "
         "private network namespace")
    try:
        return subprocess.call(netns.argv(list(cmd)), env=dict(os.environ, **netns.env(note)))
    except KeyboardInterrupt:
        return 130
