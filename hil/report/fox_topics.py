"""The Foxglove topics of one run, under a prefix (/fuzzy, /classical, /oracle): what a run
recording (hil.report.mcap_export) and the live view (hil.report.live) both publish, through one
foxglove-sdk Context, so that the file and the stream carry the same messages.

    PREFIX/tf            foxglove.FrameTransforms  every tick: world -> PREFIX/base_link (the
                                                   robot), world -> PREFIX/reference
    PREFIX/scene         foxglove.SceneUpdate      body, wheels, heading, the reference point
                                                   (frame-locked to those frames) and the
                                                   whole reference path; every SCENE_EVERY_S
    PREFIX/trail         foxglove.SceneUpdate      the path driven so far; every TRAIL_EVERY_S
    PREFIX/reference_path foxglove.PosesInFrame    the reference path as poses; with the scene
    PREFIX/errors, gains, torques, velocity, supervision   JSON, every tick (TICK_TOPICS)
    PREFIX/can/raw       JSON, every frame: id, bytes, the recorder's own stamp
    PREFIX/can/NAME      JSON, every frame of NAME in protocol/robot.dbc: its signals

Well-known Foxglove schemas go as protobuf (the SDK's own encoding and descriptors, the
names the 3D panel looks for); the plain time series and the frames as JSON with a JSON
Schema, which the Plot and Raw Messages panels read field by field. Every message's log
time is the run's own clock (tick x control period, from 0), in nanoseconds."""
from __future__ import annotations

import json
import math

import numpy as np

SCENE_EVERY_S = 1.0       # static entities again, so that a seek or a late viewer has them
TRAIL_EVERY_S = 0.25
TRAIL_STEP_S = 0.02       # one trail point every 20 ms of run time
WORLD = "world"

# topic suffix -> ((field, trace column or None, description), ...) for the per-tick series
TICK_TOPICS = {
    "errors": (("e_x", "ex", "true longitudinal error in the robot frame [m]"),
               ("e_y", "ey", "true lateral error [m]"),
               ("e_theta", "eth", "true heading error [rad]"),
               ("fw_e_x", "fw_ex", "the firmware's estimate of e_x [m]"),
               ("fw_e_y", "fw_ey", "the firmware's estimate of e_y [m]"),
               ("fw_e_theta", "fw_eth", "the firmware's estimate of e_theta [rad]")),
    "gains": (("k_x", "kx", "gain k_x"), ("k_y", "ky", "gain k_y"),
              ("k_theta", "kth", "gain k_theta"), ("k_d", "kd", "dynamic gain k_d")),
    "torques": (("tau_r", "tau_r", "right wheel torque commanded [N m]"),
                ("tau_l", "tau_l", "left wheel torque commanded [N m]"),
                ("tau_r_applied", "tau_r_applied", "right wheel torque the drive delivered [N m]"),
                ("tau_l_applied", "tau_l_applied", "left wheel torque the drive delivered [N m]")),
    "velocity": (("v_c", "vc", "kinematic command v_c [m/s]"),
                 ("omega_c", "wc", "kinematic command omega_c [rad/s]"),
                 ("v", "v", "the robot's speed [m/s]"), ("omega", "omega", "its yaw rate [rad/s]")),
    "supervision": (("V0", "V0", "Lyapunov function V0"),
                    ("V0dot", "V0dot", "its time derivative (backward difference)"),
                    ("state", "state", "firmware state (FW_STATUS.STATE)"),
                    ("fault", "fault", "firmware fault code (FW_STATUS.FAULT)"),
                    ("missed", "missed", "1 when the plant missed this tick's torque")),
}
TRACE_COLUMNS_USED = ("tick", "t", "x", "y", "theta", "xr", "yr", "thr") + tuple(
    col for fields in TICK_TOPICS.values() for _, col, _ in fields)


def json_schema(title: str, fields, extra: dict | None = None) -> bytes:
    props = {"tick": {"type": "integer", "description": "control tick"}}
    props.update({name: {"type": ["number", "null"], "description": desc}
                  for name, _, desc in fields})
    props.update(extra or {})
    return json.dumps({"title": title, "type": "object", "properties": props},
                      sort_keys=True).encode()


def _num(v: float) -> str:
    """A JSON number (repr round-trips); JSON has no NaN or infinity: null."""
    return repr(v) if math.isfinite(v) else "null"


