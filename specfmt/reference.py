"""Reference trajectories: piecewise constant-acceleration segments and their evaluation.

A segment holds v_r and omega_r at its start and constant a_r, alpha_r over its
duration, exactly what the REF_SEG_A/REF_SEG_B frames carry. Within a segment

    v_r(s) = v0 + a s,   omega_r(s) = w0 + alpha s,   theta_r(s) = th0 + w0 s + alpha s^2 / 2

are exact; x_r, y_r are integrals of v_r cos(theta_r), v_r sin(theta_r), which have no
closed form when alpha != 0, so they are computed by Gauss-Legendre quadrature (5 nodes
per piece of at most 10 ms: error far below 1e-9 m over a minute). `reference_at` is
therefore "analytic" for every practical purpose; it is the ground truth a firmware's
per-tick integrator is judged against, not a copy of any integrator.

After the last segment the reference holds its final velocities (constant extrapolation
of v_r and omega_r, a_r = alpha_r = 0); a firmware would report an underrun instead.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_PIECE_S = 0.01


@dataclasses.dataclass(frozen=True)
class Segment:
    duration_s: float
    v_r: float          # m/s at the segment start
    omega_r: float      # rad/s at the segment start
    a_r: float = 0.0    # m/s^2, constant over the segment
    alpha_r: float = 0.0  # rad/s^2, constant over the segment

    def end_velocities(self) -> tuple[float, float]:
        return (self.v_r + self.a_r * self.duration_s,
                self.omega_r + self.alpha_r * self.duration_s)


@dataclasses.dataclass(frozen=True)
class RefState:
    t: float
    x: float
    y: float
    theta: float        # unwrapped (continuous) heading
    v: float
    omega: float
    a: float
    alpha: float


def _advance(seg: Segment, x0: float, y0: float, th0: float, s: float) -> tuple[float, float, float]:
    """Pose after s seconds into seg, starting from (x0, y0, th0)."""
    th = th0 + seg.omega_r * s + 0.5 * seg.alpha_r * s * s
    if s <= 0.0:
        return x0, y0, th0
    n = max(1, math.ceil(s / _PIECE_S))
    edges = np.linspace(0.0, s, n + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    u = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()
    w = (half[:, None] * _GL_W[None, :]).ravel()
    v = seg.v_r + seg.a_r * u
    ang = th0 + seg.omega_r * u + 0.5 * seg.alpha_r * u * u
    return (x0 + float(np.sum(w * v * np.cos(ang))),
            y0 + float(np.sum(w * v * np.sin(ang))), th)


def _advance_many(seg: Segment, x0: float, y0: float, th0: float, s: np.ndarray):
    """_advance(seg, x0, y0, th0, s[k]) for every k, bit for bit: its float operations on
    the same numbers in the same order, ticks of one piece count as the rows of one array
    (in chunks of at most _CHUNK numbers: small arrays stay in the cache, big ones cost
    a fresh mapping each)."""
    x, y = np.full(s.shape, x0), np.full(s.shape, y0)
    th = th0 + seg.omega_r * s + 0.5 * seg.alpha_r * s * s
    th[s <= 0.0] = th0
    n = np.where(s > 0.0, np.maximum(1, np.ceil(s / _PIECE_S)), 0)
    for lo, hi in _runs(n):                    # s ascends: ticks of one piece count are a run
        if n[lo] == 0:                         # s <= 0: the start pose
            continue
        count = int(n[lo])
        per = max(1, _CHUNK // (len(_GL_X) * count))
        for k in range(lo, hi, per):
            r = slice(k, min(k + per, hi))
            x[r], y[r] = _integrate(seg, x0, y0, th0, s[r], count)
    return x, y, th


def _runs(a: np.ndarray):
    """(start, end) of each run of equal values in a."""
    cut = np.flatnonzero(a[1:] != a[:-1]) + 1
    edges = [0, *cut.tolist(), len(a)]
    return [(edges[j], edges[j + 1]) for j in range(len(edges) - 1) if edges[j] < edges[j + 1]]


_CHUNK = 16384


def _nodes(half: np.ndarray, c: np.ndarray, mid: np.ndarray | None = None) -> np.ndarray:
    """Row by row, (mid[:, None] +) half[:, None] * c[None, :], raveled: _advance's node
    numbers, one pass over the pieces per Gauss node (a product of two numbers is the same
    whichever comes first)."""
    out = np.empty(half.shape + c.shape)
    for j, cj in enumerate(c):
        np.multiply(half, cj, out=out[:, :, j])
        if mid is not None:
            np.add(mid, out[:, :, j], out=out[:, :, j])
    return out.reshape(half.shape[0], -1)


def _integrate(seg: Segment, x0: float, y0: float, th0: float, s: np.ndarray, n: int):
    """The x, y of _advance for ticks whose s all cut into n pieces (one row a tick)."""
    step = s / n                       # np.linspace(0.0, s, n + 1), row by row
    if not np.all(s > 1e-300):         # linspace's zero-step branch, subnormal nodes
        return tuple(np.array(c) for c in zip(*(_advance(seg, x0, y0, th0, float(v))[:2]
                                                 for v in s)))
    edges = np.arange(n + 1, dtype=float)[None, :] * step[:, None]
    edges += 0.0
    edges[:, -1] = s
    half = 0.5 * (edges[:, 1:] - edges[:, :-1])
    w = _nodes(half, _GL_W)
    turning = seg.omega_r != 0.0 or seg.alpha_r != 0.0
    if turning or seg.a_r != 0.0:
        mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
        u = _nodes(half, _GL_X, mid)
    if turning:
        ang = th0 + seg.omega_r * u + 0.5 * seg.alpha_r * u * u
    else:
        # every node u > 0, so omega_r * u and 0.5 * alpha_r * u * u are omega_r's and
        # alpha_r's own signed zeros: one heading for all nodes, one cos and one sin
        ang = np.array([th0 + seg.omega_r + seg.alpha_r])
    v = seg.v_r + seg.a_r * u if seg.a_r != 0.0 else seg.v_r + seg.a_r
    wv = w * v
    return x0 + np.sum(wv * np.cos(ang), axis=1), y0 + np.sum(wv * np.sin(ang), axis=1)


class Reference:
    """The reference of a scenario: segments placed at a world origin pose.

    `Reference(segments, origin)` precomputes the pose at every segment start, so
    `at(t)` costs one segment's quadrature.
    """

    def __init__(self, segments, origin=(0.0, 0.0, 0.0)):
        self.segments = tuple(segments)
        if not self.segments:
            raise ValueError("a reference needs at least one segment")
        self.origin = tuple(float(c) for c in origin)
        self.starts = []          # (t0, x0, y0, th0) per segment
        t, x, y, th = 0.0, *self.origin
        for seg in self.segments:
            self.starts.append((t, x, y, th))
            x, y, th = _advance(seg, x, y, th, seg.duration_s)
            t += seg.duration_s
        self.end = (t, x, y, th)
        self.duration_s = t

    def at(self, t: float) -> RefState:
        if t < 0:
            raise ValueError(f"reference time must be >= 0, got {t}")
        if t >= self.duration_s:
            t_end, x, y, th = self.end
            v, w = self.segments[-1].end_velocities()
            s = t - t_end
            tail = Segment(s, v, w)
            x, y, th = _advance(tail, x, y, th, s)
            return RefState(t, x, y, th, v, w, 0.0, 0.0)
        i = self._index(t)
        seg = self.segments[i]
        t0, x0, y0, th0 = self.starts[i]
        s = t - t0
        x, y, th = _advance(seg, x0, y0, th0, s)
        return RefState(t, x, y, th, seg.v_r + seg.a_r * s, seg.omega_r + seg.alpha_r * s,
                        seg.a_r, seg.alpha_r)

    def _index(self, t: float) -> int:
        lo, hi = 0, len(self.segments) - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.starts[mid][0] <= t:
                lo = mid
            else:
                hi = mid - 1
        return lo

    def tick_poses(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, theta) arrays of at(k * dt) for k = 0..n-1, the same bits as those n calls
        for a fraction of their cost: the ticks of one segment with the same piece count
        are integrated together, row by row (a row's sum is np.sum's pairwise sum of that
        tick's own terms, in the same order), and where every node's heading is the same
        number (a straight segment) its cosine and sine are taken once."""
        t = np.arange(n) * float(dt)
        xs, ys, ths = np.empty(n), np.empty(n), np.empty(n)
        t0s = np.array([st[0] for st in self.starts])
        inside = t < self.duration_s
        idx = np.where(inside, np.searchsorted(t0s, t, side="right") - 1, len(self.segments))
        v_end, w_end = self.segments[-1].end_velocities()
        for lo, hi in _runs(idx):              # t ascends, so each segment's ticks are a run
            i = int(idx[lo])
            if i < len(self.segments):
                seg, (t0, x0, y0, th0) = self.segments[i], self.starts[i]
            else:                              # after the end: the final velocities held
                seg, (t0, x0, y0, th0) = Segment(0.0, v_end, w_end), self.end
            xs[lo:hi], ys[lo:hi], ths[lo:hi] = _advance_many(seg, x0, y0, th0, t[lo:hi] - t0)
        return xs, ys, ths

    def sample(self, dt: float, n: int) -> dict[str, np.ndarray]:
        """The reference at t = k*dt, k = 0..n-1, as arrays t, x, y, theta, v, omega."""
        out = {k: np.empty(n) for k in ("t", "x", "y", "theta", "v", "omega")}
        for k in range(n):
            st = self.at(k * dt)
            for name in out:
                out[name][k] = getattr(st, name)
        return out


