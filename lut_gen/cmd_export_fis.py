"""The `export-fis` verb: a spec as a MATLAB .fis file."""
from __future__ import annotations

from .cmd_common import UserError, read_spec, write


def add_parser(sub) -> None:
    x = sub.add_parser("export-fis", help="write SPEC as a MATLAB .fis (v2.0) file")
    x.add_argument("spec", metavar="SPEC")
    x.add_argument("-o", "--output", required=True, help="e.g. paper.fis")


def run(a) -> int:
    from .fis_io import to_fis
    try:
        text = to_fis(read_spec(a.spec))
    except ValueError as exc:
        raise UserError(f"{a.spec}: cannot write as .fis: {exc}") from None
    write(a.output, text, ".fis")
    print(a.output)
    return 0
