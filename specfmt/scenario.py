"""Scenario files (scenarios/*.toml): what one run is. Format: docs/scenarios.md.

    sc = load_scenario("scenarios/paper_mixed.toml")      # SpecError names file + field
    sc.segments               # tuple[Segment, ...], the reference the harness queues
    sc.reference_origin()     # world pose (x, y, theta) of the reference at t = 0
    sc.reference()            # Reference: .at(t) -> RefState (exact, see reference.py)
    sc.vehicle                # the controller's calibration (vehicle file + [drive] overrides)
    sc.plant_vehicle()        # the simulated robot: calibration x [mismatch] factors
    sc.n_ticks, sc.control_period_s
    sc.faults                 # PlantFaults: encoder jumps, pose outliers, torque-limit drop
    sc.bus_faults             # dict: the [faults] fields the bus layer acts on (not the plant)
    sc.bus_fault_spec         # the same, checked and parsed (specfmt.bus_faults.BusFaultSpec)
    sc.kill_fw_at_s           # float | None: for the runner
    sc.kill_plant_at_s        # float | None: for the runner

Everything is a frozen dataclass; the file is read once and nothing refers back to it.
"""
from __future__ import annotations

import dataclasses
import math
import types
from pathlib import Path

from . import reference as ref
from .bus_faults import BUS_FAULTS, BusFaultError, BusFaultSpec
from .bus_faults import parse as parse_bus_faults
from .reference import Reference, Segment
from .specfile import SpecError, number, read_toml, reject_unknown, table
from .vehicle import DEFAULT_VEHICLE, Vehicle, load_vehicle

# Wire limits (protocol/robot.dbc, REF_SEG_A/B): DUR is 16 bits of ms, the rates and
# accelerations are Q12 in [-8, 8).
_MAX_SEG_MS = 65535
_WIRE_LIMIT = 8.0


@dataclasses.dataclass(frozen=True)
class Run:
    duration_s: float
    control_rate_hz: float = 1000.0
    substeps: int = 4
    telemetry_every: int = 10
    bus_bitrate: float = 0.0     # in-process runs: CAN bit time and arbitration (0 = off)


@dataclasses.dataclass(frozen=True)
class Start:
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    omega: float = 0.0
    e_x: float = 0.0       # reference offset at t = 0, robot body frame
    e_y: float = 0.0
    e_theta: float = 0.0


@dataclasses.dataclass(frozen=True)
class Noise:
    """The paper's triangular noise in world X (zero mean, starts at 0 rising at start_s)."""
    kind: str              # "slip" (m/s added to x') or "displacement" (m added to x)
    amplitude: float
    period_s: float
    start_s: float = 0.0
    end_s: float = math.inf

    def value(self, t: float) -> float:
        if t < self.start_s or t >= self.end_s:
            return 0.0
        ph = ((t - self.start_s) / self.period_s) % 1.0
        if ph < 0.25:
            tri = 4.0 * ph
        elif ph < 0.75:
            tri = 2.0 - 4.0 * ph
        else:
            tri = 4.0 * ph - 4.0
        return self.amplitude * tri


@dataclasses.dataclass(frozen=True)
class TorqueDisturbance:
    """tau_d of eq. (9), on the left-hand side: a positive force_n opposes forward motion."""
    force_n: float = 0.0
    moment_nm: float = 0.0
    force_amplitude_n: float = 0.0
    moment_amplitude_nm: float = 0.0
    period_s: float = 1.0

    def value(self, t: float) -> tuple[float, float]:
        s = math.sin(2 * math.pi * t / self.period_s)
        return (self.force_n + self.force_amplitude_n * s,
                self.moment_nm + self.moment_amplitude_nm * s)

    @property
    def active(self) -> bool:
        return any((self.force_n, self.moment_nm, self.force_amplitude_n,
                    self.moment_amplitude_nm))


@dataclasses.dataclass(frozen=True)
class Friction:
    """F(v) of eq. (9): viscous + Coulomb, the sign smoothed as tanh(v / coulomb_eps)."""
    viscous_v: float = 0.0        # N per m/s
    viscous_omega: float = 0.0    # N*m per rad/s
    coulomb_v: float = 0.0        # N
    coulomb_omega: float = 0.0    # N*m
    coulomb_eps: float = 1e-3     # m/s and rad/s: width of the smoothed sign

    def value(self, v: float, w: float) -> tuple[float, float]:
        e = self.coulomb_eps
        return (self.viscous_v * v + self.coulomb_v * math.tanh(v / e),
                self.viscous_omega * w + self.coulomb_omega * math.tanh(w / e))


