"""Sensors: wrapping wheel encoders and the absolute pose fix, quantized as the wire is.

Encoders count floor(phi / 2pi * counts_per_rev) from phi = 0 at start, modulo
2^counter_bits, so a negative wheel angle reads as a large count (as a hardware counter
does). The pose fix of tick k, when k is a multiple of control_rate/rate_hz, measures the
pose at tick k - latency (the start pose before that), adds seeded Gaussian noise and
rounds to the POSE_FIX scaling: 1/4096 m (20-bit signed, saturated at +-128 m) and
2pi/4096 rad (12-bit signed, theta wrapped to [-pi, pi)).

A pose-outlier fault ([faults] pose_outlier) then displaces the fix, with its probability,
by +-magnitude_m in x and in y, from its own seeded stream: three uniform draws per fix,
outlier or not, so the noise stream and the outlier pattern do not disturb each other.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from specfmt.scenario import PoseOutlier, PoseSensor

XY_LSB = 1.0 / 4096           # POSE_FIX.X/Y scale (m)
TH_LSB = 2 * math.pi / 4096   # POSE_FIX.TH scale (rad)
_XY_MIN, _XY_MAX = -(1 << 19), (1 << 19) - 1
_TH_MIN, _TH_MAX = -(1 << 11), (1 << 11) - 1


def encoder_count(phi: float, counts_per_rev: int, counter_bits: int) -> int:
    return math.floor(phi / (2 * math.pi) * counts_per_rev) % (1 << counter_bits)


@dataclasses.dataclass(frozen=True)
class PoseFix:
    tick: int        # the tick it is sent at
    x_raw: int       # units of XY_LSB
    y_raw: int
    th_raw: int      # units of TH_LSB

    @property
    def x(self) -> float:
        return self.x_raw * XY_LSB

    @property
    def y(self) -> float:
        return self.y_raw * XY_LSB

    @property
    def theta(self) -> float:
        return self.th_raw * TH_LSB


def quantize_pose(x: float, y: float, theta: float) -> tuple[int, int, int]:
    qx = max(_XY_MIN, min(_XY_MAX, round(x / XY_LSB)))
    qy = max(_XY_MIN, min(_XY_MAX, round(y / XY_LSB)))
    qt = round(theta / TH_LSB)
    qt = (qt - _TH_MIN) % 4096 + _TH_MIN       # wrap the circle onto [-2048, 2047]
    return qx, qy, qt


class PoseSensorModel:
    def __init__(self, cfg: PoseSensor, control_rate_hz: float, start_pose,
                 outlier: PoseOutlier | None = None):
        self.cfg = cfg
        self.outlier = outlier
        self.outlier_rng = (np.random.Generator(np.random.PCG64(outlier.seed))
                            if outlier is not None else None)
        self.outliers = 0          # fixes displaced by the outlier fault
        self.every = 0 if cfg.rate_hz <= 0 else int(round(control_rate_hz / cfg.rate_hz))
        self.latency = int(round(cfg.latency_ms / 1000.0 * control_rate_hz))
        self.history = collections.deque([tuple(start_pose)], maxlen=self.latency + 1)
        self.rng = np.random.Generator(np.random.PCG64(cfg.seed))
        self._last: PoseFix | None = None

    def record(self, pose) -> None:
        """The true pose at the current tick (call once per tick, before measuring)."""
        self.history.append(tuple(pose))

    def due(self, tick: int) -> bool:
        return self.every > 0 and tick % self.every == 0

    def measure(self, tick: int) -> PoseFix | None:
        if not self.due(tick):
            return None
        if self._last is not None and self._last.tick == tick:
            return self._last          # same tick, same noise draw
        x, y, th = self.history[0]     # oldest kept = latency ticks ago
        if self.cfg.noise_xy_m > 0:
            x += self.cfg.noise_xy_m * float(self.rng.standard_normal())
            y += self.cfg.noise_xy_m * float(self.rng.standard_normal())
        if self.cfg.noise_theta_rad > 0:
            th += self.cfg.noise_theta_rad * float(self.rng.standard_normal())
        if self.outlier is not None:
            u, sx, sy = (float(a) for a in self.outlier_rng.random(3))
            if u < self.outlier.probability:
                m = self.outlier.magnitude_m
                x += m if sx < 0.5 else -m
                y += m if sy < 0.5 else -m
                self.outliers += 1
        self._last = PoseFix(tick, *quantize_pose(x, y, th))
        return self._last
