"""Encoders and the pose fix."""
import math

import pytest

from plant_sim.model import Plant
from specfmt.scenario import load_scenario
from plant_sim.sensors import TH_LSB, XY_LSB, encoder_count, quantize_pose

BASE = """
[run]
duration_s = 5.0
[reference]
[[reference.segment]]
duration_s = 5.0
v_r = 0.5
"""


def plant(tmp_path, extra="", start=""):
    p = tmp_path / "s.toml"
    p.write_text(BASE + start + extra)
    return Plant(None, load_scenario(p))


def test_encoder_quantization_and_wrap():
    cpr, bits = 65536, 24
    one = 2 * math.pi / cpr
    assert encoder_count(0.0, cpr, bits) == 0
    assert encoder_count(0.999 * one, cpr, bits) == 0
    assert encoder_count(1.001 * one, cpr, bits) == 1
    assert encoder_count(-0.5 * one, cpr, bits) == (1 << 24) - 1      # wraps below zero
    assert encoder_count(256 * 2 * math.pi + 3.5 * one, cpr, bits) == 3   # 256 revs = 2^24
    assert encoder_count(-256 * 2 * math.pi + 3.5 * one, cpr, bits) == 3
    assert encoder_count(1.5 * one, 1000, 16) == 0


def test_plant_encoders_wrap_when_driving_backwards(tmp_path):
    p = plant(tmp_path, start="[start]\nv = -0.5\n")
    for _ in range(100):
        p.step(0.0, 0.0)
    right, left = p.encoder_counts()
    travelled = -0.5 * 0.1                        # 100 ms at -0.5 m/s
    expect = math.floor(travelled / 0.1 / (2 * math.pi) * 65536) % (1 << 24)
    assert right == left == expect and right > (1 << 23)


def test_pose_fix_rate_quantization_and_no_noise(tmp_path):
    p = plant(tmp_path, start="[start]\nx = 1.23456\ny = -2.5\ntheta = 3.1\n")
    fixes = []
    for k in range(30):
        fixes.append(p.pose_fix())
        p.step(1.0, 2.0)
    due = [k for k, f in enumerate(fixes) if f is not None]
    assert due == [0, 10, 20]                     # 100 Hz at 1 kHz
    f = fixes[0]
    assert f.x_raw == round(1.23456 * 4096) and f.y_raw == -10240
    assert f.th_raw == round(3.1 / TH_LSB)
    assert abs(f.x - 1.23456) <= XY_LSB / 2


def test_theta_wraps_onto_the_12_bit_range():
    assert quantize_pose(0, 0, math.pi)[2] == -2048
    assert quantize_pose(0, 0, -math.pi)[2] == -2048
    assert quantize_pose(0, 0, 2 * math.pi + 0.01)[2] == round(0.01 / TH_LSB)
    assert quantize_pose(200.0, -300.0, 0)[:2] == ((1 << 19) - 1, -(1 << 19))


def test_pose_fix_latency(tmp_path):
    p = plant(tmp_path, "[sensors.pose]\nrate_hz = 1000\nlatency_ms = 5\n", "[start]\nv = 1.0\n")
    xs = []
    fixes = []
    for k in range(20):
        xs.append(p.pose()[0])
        fixes.append(p.pose_fix())
        p.step(0.0, 0.0)
    for k in range(20):
        seen = xs[max(0, k - 5)]
        assert fixes[k].x_raw == round(seen / XY_LSB), k


def test_pose_noise_is_seeded(tmp_path):
    extra = "[sensors.pose]\nnoise_xy_m = 0.01\nnoise_theta_rad = 0.01\nseed = {}\n"

    def fixes(seed):
        p = plant(tmp_path, extra.format(seed))
        out = []
        for _ in range(500):
            f = p.pose_fix()
            if f:
                out.append((f.x_raw, f.y_raw, f.th_raw))
            p.step(0.0, 0.0)
        return out

    a, b, c = fixes(7), fixes(7), fixes(8)
    assert a == b and a != c
    xs = [x * XY_LSB for x, _, _ in a]
    sd = (sum(x * x for x in xs) / len(xs)) ** 0.5
    assert 0.005 < sd < 0.015                       # sigma 1 cm, 50 samples
    assert p_same_tick_same_draw(tmp_path, extra.format(3))


def p_same_tick_same_draw(tmp_path, extra):
    p = plant(tmp_path, extra)
    return p.pose_fix() == p.pose_fix()


def test_pose_fix_only_for_the_current_tick(tmp_path):
    p = plant(tmp_path)
    with pytest.raises(ValueError):
        p.pose_fix(5)