@dataclasses.dataclass(frozen=True)
class Mismatch:
    mass_kg: float = 1.0
    inertia_kgm2: float = 1.0
    wheel_radius_m: float = 1.0
    half_track_m: float = 1.0
    com_offset_m: float = 1.0


@dataclasses.dataclass(frozen=True)
class PoseSensor:
    rate_hz: float = 100.0        # 0 = no pose fixes
    noise_xy_m: float = 0.0       # Gaussian sigma
    noise_theta_rad: float = 0.0
    latency_ms: float = 0.0       # rounded to whole control ticks
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class EncoderJump:
    """A counter glitch: from tick round(at_s * rate) on, the counts read `counts` more
    (mod 2^counter_bits); the wheel did not move."""
    at_s: float
    counts: int
    wheel: str = "right"          # "right", "left" or "both"


@dataclasses.dataclass(frozen=True)
class PoseOutlier:
    """Each pose fix is, with this probability, displaced by +-magnitude_m in x and in y
    (independent signs), drawn from its own seeded stream (the Gaussian noise is unchanged)."""
    probability: float
    magnitude_m: float
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class TorqueLimitDrop:
    """A drive derating: from tick round(at_s * rate) on, the drive saturates at limit_nm."""
    at_s: float
    limit_nm: float


@dataclasses.dataclass(frozen=True)
class PlantFaults:
    encoder_jumps: tuple = ()                     # tuple[EncoderJump, ...]
    pose_outlier: PoseOutlier | None = None
    torque_limit_drop: TorqueLimitDrop | None = None


# [faults] fields the harness's bus layer acts on (hil.bus.faults); checked here, with the
# ranges of specfmt.bus_faults, and handed on parsed.
_BUS_FAULTS = BUS_FAULTS + ("seed",)
_PLANT_FAULTS = ("encoder_jump", "pose_outlier", "torque_limit_drop")
# the runner's: SIGKILL of fw-node / plant-sim at that plant time (the order _faults returns)
_KILLS = ("kill_fw_at_s", "kill_plant_at_s")
_WHEELS = ("right", "left", "both")


@dataclasses.dataclass(frozen=True)
class Scenario:
    path: str
    name: str
    description: str
    vehicle_path: str
    vehicle: Vehicle               # calibration: the vehicle file with [drive] overrides
    run: Run
    start: Start
    segments: tuple
    reference_shape: str           # "segments", "circle", "figure8", "sinusoid"
    noise: Noise | None
    torque: TorqueDisturbance
    friction: Friction
    mismatch: Mismatch
    pose_sensor: PoseSensor
    firmware: types.MappingProxyType  # name -> number, passed to fw-node by the harness
    faults: PlantFaults = PlantFaults()
    bus_faults: dict = dataclasses.field(default_factory=dict)  # [faults] fields for the bus layer
    bus_fault_spec: BusFaultSpec = BusFaultSpec()   # the same, parsed (every run applies it)
    kill_fw_at_s: float | None = None
    kill_plant_at_s: float | None = None
    # the firmware's 128-bit key (a file of 32 hex digits, relative to the scenario): the
    # harness authenticates its commands and the firmware refuses unauthenticated ones
    key_file: str | None = None

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.run.control_rate_hz

    @property
    def n_ticks(self) -> int:
        return int(round(self.run.duration_s * self.run.control_rate_hz))

    def reference_origin(self) -> tuple[float, float, float]:
        """World pose of the reference at t = 0, theta wrapped to [-pi, pi) as REF_ORIGIN.TH."""
        s = self.start
        x, y, th = ref.body_to_world_offset(s.x, s.y, s.theta, s.e_x, s.e_y, s.e_theta)
        if not -math.pi <= th < math.pi:
            th = (th + math.pi) % (2 * math.pi) - math.pi
        return x, y, th

    def reference(self) -> Reference:
        return Reference(self.segments, self.reference_origin())

    def plant_vehicle(self) -> Vehicle:
        return self.vehicle.scaled(**dataclasses.asdict(self.mismatch))

    def with_seed(self, seed: int) -> "Scenario":
        return dataclasses.replace(self, pose_sensor=dataclasses.replace(self.pose_sensor, seed=seed))


