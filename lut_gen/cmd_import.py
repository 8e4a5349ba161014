"""The `import` verb: a fuzzy system in .fis, .fcl or .fll (by suffix) read into a spec TOML."""
from __future__ import annotations

import sys

from .cmd_common import UserError, add_no_rule, write


def add_parser(sub) -> None:
    m = sub.add_parser("import", help="read a fuzzy system (.fis, .fcl or .fll, by suffix) into a spec TOML",
                       description="Read a fuzzy system into a spec TOML, the format by the file's suffix: "
                                   ".fis (MATLAB, Octave, fuzzylite; as import-fis), .fcl (IEC 61131-7 "
                                   "Fuzzy Control Language, as fuzzylite writes it) or .fll (fuzzylite's "
                                   "language). What a format cannot say is refused with the construct "
                                   "named (docs/fis-support.md).")
    m.add_argument("path", metavar="PATH", help="e.g. SimpleDimmer.fcl")
    m.add_argument("-o", "--output", required=True, help="e.g. spec.toml")
    add_no_rule(m)


def run(a) -> int:
    from specfmt.fis_spec import spec_to_toml
    from .formats import read_any
    warnings: list = []
    try:
        spec = read_any(a.path, warnings=warnings, no_rule=a.no_rule)
    except ValueError as exc:
        raise UserError(f"{a.path}: {exc}") from None
    for w in warnings + list(spec.warnings):
        print(f"lut-gen: warning: {w}", file=sys.stderr)
    write(a.output, spec_to_toml(spec), "spec")
    print(a.output)
    return 0
