"""What every lut-gen verb shares: the one user-error type, the argument types, reading a
spec or an artifact, writing a file whole, and the output checks made before any work."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

# the argument types the verbs take, shared with hil's command line
from specfmt.cli_types import finite, named_value, positive_float, positive_int  # noqa: F401


class UserError(Exception):
    """A problem with what the user gave us: one line on stderr, exit status 2."""


def progress(msg: str) -> None:
    print(f"lut-gen: {msg}", file=sys.stderr, flush=True)


def gains(s: str) -> dict:
    out = {}
    for kv in s.split(","):
        k, eq, v = kv.partition("=")
        if not eq or not k.strip():
            raise argparse.ArgumentTypeError(f"expected NAME=VALUE,..., got {kv!r}")
        out[k.strip()] = finite(v)
    return out

def read_spec(path):
    from specfmt.fis_spec import load_spec
    spec = load_spec(path)
    for w in spec.warnings:
        print(f"lut-gen: warning: {w}", file=sys.stderr)
    return spec


def read_artifact(path):
    from firmware_py.lut import load_any
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return data, load_any(data)


def write(path, data, what="file") -> None:
    """Whole or not at all (specfmt.outputs): a failed write leaves no half file."""
    from specfmt.outputs import write_whole
    try:
        write_whole(path, data)
    except OSError as exc:
        raise UserError(f"{path}: cannot write {what}: {exc.strerror or exc}") from None


def check_outputs(a) -> None:
    """Every output of the command checked before any work (specfmt.outputs): -o (a folder
    for plot, else a file), --report (a folder)."""
    from specfmt.outputs import output_dir, output_file
    if getattr(a, "output", None) is not None:
        (output_dir if a.cmd == "plot" else output_file)(a.output, "-o")
    if getattr(a, "report", None) is not None:
        output_dir(a.report, "--report")


NO_RULE_HELP = ("what each output is where no rule fires: midpoint (of its range, MATLAB's "
                "default), refuse (NaN; a build stops there) or a value (default: the file's "
                "own, else midpoint)")


def no_rule(s: str):
    if s in ("midpoint", "refuse"):
        return s
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"midpoint, refuse or a number, got {s!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {s!r}")
    return v


def add_no_rule(p) -> None:
    p.add_argument("--no-rule", type=no_rule, default=None, metavar="midpoint|refuse|VALUE", help=NO_RULE_HELP)