# --- generated shapes -------------------------------------------------------------------
# Durations are whole milliseconds: the wire carries DUR in ms (REF_SEG_A), so a segment
# the firmware receives is exactly the segment evaluated here.

def _ms(seconds: float) -> int:
    return int(round(seconds * 1000))


def _cut(pattern, total_s: float, v_r: float, max_seg_s: float) -> list[Segment]:
    """(duration_ms, w_start, w_end) pieces -> segments, truncated at total_s.

    alpha_r is (w_end - w_start)/duration so omega_r is continuous across pieces; a hold
    longer than max_seg_s is split (DUR is 16 bits of ms on the wire).
    """
    segs: list[Segment] = []
    left = _ms(total_s)
    max_ms = _ms(max_seg_s)
    for dur, w0, w1 in pattern:
        if left <= 0:
            break
        d = min(dur, left)
        left -= d
        if w0 == w1:
            while d > 0:
                piece = min(d, max_ms)
                segs.append(Segment(piece / 1000, v_r, w0))
                d -= piece
        else:
            segs.append(Segment(d / 1000, v_r, w0, 0.0, (w1 - w0) / (dur / 1000)))
    return segs


def circle(total_s: float, v_r: float, radius_m: float, ramp_s: float,
           max_seg_s: float = 60.0) -> list[Segment]:
    """omega_r ramps from 0 to v_r/radius over ramp_s, then holds (radius < 0: clockwise)."""
    w = v_r / radius_m
    pattern = [(_ms(ramp_s), 0.0, w)] if _ms(ramp_s) > 0 else []
    pattern.append((_ms(total_s), w, w))
    return _cut(pattern, total_s, v_r, max_seg_s)


