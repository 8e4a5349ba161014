"""The float oracle: the firmware's controller in double precision, with the fuzzy gains
evaluated directly by the FIS (no tables, no quantization), run in-process on
plant_sim.model.Plant. The fixed-point firmware's deviation from it is a reported figure.

Same structure as firmware_py, step for step: encoder deltas -> odometry (midpoint
heading), the pose fix blended in with the same gains, the reference integrated per tick
from the segments and origin as the frames carry them (the firmware's input, in 1/4096
steps), body-frame error, gains, laws (14) and (19)-(20) with dv_c/dt by backward
difference, computed torque (17) in the P frame, saturation at the drive limit.
It follows the firmware's pose gate (firmware_py.pose: an outlier fix is rejected, a run of
them is POSE_LOST) and its supervision (firmware_py.supervision): the wheel-speed
torque shaping, FAULT OVERSPEED and TRACKING_LOST, and the controlled stop after them; like
the firmware's trace, its trace ends at the faulting tick (the plant runs on).
What it leaves out is only what fixed point adds: Q formats, rounding, tables. The
firmware's bus guards (stale and lagging encoders, frame counters, the origin an ARM waits
for) have nothing to act on here: the oracle's loop has no bus, every encoder reading comes
at its tick."""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from firmware_py.config import FirmwareConfig
from firmware_py.stop import STILL_TICKS as _STILL_TICKS    # the standstill confirmation
from plant_sim.model import Plant, wrap_angle
from specfmt import dbc
from specfmt.reference import Reference

from ..report import trace as trace_mod
from ..run.fw_config import firmware_config
from ..run.session import origin_as_sent, segment_as_sent


wrap = wrap_angle     # (-pi, pi], the plant's: one scalar wrap for the float side
_FW = FirmwareConfig()    # the firmware's defaults, the float side's too


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """The firmware's estimator settings (firmware_py.config.FirmwareConfig defaults):
    on each POSE_FIX, q += gain * (fix - q), unless the fix is farther than gate_m from the
    estimate in x or y (an outlier, rejected; gate_limit of them in a row: POSE_LOST; gate_m
    0 = no gate); measured v, omega are the mean over the last `speed_window` ticks of the
    encoder increments."""
    pose_gain: float = _FW.pose_gain_q16 / 65536
    theta_gain: float = _FW.pose_gain_theta_q16 / 65536
    speed_window: int = _FW.speed_window
    gate_m: float = _FW.pose_gate_mm / 1000
    gate_limit: int = _FW.pose_gate_limit
    # each fix's correction in equal parts over this many ticks; 1 here (at once), while
    # run() and from_firmware_config take the firmware's (FirmwareConfig: 10)
    pose_spread_ticks: int = 1

    @classmethod
    def from_firmware_config(cls, cfg) -> "EstimatorConfig":
        """From a firmware_py FirmwareConfig
        (hil.run.fw_config.firmware_config(scenario, mode))."""
        return cls(pose_gain=cfg.pose_gain_q16 / 65536, theta_gain=cfg.pose_gain_theta_q16 / 65536,
                   speed_window=cfg.speed_window, pose_spread_ticks=cfg.pose_spread_ticks,
                   gate_m=cfg.pose_gate_mm / 1000, gate_limit=cfg.pose_gate_limit)


@dataclasses.dataclass(frozen=True)
class SupervisionConfig:
    """The firmware's supervision settings in SI units (FirmwareConfig defaults; the wheel
    limit is the vehicle's max_wheel_speed_rad_s). window_m 0 = no window."""
    window_m: float = _FW.tracking_window_mm / 1000
    window_s: float = _FW.tracking_time_ms / 1000
    band: float = _FW.speed_band_pct / 100
    margin: float = _FW.overspeed_margin_pct / 100
    stop_full_rad_s: float = _FW.stop_full_torque_mrad_s / 1000
    stop_timeout_s: float = _FW.stop_timeout_ms / 1000
    max_counts_per_tick: int = _FW.max_counts_per_tick

    @classmethod
    def from_firmware_config(cls, cfg) -> SupervisionConfig:
        return cls(window_m=cfg.tracking_window_mm / 1000, window_s=cfg.tracking_time_ms / 1000,
                   band=cfg.speed_band_pct / 100, margin=cfg.overspeed_margin_pct / 100,
                   stop_full_rad_s=cfg.stop_full_torque_mrad_s / 1000,
                   stop_timeout_s=cfg.stop_timeout_ms / 1000,
                   max_counts_per_tick=cfg.max_counts_per_tick)


