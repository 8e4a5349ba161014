"""The `eval` verb: an artifact's outputs at one point, through the integer reader."""
from __future__ import annotations

import json
import sys

from .cmd_common import UserError, finite, named_value, read_spec, read_artifact


def add_parser(sub) -> None:
    e = sub.add_parser("eval", help="the outputs from the table at one point (firmware integer path)",
                       description="The outputs of FILE at one point, through the integer reader. "
                                   "Give each input by name (--input NAME=VALUE); --ex/--ey/--eth are "
                                   "the paper's shorthands.")
    e.add_argument("file", metavar="FILE")
    e.add_argument("--input", action="append", type=named_value, default=[], metavar="NAME=VALUE",
                   help="an input's value by name, once per input, e.g. --input service=3")
    e.add_argument("--ex", type=finite, default=None, help="e_x [m] (signed ok); = --input ex=VALUE")
    e.add_argument("--ey", type=finite, default=None, help="e_y [m] (signed ok); = --input ey=VALUE")
    e.add_argument("--eth", type=finite, default=None,
                   help="e_theta [rad], wrapped to (-pi, pi]; = --input eth=VALUE")
    e.add_argument("--spec", default=None, help="also show the float FIS value of SPEC")
    e.add_argument("--json", action="store_true", help="machine-readable output")


def run(a) -> int:
    import math

    from firmware_py.lut import GAIN_NAMES, GENERAL_FORMAT_VERSION, IN_MAGNITUDE, IN_WRAP
    _, art = read_artifact(a.file)
    given = dict(a.input)
    for n in ("ex", "ey", "eth"):
        if getattr(a, n) is not None:
            if n in given:
                raise UserError(f"--{n} and --input {n}=... both given")
            given[n] = getattr(a, n)
    unknown = [n for n in given if n not in art.inputs]
    missing = [n for n in art.inputs if n not in given]
    if unknown or missing:
        raise UserError(f"{a.file}: inputs are {', '.join(art.inputs)}"
                        + (f"; no input {', '.join(map(repr, unknown))}" if unknown else "")
                        + (f"; missing {', '.join(missing)} (--input NAME=VALUE)" if missing else ""))
    vals = [given[n] for n in art.inputs]
    controller = art.version != GENERAL_FORMAT_VERSION
    if controller:       # the firmware wraps e_theta to (-pi, pi] before the lookup
        eth = math.remainder(vals[2], 2 * math.pi)
        vals[2] = eth + 2 * math.pi if eth <= -math.pi else eth
    for n, v in zip(art.inputs, vals):
        if abs(v) >= 32768:
            raise UserError(f"{a.file}: input {n} = {v:g} does not fit the Q16 inputs (|x| < 32768)")
    q = [int(math.floor(x * 65536 + 0.5)) for x in vals]
    for i, (lo, hi) in enumerate(getattr(art, "input_ranges", ())):
        flags = art.input_flags[i]
        x = abs(q[i]) if flags & IN_MAGNITUDE else q[i]
        if not flags & IN_WRAP and not lo <= x <= hi:
            print(f"lut-gen: warning: input {art.inputs[i]} = {vals[i]:g} is outside the table's "
                  f"range [{lo / 65536:g}, {hi / 65536:g}]: the tables hold their edge value "
                  "there (clamped)", file=sys.stderr)
    names = GAIN_NAMES if controller else art.outputs
    g = [k / 65536 for k in (art.gains(*q) if controller else art.values(*q))]
    out = {"inputs": dict(zip(art.inputs, vals)), "table": dict(zip(names, g))}
    if a.spec:
        from .mamdani import FIS
        spec = read_spec(a.spec)
        if spec.sha256 != art.spec_sha256:
            print(f"lut-gen: warning: {a.file} was not built from {a.spec} (SHA-256 differs)", file=sys.stderr)
        fis = FIS.from_spec(spec)
        if tuple(v.name for v in fis.inputs) != tuple(art.inputs) or any(n not in fis.names for n in names):
            raise UserError(f"{a.spec}: not the system of {a.file} (other inputs or outputs)")
        f = fis.evaluate(*[x / 65536 for x in q])[0]
        out["fis"] = {n: float(f[fis.names.index(n)]) for n in names}
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    w = max(4, *(len(n) for n in names))
    for n in names:
        line = f"{n:{w}s} {out['table'][n]:10.5f}"
        if a.spec:
            line += f"   fis {out['fis'][n]:10.5f}   diff {out['table'][n] - out['fis'][n]:+.5f}"
        print(line)
    return 0
