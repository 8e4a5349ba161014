"""`hil`: the harness command line. Each subcommand lives in its own module; this file only
wires them together and turns user errors into one clean line and exit status 2 (3 for a run
cut short by a failing node, 130 for Ctrl-C, 143 for SIGTERM)."""
from __future__ import annotations

import argparse
import signal
import sys

import importlib

from specfmt.outputs import OutputError

from .errors import Terminated, UserError

# Each verb: its module, with add_parser(subparsers, help) that sets `func` on its parser,
# and its line in `hil --help`. The lines are here, not in the modules, so that `hil --help`
# and `hil VERB` import no other verb's module: importing them all (numpy, python-can,
# cantools, the sweep's studies) costs a second on the host, half a minute in an emulated guest.
VERBS = {
    "sandbox": ("hil.sandbox.cli", "run a command where vcan0 exists (host, UML or QEMU guest)"),
    "gateway": ("hil.bus.gateway", "forward frames between two CAN buses through injected faults"),
    "sweep": ("hil.commands.sweep", "Monte-Carlo comparison: fuzzy vs classical (paper gains, a "
              "gain line, and matched effort) over seeded cases, on Dask"),
    "tune": ("hil.commands.tune", "search the membership functions for one that beats classical "
             "at matched effort (optuna, on Dask)"),
    "run": ("hil.commands.run", "one scenario, one controller, over CAN"),
    "compare": ("hil.commands.compare", "fuzzy vs classical on one scenario, report and figures"),
    "export": ("hil.report.mcap_export",
               "a run's folder as MCAP (Foxglove) or flat CSV (PlotJuggler)"),
    "live": ("hil.report.live", "serve a run folder being written to Foxglove, live"),
    "attack": ("hil.commands.attack", "attack the authenticated commands, count what passes"),
}


def verb_of(argv) -> str | None:
    """The verb an argument list runs: its first word that is no option (`hil` itself has
    only -h), when that is a verb."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in VERBS else None


def build_parser(only: str | None = None, *, lazy: bool = False) -> argparse.ArgumentParser:
    """Every verb's full parser; lazy: only that of verb `only` (None: none), the others
    listed by name and help line (what `hil --help` shows is the same)."""
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop harness: runs the integer firmware (fw-node) against "
                    "the simulated robot (plant-sim) over a CAN socket, measures tracking and "
                    "compares the fuzzy and the classical controller.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_line) in VERBS.items():
        if lazy and name != only:
            sub.add_parser(name, help=help_line)
        else:
            importlib.import_module(module).add_parser(sub, help_line)
    return parser


_NOT_SET = object()


def _terminate(signum, frame):
    raise Terminated


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(verb_of(argv), lazy=True)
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