_FAULT = dbc.choices("FW_STATUS", "FAULT")
FAULT_TRACKING_LOST, FAULT_OVERSPEED, FAULT_ENCODER_JUMP, FAULT_POSE_LOST = (
    _FAULT["TRACKING_LOST"], _FAULT["OVERSPEED"], _FAULT["ENCODER_JUMP"], _FAULT["POSE_LOST"])


class FloatController:
    """The firmware's control node in float. Frames are replaced by calls:
    `pose_fix(x, y, theta)` when a POSE_FIX arrives, `tick(enc_r, enc_l)` for a WHEEL_ENC,
    returning (tau_r, tau_l) in N*m."""

    def __init__(self, vehicle, dt: float, segments, origin, gains_fn,
                 est: EstimatorConfig = EstimatorConfig(),
                 sup: SupervisionConfig = SupervisionConfig()):
        self.r, self.R, self.d = vehicle.wheel_radius_m, vehicle.half_track_m, vehicle.com_offset_m
        self.m, self.I = vehicle.mass_kg, vehicle.inertia_kgm2
        self.limit = vehicle.torque_limit_nm
        self.cpr, self.wrap_mod = vehicle.counts_per_rev, 1 << vehicle.counter_bits
        self.m_per_count = 2 * math.pi * self.r / self.cpr
        self.dt = dt
        self.gains_fn = gains_fn
        self.est = est
        self.ref = Reference(segments, origin)
        self.k = 0
        self.enc = None
        self.pose = None
        self.last_fix = None
        self.pend = None            # (dx, dy, dth, ticks left) of a spread correction
        self.win = collections.deque([(0, 0)] * est.speed_window, maxlen=est.speed_window)
        self.prev_vc = None
        self.row: dict = {}
        self.sup = sup
        self.max_wheel = getattr(vehicle, "max_wheel_speed_rad_s", 0.0)
        self.fault = 0
        self.outliers = 0           # pose fixes rejected in a row
        self.rejected = 0           # pose fixes rejected over the run
        self.stopping = False
        self.stop_result = None
        self._track_t = 0.0
        # one of the firmware's roundings put back into the float loop, to measure what it
        # alone does (bench/oracle_replay.py): of e_x, e_y, e_theta before the gains and the
        # laws, of the torques after the drive limit; None: none (the oracle)
        self.round_error = self.round_torque = None

    def _delta(self, now: int, before: int) -> int:
        half = self.wrap_mod // 2
        return (now - before + half) % self.wrap_mod - half

    def pose_fix(self, x: float, y: float, th: float) -> None:
        """A fix is blended in on arrival (before the odometry of the tick it precedes),
        except before tick 0, where it becomes the start pose, and an outlier (firmware_py's
        pose gate: farther than gate_m from the estimate in x or y), which is rejected;
        gate_limit of them in a row are FAULT POSE_LOST (zero torque from then on)."""
        if self.k == 0:
            self.last_fix = (x, y, th)
            return
        if self.fault:
            return
        px, py, pth = self.pose
        gate = self.est.gate_m
        if gate > 0 and (abs(x - px) > gate or abs(y - py) > gate):
            self.rejected += 1
            self.outliers += 1
            if self.outliers >= self.est.gate_limit:
                self.fault = FAULT_POSE_LOST
            return
        self.outliers = 0
        while self.pend is not None:          # the previous fix's correction first
            self._apply_share()
        gp, gt = self.est.pose_gain, self.est.theta_gain
        px, py, pth = self.pose
        self.pend = (gp * (x - px), gp * (y - py), gt * wrap(th - pth), self.est.pose_spread_ticks)
        if self.est.pose_spread_ticks == 1:
            self._apply_share()

    def _apply_share(self) -> None:
        cx, cy, cth, k = self.pend
        x, y, th = self.pose
        self.pose = (x + cx / k, y + cy / k, wrap(th + cth / k))
        self.pend = None if k == 1 else (cx - cx / k, cy - cy / k, cth - cth / k, k - 1)

    def _wheel_speeds(self):
        """Both wheels' speeds [rad/s] over the speed window, as the firmware measures them."""
        s_sum = sum(a for a, _ in self.win)
        d_sum = sum(b for _, b in self.win)
        f = 2 * math.pi / (self.cpr * self.est.speed_window * self.dt * 2)
        return (s_sum + d_sum) * f, (s_sum - d_sum) * f

    def _shape(self, tau: float, w: float) -> float:
        top = self.max_wheel
        a = abs(w)
        if top <= 0 or a <= top * (1 - self.sup.band):
            return tau
        ceil = max(-self.limit, min(self.limit, self.limit * (top - a) / (top * self.sup.band)))
        return min(tau, ceil) if w >= 0 else max(tau, -ceil)

    def _brake(self, w: float) -> float:
        return max(-self.limit, min(self.limit, -self.limit * w / self.sup.stop_full_rad_s))

    def _stop_tick(self, enc_r: int, enc_l: int):
        dr, dl = self._delta(enc_r, self.enc[0]), self._delta(enc_l, self.enc[1])
        self.enc = (enc_r, enc_l)
        lim = self.sup.max_counts_per_tick
        if abs(dr) > lim or abs(dl) > lim:
            self.stopping, self.stop_result = False, "encoder jump"
            return 0.0, 0.0
        self.win.append((dr + dl, dr - dl))
        self.stop_t += self.dt
        qr, ql = self.still_at
        if abs(self._delta(enc_r, qr)) <= 1 and abs(self._delta(enc_l, ql)) <= 1:
            self.still += 1
        else:
            self.still, self.still_at = 0, (enc_r, enc_l)
        if self.still >= _STILL_TICKS:
            self.stopping, self.stop_result = False, "standstill"
            return 0.0, 0.0
        if self.stop_t > self.sup.stop_timeout_s + 1e-9:
            self.stopping, self.stop_result = False, "timeout"
            return 0.0, 0.0
        wr, wl = self._wheel_speeds()
        return self._brake(wr), self._brake(wl)

    def tick(self, enc_r: int, enc_l: int):
        """(tau_r, tau_l) for this WHEEL_ENC. After a supervision fault: the controlled
        stop's torques, and self.row is left as the faulting tick's."""
        if self.fault:
            return self._stop_tick(enc_r, enc_l) if self.stopping else (0.0, 0.0)
        if self.k == 0:   # tick 0: encoder baseline, pose from the last fix (or the origin)
            self.enc = (enc_r, enc_l)
            self.pose = self.last_fix if self.last_fix is not None else (0.0, 0.0, 0.0)
            dr = dl = 0
        else:
            dr, dl = self._delta(enc_r, self.enc[0]), self._delta(enc_l, self.enc[1])
            self.enc = (enc_r, enc_l)
        self.win.append((dr + dl, dr - dl))
        s_sum = sum(a for a, _ in self.win)
        d_sum = sum(b for _, b in self.win)
        w_n = self.est.speed_window
        v_meas = s_sum * self.m_per_count / (2 * w_n * self.dt)
        w_meas = d_sum * self.m_per_count / (2 * self.R * w_n * self.dt)
        # odometry of P, midpoint heading
        ds = (dr + dl) * self.m_per_count / 2
        dth = (dr - dl) * self.m_per_count / (2 * self.R)
        x, y, th = self.pose
        mid = th + 0.5 * dth
        self.pose = (x + ds * math.cos(mid), y + ds * math.sin(mid), wrap(th + dth))
        if self.pend is not None:
            self._apply_share()

        rs = self.ref.at(self.k * self.dt)
        x, y, th = self.pose
        dxw, dyw = rs.x - x, rs.y - y
        c, s = math.cos(th), math.sin(th)
        ex, ey, eth = c * dxw + s * dyw, -s * dxw + c * dyw, wrap(rs.theta - th)
        if self.round_error is not None:
            ex, ey, eth = map(self.round_error, (ex, ey, eth))
        kx, ky, kth, kd = self.gains_fn(ex, ey, eth)
        vc = rs.v * math.cos(eth) + kx * ex
        wc = rs.omega + ky * rs.v * ey + kth * rs.v * math.sin(eth)
        if self.prev_vc is None:   # no previous v_c: no feed-forward on tick 0
            dvc = dwc = 0.0
        else:
            dvc, dwc = (vc - self.prev_vc[0]) / self.dt, (wc - self.prev_vc[1]) / self.dt
        self.prev_vc = (vc, wc)
        u1 = dvc + kd * (vc - v_meas)
        u2 = dwc + kd * (wc - w_meas)
        # (17): tau = B^-1 (M u + V v), M = diag(m, I), V v = m d w [-w, v]
        f = self.m * u1 - self.m * self.d * w_meas * w_meas
        mz = self.I * u2 + self.m * self.d * w_meas * v_meas
        tau_r = 0.5 * self.r * (f + mz / self.R)
        tau_l = 0.5 * self.r * (f - mz / self.R)
        tau_r = max(-self.limit, min(self.limit, tau_r))
        tau_l = max(-self.limit, min(self.limit, tau_l))
        if self.round_torque is not None:
            tau_r, tau_l = self.round_torque(tau_r), self.round_torque(tau_l)
        fault = 0
        if self.max_wheel > 0:
            wr, wl = self._wheel_speeds()
            if max(abs(wr), abs(wl)) > self.max_wheel * (1 + self.sup.margin):
                fault = FAULT_OVERSPEED
            tau_r, tau_l = self._shape(tau_r, wr), self._shape(tau_l, wl)
        if self.sup.window_m > 0 and math.hypot(ex, ey) > self.sup.window_m:
            self._track_t += self.dt
            if self._track_t > self.sup.window_s + 1e-9:
                fault = fault or FAULT_TRACKING_LOST
        else:
            self._track_t = 0.0
        if fault:
            self.fault, self.stopping = fault, True
            self.stop_t, self.still, self.still_at = 0.0, 0, self.enc
            tau_r, tau_l = self._wheel_speeds()
            tau_r, tau_l = self._brake(tau_r), self._brake(tau_l)
        self.row = dict(tick=self.k, x=x, y=y, th=th, xr=rs.x, yr=rs.y, thr=wrap(rs.theta),
                        ex=ex, ey=ey, eth=eth, kx=kx, ky=ky, kth=kth, kd=kd, vc=vc, wc=wc,
                        v=v_meas, w=w_meas, tau_r=tau_r, tau_l=tau_l,
                        state=2 if fault else 1, fault=fault)
        self.k += 1
        return tau_r, tau_l


