"""`lut-gen build`: spec -> tables -> .flut, verified through the firmware reader, + report."""
from __future__ import annotations

import time

import numpy as np

from firmware_py.lut import GAIN_NAMES, load_any, load_artifact

from . import artifact
from .mamdani import FIS
from specfmt.fis_spec import INPUT_NAMES, OUTPUT_NAMES, Spec, firmware_shape_problems
from .tables import ONE, Compiler, q16

DISCONTINUITY = (
    "continuous: S+ and S- overlap on [-0.05, 0.05] rad (both 1 at e_theta = 0), so rules 4 "
    "(K_y = S) and 40 (K_y = M) hand over linearly instead of k_y jumping at e_theta = 0; "
    "k_y, hence g = 1/k_y (eq. 23), is continuous and piecewise smooth as Theorem III.1's "
    "proof needs. The .flut format and reader also support a held jump (a repeated "
    "breakpoint), unused by this spec.")


def firmware_values(art, pts_q16: np.ndarray, names) -> np.ndarray:
    """Outputs (engineering units) through firmware_py.lut at Q16 points (N, n_inputs)."""
    out = np.empty((len(pts_q16), len(names)))
    if tuple(names) == GAIN_NAMES and art.version != 3:   # the firmware's own entry point
        for i, p in enumerate(pts_q16.tolist()):
            out[i] = art.gains(*p)
        return out / ONE
    if getattr(art, "outputs", None) and tuple(art.outputs) == tuple(names) and hasattr(art, "values"):
        for i, p in enumerate(pts_q16.tolist()):
            out[i] = art.values(*p)
        return out / ONE
    for i, p in enumerate(pts_q16.tolist()):
        for k, n in enumerate(names):
            out[i, k] = art.lookup(n, *p)
    return out / ONE


def random_points(fis: FIS, n: int, seed: int) -> np.ndarray:
    """Q16 points over the input ranges (signed for magnitude inputs: the firmware takes |x|)."""
    rng = np.random.default_rng(seed)
    cols = []
    for v in fis.inputs:
        lo = -v.hi if v.magnitude else v.lo
        cols.append(q16(rng.uniform(lo, v.hi, n)))
    return np.stack(cols, axis=1)


def verify(art, fis: FIS, points: int = 2000, seed: int = 12345) -> dict:
    """Max/RMS error (fraction of range) of the firmware path vs the float FIS at fresh points."""
    pts = random_points(fis, points, seed)
    got = firmware_values(art, pts, fis.names)
    ref = fis.evaluate(*(pts.T / ONE))
    span = np.array([o.span for o in fis.outputs])
    e = np.abs(got - ref) / span
    return {"points": int(points), "seed": seed,
            "max": {n: float(e[:, k].max()) for k, n in enumerate(fis.names)},
            "rms": {n: float(np.sqrt(np.mean(e[:, k] ** 2))) for k, n in enumerate(fis.names)}}


def theorem_checks(art, fis: FIS, tables) -> dict:
    res = {}
    bounds = {}
    for t in tables:
        o = fis.outputs[fis.names.index(t.name)]
        v = t.values.astype(float) / (1 << t.frac_bits)
        bounds[t.name] = {"min": float(v.min()), "max": float(v.max()), "k_max": o.hi,
                          "holds": bool(v.min() >= 0 and v.max() <= o.hi)}
    res["bounds_0_le_k_le_kmax"] = bounds
    ky = next(t for t in tables if t.name == "ky")
    ky_min = float(ky.values.min()) / (1 << ky.frac_bits)
    res["ky_positive_everywhere"] = {"holds": ky_min > 0, "min": ky_min,
                                     "note": "linear interpolation stays within the node values, so the node minimum is the table minimum"}
    zero = art.gains(0, 0, 0)
    res["K_zero_iff_e_zero"] = {
        "holds": False, "K_at_e0": [g / ONE for g in zero],
        "note": "centroid defuzzification of sets with positive support never gives 0; at e = 0 "
                "the gains are the S-set centroids (the classical gains), not 0"}
    ey_ax = 1
    if ey_ax in ky.axes:
        k = ky.axes.index(ey_ax)
        d = np.diff(ky.values.astype(np.int64), axis=k)
        res["sign_dky_d_abs_ey"] = {
            "over": "differences of neighbouring k_y table nodes along |e_y|",
            "positive": int((d > 0).sum()), "zero": int((d == 0).sum()), "negative": int((d < 0).sum()),
            "most_negative": float(d.min()) / (1 << ky.frac_bits),
            "nonnegative_everywhere": bool((d >= 0).all())}
    else:
        res["sign_dky_d_abs_ey"] = {"over": "k_y does not depend on |e_y|", "nonnegative_everywhere": True}
    return res


def target_of(spec: Spec) -> str:
    """The default `--for`: the firmware when the spec has the controller's shape."""
    names = (tuple(v.name for v in spec.inputs), tuple(v.name for v in spec.outputs))
    return "firmware" if names == (INPUT_NAMES, OUTPUT_NAMES) else "general"


