"""The robot's estimated state: the encoder counts of the last tick, the speed window the
measured v and omega are taken over, and the pose of P dead-reckoned from the encoders
(odometry, eq. 7) and pulled towards each absolute POSE_FIX (a complementary correction,
spread over a few ticks, behind an outlier gate).

The pose is x, y in Q32 metres and th a 48-bit binary angle, as the reference's. A POSE_FIX
carries Q12 metres and a 12-bit angle.
"""
from __future__ import annotations

from . import fx

MASK48 = (1 << 48) - 1
_HALF48 = 1 << 47
_sincos = fx.sincos_q30


def counter_delta(now: int, prev: int, mask: int, half: int) -> int:
    """The wrap-safe step of a counter of mask + 1 values (half = (mask + 1) // 2) from
    reading `prev` to reading `now`, in [-half, half)."""
    return ((now - prev + half) & mask) - half


class Pose:
    """The estimate of one run (reset at ARM) and the fixes seen over the node's life."""

    __slots__ = ("x", "y", "th", "enc", "win_s", "win_d", "win_i", "sum_s", "sum_d", "pend",
                 "outliers", "rejected", "last_fix", "_gain", "_gain_th", "_spread",
                 "_gate_mm", "_gate_limit", "_window")

    def __init__(self, config):
        self._gain, self._gain_th = config.pose_gain_q16, config.pose_gain_theta_q16
        self._spread = config.pose_spread_ticks
        self._gate_mm, self._gate_limit = config.pose_gate_mm, config.pose_gate_limit
        self._window = config.speed_window
        self.rejected = 0             # pose fixes outside the gate
        self.last_fix = None          # last POSE_FIX raw (X, Y, TH): the next run's start pose
        self.reset_run()

    def reset_run(self) -> None:
        self.x = self.y = 0           # Q32 m
        self.th = 0                   # 48-bit angle
        self.enc = (0, 0)             # the encoder counts of the last tick
        # the speed window: per-period count sums s = dr + dl and differences d = dr - dl,
        # a ring, and their running totals
        self.win_s = [0] * self._window
        self.win_d = [0] * self._window
        self.win_i = 0
        self.sum_s = self.sum_d = 0
        self.pend = None              # pose-fix correction still to apply (x, y, th, ticks)
        self.outliers = 0             # fixes rejected in a row

    def start(self, enc_r: int, enc_l: int) -> None:
        """Tick 0: the encoder baseline, and the pose of the last fix (else the origin)."""
        self.enc = (enc_r, enc_l)
        fx_, fy, fth = self.last_fix if self.last_fix is not None else (0, 0, 0)
        self.x, self.y, self.th = fx_ << 20, fy << 20, (fth << 36) & MASK48

    def encoder_step(self, enc_r: int, enc_l: int, mask: int, half: int, lim: int):
        """(dr, dl): the wrap-safe counter deltas since the last tick, whose counts become
        the baseline; None when either wheel moved more than `lim` counts (a glitch)."""
        pr, pl = self.enc
        dr = counter_delta(enc_r, pr, mask, half)
        dl = counter_delta(enc_l, pl, mask, half)
        self.enc = (enc_r, enc_l)
        if dr > lim or -dr > lim or dl > lim or -dl > lim:
            return None
        return dr, dl

    def add_to_window(self, s1: int, d1: int, periods: int = 1) -> None:
        """A tick's count sum and difference into the speed window; over several periods
        (lost WHEEL_ENC frames) as that many per-period entries that add up to the whole."""
        if periods > 1:
            for k in range(periods, 0, -1):
                ps, pd = s1 // k, d1 // k
                s1 -= ps
                d1 -= pd
                self.add_to_window(ps, pd)
            return
        i = self.win_i
        self.sum_s += s1 - self.win_s[i]
        self.sum_d += d1 - self.win_d[i]
        self.win_s[i] = s1
        self.win_d[i] = d1
        self.win_i = i + 1 if i + 1 < self._window else 0

    def odometry(self, s1: int, d1: int, th48_per_count: int, m_per_count_q48: int) -> None:
        """Dead reckoning of P over one tick's counts (s1 = dr + dl, d1 = dr - dl), with the
        heading at the middle of the step."""
        dth = d1 * th48_per_count
        sn, cs = _sincos(((self.th + (dth >> 1)) & MASK48) >> 16)
        ds = (s1 * m_per_count_q48 + (1 << 16)) >> 17                  # Q32 m
        self.x += (ds * cs + (1 << 29)) >> 30
        self.y += (ds * sn + (1 << 29)) >> 30
        self.th = (self.th + dth) & MASK48

    def on_fix(self, fix) -> bool:
        """A POSE_FIX while running: fused, or rejected as an outlier. True when the estimate
        is lost (pose_gate_limit outliers in a row)."""
        if self.is_outlier(fix):
            self.rejected += 1
            self.outliers += 1
            return self.outliers >= self._gate_limit
        self.outliers = 0
        self.fuse(fix)
        return False

    def is_outlier(self, fix) -> bool:
        """A fix farther than pose_gate_mm from the estimate in x or y (the Chebyshev
        distance: no square root) is a sensor glitch, not a disturbance: the paper's noise
        moves the robot centimetres, a glitch moves the fix metres."""
        gate = self._gate_mm
        if gate == 0:
            return False
        lim = (gate << 32) // 1000                 # Q32 m, the estimate's format
        return abs((fix[0] << 20) - self.x) > lim or abs((fix[1] << 20) - self.y) > lim

    def fuse(self, fix) -> None:
        """Complementary correction towards an absolute pose fix: q += g (fix - q), at once
        or spread over pose_spread_ticks ticks (a step in q would otherwise go through the
        one-tick dv_c/dt of law (19) as a torque spike)."""
        while self.pend is not None:           # finish the previous fix's correction first
            self.apply_pending()
        g = self._gain
        cx = ((fix[0] << 20) - self.x) * g >> 16
        cy = ((fix[1] << 20) - self.y) * g >> 16
        d = ((fix[2] << 36) - self.th) & MASK48
        if d >= _HALF48:
            d -= 1 << 48
        self.pend = (cx, cy, d * self._gain_th >> 16, self._spread)
        if self._spread == 1:
            self.apply_pending()

    def apply_pending(self) -> None:
        """One tick's share of the pending correction; the last share is what is left."""
        cx, cy, cth, k = self.pend
        px, py, pth = cx // k, cy // k, cth // k
        self.x += px
        self.y += py
        self.th = (self.th + pth) & MASK48
        self.pend = None if k == 1 else (cx - px, cy - py, cth - pth, k - 1)
