"""libengine.so: lockstep.c with the C firmware core linked in, built on demand with gcc
into build/engine/, and the ctypes glue that hands it one scenario and takes back the
traces. Nothing of the plant's physics is defined here: every number the C plant uses is
read off plant_sim's own objects (a Plant and a PlantNode built for the scenario), and the
pose sensor's random draws are made by that Plant's own generators."""
from __future__ import annotations

import ctypes
import math
import zlib
from pathlib import Path

import numpy as np

from firmware_c import binding

HERE = Path(__file__).resolve().parent
BUILD = binding.BUILD.parent / "engine"
LIB = BUILD / "libengine.so"
# the float code must round as CPython does: no contraction into FMA, no fast-math
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-ffp-contract=off",
          "-fno-fast-math", "-D_DEFAULT_SOURCE")
JUMPS, SEGMENTS, HISTORY = 16, 1024, 4096        # lockstep.c: ENG_JUMPS, ENG_SEGS, ENG_HISTORY
RESULTS = {1: "the firmware did not arm", 2: "in-process run did not finish",
           3: "a result buffer of the fast engine is full", 4: "an inbox of the fast engine overflowed"}
COUNTS = ("ticks", "misses", "watchdog_trips", "stale", "bad_length", "bad_crc", "bad_counter",
          "pose_outliers", "torque_limited_ticks", "plant_rows", "fw_rows", "torque_frames",
          "state", "normals_used", "uniforms_used")
PLANT_COLUMNS = 14


Unavailable = binding.Unavailable      # libengine.so cannot be built here; str() says why


class TableRejected(ValueError):
    """The C core refused the table (what Firmware.table_error says for firmware_py)."""


class _Field(ctypes.Structure):
    _fields_ = [("start", ctypes.c_uint8), ("len", ctypes.c_uint8)]


_FIELDS = ("we_cnt", "we_flags", "we_r", "we_l", "pf_cnt", "pf_x", "pf_y", "pf_th",
           "ps_cnt", "ps_state", "ps_wdog", "ps_tick", "tq_cnt", "tq_echo", "tq_r", "tq_l",
           "fs_state", "ack_next", "ack_free")
_D, _I32, _I64, _U32, _U8 = ctypes.c_double, ctypes.c_int32, ctypes.c_int64, ctypes.c_uint32, ctypes.c_uint8


class _Params(ctypes.Structure):
    _fields_ = ([(n, _D) for n in ("r", "R", "d", "m", "J", "limit", "deadband", "lag_gain")]
                + [(n, _I32) for n in ("watchdog_periods", "counts_per_rev", "counter_bits",
                                       "substeps")]
                + [("dt", _D), ("n_ticks", _I64), ("slip_on", _I32), ("disp_on", _I32),
                   ("slip", _D * 4), ("disp", _D * 4), ("torque_on", _I32),
                   ("friction_on", _I32), ("torque", _D * 5), ("friction", _D * 5),
                   ("start", _D * 7)]
                + [(n, _I32) for n in ("pose_every", "pose_latency", "noise_xy_on",
                                       "noise_th_on", "outlier_on", "n_jumps")]
                + [(n, _D) for n in ("noise_xy", "noise_th", "outlier_p", "outlier_mag")]
                + [("jump_tick", _I64 * JUMPS), ("jump_r", _I64 * JUMPS),
                   ("jump_l", _I64 * JUMPS), ("drop_on", _I32), ("drop_tick", _I64),
                   ("drop_limit", _D), ("timeout_s", _D), ("status_period_s", _D),
                   ("status_every_ticks", _I32), ("rx_max_delta", _I32)]
                + [(n, _U32) for n in ("id_wheel_enc", "id_pose_fix", "id_plant_status",
                                       "id_torque", "id_fw_status", "id_ref_ack")]
                + [("len_torque", _U8), ("len_fw_status", _U8)]
                + [(n, _Field) for n in _FIELDS]
                + [(n, _I32) for n in ("plant_idle", "plant_running", "plant_finished",
                                       "fw_armed")]
                + [("max_steps", _I64), ("mute_torque_from", _I64)])


