"""Lyapunov monitor: the paper's V0 (22) along a run, its time derivative by finite
difference, and per tick which hypotheses of Theorem III.1 (21) actually held."""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class GainBounds:
    """k_max of (21). None = no upper bound known (only k >= 0 is then checked)."""
    kx_max: float | None = None
    ky_max: float | None = None
    kth_max: float | None = None


def v0(ex, ey, eth, ky):
    """V0 = 1/2 (e_x^2 + e_y^2) + (1 - cos e_theta) / k_y   (22), (23).

    k_y <= 0 makes g = 1/k_y undefined or negative; V0 is then NaN at that tick (and the
    k_y > 0 hypothesis is reported as failed there)."""
    ex, ey, eth, ky = (np.asarray(a, dtype=float) for a in (ex, ey, eth, ky))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(ky > 0, 1.0 / np.where(ky > 0, ky, 1.0), np.nan)
    return 0.5 * (ex * ex + ey * ey) + (1.0 - np.cos(eth)) * g


def backward_diff(x, dt: float):
    """dx/dt by backward difference, 0 at the first sample: the value at tick k uses only
    ticks k-1 and k, as an online monitor on the firmware would."""
    x = np.asarray(x, dtype=float)
    d = np.zeros_like(x)
    if x.size > 1:
        d[1:] = np.diff(x) / dt
    return d


def monitor(ex, ey, eth, kx, ky, kth, dt: float, bounds: GainBounds = GainBounds(),
            zero_tol: float = 0.0, vdot_tol: float = 0.0) -> dict:
    """V0, V0' and the hypotheses of Theorem III.1, tick by tick.

    Returns {"V0": array, "V0dot": array, "fractions": {...}} where each fraction is the
    share of ticks at which the condition held:
      bounds:       0 <= k_x <= k_x,max and the same for k_y and k_theta
      ky_positive:  k_y > 0   (24)
      k_zero_iff_e_zero: (K = 0) <=> (e = 0), "= 0" meaning |.| <= zero_tol on every component
      dky_dt_positive: dk_y/dt > 0, the last hypothesis of (21) (backward difference; the
                    first tick, which has no predecessor, counts as not holding)
      all_hypotheses: all of the above at once
      v0dot_nonpositive: V0' <= vdot_tol
    """
    ex, ey, eth, kx, ky, kth = (np.asarray(a, dtype=float) for a in (ex, ey, eth, kx, ky, kth))
    n = ex.size
    if n == 0:
        raise ValueError("empty trace")
    V = v0(ex, ey, eth, ky)
    Vd = backward_diff(V, dt)

    def within(k, kmax):
        ok = k >= 0
        if kmax is not None:
            ok &= k <= kmax
        return ok

    bounds_ok = within(kx, bounds.kx_max) & within(ky, bounds.ky_max) & within(kth, bounds.kth_max)
    ky_pos = ky > 0
    k_zero = (np.abs(kx) <= zero_tol) & (np.abs(ky) <= zero_tol) & (np.abs(kth) <= zero_tol)
    e_zero = (np.abs(ex) <= zero_tol) & (np.abs(ey) <= zero_tol) & (np.abs(eth) <= zero_tol)
    iff = k_zero == e_zero
    dky = backward_diff(ky, dt)
    dky_pos = dky > 0
    dky_pos[0] = False
    all_h = bounds_ok & ky_pos & iff & dky_pos
    vneg = np.nan_to_num(Vd, nan=np.inf) <= vdot_tol
    vneg[0] = True  # no derivative at the first tick: nothing to violate

    def frac(m):
        return float(np.count_nonzero(m)) / n

    return {
        "V0": V,
        "V0dot": Vd,
        "fractions": {
            "bounds": frac(bounds_ok),
            "ky_positive": frac(ky_pos),
            "k_zero_iff_e_zero": frac(iff),
            "dky_dt_positive": frac(dky_pos),
            "all_hypotheses": frac(all_h),
            "v0dot_nonpositive": frac(vneg),
        },
        "V0_max": float(np.nanmax(V)) if np.any(np.isfinite(V)) else None,
        "V0_final": float(V[-1]) if np.isfinite(V[-1]) else None,
    }
