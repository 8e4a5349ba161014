"""The `plot` verb: control surfaces of a spec as PNG."""
from __future__ import annotations

from pathlib import Path

from .cmd_common import UserError, read_spec


def add_parser(sub) -> None:
    pl = sub.add_parser("plot", help="control surfaces of SPEC as PNG (incl. the paper's Fig. 5 views)")
    pl.add_argument("spec", metavar="SPEC")
    pl.add_argument("-o", "--output", required=True, metavar="DIR")


def run(a) -> int:
    from .mamdani import FIS
    from .plots import plot_all
    fis = FIS.from_spec(read_spec(a.spec))
    try:
        files = plot_all(fis, Path(a.output))
    except OSError as exc:
        raise UserError(f"{a.output}: cannot write plots: {exc}") from None
    for f in files:
        print(f)
    return 0