class _Frame(ctypes.Structure):
    _fields_ = [("id", _U32), ("len", _U8), ("data", _U8 * 8)]


def _sources() -> list[Path]:
    return [HERE / "lockstep.c", *binding._sources()]


def _stale() -> bool:
    if not LIB.exists():
        return True
    built = LIB.stat().st_mtime
    src = binding.HERE
    deps = _sources() + sorted((src / "src").glob("*.h")) + sorted((src / "include").glob("*.h"))
    return any(p.stat().st_mtime > built for p in deps)


def build(force: bool = False) -> Path:
    """Compile libengine.so if it is missing or stale; Unavailable where gcc is missing."""
    if not force and not _stale():
        return LIB
    return binding.compile_shared(LIB, _sources(), CFLAGS, "the fast engine", libs=("-lm",))


_lib = None


def load() -> ctypes.CDLL:
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(str(build()))
        P = ctypes.c_void_p
        lib.eng_sizeof.restype = ctypes.c_size_t
        lib.fw_node_sizeof.restype = ctypes.c_size_t
        lib.eng_init.argtypes = (P, ctypes.POINTER(_Params), P, P, P, _I64, P, _I64)
        lib.eng_init.restype = ctypes.c_int
        lib.eng_set_segment.argtypes = (P, _I32, _U32, ctypes.c_char_p, _U8, _U32,
                                        ctypes.c_char_p, _U8)
        lib.eng_set_segment.restype = ctypes.c_int
        lib.eng_buffers.argtypes = (P, P, _I64, P, _I64, P, _I64, P, P, _I64)
        lib.eng_buffers.restype = None
        lib.eng_run.argtypes = (P, ctypes.POINTER(_Frame))
        lib.eng_run.restype = ctypes.c_int
        lib.eng_counts.argtypes = (P, ctypes.POINTER(_I64))
        lib.eng_counts.restype = None
        lib.fw_node_init_expect.argtypes = (P, ctypes.POINTER(binding._Config), ctypes.c_char_p,
                                            _U32, ctypes.c_char_p, P)
        lib.fw_node_init_expect.restype = ctypes.c_int
        lib.fw_node_counters.argtypes = (P, ctypes.POINTER(binding._Counters))
        lib.fw_node_counters.restype = None
        lib.fw_table_error_text.argtypes = (P,)
        lib.fw_table_error_text.restype = ctypes.c_char_p
        _lib = lib
    return _lib


def available() -> tuple[bool, str]:
    """(True, "") if libengine.so builds and loads here, else (False, why in one line)."""
    return binding.available(load)


# ---------------------------------------------------------------- the table's bytes

def with_calibration(table: bytes, calibration: dict) -> bytes:
    """The .flut bytes with their calibration records set to `calibration` (name -> raw
    integer, e.g. classical gains at another scale) and the CRC32 made again: what the C
    core reads, for the artifact hil.run.classical.ScaledClassical gives firmware_py."""
    from firmware_py import lut
    data = bytearray(table)
    (_, _, hsize, total, n_in, _, n_cal, *_rest) = lut.HEADER.unpack_from(data, 0)
    at = hsize + n_in * lut.INPUT.size
    for i in range(n_cal):
        off = at + i * lut.CALIB.size
        name, bits, val = lut.CALIB.unpack_from(data, off)
        key = name.rstrip(b"\0").decode("ascii")
        new = calibration.get(key, val)
        if new != val:
            lut.CALIB.pack_into(data, off, name, bits, new)
    lut.CRC.pack_into(data, total - lut.CRC.size, zlib.crc32(bytes(data[:total - lut.CRC.size])))
    return bytes(data)


# ---------------------------------------------------------------- one run

def _field(packer, name) -> _Field:
    start, _, _, length = packer.layout[name]
    return _Field(start, length)


