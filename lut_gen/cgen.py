"""What every C header export writes the same way: identifiers and constant arrays."""
from __future__ import annotations

import re


def ident(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", s)


def array(ctype: str, name: str, vals, per_line: int = 12) -> list:
    """`static const ctype name[n] = {...};` as lines (an empty list becomes {0}: C has no
    zero-length arrays)."""
    vals = list(vals) or [0]
    out = [f"static const {ctype} {name}[{len(vals)}] = {{"]
    for i in range(0, len(vals), per_line):
        out.append("    " + ", ".join(str(v) for v in vals[i:i + per_line]) + ",")
    out.append("};")
    return out