_TOP = ("name", "description", "vehicle", "run", "start", "reference", "disturbance",
        "mismatch", "sensors", "drive", "firmware", "faults", "key_file")
_SHAPES = {
    "circle": ("shape", "v_r", "radius_m", "ramp_s"),
    "figure8": ("shape", "v_r", "radius_m", "ramp_s"),
    "sinusoid": ("shape", "v_r", "omega_amp", "period_s", "points_per_period"),
}
_SEG_FIELDS = ("duration_s", "v_r", "omega_r", "a_r", "alpha_r")


def _fields(cls):
    return tuple(f.name for f in dataclasses.fields(cls))


def _numbers(doc, cls, path, prefix, ranges, ints=()):
    """Build dataclass cls from the numeric fields of doc (defaults from cls)."""
    reject_unknown(doc, _fields(cls), path, prefix=prefix)
    kw = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else None
        lo, hi, lo_open = ranges.get(f.name, (None, None, False))
        kw[f.name] = number(doc, f.name, path, default=default, lo=lo, hi=hi, lo_open=lo_open,
                            integer=f.name in ints, prefix=prefix)
    return cls(**kw)


def _string(doc, key, path, default=None, prefix=""):
    if key not in doc:
        if default is None:
            raise SpecError(path, prefix + key, "missing")
        return default
    val = doc[key]
    if not isinstance(val, str):
        raise SpecError(path, prefix + key, f"must be a string, got {val!r}")
    return val


def load_scenario(path) -> Scenario:
    path = Path(path)
    doc = read_toml(path)
    reject_unknown(doc, _TOP, path)
    name = _string(doc, "name", path, default=path.stem)
    description = _string(doc, "description", path, default="")

    if "vehicle" in doc:
        vpath = (path.parent / _string(doc, "vehicle", path)).resolve()
    else:
        vpath = DEFAULT_VEHICLE
    try:
        vehicle = load_vehicle(vpath)
    except SpecError as exc:
        raise SpecError(path, "vehicle", f"bad vehicle file: {exc}") from None

    run = _numbers(table(doc, "run", path), Run, path, "run.", {
        "duration_s": (0, 3600, True), "control_rate_hz": (0, 10000, True),
        "substeps": (1, 1000, False), "telemetry_every": (1, 100000, False),
        "bus_bitrate": (0, 1_000_000, False)},
        ints=("substeps", "telemetry_every"))
    if 0 < run.bus_bitrate < 10_000:
        raise SpecError(path, "run.bus_bitrate",
                        f"must be 0 (off) or a CAN bit rate of 10000 to 1000000 bit/s, got {run.bus_bitrate:g}")
    if not (run.duration_s * run.control_rate_hz) >= 1:
        raise SpecError(path, "run.duration_s", "shorter than one control period")
    start = _numbers(table(doc, "start", path, required=False), Start, path, "start.", {
        f: (-1e4, 1e4, False) for f in _fields(Start)})

    segments, shape = _reference(table(doc, "reference", path), path, run)

    dist = table(doc, "disturbance", path, required=False)
    reject_unknown(dist, ("noise", "torque", "friction"), path, prefix="disturbance.")
    noise = _noise(table(dist, "noise", path, required=False, prefix="disturbance."), path)
    torque = _numbers(table(dist, "torque", path, required=False, prefix="disturbance."),
                      TorqueDisturbance, path, "disturbance.torque.",
                      {"period_s": (0, 1e6, True),
                       **{f: (-1e4, 1e4, False) for f in ("force_n", "moment_nm",
                                                         "force_amplitude_n", "moment_amplitude_nm")}})
    friction = _numbers(table(dist, "friction", path, required=False, prefix="disturbance."),
                        Friction, path, "disturbance.friction.",
                        {"coulomb_eps": (0, 10, True),
                         **{f: (0, 1e4, False) for f in ("viscous_v", "viscous_omega",
                                                        "coulomb_v", "coulomb_omega")}})
    mismatch = _numbers(table(doc, "mismatch", path, required=False), Mismatch, path,
                        "mismatch.", {f: (0, 100, True) for f in _fields(Mismatch)})

    sensors = table(doc, "sensors", path, required=False)
    reject_unknown(sensors, ("pose",), path, prefix="sensors.")
    pose = _numbers(table(sensors, "pose", path, required=False, prefix="sensors."), PoseSensor,
                    path, "sensors.pose.", {
                        "rate_hz": (0, run.control_rate_hz, False), "noise_xy_m": (0, 10, False),
                        "noise_theta_rad": (0, 10, False), "latency_ms": (0, 10000, False),
                        "seed": (0, 2**63 - 1, False)}, ints=("seed",))
    if pose.rate_hz > 0:
        every = run.control_rate_hz / pose.rate_hz
        if abs(every - round(every)) > 1e-9:
            raise SpecError(path, "sensors.pose.rate_hz",
                            f"must divide run.control_rate_hz ({run.control_rate_hz:g}) evenly")

    drive = table(doc, "drive", path, required=False)
    vehicle = _drive_overrides(vehicle, drive, path)

    fw = table(doc, "firmware", path, required=False)
    for key in fw:
        number(fw, key, path, prefix="firmware.")    # validates: finite number
    firmware = types.MappingProxyType(dict(fw))

    faults, (bus_faults, bus_spec), (kill_at, kill_plant_at) = _faults(
        table(doc, "faults", path, required=False), path, run, vehicle, pose)

    key_file = None
    if "key_file" in doc:
        key_file = str((path.parent / _string(doc, "key_file", path)).resolve())
        if not Path(key_file).is_file():
            raise SpecError(path, "key_file", f"{key_file}: file not found")
    return Scenario(path=str(path), name=name, description=description, key_file=key_file,
                    vehicle_path=str(vpath), vehicle=vehicle, run=run, start=start,
                    segments=tuple(segments), reference_shape=shape, noise=noise,
                    torque=torque, friction=friction, mismatch=mismatch, pose_sensor=pose,
                    firmware=firmware, faults=faults, bus_faults=bus_faults,
                    bus_fault_spec=bus_spec,
                    kill_fw_at_s=kill_at, kill_plant_at_s=kill_plant_at)