def _noise(n) -> tuple[int, list]:
    if n is None:
        return 0, [0.0] * 4
    return 1, [n.amplitude, n.period_s, n.start_s, n.end_s]


def params(sc, node, max_steps: int) -> _Params:
    """The C plant's numbers for scenario sc, read off plant_sim's PlantNode `node`."""
    from plant_sim import node as node_mod
    from plant_sim import wire as pw
    plant = node.plant
    dyn, drv, ps = plant.dyn, plant.drive, plant.pose_sensor
    p = _Params()
    p.r, p.R, p.d, p.m, p.J = dyn.r, dyn.R, dyn.d, dyn.m, dyn.J
    p.limit, p.deadband, p.lag_gain = drv.limit, drv.deadband, drv.lag_gain
    p.watchdog_periods = drv.watchdog_periods
    v = plant.vehicle
    p.counts_per_rev, p.counter_bits, p.substeps = v.counts_per_rev, v.counter_bits, plant.substeps
    p.dt, p.n_ticks = plant.dt, sc.n_ticks
    p.slip_on, slip = _noise(dyn.slip)
    p.disp_on, disp = _noise(plant.disp)
    p.slip[:], p.disp[:] = slip, disp
    if dyn.torque is not None:
        t = dyn.torque
        p.torque_on = 1
        p.torque[:] = [t.force_n, t.moment_nm, t.force_amplitude_n, t.moment_amplitude_nm, t.period_s]
    if dyn.friction is not None:
        f = dyn.friction
        p.friction_on = 1
        p.friction[:] = [f.viscous_v, f.viscous_omega, f.coulomb_v, f.coulomb_omega, f.coulomb_eps]
    p.start[:] = list(plant.state)
    p.pose_every, p.pose_latency = ps.every, ps.latency
    p.noise_xy_on, p.noise_th_on = int(ps.cfg.noise_xy_m > 0), int(ps.cfg.noise_theta_rad > 0)
    p.noise_xy, p.noise_th = ps.cfg.noise_xy_m, ps.cfg.noise_theta_rad
    if ps.outlier is not None:
        p.outlier_on, p.outlier_p, p.outlier_mag = 1, ps.outlier.probability, ps.outlier.magnitude_m
    p.n_jumps = len(plant.encoder_jumps)
    for i, (k, r, left) in enumerate(plant.encoder_jumps):
        p.jump_tick[i], p.jump_r[i], p.jump_l[i] = k, r, left
    if plant.drop is not None:
        p.drop_on, p.drop_tick, p.drop_limit = 1, plant.drop[0], plant.drop[1]
    p.timeout_s = node.timeout
    p.status_period_s, p.status_every_ticks = node_mod.STATUS_PERIOD_S, node_mod.STATUS_EVERY_TICKS
    p.rx_max_delta = node.rx.max_delta
    from hil.bus import wire as hw
    ack = pw.Packer(hw.frame_id(hw.REF_ACK))
    pk = {i: pw.Packer(i) for i in (pw.WHEEL_ENC, pw.POSE_FIX, pw.PLANT_STATUS, pw.TORQUE_CMD,
                                    pw.FW_STATUS)}
    p.id_wheel_enc, p.id_pose_fix, p.id_plant_status = pw.WHEEL_ENC, pw.POSE_FIX, pw.PLANT_STATUS
    p.id_torque, p.id_fw_status, p.id_ref_ack = pw.TORQUE_CMD, pw.FW_STATUS, hw.frame_id(hw.REF_ACK)
    p.len_torque, p.len_fw_status = pk[pw.TORQUE_CMD].length, pk[pw.FW_STATUS].length
    for name, (can_id, sig) in {
            "we_cnt": (pw.WHEEL_ENC, "CNT"), "we_flags": (pw.WHEEL_ENC, "FLAGS"),
            "we_r": (pw.WHEEL_ENC, "ENC_R"), "we_l": (pw.WHEEL_ENC, "ENC_L"),
            "pf_cnt": (pw.POSE_FIX, "CNT"), "pf_x": (pw.POSE_FIX, "X"), "pf_y": (pw.POSE_FIX, "Y"),
            "pf_th": (pw.POSE_FIX, "TH"), "ps_cnt": (pw.PLANT_STATUS, "CNT"),
            "ps_state": (pw.PLANT_STATUS, "STATE"), "ps_wdog": (pw.PLANT_STATUS, "WDOG_TRIPS"),
            "ps_tick": (pw.PLANT_STATUS, "TICK"), "tq_cnt": (pw.TORQUE_CMD, "CNT"),
            "tq_echo": (pw.TORQUE_CMD, "ECHO"), "tq_r": (pw.TORQUE_CMD, "TAU_R"),
            "tq_l": (pw.TORQUE_CMD, "TAU_L"), "fs_state": (pw.FW_STATUS, "STATE")}.items():
        setattr(p, name, _field(pk[can_id], sig))
    p.ack_next, p.ack_free = _field(ack, "NEXT_SEQ"), _field(ack, "FREE")
    p.plant_idle, p.plant_running, p.plant_finished = pw.PLANT_IDLE, pw.PLANT_RUNNING, pw.PLANT_FINISHED
    p.fw_armed = pw.FW_ARMED
    p.max_steps = max_steps
    p.mute_torque_from = -1
    return p