def _strs(col) -> list[str]:
    """Each value as a JSON number (json's C encoder: repr of each float), null where not
    finite."""
    a = np.asarray(col, dtype=float)
    if a.size == 0:
        return []
    out = json.dumps(a.tolist())[1:-1].split(", ")
    if not np.isfinite(a).all():
        for i in np.flatnonzero(~np.isfinite(a)).tolist():
            out[i] = "null"
    return out


def quat_z(theta: float) -> dict:
    """A rotation about z by theta as Quaternion's keyword arguments."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}


class RunTopics:
    """The channels of one run in a Context. publish_ticks / publish_frames take the merged
    trace (hil.report.trace.COLUMNS as arrays) and the bus frames; both can be fed in pieces (the
    live view) or at once (a recording), with the same messages either way."""

    def __init__(self, ctx, prefix: str, *, wheel_radius_m: float = 0.05,
                 half_track_m: float = 0.2, dt: float = 1e-3):
        import foxglove
        from foxglove.channels import (
            FrameTransformsChannel,
            PosesInFrameChannel,
            SceneUpdateChannel,
        )
        self.fg = foxglove
        self.prefix = prefix.rstrip("/")
        self.r, self.half_track, self.dt = wheel_radius_m, half_track_m, dt
        p = self.prefix
        self.frame_robot, self.frame_ref = f"{p[1:]}/base_link", f"{p[1:]}/reference"
        self.ctx = ctx
        self.tf = FrameTransformsChannel(f"{p}/tf", context=ctx)
        self.scene = SceneUpdateChannel(f"{p}/scene", context=ctx)
        self.trail = SceneUpdateChannel(f"{p}/trail", context=ctx)
        self.ref_path = PosesInFrameChannel(f"{p}/reference_path", context=ctx)
        self.series = {}
        for name, fields in TICK_TOPICS.items():
            schema = foxglove.Schema(name=f"hil.{name.capitalize()}", encoding="jsonschema",
                                     data=json_schema(f"{name} of {p[1:]}", fields))
            self.series[name] = foxglove.Channel(f"{p}/{name}", schema=schema,
                                                 message_encoding="json", context=ctx)
        self.frame_channels: dict[str, object] = {}
        self.raw = foxglove.Channel(f"{p}/can/raw", schema=foxglove.Schema(
            name="hil.CanFrame", encoding="jsonschema", data=json.dumps({
                "title": "a CAN frame as recorded", "type": "object", "properties": {
                    "id": {"type": "integer"}, "name": {"type": ["string", "null"]},
                    "dlc": {"type": "integer"}, "data": {"type": "string",
                                                         "description": "payload, hex"},
                    "t_recorded": {"type": "number",
                                   "description": "the recorder's timestamp [s]"}}},
                sort_keys=True).encode()), message_encoding="json", context=ctx)
        self._trail_pts: list = []      # the trail so far (Point3), grown as ticks come
        self._next_trail_tick = 0
        self._next_scene_s = 0.0
        self._next_trail_s = 0.0
        self._ref_pts: list = []        # the reference path (x, y, theta) so far
        self._ref_full = None           # the whole path where known in advance (a recording)

    # -- the per-tick series and the transforms -------------------------------------------
    def publish_ticks(self, tr: dict, start: int = 0, stop: int | None = None) -> int:
        """Messages of rows [start, stop) of the merged trace; returns how many rows."""
        n = len(tr["tick"]) if stop is None else stop
        if n <= start:
            return 0
        sl = slice(start, n)
        ticks = [int(v) for v in np.asarray(tr["tick"][sl]).tolist()]
        t_ns = np.round(np.asarray(tr["t"][sl], dtype=float) * 1e9).astype(np.int64).tolist()
        series = []     # a topic no sink takes (a live viewer's choice) is not built
        for name, fields in TICK_TOPICS.items():
            if not self.series[name].has_sinks():
                continue
            tmpl = "{\"tick\":%d," + ",".join(f"\"{f}\":%s" for f, _, _ in fields) + "}"
            cols = [_strs(tr[c][sl]) for _, c, _ in fields]
            series.append((self.series[name].base.log, tmpl, cols))
        x, y, th = (np.asarray(tr[c][sl], dtype=float).tolist() for c in ("x", "y", "theta"))
        xr, yr, thr = (np.asarray(tr[c][sl], dtype=float).tolist() for c in ("xr", "yr", "thr"))
        tf_log = self.tf.log if self.tf.has_sinks() else None
        trail_every = max(1, int(round(TRAIL_STEP_S / self.dt)))
        for i in range(n - start):
            ns = t_ns[i]
            if ns < 0:
                continue
            if tf_log is not None:
                self._log_tf(tf_log, ns, x[i], y[i], th[i], xr[i], yr[i], thr[i])
            tk = ticks[i]
            for log, tmpl, cols in series:
                log((tmpl % (tk, *[c[i] for c in cols])).encode(), ns)
            if tk >= self._next_trail_tick:
                self._next_trail_tick = tk + trail_every
                self._add_trail(x[i], y[i], xr[i], yr[i], thr[i])
            s = ns * 1e-9
            if s >= self._next_scene_s:
                self._next_scene_s = (math.floor(s / SCENE_EVERY_S) + 1) * SCENE_EVERY_S
                self.publish_scene(ns)
            if s >= self._next_trail_s:
                self._next_trail_s = (math.floor(s / TRAIL_EVERY_S) + 1) * TRAIL_EVERY_S
                self.publish_trail(ns)
        return n - start

    def _log_tf(self, tf_log, ns, x, y, th, xr, yr, thr) -> None:
        from foxglove.messages import (
            FrameTransform,
            FrameTransforms,
            Quaternion,
            Vector3,
        )
        stamp = self._stamp(ns)
        tf_log(FrameTransforms(transforms=[
            FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=self.frame_robot,
                           translation=Vector3(x=x, y=y, z=0.0), rotation=Quaternion(**quat_z(th))),
            FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=self.frame_ref,
                           translation=Vector3(x=xr, y=yr, z=0.0),
                           rotation=Quaternion(**quat_z(thr)))]), log_time=ns)

    def set_reference_path(self, xs, ys, ths) -> None:
        """The whole reference path (a recording knows it from the start; live, the path
        so far is drawn instead)."""
        step = max(1, int(round(TRAIL_STEP_S / self.dt)))
        self._ref_full = list(zip(np.asarray(xs)[::step].tolist(), np.asarray(ys)[::step].tolist(),
                                  np.asarray(ths)[::step].tolist()))

    def _add_trail(self, x, y, xr, yr, thr) -> None:
        from foxglove.messages import Point3
        self._trail_pts.append(Point3(x=x, y=y, z=0.0))
        self._ref_pts.append((xr, yr, thr))

    @staticmethod
    def _stamp(ns: int):
        from foxglove.messages import Timestamp
        return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def publish_trail(self, ns: int) -> None:
        from foxglove.messages import (
            Color,
            LinePrimitive,
            LinePrimitiveLineType,
            SceneEntity,
            SceneUpdate,
        )
        if len(self._trail_pts) < 2 or not self.trail.has_sinks():
            return
        line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.01,
                             points=self._trail_pts, color=Color(r=0.2, g=0.6, b=1.0, a=1.0))
        self.trail.log(SceneUpdate(entities=[SceneEntity(
            timestamp=self._stamp(ns), frame_id=WORLD, id="trail", lines=[line])]), log_time=ns)

    def publish_scene(self, ns: int) -> None:
        """The robot (frame-locked to its transform), the reference point and path."""
        if not (self.scene.has_sinks() or self.ref_path.has_sinks()):
            return
        from foxglove.messages import (
            ArrowPrimitive,
            Color,
            CubePrimitive,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            Pose,
            PosesInFrame,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            Vector3,
        )
        stamp = self._stamp(ns)
        ident = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        r, b = self.r, self.half_track

        def pose(x, y, th=0.0):
            return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=Quaternion(**quat_z(th)))

        body = CubePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=r),
                                       orientation=ident),
                             size=Vector3(x=1.6 * b, y=1.6 * b, z=r),
                             color=Color(r=0.85, g=0.85, b=0.9, a=0.9))
        wheels = [CubePrimitive(pose=Pose(position=Vector3(x=0.0, y=side * b, z=r),
                                          orientation=ident),
                                size=Vector3(x=2 * r, y=0.25 * b, z=2 * r),
                                color=Color(r=0.15, g=0.15, b=0.15, a=1.0)) for side in (1, -1)]
        heading = ArrowPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=1.6 * r),
                                           orientation=ident),
                                 shaft_length=b, shaft_diameter=0.1 * b, head_length=0.4 * b,
                                 head_diameter=0.25 * b, color=Color(r=1.0, g=0.5, b=0.0, a=1.0))
        marker = SpherePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                                           orientation=ident),
                                 size=Vector3(x=0.3 * b, y=0.3 * b, z=0.3 * b),
                                 color=Color(r=1.0, g=0.1, b=0.1, a=1.0))
        ref_arrow = ArrowPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                                             orientation=ident),
                                   shaft_length=0.6 * b, shaft_diameter=0.06 * b,
                                   head_length=0.2 * b, head_diameter=0.15 * b,
                                   color=Color(r=1.0, g=0.1, b=0.1, a=1.0))
        path = self._ref_full if self._ref_full is not None else self._ref_pts
        entities = [
            SceneEntity(timestamp=stamp, frame_id=self.frame_robot, id="robot", frame_locked=True,
                        cubes=[body, *wheels], arrows=[heading]),
            SceneEntity(timestamp=stamp, frame_id=self.frame_ref, id="reference_point",
                        frame_locked=True, spheres=[marker], arrows=[ref_arrow])]
        if len(path) >= 2:
            entities.append(SceneEntity(timestamp=stamp, frame_id=WORLD, id="reference_path",
                                        lines=[LinePrimitive(
                                            type=LinePrimitiveLineType.LineStrip, thickness=0.005,
                                            points=[Point3(x=px, y=py, z=0.0) for px, py, _ in path],
                                            color=Color(r=1.0, g=0.3, b=0.3, a=0.7))]))
        self.scene.log(SceneUpdate(entities=entities), log_time=ns)
        if path:
            self.ref_path.log(PosesInFrame(timestamp=stamp, frame_id=WORLD,
                                           poses=[pose(px, py, pth) for px, py, pth in path]),
                              log_time=ns)

    # -- the bus ------------------------------------------------------------------------------
    def publish_frames(self, t_ns, ids, datas, recorded) -> None:
        """Every frame raw, and decoded where protocol/robot.dbc has it (hil.bus.can_decode).
        t_ns: the run's clock; recorded: the recorder's own timestamps [s]."""
        from specfmt.dbc import database

        from ..bus import can_decode
        t_ns = [int(v) for v in t_ns]
        ids = [int(v) for v in ids]
        db = database()
        names = {}
        for i in set(ids):
            try:
                names[i] = db.get_message_by_frame_id(i).name
            except KeyError:
                names[i] = None
        if self.raw.has_sinks():
            hexes = [bytes(d).hex().upper() for d in datas]
            rec = [_num(float(v)) for v in recorded]
            raw_log = self.raw.base.log
            quoted = {i: json.dumps(nm) for i, nm in names.items()}
            for k in range(len(ids)):
                raw_log((f'{{"id":{ids[k]},"name":{quoted[ids[k]]},"dlc":{len(datas[k])},'
                         f'"data":"{hexes[k]}","t_recorded":{rec[k]}}}').encode(), t_ns[k])
        wanted = {i for i, nm in names.items() if nm is not None and self.frame_channel(nm).has_sinks()}
        if not wanted:
            return
        if len(wanted) < len(names):
            sel = [k for k, i in enumerate(ids) if i in wanted]
            ids, datas, t_ns = [ids[k] for k in sel], [datas[k] for k in sel], [t_ns[k] for k in sel]
        for name, rows, values in can_decode.decode_columns(ids, datas):
            ch = self.frame_channel(name)
            fields = list(values)
            tmpl = "{" + ",".join(f"\"{f}\":%s" for f in fields) + "}"
            cols = [_strs(values[f]) if values[f].dtype.kind == "f"
                    else [str(v) for v in values[f].tolist()] for f in fields]
            log = ch.base.log
            for j, k in enumerate(rows):
                log((tmpl % tuple(c[j] for c in cols)).encode(), t_ns[k])

    def frame_channel(self, name: str):
        ch = self.frame_channels.get(name)
        if ch is None:
            from specfmt.dbc import database
            msg = database().get_message_by_name(name)
            props = {s.name: {"type": "integer" if s.scale == 1 and s.offset == 0 and not s.is_float
                              else "number", "description": s.comment or s.name}
                     for s in msg.signals}
            schema = self.fg.Schema(name=f"robot_dbc.{name}", encoding="jsonschema",
                                    data=json.dumps({"title": f"{name} (0x{msg.frame_id:X}), "
                                                     "decoded through protocol/robot.dbc",
                                                     "type": "object", "properties": props},
                                                    sort_keys=True).encode())
            ch = self.fg.Channel(f"{self.prefix}/can/{name}", schema=schema,
                                 message_encoding="json", context=self.ctx)
            self.frame_channels[name] = ch
        return ch
