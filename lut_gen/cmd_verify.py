"""The `verify` verb: an artifact against the float FIS of its spec."""
from __future__ import annotations

import json
import sys

from .cmd_common import UserError, positive_int, read_spec, read_artifact


def add_parser(sub) -> None:
    v = sub.add_parser("verify", help="max/RMS error of FILE against the float FIS of SPEC (JSON)")
    v.add_argument("file", metavar="FILE")
    v.add_argument("--spec", required=True)
    v.add_argument("--points", type=positive_int, default=5000, help="random points (default: %(default)s)")
    v.add_argument("--seed", type=int, default=1, help="random seed (default: %(default)s)")


def run(a) -> int:
    from .build import verify
    from .mamdani import FIS
    _, art = read_artifact(a.file)
    spec = read_spec(a.spec)
    if spec.sha256 != art.spec_sha256:
        print(f"lut-gen: warning: {a.file} was not built from {a.spec} (SHA-256 differs)", file=sys.stderr)
    outs = getattr(art, "outputs", ())
    names = [o[0] if isinstance(o, tuple) else o for o in outs]
    if tuple(v.name for v in spec.inputs) != tuple(art.inputs) or any(o.name not in names for o in spec.outputs):
        raise UserError(f"{a.spec}: not the system of {a.file} (inputs {', '.join(art.inputs)}; outputs "
                        f"{', '.join(names)})")
    res = verify(art, FIS.from_spec(spec), a.points, a.seed)
    res["file"], res["spec"] = a.file, a.spec
    res["spec_matches_artifact"] = spec.sha256 == art.spec_sha256
    print(json.dumps(res, indent=2))
    return 0