def _faults(doc: dict, path, run: Run, vehicle: Vehicle, pose: PoseSensor):
    """[faults]: the plant-side faults parsed here; the bus-level fields are only checked
    for type and handed on, the kills for range (the bus layer and the runner act on them)."""
    p = "faults."
    reject_unknown(doc, _PLANT_FAULTS + _BUS_FAULTS + _KILLS, path, prefix=p)
    n_ticks = int(round(run.duration_s * run.control_rate_hz))

    def fault_time(d, prefix):
        t = number(d, "at_s", path, lo=0, hi=run.duration_s, prefix=prefix)
        if round(t * run.control_rate_hz) >= n_ticks:
            raise SpecError(path, prefix + "at_s",
                            f"must be before the end of the run ({run.duration_s:g} s), got {t!r}")
        return t

    jumps = []
    if "encoder_jump" in doc:
        raw = doc["encoder_jump"]
        many = isinstance(raw, list) and raw and all(isinstance(e, (list, dict)) for e in raw)
        items = raw if many else [raw]
        for i, e in enumerate(items):
            jp = f"{p}encoder_jump[{i}]." if many else f"{p}encoder_jump."
            if isinstance(e, list):
                if len(e) != 2:
                    raise SpecError(path, jp.rstrip("."),
                                    f"must be [at_s, counts] or {{at_s, counts, wheel}}, got {e!r}")
                e = {"at_s": e[0], "counts": e[1]}
            elif not isinstance(e, dict):
                raise SpecError(path, jp.rstrip("."),
                                f"must be [at_s, counts] or {{at_s, counts, wheel}}, got {e!r}")
            reject_unknown(e, _fields(EncoderJump), path, prefix=jp)
            at = fault_time(e, jp)
            span = (1 << vehicle.counter_bits) - 1
            counts = number(e, "counts", path, lo=-span, hi=span, integer=True, prefix=jp)
            if counts == 0:
                raise SpecError(path, jp + "counts", "must not be 0")
            wheel = _string(e, "wheel", path, default="right", prefix=jp)
            if wheel not in _WHEELS:
                raise SpecError(path, jp + "wheel",
                                f"must be \"right\", \"left\" or \"both\", got {wheel!r}")
            jumps.append(EncoderJump(at, counts, wheel))

    outlier = None
    if "pose_outlier" in doc:
        op = p + "pose_outlier."
        d = table(doc, "pose_outlier", path, prefix=p)
        reject_unknown(d, _fields(PoseOutlier), path, prefix=op)
        outlier = PoseOutlier(
            probability=number(d, "probability", path, lo=0, hi=1, prefix=op),
            magnitude_m=number(d, "magnitude_m", path, lo=0, lo_open=True, hi=100, prefix=op),
            seed=number(d, "seed", path, default=0, lo=0, hi=2**63 - 1, integer=True, prefix=op))
        if pose.rate_hz <= 0:
            raise SpecError(path, p + "pose_outlier", "no pose fixes to displace (sensors.pose.rate_hz = 0)")

    drop = None
    if "torque_limit_drop" in doc:
        dp = p + "torque_limit_drop."
        d = table(doc, "torque_limit_drop", path, prefix=p)
        reject_unknown(d, _fields(TorqueLimitDrop), path, prefix=dp)
        drop = TorqueLimitDrop(
            at_s=fault_time(d, dp),
            limit_nm=number(d, "limit_nm", path, lo=0, hi=vehicle.torque_limit_nm, prefix=dp))

    bus = {}
    for key in _BUS_FAULTS:
        if key not in doc:
            continue
        val = doc[key]
        vals = val if isinstance(val, list) else [val]
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise SpecError(path, p + key,
                                f"must be a number, a string or an array of them, got {val!r}")
            if isinstance(v, float) and not math.isfinite(v):
                raise SpecError(path, p + key, f"must be finite, got {val!r}")
        bus[key] = list(val) if isinstance(val, list) else val
    try:
        bus_spec = parse_bus_faults(bus, seed=0)
    except BusFaultError as exc:
        raise SpecError(path, p + exc.field, exc.problem) from None

    kills = tuple(number(doc, key, path, lo=0, hi=run.duration_s, prefix=p) if key in doc
                  else None for key in _KILLS)

    return PlantFaults(tuple(jumps), outlier, drop), (bus, bus_spec), kills


