"""Classical backstepping as the comparisons use it, defined once for `hil compare`,
`hil sweep` and `hil tune` (hil compare's matched_effort runs the search): the gains (always the table's own calibration, i.e. the
`[classical]` of the spec it was built from), that controller at other gains or at gain
scale s, and the scale whose control effort matches a target.

    base = gains_of(artifact)            # (kc_x, kc_y, kc_th, kd) of the table
    scaled(base, s)                      # every gain times s
    ScaledClassical(artifact, gains)     # an artifact whose classical mode runs at `gains`
    at_scale(artifact, s)                # ... at s x base
    match_effort(effort_at, target, lo, hi)

The calibration is quantised as lut-gen writes it (lut_gen.artifact.to_fixed), so that a
table's own gains given here give the table's own integers.
"""
from __future__ import annotations

import math

from firmware_py.config import CALIBRATION_LIMIT, CALIBRATION_Q
from firmware_py.config import CLASSICAL_GAINS as GAIN_FIELDS   # the classical mode's fields
from lut_gen.artifact import calibration, to_fixed

MATCH_TOL = 0.01   # |effort / target - 1| at which a scale counts as effort-matched


def gains_of(artifact) -> tuple[float, float, float, float]:
    """The classical gains the firmware's classical mode reads from this artifact."""
    cal, bits = artifact.calibration, artifact.calibration_frac_bits
    return tuple(cal[n] / (1 << bits[n]) for n in GAIN_FIELDS)


def scaled(base, scale: float) -> tuple[float, float, float, float]:
    return tuple(g * scale for g in base)


def check_scales(base, scales, flag: str = "--classical-scale") -> None:
    """A UserError where the largest scale takes a gain beyond what the firmware's
    calibration holds (every run at it would fail, one by one, after the sweep started)."""
    from ..errors import UserError
    top = max(scales)
    for name, g in zip(GAIN_FIELDS, base):
        room = CALIBRATION_LIMIT / (1 << CALIBRATION_Q[name])
        if abs(g) * top >= room:
            raise UserError(f"{flag}: HI {top:g} takes {name} {g:g} to {g * top:g}, beyond the "
                            f"firmware's calibration (|{name}| < {room:.6g}): HI below "
                            f"{room / abs(g) * (1 - 1e-6):.6g} for this table")


class ScaledClassical:
    """An artifact whose classical gains are replaced (the fuzzy tables, if any, untouched):
    classical runs at other gains than the calibration's, e.g. matched effort.
    `base` None gives a calibration-only artifact built from a vehicle as lut-gen would
    (classical mode only; fuzzy mode has no table to read)."""

    def __init__(self, base, gains, vehicle=None, control_period_us: int = 1000):
        from firmware_py.lut_table import GAIN_NAMES
        if base is not None:
            cal = dict(base.calibration)
            bits = dict(base.calibration_frac_bits)
        else:
            rate_hz = 1e6 / control_period_us
            cal = {n: q for n, _, q in calibration(vehicle, dict(zip(GAIN_NAMES, gains)), rate_hz)}
            bits = dict(CALIBRATION_Q)
        for name, g in zip(GAIN_FIELDS, gains):
            cal[name] = to_fixed(g, bits.get(name, CALIBRATION_Q[name]))
        self.calibration = cal
        self.calibration_frac_bits = bits
        self._base = base

    def gains(self, *e):
        if self._base is None:
            raise RuntimeError("calibration-only artifact: no fuzzy tables")
        return self._base.gains(*e)

    def __getattr__(self, name):
        if self._base is None:
            raise AttributeError(name)
        return getattr(self._base, name)


def at_scale(artifact, scale: float) -> ScaledClassical:
    """The artifact with its classical gains times `scale` (the fuzzy tables untouched)."""
    return ScaledClassical(artifact, scaled(gains_of(artifact), scale))


class MatchError(RuntimeError):
    pass


