"""The robot of the paper in the P frame, eqs. (8)-(10), and the in-process `Plant`.

Dynamics (state x, y, theta, v, omega and the wheel angles phi_r, phi_l):

    x'  = v cos(theta) + s(t)          s: the slip noise, a world-X velocity (0 if none)
    y'  = v sin(theta)
    th' = omega
    M v' + V(v) v + F(v) + tau_d = B tau,  M = diag(m, I), V = [[0, -d w m], [d w m, 0]],
                                           B = (1/r) [[1, 1], [R, -R]], tau = [tau_r, tau_l]
      =>  v' = (tau_r + tau_l)/(r m) + d w^2 - (F_v + tau_dv)/m
          w' = (R (tau_r - tau_l)/r - m d w v - F_w - tau_dw)/I
    phi_r' = (v + R w)/r,  phi_l' = (v - R w)/r          (slip does not turn the wheels)

integrated by classic RK4 with `substeps` equal steps per control period, the wheel
torques held over the period. Displacement noise is not integrated: it is an offset
added to the world X of the reported pose (the wheels do not see it either).

In-process API (the harness's float oracle and sweeps use it directly):

    plant = Plant(vehicle, scenario)   # vehicle: the robot's true parameters;
                                       # None -> scenario.plant_vehicle() (with mismatch)
    plant.tick, plant.t                # ticks done, simulated time (s)
    plant.pose()                       # (x, y, theta) of P including displacement noise
    plant.velocity()                   # (v, omega)
    plant.encoder_counts()             # (enc_r, enc_l), wrapped hardware counts
    plant.pose_fix()                   # PoseFix due at this tick, or None
    rec = plant.step(tau_r, tau_l)     # one control period; step(None) = no command
    rec: TickRecord                    # the trace row of the tick just done
    plant.finished                     # tick >= scenario.n_ticks
    plant.fault_counts()               # {encoder_jumps, pose_outliers, torque_limited_ticks}

The plant-side faults of scenario.faults act here and in the sensors/drive: an encoder
jump offsets the counter from its tick on (phi is untouched), a torque-limit drop derates
the drive from its tick on, pose outliers are drawn in the pose sensor.

A control loop is: read encoder_counts() and pose_fix() at tick k, compute torques,
step(). The sensor values at tick k are those of time k*dt, before the step.
"""
from __future__ import annotations

import math
import typing

from .drive import Drive
from specfmt.scenario import Scenario
from .sensors import PoseSensorModel, encoder_count
from specfmt.vehicle import Vehicle


class TickRecord(typing.NamedTuple):
    """One row of the plant trace (docs/contracts.md): the state at t = tick*dt and the
    torques applied over [t, t + dt). (A named tuple: one is made every tick, and a frozen
    dataclass took ~5 us of the plant's lockstep tick to build.)"""
    tick: int
    t: float
    x: float
    y: float
    theta: float        # wrapped to (-pi, pi]
    v: float
    omega: float
    tau_r_cmd: float
    tau_l_cmd: float
    tau_r: float
    tau_l: float
    slip_vx: float
    disp_x: float
    missed: int

    COLUMNS = ("tick", "t", "x", "y", "theta", "v", "omega", "tau_r_cmd", "tau_l_cmd",
               "tau_r", "tau_l", "slip_vx", "disp_x", "missed")


def wrap_angle(a: float) -> float:
    """(-pi, pi]"""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


