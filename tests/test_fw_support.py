"""Shared helpers of the firmware_py tests (no tests here): a stand-in table artifact with the
paper's calibration, a frame sender with rolling counters, and a small float plant.

The fake artifact exposes the same attributes as firmware_py.lut.Artifact, so the control
tick can be tested before and independently of a built .flut; tests/test_fw_table.py runs
the same tick against the real artifact.
"""
from __future__ import annotations

import math

from firmware_py import controller as ctl
from firmware_py import wire

DT_US = 1000

PAPER = {
    "wheel_radius_m": 0.1, "half_track_m": 0.4, "com_offset_m": 0.5,
    "mass_kg": 30.0, "inertia_kgm2": 15.0, "torque_limit_nm": 15.0,
    "counts_per_rev": 65536, "counter_bits": 24, "control_period_us": DT_US,
    "kc_x": 20.0, "kc_y": 20.0, "kc_th": 5.0, "kd": 30.0,
}


def q(x: float, bits: int) -> int:
    return int(round(x * (1 << bits)))


class FakeArtifact:
    """The artifact interface; gains() is classical unless gain_fn(ex, ey, eth) is given."""

    def __init__(self, gain_fn=None, **overrides):
        values = dict(PAPER, **overrides)
        self.calibration_frac_bits = dict(ctl.CALIBRATION_Q)
        self.calibration = {k: q(v, self.calibration_frac_bits[k]) for k, v in values.items()}
        self.gain_fn = gain_fn
        self.calls = []

    def gains(self, ex, ey, eth):
        self.calls.append((ex, ey, eth))
        if self.gain_fn is not None:
            return self.gain_fn(ex, ey, eth)
        c = self.calibration
        return (c["kc_x"], c["kc_y"], c["kc_th"], c["kd"])


class Sender:
    """Builds frames the way a correct peer does: counter +1 per frame of each id."""

    def __init__(self):
        self.cnt = {}

    def frame(self, arb_id, **values):
        c = self.cnt.get(arb_id, 0)
        self.cnt[arb_id] = (c + 1) & 0xF
        return wire.pack(arb_id, c, **values)


def segment_frames(s: Sender, seq, dur_ms, v_r, w_r, a_r=0.0, alpha_r=0.0):
    return [(wire.REF_SEG_A, s.frame(wire.REF_SEG_A, SEQ=seq, DUR=dur_ms, V_R=q(v_r, 12),
                                     W_R=q(w_r, 12))),
            (wire.REF_SEG_B, s.frame(wire.REF_SEG_B, SEQ=seq, A_R=q(a_r, 12),
                                     ALPHA_R=q(alpha_r, 12)))]


def feed(fw, frames, now_us=0):
    out = []
    for arb_id, data in frames:
        out.extend(fw.on_frame(arb_id, data, now_us))
    return out


def arm(fw, s: Sender, segments=((10000, 0.5, 0.0),), mode=ctl.MODE_CLASSICAL,
        origin=(0.0, 0.0, 0.0), now_us=0):
    """Queue the segments (dur_ms, v_r, w_r[, a_r, alpha_r]), set the origin, then ARM."""
    frames = [(wire.REF_ORIGIN, s.frame(wire.REF_ORIGIN, X=q(origin[0], 12), Y=q(origin[1], 12),
                                        TH=round(origin[2] * 4096 / (2 * math.pi))))]
    for seq, seg in enumerate(segments):
        frames += segment_frames(s, seq & 0xF, *seg)
    frames.append((wire.FW_CMD, s.frame(wire.FW_CMD, CMD=ctl.CMD_ARM, MODE=mode)))
    return feed(fw, frames, now_us)


def decode_torque(data: bytes) -> tuple[int, float, float]:
    _, sig = wire.unpack(wire.TORQUE_CMD, data)
    return sig["ECHO"], sig["TAU_R"] / 1000, sig["TAU_L"] / 1000


class FloatPlant:
    """Model (8)-(10) in the P frame, explicit Euler substeps; encoders as the real plant."""

    def __init__(self, x=0.0, y=0.0, th=0.0, substeps=10, p=PAPER):
        self.p = p
        self.s = [x, y, th, 0.0, 0.0, 0.0, 0.0]   # x y th v w phi_r phi_l
        self.n = substeps
        self.tick = 0

    def counts(self):
        p = self.p
        m = (1 << p["counter_bits"]) - 1
        return tuple(int(math.floor(phi / (2 * math.pi) * p["counts_per_rev"])) & m
                     for phi in self.s[5:])

    def step(self, tau_r, tau_l, dt=DT_US / 1e6, push_x=0.0):
        p = self.p
        r, big_r, d, m, inertia = (p["wheel_radius_m"], p["half_track_m"], p["com_offset_m"],
                                   p["mass_kg"], p["inertia_kgm2"])
        h = dt / self.n
        x, y, th, v, w, pr, pl = self.s
        for _ in range(self.n):
            dv = ((tau_r + tau_l) / r + m * d * w * w) / m
            dw = (big_r * (tau_r - tau_l) / r - m * d * w * v) / inertia
            x += h * v * math.cos(th)
            y += h * v * math.sin(th)
            th += h * w
            pr += h * (v + big_r * w) / r
            pl += h * (v - big_r * w) / r
            v += h * dv
            w += h * dw
        self.s = [x + push_x, y, th, v, w, pr, pl]
        self.tick += 1


def run_closed_loop(fw, plant, s: Sender, ticks, pose_every=10, push=None):
    """Lockstep as in docs/contracts.md; returns the trace rows."""
    rows = []
    for k in range(ticks):
        now = k * DT_US
        if pose_every and k % pose_every == 0:
            x, y, th = plant.s[:3]
            th_raw = round(math.remainder(th, 2 * math.pi) * 4096 / (2 * math.pi))
            th_raw = max(-2048, min(2047, th_raw))
            fw.on_frame(wire.POSE_FIX, s.frame(wire.POSE_FIX, X=q(x, 12), Y=q(y, 12),
                                               TH=th_raw), now)
        er, el = plant.counts()
        out = fw.on_frame(wire.WHEEL_ENC, s.frame(wire.WHEEL_ENC, ENC_R=er, ENC_L=el), now)
        torques = [decode_torque(d) for i, d in out if i == wire.TORQUE_CMD]
        assert len(torques) == 1
        _, tr, tl = torques[0]
        if fw.trace_row() is not None:
            rows.append(fw.trace_row())
        plant.step(tr, tl, push_x=push(k) if push else 0.0)
    return rows