def default_kind(target: str) -> str:
    """The default --kind: rules for the firmware (it meets the targets, bench/results/lut.json),
    surface for a general system (the only kind that represents any system)."""
    return "rules" if target == "firmware" else "surface"


def build(spec: Spec, vehicle, tol: float = 0.005, max_bytes: int | None = None,
          control_rate_hz: float = 1000.0, verify_points: int = 2000, progress=None,
          grid_sub: int = 8, grid_even: int = 21, kind: str = "surface", target: str = "firmware"):
    """(artifact bytes, report dict, compiler, tables) for spec; for kind rules or exact
    (rule-level inference, lut_gen/rules_compile.py) compiler and tables are None.
    target "firmware": the controller's artifact (the spec must have its shape); "general":
    any system's surface tables (format version 3), which the firmware refuses."""
    if target == "general":
        if kind != "surface":
            raise ValueError(f"the {kind} kind is the firmware's rule-level inference of the controller's "
                             "system (ex, ey, eth -> kx, ky, kth, kd); a general system builds as "
                             "--kind surface")
        return _build_general(spec, tol, max_bytes, verify_points, progress, grid_sub, grid_even)
    shape = firmware_shape_problems(spec)
    if shape:
        raise ValueError("--for firmware: " + "; ".join(shape)
                         + " (any other system builds with --for general)")
    if kind != "surface":
        return _build_rule_kind(spec, vehicle, kind, tol, max_bytes, control_rate_hz,
                                verify_points, progress)
    t0 = time.perf_counter()
    fis = FIS.from_spec(spec)
    comp = Compiler(fis, sub=grid_sub, even=grid_even, progress=progress)
    tables = comp.build(tol=tol, max_bytes=max_bytes)
    calib = artifact.calibration(vehicle, spec.classical, control_rate_hz)
    data = artifact.pack(spec, tables, calib)
    t_build = time.perf_counter() - t0
    art = load_artifact(data)
    if progress:
        progress(f"verifying through firmware_py.lut at {verify_points} random points")
    ver = verify(art, fis, verify_points)
    uni = comp.uniform(tables)
    names = [v.name for v in fis.inputs]
    report = {
        "kind": "surface",
        "spec": spec.path, "spec_sha256": spec.sha256.hex(), "defuzzifier": spec.defuzzifier,
        "tol": tol, "max_bytes": max_bytes, "file_bytes": len(data),
        "tol_note": ("the compiler meets tol (with a 0.8 margin) on the validation grid below; "
                     "between its points the error can be larger: firmware_check gives the "
                     "error at fresh random points through the firmware reader. The excess is "
                     "local, between grid points where the surface bends: a tighter tol does not "
                     "remove it (breakpoints are chosen among the grid's points), a denser grid "
                     "(--grid-sub, --grid-even) does, at the cost of more breakpoints"),
        "tol_met": None if max_bytes is not None else {
            "validation_grid": bool(all(t.max_err <= tol for t in tables)),
            "random_points": bool(max(ver["max"].values()) <= tol),
            "random_points_max": max(ver["max"].values()), "random_points_n": ver["points"]},
        "table_bytes": sum(t.nbytes for t in tables),
        "build_seconds": round(t_build, 3),
        "validation_grid": {n: len(g) for n, g in zip(names, comp.grid)},
        "validation_points": int(np.prod([len(g) for g in comp.grid])),
        "discontinuity_at_eth_0": DISCONTINUITY,
        "outputs": {},
        "uniform_same_bytes": {
            "bytes": sum(t.nbytes for t in uni),
            "max": {t.name: t.max_err for t in uni}, "rms": {t.name: t.rms_err for t in uni},
            "breakpoints": {t.name: {names[a]: len(b) for a, b in zip(t.axes, t.bps)} for t in uni}},
        "firmware_check": ver,
        "theorem_III_1": theorem_checks(art, fis, tables),
        "calibration": {n: {"value": v, "frac_bits": f} for n, f, v in calib},
    }
    for t in tables:
        o = fis.outputs[fis.names.index(t.name)]
        report["outputs"][t.name] = {
            "axes": [names[a] for a in t.axes],
            "dropped_axes": [n for a, n in enumerate(names) if a not in t.axes],
            "breakpoints": {names[a]: len(b) for a, b in zip(t.axes, t.bps)},
            "q_format": f"Q{t.frac_bits} int16", "range": [o.lo, o.hi], "bytes": t.nbytes,
            "max_err": t.max_err, "rms_err": t.rms_err,
        }
    return data, report, comp, tables