def classical_gains(kx, ky, kth, kd):
    g = (float(kx), float(ky), float(kth), float(kd))
    return lambda ex, ey, eth: g


class FuzzyGains:
    """Gains straight from the Mamdani evaluator (lut_gen.mamdani.FIS), one point a call.

    The crisp output of a Mamdani system depends on the error only through the cut level
    of each output set (the rule firings aggregated per set), and the defuzzification of a
    cut vector is the expensive part (~0.5 ms per output here). So the cuts are computed for
    every tick and the defuzzified values memoized per distinct cut vector: exactly the
    numbers FIS.evaluate gives (test_hil_oracle checks it), several times faster on a run
    that spends most ticks where a few sets fire fully."""

    def __init__(self, fis):
        self.fis = fis
        self.cache = [{} for _ in fis.outputs]
        defuzz = getattr(fis, "defuzz", None)
        if defuzz is None:           # older lut_gen: the module-level defuzzifier
            from lut_gen import mamdani
            defuzz = lambda j, cut: mamdani._defuzz(fis._out[j], cut, fis.spec.defuzzifier)  # noqa: E731
        self._defuzz = defuzz
        self.hits = self.misses = 0

    def __call__(self, ex, ey, eth):
        cuts = self.fis.cuts(np.array([abs(ex)]), np.array([abs(ey)]), np.array([eth]))
        out = []
        for j, c in enumerate(cuts):
            key = tuple(np.nan_to_num(c[0], nan=-1.0).tolist())
            v = self.cache[j].get(key)
            if v is None:
                self.misses += 1
                v = float(self._defuzz(j, c)[0])
                self.cache[j][key] = v
            else:
                self.hits += 1
            out.append(v)
        return tuple(out)