def _drive_overrides(vehicle: Vehicle, drive: dict, path) -> Vehicle:
    allowed = ("torque_limit_nm", "lag_s", "deadband_nm", "watchdog_ms")
    reject_unknown(drive, allowed, path, prefix="drive.")
    ranges = {"torque_limit_nm": (0, 32.0, True), "lag_s": (0, 1.0, False),
              "deadband_nm": (0, 32.0, False), "watchdog_ms": (0, 10000, True)}
    kw = {}
    for key in drive:
        lo, hi, lo_open = ranges[key]
        kw[key] = number(drive, key, path, lo=lo, hi=hi, lo_open=lo_open, prefix="drive.")
    v = dataclasses.replace(vehicle, **kw)
    if v.deadband_nm >= v.torque_limit_nm:
        raise SpecError(path, "drive.deadband_nm", "must be below the torque limit")
    return v


def _noise(doc: dict, path) -> Noise | None:
    if not doc:
        return None
    p = "disturbance.noise."
    reject_unknown(doc, _fields(Noise), path, prefix=p)
    kind = _string(doc, "kind", path, prefix=p)
    if kind not in ("slip", "displacement"):
        raise SpecError(path, p + "kind", f"must be \"slip\" or \"displacement\", got {kind!r}")
    n = Noise(kind=kind,
              amplitude=number(doc, "amplitude", path, lo=0, hi=100, prefix=p),
              period_s=number(doc, "period_s", path, lo=0, lo_open=True, hi=1e6, prefix=p),
              start_s=number(doc, "start_s", path, default=0.0, lo=0, hi=1e6, prefix=p),
              end_s=number(doc, "end_s", path, default=math.inf, lo=0, hi=1e9, prefix=p))
    if n.end_s <= n.start_s:
        raise SpecError(path, p + "end_s", "must be after start_s")
    return n


