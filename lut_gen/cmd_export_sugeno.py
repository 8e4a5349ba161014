"""The `export-sugeno` verb: a Takagi-Sugeno spec compiled into the firmware's integer program."""
from __future__ import annotations

import sys
from pathlib import Path

from .cmd_common import UserError, read_spec, write, add_no_rule


def add_parser(sub) -> None:
    sg = sub.add_parser("export-sugeno", help="compile a Takagi-Sugeno SPEC into the firmware's integer program",
                        description="Compile a Takagi-Sugeno SPEC (a spec TOML, or a .fis, .fcl or .fll) into "
                                    "the integer program of firmware_py/sugeno.py and firmware_c/src/sugeno.c: "
                                    "a C header (FILE.h) or the program's raw bytes (any other suffix). Only "
                                    "where the integer evaluator is exact to its roundings (piecewise-linear "
                                    "input sets, min/max/prod/probor, no hedges, no wrapped input); anything "
                                    "else is refused with the reason.")
    sg.add_argument("spec", metavar="SPEC")
    sg.add_argument("-o", "--output", required=True, help="e.g. dimmer_sugeno.h (C header) or dimmer.fsg (bytes)")
    add_no_rule(sg)


def run(a) -> int:
    from .sugeno_int import c_header, compile_program
    if Path(a.spec).suffix.lower() in (".fis", ".fcl", ".fll"):
        from .formats import read_any
        warnings = []
        spec = read_any(a.spec, warnings=warnings, no_rule=a.no_rule)
        for w in warnings + list(spec.warnings):
            print(f"lut-gen: warning: {w}", file=sys.stderr)
    else:
        spec = read_spec(a.spec)
        if a.no_rule is not None:        # over the spec's system.no_rule
            import dataclasses
            spec = dataclasses.replace(spec, no_rule=a.no_rule)
    try:
        blob = compile_program(spec)
    except ValueError as exc:
        raise UserError(f"{a.spec}: {exc}") from None
    out = Path(a.output)
    write(out, c_header(blob, out.stem) if out.suffix == ".h" else blob, "Sugeno program")
    print(f"{a.output}: {len(blob)} bytes")
    return 0