def fuzzy_gains(fis):
    return FuzzyGains(fis)


def controller_for(scenario, gains_fn, est: EstimatorConfig | None = None,
                   sup: SupervisionConfig | None = None) -> FloatController:
    """The FloatController of the scenario, configured as the firmware of its runs
    (hil.run.fw_config; est and sup override), tracking the reference as the frames carry it
    (REF_SEG_A/B, REF_ORIGIN): what the firmware receives."""
    if est is None or sup is None:
        cfg = firmware_config(scenario, "fuzzy")
        est = est or EstimatorConfig.from_firmware_config(cfg)
        sup = sup or SupervisionConfig.from_firmware_config(cfg)
    return FloatController(scenario.vehicle, scenario.control_period_s,
                           [segment_as_sent(s) for s in scenario.segments],
                           origin_as_sent(scenario.reference_origin()), gains_fn, est, sup)


def run(scenario, gains_fn, est: EstimatorConfig | None = None,
        n_ticks=None, progress=False, sup: SupervisionConfig | None = None) -> dict[str, np.ndarray]:
    """Closed loop of FloatController and Plant for the scenario; returns the merged trace
    (hil.report.trace.COLUMNS) with the controller's values in SI units (simulate() also
    says which faults the controller entered)."""
    return simulate(scenario, gains_fn, est, n_ticks, progress, sup)[0]