def _reference(doc: dict, path, run: Run):
    p = "reference."
    if "shape" in doc:
        shape = _string(doc, "shape", path, prefix=p)
        if shape not in _SHAPES:
            raise SpecError(path, p + "shape",
                            f"must be one of {', '.join(sorted(_SHAPES))}, got {shape!r}")
        reject_unknown(doc, _SHAPES[shape], path, prefix=p)
        v_r = number(doc, "v_r", path, lo=-_WIRE_LIMIT, hi=_WIRE_LIMIT, prefix=p)
        total = run.duration_s
        try:
            if shape in ("circle", "figure8"):
                radius = number(doc, "radius_m", path, lo=-1e4, hi=1e4, prefix=p)
                if abs(radius) < 1e-3:
                    raise SpecError(path, p + "radius_m", "must not be 0 (|radius| >= 1 mm)")
                ramp = number(doc, "ramp_s", path, default=1.0, lo=0, hi=1e4, prefix=p)
                gen = ref.circle if shape == "circle" else ref.figure8
                segs = gen(total, v_r, radius, ramp)
            else:
                segs = ref.sinusoid(
                    total, v_r,
                    number(doc, "omega_amp", path, lo=-_WIRE_LIMIT, hi=_WIRE_LIMIT, prefix=p),
                    number(doc, "period_s", path, lo=0, lo_open=True, hi=1e4, prefix=p),
                    number(doc, "points_per_period", path, default=16, lo=2, hi=10000,
                           integer=True, prefix=p))
        except ValueError as exc:
            raise SpecError(path, p + "shape", str(exc)) from None
        _check_segments(segs, path, p + "shape", allow_steps=False)
        return segs, shape

    reject_unknown(doc, ("segment", "allow_steps"), path, prefix=p)
    allow_steps = doc.get("allow_steps", False)
    if not isinstance(allow_steps, bool):
        raise SpecError(path, p + "allow_steps", f"must be true or false, got {allow_steps!r}")
    raw = doc.get("segment")
    if raw is None:
        raise SpecError(path, p + "segment",
                        "missing: give [[reference.segment]] tables or reference.shape")
    if not isinstance(raw, list) or not raw or not all(isinstance(s, dict) for s in raw):
        raise SpecError(path, p + "segment", "must be a non-empty array of tables ([[reference.segment]])")
    segs = []
    for i, s in enumerate(raw):
        sp = f"{p}segment[{i}]."
        reject_unknown(s, _SEG_FIELDS, path, prefix=sp)
        dur = number(s, "duration_s", path, lo=0, lo_open=True, hi=_MAX_SEG_MS / 1000, prefix=sp)
        if abs(dur * 1000 - round(dur * 1000)) > 1e-6:
            raise SpecError(path, sp + "duration_s",
                            f"must be a whole number of milliseconds (the wire carries ms), got {dur!r}")
        lim = dict(lo=-_WIRE_LIMIT, hi=_WIRE_LIMIT, prefix=sp)
        segs.append(Segment(round(dur * 1000) / 1000,
                            number(s, "v_r", path, **lim),
                            number(s, "omega_r", path, default=0.0, **lim),
                            number(s, "a_r", path, default=0.0, **lim),
                            number(s, "alpha_r", path, default=0.0, **lim)))
    _check_segments(segs, path, p + "segment", allow_steps)
    total = sum(s.duration_s for s in segs)
    if total < run.duration_s - 1e-9:
        raise SpecError(path, p + "segment",
                        f"segments last {total:g} s, shorter than run.duration_s = {run.duration_s:g} s")
    return segs, "segments"


def _check_segments(segs, path, field, allow_steps: bool) -> None:
    """Values stay on the wire's range and, unless allowed, v_r and omega_r are continuous."""
    for i, s in enumerate(segs):
        v1, w1 = s.end_velocities()
        if abs(v1) >= _WIRE_LIMIT or abs(w1) >= _WIRE_LIMIT:
            raise SpecError(path, f"{field}[{i}]", "v_r/omega_r leave the wire range [-8, 8) within the segment")
        if allow_steps or i == 0:
            continue
        pv, pw = segs[i - 1].end_velocities()
        for label, a, b in (("v_r", pv, s.v_r), ("omega_r", pw, s.omega_r)):
            if abs(a - b) > 1e-6:
                raise SpecError(path, f"{field}[{i}].{label}",
                                f"jumps from {a:.6g} (end of segment {i - 1}) to {b:.6g}: ramp it "
                                "with a_r/alpha_r in the segment before (a step makes dv_c/dt spike, "
                                "DESIGN 8a), or set reference.allow_steps = true")
