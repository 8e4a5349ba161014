"""The argparse types the command lines share (lut-gen's and hil's): a bad value is one
line of argparse's usage error, exit 2."""
from __future__ import annotations

import argparse
import math


def _number(s: str, kind=float):
    try:
        return kind(s)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"not {what}: {s!r}") from None


def finite(s: str) -> float:
    v = _number(s)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {s!r}")
    return v


def positive_float(s: str) -> float:
    v = _number(s)
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {s!r}")
    return v


def positive_int(s: str) -> int:
    v = _number(s, int)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {s!r}")
    return v


def nonnegative_int(s: str) -> int:
    v = _number(s, int)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s!r}")
    return v


def named_value(s: str) -> tuple:
    """NAME=VALUE, VALUE finite."""
    k, eq, v = s.partition("=")
    if not eq or not k.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {s!r}")
    return k.strip(), finite(v)