def simulate(scenario, gains_fn, est: EstimatorConfig | None = None, n_ticks=None,
             progress=False, sup: SupervisionConfig | None = None):
    """run()'s closed loop; returns (the merged trace, the fault codes the controller
    entered, in order: the firmware's fault history). Like the firmware's, the controller's
    trace ends at a faulting tick (the plant, and the controlled stop, run on to the end);
    the last row's state and fault say how the run ended. A fault between control ticks
    (POSE_LOST, raised by a POSE_FIX) has no row, as in the firmware: the trace ends at the
    last control tick, and only the fault codes say why (hil.report.analysis.run_end's
    faults_seen, as the runner passes the firmware's)."""
    plant = Plant(None, scenario)
    ctl = controller_for(scenario, gains_fn, est, sup)
    n = scenario.n_ticks if n_ticks is None else n_ticks
    fw_rows, plant_rows = [], []
    ticks = range(n)
    if progress:
        import sys
        from tqdm import tqdm
        ticks = tqdm(ticks, desc=f"{scenario.name} float oracle", unit="tick", file=sys.stderr,
                     mininterval=0.5, leave=False)
    for _ in ticks:
        fix = plant.pose_fix()
        if fix is not None:          # the plant sends POSE_FIX before WHEEL_ENC
            ctl.pose_fix(fix.x, fix.y, fix.theta)
        enc = plant.encoder_counts()
        faulted = ctl.fault != 0
        tau = ctl.tick(enc[0], enc[1])
        if not faulted:
            fw_rows.append(ctl.row)
        plant_rows.append(plant.step(*tau))
    raw = ("tick", "state", "fault")
    fw = {c: np.array([r[c] for r in fw_rows], dtype=float) * (trace_mod.Q16 if c not in raw else 1)
          for c in fw_rows[0]}
    fw["mode"] = np.zeros(len(fw_rows))
    pl = {c: np.array([getattr(r, c) for r in plant_rows], dtype=float) for c in plant_rows[0].COLUMNS}
    faults = [ctl.fault] if ctl.fault else []
    return (trace_mod.merge(fw, pl, scenario.reference(), scenario.control_period_s,
                            faults_seen=faults), faults)


FAULTS_KEY = "faults_seen"    # main()'s npz: the fault codes beside the trace's columns


def deviation(fixed: dict, oracle: dict) -> dict:
    """How far the fixed-point run strays from the float one, tick by tick (common ticks)."""
    n = min(len(fixed["t"]), len(oracle["t"]))
    dp = np.hypot(fixed["x"][:n] - oracle["x"][:n], fixed["y"][:n] - oracle["y"][:n])
    dth = np.abs([wrap(a - b) for a, b in zip(fixed["theta"][:n], oracle["theta"][:n])])
    dtau = np.maximum(np.abs(fixed["tau_r"][:n] - oracle["tau_r"][:n]),
                      np.abs(fixed["tau_l"][:n] - oracle["tau_l"][:n]))
    dk = {k: float(np.max(np.abs(fixed[k][:n] - oracle[k][:n]))) for k in ("kx", "ky", "kth", "kd")}
    return {
        "ticks": int(n),
        "pose_deviation_max_m": float(dp.max()),
        "pose_deviation_rms_m": float(np.sqrt(np.mean(dp * dp))),
        "heading_deviation_max_rad": float(np.max(dth)),
        "torque_deviation_max_nm": float(dtau.max()),
        "torque_deviation_rms_nm": float(np.sqrt(np.mean(dtau * dtau))),
        "gain_deviation_max": dk,
    }


def main(argv=None) -> int:
    """`python -m hil.studies.oracle SCENARIO SPEC OUT.npz`: the fuzzy float oracle's merged trace
    to an npz file (hil compare runs it as a worker process next to the CAN runs)."""
    import sys
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 3:
        print("usage: python -m hil.studies.oracle SCENARIO SPEC OUT.npz", file=sys.stderr)
        return 2
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec
    from specfmt.scenario import load_scenario
    sc = load_scenario(argv[0])
    tr, faults = simulate(sc, fuzzy_gains(FIS.from_spec(load_spec(argv[1]))))
    np.savez(argv[2], **tr, **{FAULTS_KEY: np.array(faults, dtype=np.int64)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
