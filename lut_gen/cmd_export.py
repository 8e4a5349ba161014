"""The `export` verb: a spec written as .fis, .fcl or .fll."""
from __future__ import annotations

from pathlib import Path

from .cmd_common import UserError, read_spec, write


def add_parser(sub) -> None:
    from .formats import FORMATS
    x = sub.add_parser("export", help="write SPEC as .fis, .fcl or .fll",
                       description="Write SPEC in another fuzzy-system format (--format, or the suffix of "
                                   "-o). A spec field the format cannot say is refused with its name, "
                                   "so that importing the file gives the same system back.")
    x.add_argument("spec", metavar="SPEC")
    x.add_argument("-o", "--output", required=True, help="e.g. paper.fcl")
    x.add_argument("--format", choices=FORMATS, default=None,
                   help="fis, fcl or fll (default: the suffix of -o)")


def run(a) -> int:
    from .formats import FORMATS, write_any
    fmt = a.format or Path(a.output).suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        raise UserError(f"{a.output}: give --format ({', '.join(FORMATS)}): the suffix {fmt!r} names none")
    try:
        text = write_any(read_spec(a.spec), fmt)
    except ValueError as exc:
        raise UserError(f"{a.spec}: cannot write as .{fmt}: {exc}") from None
    write(a.output, text, f".{fmt}")
    print(a.output)
    return 0