class Dynamics:
    """The right-hand side of the model for one robot and one scenario's disturbances."""

    def __init__(self, vehicle: Vehicle, scenario: Scenario):
        p = vehicle
        self.r, self.R, self.d = p.wheel_radius_m, p.half_track_m, p.com_offset_m
        self.m, self.J = p.mass_kg, p.inertia_kgm2   # J: the paper's I (inertia about P)
        self.slip = scenario.noise if scenario.noise and scenario.noise.kind == "slip" else None
        self.torque = scenario.torque if scenario.torque.active else None
        fr = scenario.friction
        self.friction = fr if any((fr.viscous_v, fr.viscous_omega, fr.coulomb_v,
                                   fr.coulomb_omega)) else None

    def slip_vx(self, t: float) -> float:
        return self.slip.value(t) if self.slip else 0.0

    def deriv(self, t, s, tau_r, tau_l):
        """s = (x, y, th, v, w, phi_r, phi_l) -> ds/dt."""
        _, _, th, v, w, _, _ = s
        r, R, d, m, J = self.r, self.R, self.d, self.m, self.J
        fv = fw = 0.0
        if self.friction:
            fv, fw = self.friction.value(v, w)
        if self.torque:
            dv, dw = self.torque.value(t)
            fv += dv
            fw += dw
        return (v * math.cos(th) + self.slip_vx(t),
                v * math.sin(th),
                w,
                (tau_r + tau_l) / (r * m) + d * w * w - fv / m,
                (R * (tau_r - tau_l) / r - m * d * w * v - fw) / J,
                (v + R * w) / r,
                (v - R * w) / r)

    def rk4(self, t, s, h, n, tau_r, tau_l):
        """n RK4 steps of size h from (t, s) with constant torques."""
        if self.torque or self.friction:
            return self._rk4_general(t, s, h, n, tau_r, tau_l)
        return self._rk4_plain(t, s, h, n, tau_r, tau_l)

    def _rk4_general(self, t, s, h, n, tau_r, tau_l):
        f = self.deriv
        for _ in range(n):
            k1 = f(t, s, tau_r, tau_l)
            k2 = f(t + h / 2, tuple(a + h / 2 * b for a, b in zip(s, k1)), tau_r, tau_l)
            k3 = f(t + h / 2, tuple(a + h / 2 * b for a, b in zip(s, k2)), tau_r, tau_l)
            k4 = f(t + h, tuple(a + h * b for a, b in zip(s, k3)), tau_r, tau_l)
            s = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
            t += h
        return s

    def _rk4_plain(self, t, s, h, n, tau_r, tau_l):
        """The same RK4 written out for the model without tau_d and friction (the 1 kHz
        hot path; a test checks it against _rk4_general to round-off). The slip enters
        x' additively, so its RK4 contribution is h/6 (s(t) + 4 s(t + h/2) + s(t + h))."""
        r, R, d, m, J = self.r, self.R, self.d, self.m, self.J
        cos, sin = math.cos, math.sin
        acc = (tau_r + tau_l) / (r * m)            # constant over the period
        rot = R * (tau_r - tau_l) / (r * J)
        mdJ = m * d / J
        h2, h6 = h / 2, h / 6
        slip = self.slip.value if self.slip else None
        x, y, th, v, w, pr, pl = s
        # float constants (2.0, not 2) keep CPython on its float-float fast path; same bits.
        # The slip at the end of a step is the one at the start of the next (the same t + h)
        s_a = slip(t) if slip else 0.0
        for _ in range(n):
            # stage derivatives of (x, y, th, v, w); wheel angles are linear in v, w
            dx1, dy1, dv1, dw1 = v * cos(th), v * sin(th), acc + d * w * w, rot - mdJ * w * v
            th2, v2, w2 = th + h2 * w, v + h2 * dv1, w + h2 * dw1
            dx2, dy2, dv2, dw2 = v2 * cos(th2), v2 * sin(th2), acc + d * w2 * w2, rot - mdJ * w2 * v2
            th3, v3, w3 = th + h2 * w2, v + h2 * dv2, w + h2 * dw2
            dx3, dy3, dv3, dw3 = v3 * cos(th3), v3 * sin(th3), acc + d * w3 * w3, rot - mdJ * w3 * v3
            th4, v4, w4 = th + h * w3, v + h * dv3, w + h * dw3
            dx4, dy4, dv4, dw4 = v4 * cos(th4), v4 * sin(th4), acc + d * w4 * w4, rot - mdJ * w4 * v4
            vs = v + 2.0 * v2 + 2.0 * v3 + v4
            ws = w + 2.0 * w2 + 2.0 * w3 + w4
            x += h6 * (dx1 + 2.0 * dx2 + 2.0 * dx3 + dx4)
            if slip:
                t_end = t + h
                s_b = slip(t_end)
                x += h6 * (s_a + 4.0 * slip(t + h2) + s_b)
                t, s_a = t_end, s_b
            y += h6 * (dy1 + 2.0 * dy2 + 2.0 * dy3 + dy4)
            th += h6 * ws
            pr += h6 * (vs + R * ws) / r
            pl += h6 * (vs - R * ws) / r
            v += h6 * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4)
            w += h6 * (dw1 + 2.0 * dw2 + 2.0 * dw3 + dw4)
        return (x, y, th, v, w, pr, pl)