def figure8(total_s: float, v_r: float, radius_m: float, ramp_s: float,
            max_seg_s: float = 60.0) -> list[Segment]:
    """Two loops of opposite sense through one crossing point, joined C^1.

    omega_r goes 0 -> +w over ramp_s, holds h, then alternates -w/+w through reversals
    of 2*ramp_s (omega_r = 0 mid-way, at the crossing). A loop with ramped ends does not
    close if it turns exactly 2*pi (the ramps add a drift along the loop's mean heading),
    so h is chosen (bisection, then rounded to a whole ms) so that each loop's chord is
    zero; each loop then turns a little less than 2*pi and the two loops cross at that
    small angle. radius < 0 starts clockwise.
    """
    w = v_r / radius_m
    ramp = _ms(ramp_s)
    if ramp <= 0:
        raise ValueError("ramp_s must be > 0")
    h = _ms(_closing_hold(abs(w), ramp / 1000))
    if h <= 0:
        raise ValueError("ramp_s too long for one loop (2*pi*radius/v_r)")
    pattern = [(ramp, 0.0, w), (h, w, w)]
    sign = 1.0
    total = _ms(total_s)
    while sum(p[0] for p in pattern) < total:
        pattern += [(2 * ramp, sign * w, -sign * w), (h, -sign * w, -sign * w)]
        sign = -sign
    return _cut(pattern, total_s, v_r, max_seg_s)


def _closing_hold(w: float, ramp: float) -> float:
    """Hold time at omega = w that closes a loop ramp(0->w), hold, ramp(w->0) (v = 1)."""
    def chord(h):
        x, y, th = 0.0, 0.0, 0.0
        for seg in (Segment(ramp, 1.0, 0.0, 0.0, w / ramp), Segment(h, 1.0, w),
                    Segment(ramp, 1.0, w, 0.0, -w / ramp)):
            x, y, th = _advance(seg, x, y, th, seg.duration_s)
        mid = th / 2            # the loop is symmetric: its chord points along mid
        return x * math.cos(mid) + y * math.sin(mid)

    lo, hi = max(0.0, 2 * math.pi / w - ramp - 0.5 * math.pi / w), 2 * math.pi / w
    if chord(lo) * chord(hi) > 0:
        return 2 * math.pi / w - ramp          # no sign change: plain 2*pi turning
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if (chord(mid) > 0) == (chord(lo) > 0):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def sinusoid(total_s: float, v_r: float, omega_amp: float, period_s: float,
             points_per_period: int) -> list[Segment]:
    """omega_r = omega_amp*sin(2 pi t/period), linear between knots (points_per_period
    per period, knot spacing rounded to whole ms): C^0 in omega_r, so C^1 in heading."""
    step = _ms(period_s / points_per_period)
    if step <= 0:
        raise ValueError("knot spacing below 1 ms")
    pattern = []
    total = _ms(total_s)
    k = 0
    while k * step < total:
        w0 = omega_amp * math.sin(2 * math.pi * k * step / 1000 / period_s)
        w1 = omega_amp * math.sin(2 * math.pi * (k + 1) * step / 1000 / period_s)
        pattern.append((step, w0, w1))
        k += 1
    return _cut(pattern, total_s, v_r, max_seg_s=60.0)


def body_to_world_offset(x, y, theta, e_x, e_y, e_theta) -> tuple[float, float, float]:
    """The world pose q_r with e = R(theta)^T (q_r - q) = (e_x, e_y), theta_r = theta + e_theta."""
    c, s = math.cos(theta), math.sin(theta)
    return (x + c * e_x - s * e_y, y + s * e_x + c * e_y, theta + e_theta)