def match_effort(effort_at, target: float, lo: float, hi: float, tol: float = MATCH_TOL,
                 max_iter: int = 40, max_expand: int = 2):
    """A bracketing search for the scale s with |effort_at(s) / target - 1| <= tol: the
    Illinois variant of regula falsi in (log s, log effort), which keeps bisection's
    guarantee (the answer stays inside the bracket) and needs fewer runs.

    effort_at(s) -> (effort, payload); effort = math.inf marks a scale as unusable and too
    high (the firmware faulted there), so the search moves below it. The bracket [lo, hi]
    is widened by 4x at either end, up to max_expand times (default 2: from 0.25..4 to
    1/64..64), when it does not contain the target. Returns (scale, effort, payload,
    evaluations). Raises MatchError when no scale in reach gives that effort (e.g. the
    torque limit caps classical effort below the fuzzy run's) or the steps run out.
    Assumes effort rises with the scale, which holds for backstepping with computed torque
    until saturation flattens it."""
    if not (target > 0 and math.isfinite(target)):
        raise MatchError(f"fuzzy effort {target!r} is not a positive number")
    evals = 0

    def f(s):
        nonlocal evals
        evals += 1
        e, payload = effort_at(s)
        if math.isnan(e):
            raise MatchError(f"effort at scale {s:.6g} is NaN")
        return e, payload

    def close(e):
        return abs(e / target - 1.0) <= tol

    e_lo, p_lo = f(lo)
    if close(e_lo):
        return lo, e_lo, p_lo, evals
    for _ in range(max_expand):
        if e_lo < target:
            break
        lo /= 4.0
        e_lo, p_lo = f(lo)
        if close(e_lo):
            return lo, e_lo, p_lo, evals
    if e_lo > target:
        raise MatchError(f"classical effort at scale {lo:.4g} is {e_lo:.6g}, still above the "
                         f"fuzzy run's {target:.6g}")
    e_hi, p_hi = f(hi)
    if close(e_hi):
        return hi, e_hi, p_hi, evals
    for _ in range(max_expand):
        if e_hi > target:
            break
        lo, e_lo = hi, e_hi     # the old top is a valid lower end
        hi *= 4.0
        e_hi, p_hi = f(hi)
        if close(e_hi):
            return hi, e_hi, p_hi, evals
        if e_hi < e_lo:
            raise MatchError(f"classical effort falls from {e_lo:.6g} to {e_hi:.6g} as the scale "
                             f"rises from {lo:.4g} to {hi:.4g}, below the fuzzy run's {target:.6g}")
    if e_hi < target:
        raise MatchError(f"classical effort at scale {hi:.4g} is {e_hi:.6g}, still below the "
                         f"fuzzy run's {target:.6g} (torque limit?)")
    # Illinois regula falsi on g(log s) = log(effort / target), bisection of log s while an
    # end is unusable (inf): the bracket always holds the answer, as with bisection, and
    # the steps converge superlinearly on an effort that is close to a power of the scale.
    a, b = math.log(lo), math.log(hi)
    ga = math.log(e_lo / target) if e_lo > 0 else -math.inf
    gb = math.log(e_hi / target) if e_hi < math.inf else math.inf
    side = 0
    for _ in range(max_iter):
        if math.isfinite(ga) and math.isfinite(gb):
            x = (ga * b - gb * a) / (ga - gb)
        else:
            x = 0.5 * (a + b)
        e_x, p_x = f(math.exp(x))
        if close(e_x):
            return math.exp(x), e_x, p_x, evals
        gx = math.log(e_x / target) if e_x < math.inf else math.inf
        if gx > 0:                      # too much effort: x is the new top
            b, gb = x, gx
            if side == -1:
                ga *= 0.5
            side = -1
        else:
            a, ga = x, gx
            if side == 1:
                gb *= 0.5
            side = 1
    lo, hi = math.exp(a), math.exp(b)
    raise MatchError(f"no match within {tol:.1%} after {max_iter} steps "
                     f"(bracket {lo:.6g}..{hi:.6g}); effort may not rise with the scale here")