class Plant:
    def __init__(self, vehicle: Vehicle | None, scenario: Scenario):
        self.scenario = scenario
        self.vehicle = vehicle if vehicle is not None else scenario.plant_vehicle()
        self.dt = scenario.control_period_s
        self.substeps = scenario.run.substeps
        self.dyn = Dynamics(self.vehicle, scenario)
        self.drive = Drive(self.vehicle, self.dt)
        self.disp = scenario.noise if scenario.noise and scenario.noise.kind == "displacement" else None
        st = scenario.start
        self.state = (st.x, st.y, st.theta, st.v, st.omega, 0.0, 0.0)
        self.tick = 0
        self.missed = 0
        faults = scenario.faults
        rate = scenario.run.control_rate_hz
        self.pose_sensor = PoseSensorModel(scenario.pose_sensor, rate, self.pose(),
                                           outlier=faults.pose_outlier)
        self.pose_sensor.record(self.pose())
        # (tick, right offset, left offset) per encoder jump, applied from that tick on
        self.encoder_jumps = tuple(
            (int(round(j.at_s * rate)), j.counts if j.wheel in ("right", "both") else 0,
             j.counts if j.wheel in ("left", "both") else 0) for j in faults.encoder_jumps)
        drop = faults.torque_limit_drop
        self.drop = None if drop is None else (int(round(drop.at_s * rate)), drop.limit_nm)

    @property
    def t(self) -> float:
        return self.tick * self.dt

    @property
    def finished(self) -> bool:
        return self.tick >= self.scenario.n_ticks

    def disp_x(self, t: float) -> float:
        return self.disp.value(t) if self.disp else 0.0

    def pose(self) -> tuple[float, float, float]:
        x, y, th = self.state[:3]
        return (x + self.disp_x(self.t), y, th)

    def velocity(self) -> tuple[float, float]:
        return self.state[3], self.state[4]

    def wheel_angles(self) -> tuple[float, float]:
        return self.state[5], self.state[6]

    def encoder_counts(self) -> tuple[int, int]:
        v = self.vehicle
        enc_r = encoder_count(self.state[5], v.counts_per_rev, v.counter_bits)
        enc_l = encoder_count(self.state[6], v.counts_per_rev, v.counter_bits)
        if self.encoder_jumps:
            mod = 1 << v.counter_bits
            enc_r = (enc_r + sum(r for k, r, _ in self.encoder_jumps if self.tick >= k)) % mod
            enc_l = (enc_l + sum(l for k, _, l in self.encoder_jumps if self.tick >= k)) % mod
        return enc_r, enc_l

    def fault_counts(self) -> dict:
        """How often each plant-side fault has acted so far (a jump counts from its tick)."""
        return {"encoder_jumps": sum(1 for k, _, _ in self.encoder_jumps if self.tick >= k),
                "pose_outliers": self.pose_sensor.outliers,
                "torque_limited_ticks": self.drive.limited_ticks}

    def pose_fix(self, tick: int | None = None):
        """The PoseFix due at this tick (None if none is due). Only the current tick."""
        if tick is not None and tick != self.tick:
            raise ValueError(f"pose_fix: the plant is at tick {self.tick}, not {tick}")
        return self.pose_sensor.measure(self.tick)

    def step(self, tau_r_cmd: float | None, tau_l_cmd: float | None = None, *,
             missed: bool | None = None) -> TickRecord:
        """Advance one control period. (None, None): no valid command arrived this tick.

        `missed` (default: no command) is what the trace records; the real-time node
        sets it for a deadline miss even when an older command drives the period."""
        got = tau_r_cmd is not None
        if got and tau_l_cmd is None:
            raise TypeError("step: give both wheel torques, or None for no command")
        if self.drop is not None and self.tick >= self.drop[0] and not self.drive.derated:
            self.drive.derate(self.drop[1])
        tau_r, tau_l = self.drive.update((tau_r_cmd, tau_l_cmd) if got else None)
        missed = (not got) if missed is None else bool(missed)
        self.missed += missed
        t0 = self.t
        x, y, th = self.pose()
        rec = TickRecord(self.tick, t0, x, y, wrap_angle(th), self.state[3], self.state[4],
                         tau_r_cmd if got else math.nan, tau_l_cmd if got else math.nan,
                         tau_r, tau_l, self.dyn.slip_vx(t0), self.disp_x(t0), int(missed))
        self.state = self.dyn.rk4(t0, self.state, self.dt / self.substeps, self.substeps,
                                  tau_r, tau_l)
        self.tick += 1
        self.pose_sensor.record(self.pose())
        return rec
