"""The `build` verb: a spec compiled into a .flut artifact (and its report)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from .cmd_common import UserError, progress, positive_float, positive_int, read_spec, write


def add_parser(sub) -> None:
    b = sub.add_parser("build", help="compile SPEC into a .flut artifact (+ report.json, surfaces.png)",
                       description="Compile SPEC into what the firmware evaluates (--kind): the rule base "
                                   "with a clip-space centroid table (rules), with the centroid in closed "
                                   "form (exact), or int16 surface tables (surface); tables get "
                                   "breakpoints chosen to meet --tol at the least memory (or the least "
                                   "error under --max-bytes); write "
                                   "the .flut with the vehicle calibration; verify it through the "
                                   "firmware's own reader. A spec that is not the controller's "
                                   "(other inputs or outputs) builds surface tables of a general "
                                   "system instead (--for general, docs/fis-support.md).")
    b.add_argument("spec", metavar="SPEC", help="FIS spec (TOML), e.g. specs/paper_fis.toml")
    b.add_argument("--for", dest="target", choices=("firmware", "general"), default=None,
                   help="firmware: the controller's artifact (the spec must have inputs ex, ey, eth "
                        "and outputs kx, ky, kth, kd and the [classical] gains; the build says what "
                        "is missing); general: integer surface tables of any system (1-4 inputs, 1-8 "
                        "outputs, format version 3), which lut-gen evaluates, verifies and exports "
                        "but the firmware refuses (default: firmware when the spec has the "
                        "controller's inputs and outputs, else general)")
    b.add_argument("--kind", choices=("surface", "rules", "exact"), default=None,
                   help="what the firmware gets (default: rules for --for firmware, surface for "
                        "--for general, the only kind of a general system): rules = integer "
                        "memberships and rule firing, then a table of the centroid over the clip "
                        "levels (a few KiB; --tol and --max-bytes apply; centroid or bisector); "
                        "exact = the same with the centroid in closed form (< 1 KiB, centroid "
                        "only); surface = tables of the final gain "
                        "surfaces (the most bytes; --tol, --max-bytes and --grid-* apply)")
    b.add_argument("-o", "--output", default=None,
                   help="artifact path (default: build/<SPEC stem>.flut, e.g. build/tipper.flut "
                        "for tipper.toml; the firmware's own table is build/paper.flut, give "
                        "-o build/paper.flut to replace it)")
    b.add_argument("--vehicle", default=None, help="vehicle spec (default: specs/vehicle.toml)")
    g = b.add_mutually_exclusive_group()
    g.add_argument("--tol", type=positive_float, default=None,
                   help="max abs error per output as a fraction of its range, met on the "
                        "validation grid (--grid-sub, --grid-even) only: between its points the "
                        "error can be larger (about twice for the paper spec at the defaults); "
                        "the build prints and reports the max at --verify-points fresh random "
                        "points through the firmware reader (default 0.005)")
    g.add_argument("--max-bytes", type=positive_int, default=None,
                   help="table memory budget in bytes: least max error that fits")
    b.add_argument("--control-rate-hz", type=positive_float, default=None,
                   help="control rate baked into the calibration as control_period_us (default: "
                        "1000; a firmware build's setting, as --vehicle)")
    b.add_argument("--report", metavar="DIR", default=None, help="write DIR/report.json and DIR/surfaces.png")
    b.add_argument("--grid-sub", type=positive_int, default=8,
                   help="candidate/validation grid: points inside each interval between MF vertices (default: %(default)s)")
    b.add_argument("--grid-even", type=positive_int, default=21,
                   help="candidate/validation grid: evenly spaced points per input (twice for a wrapped one) (default: %(default)s)")
    b.add_argument("--verify-points", type=positive_int, default=2000,
                   help="random points checked through the firmware reader (default: %(default)s)")


def run(a) -> int:
    from specfmt.vehicle import DEFAULT_VEHICLE, load_vehicle
    from .build import build
    from .build import default_kind, target_of
    spec = read_spec(a.spec)
    target = a.target or target_of(spec)
    a.kind = a.kind or default_kind(target)
    vehicle = load_vehicle(a.vehicle or DEFAULT_VEHICLE) if target == "firmware" else None
    ignored = [f for f, v in (("--vehicle", a.vehicle), ("--control-rate-hz", a.control_rate_hz))
               if v is not None and target == "general"]
    if ignored:
        print(f"lut-gen: warning: {' and '.join(ignored)} ignored: a general system's artifact "
              "carries no vehicle calibration (only --for firmware builds one)", file=sys.stderr)
    tol = a.tol if a.tol is not None else 0.005
    if not tol < 1:
        raise UserError(f"--tol {tol:g}: a fraction of each output's range (0.005 = 0.5 %), "
                        "so below 1")
    if a.kind == "exact" and (a.tol is not None or a.max_bytes is not None):
        raise UserError("--tol and --max-bytes do not apply to --kind exact (its centroid is computed, "
                        "not tabulated)")
    try:
        data, report, comp, tables = build(spec, vehicle, tol=tol, max_bytes=a.max_bytes,
                                           control_rate_hz=a.control_rate_hz or 1000.0,
                                           verify_points=a.verify_points, progress=progress,
                                           grid_sub=a.grid_sub, grid_even=a.grid_even,
                                           kind=a.kind, target=target)
    except ValueError as exc:
        raise UserError(f"{a.spec}: {exc}") from None
    if a.report:          # the report before the artifact: a failed report leaves the old table
        surface = target == "firmware" and a.kind == "surface"
        _write_report(a.report, report, spec, comp.fis if surface or target == "general" else None,
                      tables if surface else None)
    write(a.output, data, "artifact")
    if target == "general":
        worst = max(report["firmware_check"]["max"].values())
        print(f"{a.output}: general system ({len(spec.inputs)} input(s), {len(spec.outputs)} output(s): "
              f"{', '.join(o.name for o in spec.outputs)}), surface tables, {len(data)} bytes "
              f"({report['table_bytes']} of tables), built in {report['build_seconds']:.1f} s; max error "
              f"{max(o['max_err'] for o in report['outputs'].values()):.4f} of range on the "
              f"{report['validation_points']}-point validation grid, {worst:.4f} at "
              f"{report['firmware_check']['points']} random points through the integer reader "
              "(not a firmware artifact: fw-node refuses it)")
        if a.report:
            print(f"{a.report}/report.json, {a.report}/surfaces.png")
        return 0
    if a.kind != "surface":
        worst = max(report["firmware_check"]["max"].values())
        print(f"{a.output}: kind {a.kind}, {len(data)} bytes ({report['table_bytes']} of fuzzy system), "
              f"built in {report['build_seconds']:.1f} s; max error {worst:.5f} of range at "
              f"{report['firmware_check']['points']} random points through the firmware reader")
        if a.report:
            print(f"{a.report}/report.json, {a.report}/surfaces.png")
        return 0
    worst = max(report["firmware_check"]["max"].values())
    print(f"{a.output}: {len(data)} bytes ({report['table_bytes']} of tables), built in "
          f"{report['build_seconds']:.1f} s; max error {max(o['max_err'] for o in report['outputs'].values()):.4f} "
          f"of range on the {report['validation_points']}-point validation grid"
          f"{f' (where --tol {tol:g} is met)' if a.max_bytes is None else ''}, {worst:.4f} at "
          f"{report['firmware_check']['points']} random points through the firmware reader")
    if a.report:
        print(f"{a.report}/report.json, {a.report}/surfaces.png")
    return 0


def _write_report(folder, report, spec, fis, tables) -> None:
    """DIR/report.json and DIR/surfaces.png (of `fis`, or the spec's float FIS)."""
    from .mamdani import FIS
    from .plots import surfaces_png
    write(Path(folder) / "report.json", json.dumps(report, indent=2, sort_keys=True) + "\n", "report")
    try:
        kw = {"tables": tables} if tables is not None else {}
        surfaces_png(fis if fis is not None else FIS.from_spec(spec), Path(folder) / "surfaces.png", **kw)
    except OSError as exc:
        raise UserError(f"{folder}: cannot write surfaces.png: {exc}") from None
