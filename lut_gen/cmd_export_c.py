"""The `export-c` verb: an artifact as a C header."""
from __future__ import annotations

from pathlib import Path

from .cmd_common import read_artifact, write


def add_parser(sub) -> None:
    c = sub.add_parser("export-c", help="write the artifact as a C header")
    c.add_argument("file", metavar="FILE")
    c.add_argument("-o", "--output", required=True, help="e.g. paper_lut.h")


def run(a) -> int:
    from .cexport import c_header
    data, art = read_artifact(a.file)
    write(a.output, c_header(data, art, Path(a.output).stem), "C header")
    print(a.output)
    return 0