def _build_general(spec, tol, max_bytes, verify_points, progress, grid_sub, grid_even):
    for v in spec.inputs + spec.outputs:
        if max(abs(v.lo), abs(v.hi)) >= 32768:
            raise ValueError(f"{v.name}: range [{v.lo:g}, {v.hi:g}] does not fit the tables' Q16 int32 "
                             "(|value| < 32768): rescale it")
    jumps = [f"{v.name} = {s.params[1]:g} ({s.label}, a zero-width {s.kind})"
             for v in spec.inputs for s in v.sets if s.degenerate]
    if jumps and progress:
        progress("warning: the outputs jump at " + ", ".join(jumps) + ": a table interpolates across "
                 "a jump, so the error next to it is large (firmware_check below measures it)")
    t0 = time.perf_counter()
    fis = FIS.from_spec(spec)
    comp = Compiler(fis, sub=grid_sub, even=grid_even, progress=progress)
    tables = comp.build(tol=tol, max_bytes=max_bytes)
    data = artifact.pack_general(spec, tables)
    t_build = time.perf_counter() - t0
    art = load_any(data)
    if progress:
        progress(f"verifying through firmware_py.lut at {verify_points} random points")
    ver = verify(art, fis, verify_points)
    names = [v.name for v in fis.inputs]
    report = {
        "kind": "surface", "for": "general", "format_version": art.version,
        "spec": spec.path, "spec_sha256": spec.sha256.hex(), "defuzzifier": spec.defuzzifier,
        "tol": tol, "max_bytes": max_bytes, "file_bytes": len(data),
        "tol_met": None if max_bytes is not None else {
            "validation_grid": bool(all(t.max_err <= tol for t in tables)),
            "random_points": bool(max(ver["max"].values()) <= tol),
            "random_points_max": max(ver["max"].values()), "random_points_n": ver["points"]},
        "jumps": jumps,
        "table_bytes": sum(t.nbytes for t in tables),
        "build_seconds": round(t_build, 3),
        "grid": {"sub": comp.grid_sub, "even": comp.grid_even},
        "validation_grid": {n: len(g) for n, g in zip(names, comp.grid)},
        "validation_points": int(np.prod([len(g) for g in comp.grid])),
        "outputs": {t.name: {"axes": [names[a] for a in t.axes],
                             "dropped_axes": [n for a, n in enumerate(names) if a not in t.axes],
                             "breakpoints": {names[a]: len(b) for a, b in zip(t.axes, t.bps)},
                             "q_format": f"Q{t.frac_bits} int16",
                             "range": [fis.outputs[fis.names.index(t.name)].lo, fis.outputs[fis.names.index(t.name)].hi],
                             "bytes": t.nbytes, "max_err": t.max_err, "rms_err": t.rms_err} for t in tables},
        "firmware_check": ver,
    }
    return data, report, comp, tables


def _build_rule_kind(spec, vehicle, kind, tol, max_bytes, control_rate_hz, verify_points, progress):
    from .rules_compile import compile_kind
    t0 = time.perf_counter()
    calib = artifact.calibration(vehicle, spec.classical, control_rate_hz)
    data, info = compile_kind(spec, kind, calib, tol=tol, max_bytes=max_bytes, progress=progress)
    t_build = time.perf_counter() - t0
    art = load_artifact(data)
    fis = FIS.from_spec(spec)
    if progress:
        progress(f"verifying through firmware_py at {verify_points} random points")
    ver = verify(art, fis, verify_points)
    zero = art.gains(0, 0, 0)
    report = {
        "kind": kind, "spec": spec.path, "spec_sha256": spec.sha256.hex(),
        "defuzzifier": spec.defuzzifier, "tol": tol if kind == "rules" else None,
        "max_bytes": max_bytes, "file_bytes": len(data),
        "table_bytes": info["fuzzy_bytes"],
        "bytes_note": "table_bytes here: the whole fuzzy system (input pieces, rules, output "
                      "records, shapes); the file adds header, input and calibration records, CRC",
        "build_seconds": round(t_build, 3),
        "compile": info,
        "discontinuity_at_eth_0": DISCONTINUITY,
        "firmware_check": ver,
        "K_at_e0": [g / ONE for g in zero],
        "theorem_III_1": _rule_kind_bounds(art),
        "calibration": {n: {"value": v, "frac_bits": f} for n, f, v in calib},
    }
    return data, report, None, None


def _rule_kind_bounds(art) -> dict:
    """0 <= k <= k_max and k_y > 0 for the rule-level kinds: every gain is lo + z * span with
    z the normalised centroid; a centroid lies between the ends of its support, and a table's
    interpolation between its node values."""
    out = {}
    for name, lo, span, _, shape in art.outputs:
        if art.kind == "exact":
            z_lo, z_hi, why = 0.0, 1.0, "the aggregate is integrated over the range only"
        else:
            v = art.shapes[shape].values
            z_lo, z_hi, why = min(v) / 65536, max(v) / 65536, "interpolation stays within the node values"
        k_lo, k_hi = (lo + z_lo * span) / ONE, (lo + z_hi * span) / ONE
        out[name] = {"min": k_lo, "max": k_hi, "holds": k_lo >= 0 and k_hi <= (lo + span) / ONE, "why": why}
    return {"bounds_0_le_k_le_kmax": out, "ky_positive_everywhere": {"holds": out["ky"]["min"] > 0,
                                                                     "min": out["ky"]["min"]}}
