"""The `inspect` verb: what a .flut holds, and whether it is valid."""
from __future__ import annotations

import json
from pathlib import Path

from .cmd_common import UserError


def add_parser(sub) -> None:
    i = sub.add_parser("inspect", help="print header, axes, Q formats, bytes and CRC status of a .flut",
                       description="Print the header, axes, Q formats, bytes and CRC status of a .flut. "
                                   "Exit 2 if FILE is not a valid table (as every command).")
    i.add_argument("file", metavar="FILE")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.add_argument("--spec", default=None, metavar="SPEC",
                   help="also check that the table was built from this spec file (its SHA-256); "
                        "exit 1 if not")


def run(a) -> int:
    import zlib
    from firmware_py import lut as fw
    try:
        data = Path(a.file).read_bytes()
    except OSError as exc:
        raise UserError(f"{a.file}: cannot read: {exc.strerror or exc}") from None
    try:
        art = fw.load_any(data)
    except fw.TableError as exc:
        crc_ok = len(data) >= 8 and zlib.crc32(data[:-4]) == int.from_bytes(data[-4:], "little")
        info = {"file": a.file, "valid": False, "error": str(exc), "bytes": len(data), "crc_ok": crc_ok}
        if a.json:
            print(json.dumps(info, indent=2))
            return 2
        # bad input: one line and exit 2, as eval, verify and export-c on the same file
        raise UserError(f"{a.file}: invalid table: {exc} ({len(data)} bytes, "
                        f"CRC {'ok' if crc_ok else 'bad'})") from None
    info = {
        "file": a.file, "valid": True, "format_version": art.version, "kind": art.kind,
        "bytes": len(data), "crc_ok": True,
        "crc32": f"{int.from_bytes(data[-4:], 'little'):08x}", "spec_sha256": art.spec_sha256.hex(),
        "inputs": [{"name": n, "q": "Q16", "magnitude": bool(f & fw.IN_MAGNITUDE), "wrap": bool(f & fw.IN_WRAP)}
                   for n, f in zip(art.inputs, art.input_flags)],
        "firmware": art.version != fw.GENERAL_FORMAT_VERSION,
        "tables": [{"name": t.name, "q": f"Q{t.frac_bits} int16",
                    "axes": {art.inputs[ax]: {"points": len(b), "from": b[0] / 65536, "to": b[-1] / 65536}
                             for ax, b in zip(t.axes, t.bps)},
                    "values": len(t.values),
                    "bytes": 4 * sum(len(b) for b in t.bps) + 2 * len(t.values)} for t in art.tables.values()],
        "calibration": {n: {"raw": v, "frac_bits": art.calibration_frac_bits[n],
                            "value": v / (1 << art.calibration_frac_bits[n])} for n, v in art.calibration.items()},
    }
    if art.kind != "surface":
        info["fuzzy"] = _rule_kind_info(art)
    for d, (lo, hi) in zip(info["inputs"], getattr(art, "input_ranges", ())):
        d["range"] = [lo / 65536, hi / 65536]
    rc = 0
    if a.spec is not None:
        import hashlib
        try:
            want = hashlib.sha256(Path(a.spec).read_bytes()).hexdigest()
        except OSError as exc:
            raise UserError(f"{a.spec}: cannot read: {exc.strerror or exc}") from None
        info["spec_matches"] = want == info["spec_sha256"]
        rc = 0 if info["spec_matches"] else 1
    if a.json:
        print(json.dumps(info, indent=2))
        return rc
    if a.spec is not None and rc:
        print(f"{a.file}: built from another spec (sha256 {info['spec_sha256'][:16]}..., "
              f"{a.spec} is {want[:16]}...): rebuild it with `lut-gen build {a.spec} -o {a.file}`")
    print(f"{a.file}: valid .flut v{art.version} (kind {art.kind}), {len(data)} bytes, CRC32 {info['crc32']} ok")
    if not info["firmware"]:
        print(f"  a general system's tables, not the controller's (fw-node refuses it): "
              f"{len(art.inputs)} inputs, outputs {', '.join(art.outputs)}")
    print(f"  spec sha256 {info['spec_sha256']}")
    print("  inputs: " + ", ".join(f"{i['name']} (Q16{', |x|' if i['magnitude'] else ''}{', wrap' if i['wrap'] else ''}"
                                   + (f", [{i['range'][0]:g}, {i['range'][1]:g}]" if "range" in i else "") + ")"
                                   for i in info["inputs"]))
    for t in info["tables"]:
        axes = "; ".join(f"{n} {d['points']} pts [{d['from']:g}, {d['to']:g}]" for n, d in t["axes"].items())
        print(f"  table {t['name']:4s} {t['q']}, {t['values']} values, {t['bytes']} bytes: {axes or 'constant'}")
    if "fuzzy" in info:
        fz = info["fuzzy"]
        print(f"  rule base: {fz['rules']} rules; membership pieces per input "
              + ", ".join(f"{n} {k}" for n, k in fz["pieces"].items()))
        for o in fz["outputs"]:
            print(f"  output {o['name']:4s} range [{o['lo']:g}, {o['hi']:g}], {o['sets']} sets, shape {o['shape']}")
        for k, sh in enumerate(fz["shapes"]):
            what = (f"{sh['knots']} knots" if art.kind == "exact" else
                    f"table over clip levels of sets {sh['axes']}, points {sh['points']}")
            print(f"  shape {k}: {what}")
    if info["calibration"]:
        print("  calibration:")
    for n, d in info["calibration"].items():
        print(f"    {n:18s} Q{d['frac_bits']:<2d} {d['raw']:>12d}  = {d['value']:g}")
    return rc


def _rule_kind_info(art) -> dict:
    """The rule base and output shapes of a rules/exact artifact, for inspect."""
    shapes = []
    for sh in art.shapes:
        if art.kind == "exact":
            shapes.append({"knots": len(sh[0])})
        else:
            shapes.append({"axes": list(sh.axes), "points": [len(b) for b in sh.bps]})
    return {"rules": len(art.rules),
            "pieces": {n: len(p) for n, p in zip(art.inputs, art.pieces)},
            "outputs": [{"name": n, "lo": lo / 65536, "hi": (lo + span) / 65536, "sets": ns, "shape": sh}
                        for n, lo, span, ns, sh in art.outputs],
            "shapes": shapes}
