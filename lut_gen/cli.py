"""lut-gen: compile a Mamdani FIS spec into fixed-point lookup tables (.flut) and inspect them.

One module per verb (lut_gen/cmd_*.py: its parser and its body); this one puts them in the
order of --help and turns what the user can fix into one line and exit status 2."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import (cmd_build, cmd_eval, cmd_export, cmd_export_c, cmd_export_fis, cmd_export_sugeno,
               cmd_import, cmd_import_fis, cmd_inspect, cmd_plot, cmd_verify)
from .cmd_common import UserError, check_outputs

EXAMPLES = """\
examples:
  lut-gen build specs/paper_fis.toml -o build/paper.flut --report build
  lut-gen build specs/paper_fis.toml -o build/paper_exact.flut --kind exact
  lut-gen inspect build/paper.flut
  lut-gen eval build/paper.flut --ex 0.02 --ey -0.01 --eth 0.3 --spec specs/paper_fis.toml
  lut-gen import-fis tests/data/fis/tipper.fis -o build/tipper.toml
  lut-gen build build/tipper.toml -o build/tipper.flut
  lut-gen eval build/tipper.flut --input service=3 --input food=8 --json
  lut-gen verify build/paper.flut --spec specs/paper_fis.toml --points 5000
  lut-gen export-c build/paper.flut -o build/paper_lut.h
  lut-gen export-fis specs/paper_fis.toml -o build/paper.fis
  lut-gen import-fis build/paper.fis -o build/paper_fis.toml
  lut-gen export build/tipper.toml --format fcl -o build/tipper.fcl
  lut-gen import build/tipper.fcl -o build/tipper_fcl.toml --no-rule midpoint
  lut-gen export build/tipper_fcl.toml --format fll -o build/tipper.fll
  lut-gen export-sugeno /usr/share/doc/fuzzylite/examples/takagi-sugeno/octave/linear_tip_calculator.fis -o build/tip_sugeno.h
  lut-gen plot specs/paper_fis.toml -o build/plots
"""


# verb -> its module, in the order --help lists them
VERBS = {"build": cmd_build, "inspect": cmd_inspect, "eval": cmd_eval, "verify": cmd_verify,
         "export-c": cmd_export_c, "export-sugeno": cmd_export_sugeno, "export-fis": cmd_export_fis,
         "import-fis": cmd_import_fis, "import": cmd_import, "export": cmd_export, "plot": cmd_plot}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lut-gen", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Compile the paper's Mamdani fuzzy gain scheduler (a FIS spec in TOML) into "
                    "fixed-point lookup tables for the integer firmware (a .flut artifact), and "
                    "inspect, evaluate, verify and export them. Any other Mamdani or Takagi-Sugeno "
                    "system (a .fis, .fcl or .fll through import) builds into a general artifact of integer "
                    "tables that the same commands handle (docs/fis-support.md).",
        epilog=EXAMPLES)
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND")
    sub.required = True
    for mod in VERBS.values():
        mod.add_parser(sub)
    return p


def main(argv=None) -> int:
    from specfmt.specfile import SpecError
    from firmware_py.lut import TableError
    from specfmt.outputs import OutputError
    args = _parser().parse_args(argv)
    if args.cmd == "build" and args.output is None:
        args.output = str(Path("build") / (Path(args.spec).stem + ".flut"))
    try:
        check_outputs(args)
        return VERBS[args.cmd].run(args)
    except (SpecError, UserError, OutputError) as exc:
        print(f"lut-gen: error: {exc}", file=sys.stderr)
    except TableError as exc:
        print(f"lut-gen: error: {getattr(args, 'file', '')}: invalid table: {exc}", file=sys.stderr)
    except KeyboardInterrupt:
        print("lut-gen: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        if exc.filename is None:
            raise
        print(f"lut-gen: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