def draws(sc, plant) -> tuple[np.ndarray, np.ndarray]:
    """The pose sensor's Gaussian and uniform draws for every fix the run can take, from the
    Plant's own generators, in the order PoseSensorModel.measure draws them."""
    ps = plant.pose_sensor
    fixes = 0 if ps.every <= 0 else -(-sc.n_ticks // ps.every)
    per = 2 * (ps.cfg.noise_xy_m > 0) + (ps.cfg.noise_theta_rad > 0)
    normals = ps.rng.standard_normal(per * fixes) if per else np.zeros(0)
    uniforms = ps.outlier_rng.random(3 * fixes) if ps.outlier_rng is not None else np.zeros(0)
    return np.ascontiguousarray(normals, dtype=float), np.ascontiguousarray(uniforms, dtype=float)


def unsupported(sc) -> str:
    """Why the C plant cannot run scenario sc ('' if it can)."""
    from plant_sim.model import Plant
    plant = Plant(None, sc)
    if len(plant.encoder_jumps) > JUMPS:
        return f"more than {JUMPS} encoder jumps"
    if plant.pose_sensor.latency + 1 > HISTORY:
        return "a pose-sensor latency beyond the fast engine's history"
    if len(sc.segments) > SEGMENTS:
        return f"more than {SEGMENTS} reference segments"
    if not math.isfinite(plant.dt) or plant.substeps < 1:
        return "no control period"
    return ""


def _frame(msg) -> _Frame:
    d = bytes(msg.data)
    f = _Frame(msg.arbitration_id, len(d))
    f.data[:len(d)] = list(d)
    return f


class Result:
    """What one fast run gives back: the traces, the torque frames, the counts."""

    def __init__(self, plant_rows, fw_rows, torque, counts, fw_counters, fault_history):
        self.plant_rows, self.fw_rows, self.torque = plant_rows, fw_rows, torque
        self.counts, self.fw_counters, self.fault_history = counts, fw_counters, fault_history


def run(sc, mode: str, table: bytes, config, *, mute_torque_from: int | None = None) -> Result:
    """One lockstep run of scenario sc, the C core (from `table`, config a FirmwareConfig)
    against the C plant, the harness's segment stream as hil.run.inprocess's.
    mute_torque_from (tests only): from that plant tick on, the firmware's TORQUE_CMDs are
    lost before the bus, so the plant's "firmware did not answer" timeout path runs."""
    from hil.run import session as session_mod
    from hil.bus import wire as hw
    from plant_sim.node import PlantNode
    lib = load()
    node = PlantNode(sc, mode="lockstep")
    max_steps = 50 * (sc.n_ticks + 1000)            # the lockstep run's bound (hil.run.inprocess)
    prm = params(sc, node, max_steps)
    if mute_torque_from is not None:
        prm.mute_torque_from = mute_torque_from
    normals, uniforms = draws(sc, node.plant)
    fw_mem = (ctypes.c_uint64 * (lib.fw_node_sizeof() // 8 + 1))()
    frames = binding._Frames()
    rc = lib.fw_node_init_expect(ctypes.addressof(fw_mem), ctypes.byref(binding._c_config(config)),
                                 table, len(table), None, ctypes.addressof(frames))
    if rc == -1:
        raise ValueError("the C node refused the configuration")
    if rc != 0:
        raise TableRejected(f"TableError: {lib.fw_table_error_text(ctypes.addressof(fw_mem)).decode()}")
    eng = (ctypes.c_uint64 * (lib.eng_sizeof() // 8 + 1))()
    e = ctypes.addressof(eng)
    if lib.eng_init(e, ctypes.byref(prm), ctypes.addressof(fw_mem), ctypes.addressof(frames),
                    normals.ctypes.data, len(normals), uniforms.ctypes.data, len(uniforms)) != 0:
        raise ValueError("the fast engine refused the scenario")
    enc = hw.Encoder()
    m = hw.MODES[mode]
    harness = [enc.encode(hw.FW_CMD, CMD=hw.CMD_RESET_REF, MODE=m),
               session_mod.origin_frame(enc, sc.reference_origin())]
    for k, seg in enumerate(sc.segments):
        a, b = session_mod.segment_frames(enc, k & 0xF, seg)
        lib.eng_set_segment(e, k, a.arbitration_id, bytes(a.data), len(a.data),
                            b.arbitration_id, bytes(b.data), len(b.data))
    harness += [enc.encode(hw.FW_CMD, CMD=hw.CMD_ARM, MODE=m),
                enc.encode(hw.FW_CMD, CMD=hw.CMD_DISARM, MODE=m)]
    hf = (_Frame * 4)(*map(_frame, harness))
    cap = sc.n_ticks + 64
    from firmware_py.controller import TRACE_COLUMNS
    plant_rows = np.empty((cap, PLANT_COLUMNS), dtype=float)
    fw_rows = np.empty((cap, len(TRACE_COLUMNS)), dtype=np.int64)
    torque = np.empty((2 * cap, 8), dtype=np.uint8)
    # REF_ACKs waiting in the harness's inbox: at most one a firmware frame
    ack_pos, ack_data = np.empty(2 * cap, dtype=np.uint64), np.empty((2 * cap, 8), dtype=np.uint8)
    lib.eng_buffers(e, plant_rows.ctypes.data, cap, fw_rows.ctypes.data, cap,
                    torque.ctypes.data, 2 * cap, ack_pos.ctypes.data, ack_data.ctypes.data, 2 * cap)
    rc = lib.eng_run(e, hf)
    cnt = (_I64 * len(COUNTS))()
    lib.eng_counts(e, cnt)
    counts = dict(zip(COUNTS, cnt))
    if rc != 0:
        raise RuntimeError(f"{RESULTS.get(rc, rc)} (fast engine, at tick {counts['ticks']})")
    c = binding._Counters()
    lib.fw_node_counters(ctypes.addressof(fw_mem), ctypes.byref(c))
    fw_counters = {n: getattr(c, n) for n, _ in binding._Counters._fields_
                   if n not in ("drop_reasons", "fault_history")}
    fw_counters["drop_reasons"] = dict(zip(binding.DROP_REASONS, c.drop_reasons))
    history = [c.fault_history[i] for i in range(c.fault_history_len)]
    return Result(plant_rows[:counts["plant_rows"]], fw_rows[:counts["fw_rows"]],
                  torque[:counts["torque_frames"], :prm.len_torque], counts, fw_counters, history)
