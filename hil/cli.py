"""`hil`: the harness command line. Each subcommand lives in its own module; this file only
wires them together and turns user errors into one clean line and exit status 2 (3 for a run
cut short by a failing node, 130 for Ctrl-C, 143 for SIGTERM)."""
from __future__ import annotations

import argparse
import signal
import sys

from specfmt.outputs import OutputError

from .bus import gateway
from .commands import attack, compare, run, sweep, tune
from .report import live, mcap_export
from .sandbox import cli as sandbox
from .errors import Terminated, UserError

# Each entry: module with add_parser(subparsers) that sets `func` on its parser.
_SUBCOMMANDS = [sandbox, gateway, sweep, tune, run, compare, mcap_export, live, attack]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop harness: runs the integer firmware (fw-node) against "
                    "the simulated robot (plant-sim) over a CAN socket, measures tracking and "
                    "compares the fuzzy and the classical controller.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _SUBCOMMANDS:
        mod.add_parser(sub)
    return parser


_NOT_SET = object()


def _terminate(signum, frame):
    raise Terminated


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    old = _NOT_SET
    try:
        # SIGTERM stops a verb as Ctrl-C does (what ran is written), not at once
        old = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:      # not the main thread (a verb called from a test's thread)
        pass
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except OutputError as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # a file a verb could not write or read after its checks (a full disk, a folder
        # removed under it): one line, as any user error
        if exc.filename is None:
            raise
        print(f"hil: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except Terminated:
        print("hil: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
    finally:
        if old is not _NOT_SET:
            signal.signal(signal.SIGTERM, old if old is not None else signal.SIG_DFL)
