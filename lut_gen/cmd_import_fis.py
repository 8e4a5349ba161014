"""The `import-fis` verb: a MATLAB .fis file read into a spec TOML."""
from __future__ import annotations

import sys

from .cmd_common import gains, write, add_no_rule


def add_parser(sub) -> None:
    m = sub.add_parser("import-fis", help="read a MATLAB .fis file into a spec TOML",
                       description="Read a MATLAB .fis (v2.0, Mamdani or Sugeno) into a spec TOML, as "
                                   "MATLAB, Octave and fuzzylite write it: any names, 1-4 inputs, 1-8 outputs, the MF types and "
                                   "operators of docs/fis-support.md; a NumRules that disagrees with "
                                   "[Rules] is a warning (the rules win). What MATLAB has no field "
                                   "for travels in '% lut_gen:' comment lines of our export; MATLAB "
                                   "drops them when it saves, so --classical and --magnitude give "
                                   "it instead (and override those lines): only the firmware needs "
                                   "them. A wrapped input is recognised by its LABEL~wrap sets "
                                   "without them.")
    m.add_argument("fis", metavar="F.fis")
    m.add_argument("-o", "--output", required=True, help="e.g. spec.toml")
    m.add_argument("--classical", type=gains, default=None, metavar="kx=..,ky=..,kth=..,kd=..",
                   help="the classical gains of the spec, e.g. kx=20,ky=20,kth=5,kd=30")
    m.add_argument("--magnitude", default=None, metavar="NAME,..",
                   help="the inputs whose magnitude is used (|x|), e.g. ex,ey; '' for none")
    add_no_rule(m)


def run(a) -> int:
    from .fis_io import read_fis
    from specfmt.fis_spec import spec_to_toml
    warnings = []
    mag = None if a.magnitude is None else [n.strip() for n in a.magnitude.split(",") if n.strip()]
    spec = read_fis(a.fis, classical=a.classical, magnitude=mag, warnings=warnings, no_rule=a.no_rule)
    for w in warnings + list(spec.warnings):
        print(f"lut-gen: warning: {w}", file=sys.stderr)
    write(a.output, spec_to_toml(spec), "spec")
    print(a.output)
    return 0
