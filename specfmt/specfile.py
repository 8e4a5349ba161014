"""Reading TOML spec files with errors a user can act on (file, field, problem)."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path


class SpecError(Exception):
    """A spec or scenario file is unusable; the message names the file and the field."""

    def __init__(self, path, field: str | None, problem: str):
        self.path = str(path)
        self.field = field
        self.problem = problem
        where = f"{self.path}: {field}" if field else self.path
        super().__init__(f"{where}: {problem}")


def read_text(p: Path, kind: str, invalid: str, encoding: str = "utf-8") -> str:
    """A user's text file, or one SpecError line saying why it cannot be read."""
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise SpecError(p, None, "file not found") from None
    except IsADirectoryError:
        raise SpecError(p, None, f"is a directory, not {kind}") from None
    except UnicodeDecodeError as exc:
        raise SpecError(p, None, f"not a text file (not UTF-8 at byte {exc.start}): "
                                 f"{invalid}") from None
    except OSError as exc:
        raise SpecError(p, None, f"cannot read: {exc.strerror or exc}") from None


def read_toml(path) -> dict:
    p = Path(path)
    text = read_text(p, "a TOML file", "not valid TOML")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(p, None, f"not valid TOML: {exc}") from None


def table(doc: dict, key: str, path, *, required: bool = True, prefix: str = "") -> dict:
    name = f"{prefix}{key}"
    if key not in doc:
        if required:
            raise SpecError(path, name, "missing table")
        return {}
    val = doc[key]
    if not isinstance(val, dict):
        raise SpecError(path, name, f"must be a table, got {type(val).__name__}")
    return val


def number(doc: dict, key: str, path, *, default=None, lo=None, hi=None,
           lo_open=False, integer=False, prefix: str = "") -> float:
    """A finite number from doc[key], checked against [lo, hi] (lo exclusive if lo_open)."""
    name = f"{prefix}{key}"
    if key not in doc:
        if default is None:
            raise SpecError(path, name, "missing")
        return default
    val = doc[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise SpecError(path, name, f"must be a number, got {val!r}")
    if integer and not (isinstance(val, int) or float(val).is_integer()):
        raise SpecError(path, name, f"must be an integer, got {val!r}")
    if not math.isfinite(val):
        raise SpecError(path, name, f"must be finite, got {val!r}")
    if lo is not None and (val <= lo if lo_open else val < lo):
        raise SpecError(path, name, f"must be {'>' if lo_open else '>='} {lo}, got {val!r}")
    if hi is not None and val > hi:
        raise SpecError(path, name, f"must be <= {hi}, got {val!r}")
    return int(val) if integer else float(val)


def reject_unknown(doc: dict, allowed, path, prefix: str = "") -> None:
    """Typos in a field name must not silently fall back to a default."""
    for key in doc:
        if key not in allowed:
            raise SpecError(path, f"{prefix}{key}",
                            f"unknown field (expected one of: {', '.join(sorted(allowed))})")
