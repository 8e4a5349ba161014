"""C for a general system's artifact (format version 3): the tables as arrays and an
evaluator that computes, bit for bit, what firmware_py.lut.Artifact.values() returns.

C99, int64 arithmetic; right shifts of negative values assume an arithmetic shift (gcc,
clang), like the rule-level kinds' code (cexport_rules.py)."""
from __future__ import annotations

import re

from firmware_py import lut as fw
from .cgen import array as _array




_CODE = r"""
/* value of table t at the folded inputs x (Q16): breakpoint search and the multilinear
 * blend of firmware_py.lut.Table.lookup (last axis first, rounding to nearest) */
static inline int64_t P_blend(int t, int64_t base, int k, const int64_t *ts, const int64_t *stride) {
    if (k == P_t_naxes[t]) return (int64_t)P_val[P_t_val_off[t] + base] << P_t_shift[t];
    int64_t lo = P_blend(t, base, k + 1, ts, stride);
    int64_t hi = ts[k] ? P_blend(t, base + stride[k], k + 1, ts, stride) : lo;
    return lo + (((hi - lo) * ts[k] + 32768) >> 16);
}

static inline int32_t P_lookup(int t, const int64_t *x) {
    int na = P_t_naxes[t];
    int64_t ts[4], stride[4], base = 0, s = 1;
    for (int k = na - 1; k >= 0; k--) { stride[k] = s; s *= P_t_count[t][k]; }
    for (int k = 0; k < na; k++) {
        const int32_t *b = P_bp + P_t_bp_off[t][k];
        int n1 = P_t_count[t][k] - 1;
        int64_t v = x[P_t_axis[t][k]];
        if (v <= b[0]) { ts[k] = 0; continue; }
        if (v >= b[n1]) { base += (int64_t)(n1 - 1) * stride[k]; ts[k] = 65536; continue; }
        int i = 1;
        while (i < n1 && b[i] <= v) i++;
        i--;
        int64_t w = (int64_t)b[i + 1] - b[i];
        base += (int64_t)i * stride[k];
        ts[k] = (((v - b[i]) << 16) + (w >> 1)) / w;
    }
    return (int32_t)P_blend(t, base, 0, ts, stride);
}

/* every output (Q16, in PU_OUTPUT_NAMES order) at the inputs x_q16 (Q16, in PU_INPUT_NAMES
 * order): |x| for a magnitude input, a wrapped input folded into its range, then the
 * tables (clamped at their ends) */
static inline void P_eval(const int32_t *x_q16, int32_t *y_q16) {
    int64_t x[PU_N_INPUTS];
    for (int i = 0; i < PU_N_INPUTS; i++) {
        int64_t v = x_q16[i];
        if ((P_in_flags[i] & 1) && v < 0) v = -v;
        if ((P_in_flags[i] & 2) && (v < P_in_lo[i] || v > P_in_hi[i])) {
            int64_t span = (int64_t)P_in_hi[i] - P_in_lo[i], r = (v - P_in_lo[i]) % span;
            v = (r < 0 ? r + span : r) + P_in_lo[i];
        }
        x[i] = v;
    }
    for (int t = 0; t < PU_N_OUTPUTS; t++) y_q16[t] = P_lookup(t, x);
}
"""


def general_c(art, p: str) -> list:
    """Lines of C: the tables as flat arrays and the evaluator `p`_eval."""
    P = p
    tabs = list(art.tables.values())
    bps, vals, bp_off, val_off = [], [], [], []
    for t in tabs:
        offs = []
        for b in t.bps:
            offs.append(len(bps))
            bps += list(b)
        bp_off.append(offs + [0] * (4 - len(offs)))
        val_off.append(len(vals))
        sh = 16 - t.frac_bits
        vals += [v >> sh for v in t.values]
    lines = [(f"/* A general fuzzy system ({len(art.inputs)} inputs, {len(tabs)} outputs): "
              f"{p}_eval(x_q16, y_q16) evaluates it in integers. */"),
             f"#define {P.upper()}_N_INPUTS {len(art.inputs)}", f"#define {P.upper()}_N_OUTPUTS {len(tabs)}",
             f"#define {P.upper()}_INPUT_NAMES " + ", ".join(f'"{n}"' for n in art.inputs),
             f"#define {P.upper()}_OUTPUT_NAMES " + ", ".join(f'"{t.name}"' for t in tabs)]
    lines += _array("uint8_t", f"{p}_in_flags", art.input_flags)
    lines += _array("int32_t", f"{p}_in_lo", [lo for lo, _ in art.input_ranges])
    lines += _array("int32_t", f"{p}_in_hi", [hi for _, hi in art.input_ranges])
    lines += _array("int32_t", f"{p}_bp", bps)
    lines += _array("int16_t", f"{p}_val", vals)
    lines += _array("uint8_t", f"{p}_t_naxes", [len(t.axes) for t in tabs])
    lines += _array("uint8_t", f"{p}_t_shift", [16 - t.frac_bits for t in tabs])
    lines += _array("uint32_t", f"{p}_t_val_off", val_off)
    for name, ctype, rows in (("t_axis", "uint8_t", [list(t.axes) + [0] * (4 - len(t.axes)) for t in tabs]),
                              ("t_count", "uint16_t", [[len(b) for b in t.bps] + [0] * (4 - len(t.bps)) for t in tabs]),
                              ("t_bp_off", "uint32_t", bp_off)):
        lines.append(f"static const {ctype} {p}_{name}[{len(tabs)}][4] = {{")
        lines += ["    {" + ", ".join(map(str, r)) + "}," for r in rows]
        lines.append("};")
    code = re.sub(r"\bPU_", f"{P.upper()}_", _CODE)
    code = re.sub(r"\bP_", f"{p}_", code)
    assert fw.IN_MAGNITUDE == 1 and fw.IN_WRAP == 2
    return lines + code.splitlines()
