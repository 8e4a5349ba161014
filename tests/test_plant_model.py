"""The plant model (8)-(10): tests that a wrong sign, factor or integrator would fail."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_sim.model import Dynamics, Plant, wrap_angle
from specfmt.scenario import load_scenario

BASE = """
[run]
duration_s = 5.0
substeps = {substeps}
[reference]
[[reference.segment]]
duration_s = 5.0
v_r = 0.5
"""


def scenario(tmp_path, extra="", substeps=4, name="s.toml"):
    p = tmp_path / name
    p.write_text(BASE.format(substeps=substeps) + extra)
    return load_scenario(p)


def test_rk4_is_fourth_order(tmp_path):
    sc = scenario(tmp_path, "[disturbance.torque]\nmoment_amplitude_nm = 0.5\nperiod_s = 0.7\n")
    dyn = Dynamics(sc.plant_vehicle(), sc)
    s0 = (0.0, 0.0, 0.3, 0.5, 0.8, 0.0, 0.0)
    T = 1.0

    def run(n):
        return np.array(dyn.rk4(0.0, s0, T / n, n, 2.0, -1.0))

    exact = run(2048)
    errs = [np.max(np.abs(run(n) - exact)) for n in (10, 20, 40)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    for r in ratios:
        assert 13 < r < 19, (errs, ratios)


def test_equal_torques_from_rest_accelerate_straight(tmp_path):
    sc = scenario(tmp_path, "[mismatch]\nmass_kg = 1.2\n")
    plant = Plant(None, sc)
    tau = 1.5
    for _ in range(500):
        plant.step(tau, tau)
    v, w = plant.velocity()
    r, m = 0.1, 30.0 * 1.2               # the plant's mass, not the calibration's
    a = 2 * tau / (r * m)
    assert v == pytest.approx(a * 0.5, rel=1e-12)
    assert w == 0.0
    x, y, th = plant.pose()
    assert x == pytest.approx(0.5 * a * 0.5 ** 2, rel=1e-12) and y == 0.0 and th == 0.0


def test_kinetic_energy_is_conserved_without_torque(tmp_path):
    # d/dt (m v^2/2 + I w^2/2) = m v d w^2 - m d w^2 v = 0: the Coriolis terms of V(v)
    # exchange energy between v and w; a wrong sign in either makes it grow or decay.
    sc = scenario(tmp_path, "[start]\nv = 0.5\nomega = 1.0\n")
    plant = Plant(None, sc)

    def energy():
        v, w = plant.velocity()
        return 0.5 * 30 * v * v + 0.5 * 15 * w * w

    e0 = energy()
    for _ in range(2000):
        plant.step(0.0, 0.0)
    assert plant.velocity()[0] != pytest.approx(0.5, abs=1e-3)   # energy did move
    assert energy() == pytest.approx(e0, rel=1e-10)


def test_pure_rotation_torques_give_the_predicted_rate(tmp_path):
    sc = scenario(tmp_path)
    plant = Plant(None, sc)
    tau, r, R, m, J, d = 1.0, 0.1, 0.4, 30.0, 15.0, 0.5   # J: the paper's I
    plant.step(tau, -tau)
    rate = 2 * R * tau / (r * J)          # rad/s^2 from B: R (tau_r - tau_l) / r / I
    assert plant.velocity()[1] == pytest.approx(rate * 1e-3, rel=1e-9)
    for _ in range(999):
        plant.step(tau, -tau)

    def f(t, s):                           # the same model written out independently
        v, w = s
        return [d * w * w, (2 * R * tau / r - m * d * w * v) / J]

    sol = solve_ivp(f, (0, 1.0), [0.0, 0.0], rtol=1e-12, atol=1e-14)
    v_ref, w_ref = sol.y[:, -1]
    v, w = plant.velocity()
    assert v == pytest.approx(v_ref, rel=1e-8) and w == pytest.approx(w_ref, rel=1e-8)
    assert v > 0        # d w^2 pushes P forward: a centre of mass ahead of the axle


def test_nonholonomic_constraint_holds_without_slip(tmp_path):
    sc = scenario(tmp_path)
    plant = Plant(None, sc)
    for k in range(800):
        plant.step(3.0 * math.sin(k / 90), 2.0 * math.cos(k / 70))
        dx, dy = plant.dyn.deriv(plant.t, plant.state, 0.0, 0.0)[:2]
        th = plant.state[2]
        assert abs(dy * math.cos(th) - dx * math.sin(th)) < 1e-15


def test_slip_violates_the_constraint_by_exactly_the_injected_slip(tmp_path):
    noise = "[disturbance.noise]\nkind = 'slip'\namplitude = 0.05\nperiod_s = 2.0\n"
    clean = Plant(None, scenario(tmp_path))
    slip = Plant(None, scenario(tmp_path, noise, name="slip.toml"))
    torques = [(3.0 * math.sin(k / 90), 2.0 * math.cos(k / 70)) for k in range(3000)]
    for k, (tr, tl) in enumerate(torques):
        clean.step(tr, tl)
        slip.step(tr, tl)
        dx, dy = slip.dyn.deriv(slip.t, slip.state, 0.0, 0.0)[:2]
        th = slip.state[2]
        assert dy * math.cos(th) - dx * math.sin(th) == pytest.approx(
            -slip.dyn.slip_vx(slip.t) * math.sin(th), abs=1e-15)
    # heading, speeds and wheel angles do not see the slip; x is off by its integral
    assert slip.state[1:] == pytest.approx(clean.state[1:], rel=1e-13, abs=1e-15)
    # the integral of the triangle (trapezoid rule on a fine grid is exact up to the kinks)
    ts = np.linspace(0, 3.0, 300001)
    vals = np.array([slip.dyn.slip_vx(t) for t in ts])
    integral = float(np.sum((vals[1:] + vals[:-1]) * 0.5 * np.diff(ts)))
    assert slip.state[0] - clean.state[0] == pytest.approx(integral, abs=1e-9)
    assert integral == pytest.approx(0.05 * 2.0 / 4, abs=1e-9)   # 1.5 periods: +, -, +
    assert slip.encoder_counts() == clean.encoder_counts()


def test_displacement_noise_moves_the_pose_not_the_wheels(tmp_path):
    noise = "[disturbance.noise]\nkind = 'displacement'\namplitude = 0.03\nperiod_s = 4.0\n"
    clean = Plant(None, scenario(tmp_path))
    disp = Plant(None, scenario(tmp_path, noise, name="d.toml"))
    for _ in range(1000):                 # 1 s = a quarter period: peak displacement
        clean.step(1.0, 0.8)
        disp.step(1.0, 0.8)
    assert disp.pose()[0] - clean.pose()[0] == pytest.approx(0.03, abs=1e-12)
    assert disp.pose()[1:] == clean.pose()[1:]
    assert disp.encoder_counts() == clean.encoder_counts()


def test_friction_and_torque_disturbance_oppose_motion(tmp_path):
    sc = scenario(tmp_path, "[start]\nv = 1.0\n[disturbance.friction]\nviscous_v = 3.0\n"
                            "[disturbance.torque]\nforce_n = 6.0\n")
    plant = Plant(None, sc)
    plant.step(0.0, 0.0)
    # m v' = -c v - f at v ~ 1: v' = -(3 + 6)/30 over 1 ms
    assert plant.velocity()[0] == pytest.approx(1.0 - 9.0 / 30 * 1e-3, rel=1e-6)


def test_wheel_angles_follow_the_wheel_speeds(tmp_path):
    straight = Plant(None, scenario(tmp_path))
    turning = Plant(None, scenario(tmp_path))
    for k in range(1000):
        straight.step(2.0, 2.0)
        turning.step(2.0, 1.0)
    # straight: each wheel rolls the distance P travelled
    assert straight.wheel_angles() == pytest.approx((straight.pose()[0] / 0.1,) * 2, rel=1e-12)
    # turning: phi_r - phi_l = (2 R / r) * theta
    phi_r, phi_l = turning.wheel_angles()
    assert (phi_r - phi_l) * 0.1 / (2 * 0.4) == pytest.approx(turning.state[2], rel=1e-12)
    assert phi_r > phi_l > 0


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(0.25) == 0.25


def test_fast_rk4_matches_the_general_one(tmp_path):
    sc = scenario(tmp_path)
    sl = scenario(tmp_path, "[disturbance.noise]\nkind = 'slip'\namplitude = 0.1\nperiod_s = 0.4\n",
                  name="slip.toml")
    slipping = Dynamics(sl.plant_vehicle(), sl)
    s0 = (0.1, -0.2, 0.3, 0.5, 0.8, 1.0, 2.0)
    xs = []
    for dyn in (Dynamics(sc.plant_vehicle(), sc), slipping):
        fast = dyn._rk4_plain(0.3, s0, 1e-3, 50, 2.0, -1.0)
        general = dyn._rk4_general(0.3, s0, 1e-3, 50, 2.0, -1.0)
        assert fast == pytest.approx(general, rel=1e-13, abs=1e-15)
        xs.append(fast[0])
    assert abs(xs[1] - xs[0]) > 1e-3          # the slip case did slip


def test_coulomb_friction_and_moment_disturbance(tmp_path):
    sc = scenario(tmp_path, "[start]\nv = -1.0\nomega = 0.5\n[disturbance.friction]\ncoulomb_v = 3.0\n"
                            "[disturbance.torque]\nmoment_nm = 1.5\n")
    plant = Plant(None, sc)
    plant.step(0.0, 0.0)
    v, w = plant.velocity()
    # v' = d w^2 + coulomb/m (opposes v < 0); w' = (-m d w v - moment)/I
    assert v == pytest.approx(-1.0 + (0.5 * 0.25 + 3.0 / 30) * 1e-3, rel=1e-5)
    assert w == pytest.approx(0.5 + (-30 * 0.5 * 0.5 * -1.0 - 1.5) / 15 * 1e-3, rel=1e-5)


def test_wheel_radius_mismatch_reaches_the_encoders(tmp_path):
    sc = scenario(tmp_path, "[mismatch]\nwheel_radius_m = 1.1\n")
    plant = Plant(None, sc)
    for _ in range(300):
        plant.step(1.0, 1.0)
    r = 0.1 * 1.1
    assert plant.wheel_angles()[0] == pytest.approx(plant.pose()[0] / r, rel=1e-12)
    assert plant.velocity()[0] == pytest.approx(2 * 1.0 / (r * 30) * 0.3, rel=1e-12)
