"""A run's folder as one MCAP file for Foxglove (hil.report.fox_topics says what is in it), and
`hil export RUN_DIR --mcap`.

The writer is foxglove-sdk's (one Context, its MCAP sink): the live view (hil.report.live) logs the
very same messages through the same code to its WebSocket sink, and the SDK encodes the
well-known Foxglove schemas (SceneUpdate, FrameTransforms, PosesInFrame) itself. The files
are read back in tests with the `mcap` library's reader.

What a run folder holds (hil.run.runner): trace.csv (the merged per-tick trace), bus.log (every
frame), metrics.json. A comparison's folder (hil compare) holds fuzzy/ and classical/ run
folders and oracle_trace.npz: one file with a topic prefix per run, so that they overlay.

Time: every message is stamped with the run's own clock, tick x control period from 0. An
in-process run's bus log is already on that clock; a run of processes stamps frames on the
wall clock, and those are put on the run's clock by the WHEEL_ENC of each tick (the SYNC of
a cia402 run): a frame between the frames of ticks k and k+1 goes in between, in proportion."""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from . import trace as trace_mod
from ..errors import UserError

MCAP_NAME = "run.mcap"
COMPARE_MCAP_NAME = "compare.mcap"
COMPARE_RUNS = ("fuzzy", "classical")
WINDOW_S = 1.0      # frames and ticks are written a window of the run clock at a time


# -- reading a run folder ----------------------------------------------------------------------

def read_trace(path: Path) -> dict:
    """trace.csv as column -> array (numpy's own parser: a 30 s trace in about a second)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} not found: not a run folder (`hil run --out` writes one)")
    with path.open() as f:
        head = f.readline().strip().split(",")
        try:
            data = np.loadtxt(f, delimiter=",", ndmin=2)
        except ValueError:
            data = None
    if data is None or (data.size and data.shape[1] != len(head)):
        return trace_mod.read_csv(path)      # a cut-off last row: the tolerant reader
    data = data.reshape(-1, len(head))
    return {name: data[:, i] for i, name in enumerate(head)}


class Frames:
    """The bus as arrays: timestamps [s] as recorded, ids, payloads."""

    def __init__(self, ts, ids, datas):
        self.ts = np.asarray(ts, dtype=float)
        self.ids = np.asarray(ids, dtype=np.int64)
        self.datas = list(datas)

    def __len__(self):
        return len(self.datas)

    @classmethod
    def from_messages(cls, messages):
        ms = [m for m in messages if not m.is_error_frame]
        # to the microsecond, as bus.log has them: the same file from memory as from the log
        return cls([float("%.6f" % m.timestamp) for m in ms], [m.arbitration_id for m in ms],
                   [bytes(m.data) for m in ms])

    @classmethod
    def read(cls, path: Path) -> Frames:
        """bus.log (candump -L lines, parsed here: python-can's reader takes seconds for a
        30 s run); anything else (or a line this does not parse) through python-can."""
        path = Path(path)
        if path.suffix == ".log":
            try:
                return cls._read_candump(path)
            except ValueError:
                pass
        from . import buslog
        return cls.from_messages(buslog.read_log(path))

    @classmethod
    def _read_candump(cls, path):
        ts, ids, datas = [], [], []
        with path.open() as f:
            for line in f:
                parts = line.split()
                if not parts:
                    continue
                if len(parts) < 3 or "##" in parts[2] or not parts[0].startswith("("):
                    raise ValueError(line)
                can_id, _, data = parts[2].partition("#")
                i = int(can_id, 16)
                if i & 0x20000000:          # an error frame (CAN_ERR_FLAG): not a frame
                    continue
                if data.startswith("R"):
                    raise ValueError(line)  # remote frames: python-can's reader
                ts.append(float(parts[0][1:-1]))
                ids.append(i)
                datas.append(bytes.fromhex(data))
        return cls(ts, ids, datas)


def run_clock(frames: Frames, dt: float, on_run_clock: bool) -> np.ndarray:
    """Each frame's time on the run's clock [ns] (see the module's docstring)."""
    if len(frames) == 0:
        return np.zeros(0, dtype=np.int64)
    if on_run_clock:
        t = frames.ts
    else:
        from ..bus import wire
        anchors = np.flatnonzero(frames.ids == wire.frame_id(wire.WHEEL_ENC))
        if anchors.size == 0:
            anchors = _cia402_anchors(frames)
        if anchors.size == 0:
            t = frames.ts - frames.ts[0]
        else:
            wall = frames.ts[anchors]
            run = np.arange(anchors.size) * dt
            t = np.interp(frames.ts, wall, run)
            before, after = frames.ts < wall[0], frames.ts > wall[-1]
            t[before] = 0.0
            t[after] = run[-1] + (frames.ts[after] - wall[-1])
    return np.round(np.maximum(t, 0.0) * 1e9).astype(np.int64)


def _cia402_anchors(frames: Frames) -> np.ndarray:
    import can

    from . import buslog
    msgs = [can.Message(arbitration_id=int(i), data=d, timestamp=float(t), is_extended_id=False)
            for t, i, d in zip(frames.ts, frames.ids, frames.datas)]
    syncs = {id(m) for m in buslog.cia402_loop_syncs(msgs)}
    return np.array([k for k, m in enumerate(msgs) if id(m) in syncs], dtype=np.int64)


# -- metadata ----------------------------------------------------------------------------------

def table_metadata(table=None, spec=None) -> dict[str, str]:
    """What the table and the FIS spec are (kind, the spec hash the table carries, the spec
    file's own hash), for the recording's metadata; {} where not given."""
    out = {}
    if table is not None and Path(table).is_file():
        out["table"] = str(table)
        try:
            from firmware_py.lut import load_artifact
            art = load_artifact(Path(table).read_bytes())
            out["table_kind"] = str(art.kind)
            out["table_format_version"] = str(art.version)
            sha = art.spec_sha256
            out["table_spec_sha256"] = sha.hex() if isinstance(sha, bytes) else str(sha)
        except Exception as exc:  # noqa: BLE001 - metadata only: say what went wrong
            out["table_error"] = str(exc)
    if spec is not None and Path(spec).is_file():
        out["spec"] = str(spec)
        out["spec_sha256"] = hashlib.sha256(Path(spec).read_bytes()).hexdigest()
    return out


def run_metadata(metrics: dict) -> dict[str, str]:
    keys = ("scenario", "mode", "runner", "clock", "can_bus", "profile", "axes_per_node",
            "duration_s", "ticks", "plant_ticks", "firmware_ticks")
    out = {k: str(metrics[k]) for k in keys if metrics.get(k) is not None}
    end = metrics.get("end") or {}
    if end.get("summary"):
        out["end"] = str(end["summary"])
    if metrics.get("firmware_faults_seen"):
        out["firmware_faults_seen"] = json.dumps(metrics["firmware_faults_seen"])
    return out


def _load_metrics(run_dir: Path) -> dict:
    p = run_dir / "metrics.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except ValueError:
        return {}


# -- writing -------------------------------------------------------------------------------------

def _geometry(scenario):
    if scenario is None:
        from specfmt.vehicle import load_vehicle
        v = load_vehicle()
    else:
        v = scenario.vehicle
    return {"wheel_radius_m": v.wheel_radius_m, "half_track_m": v.half_track_m}


def _dt(tr: dict, metrics: dict, scenario) -> float:
    if scenario is not None:
        return scenario.control_period_s
    t = np.asarray(tr.get("t", ()), dtype=float)
    if t.size >= 2:
        return float(np.median(np.diff(t)))
    return 1e-3


def write_run(ctx, prefix: str, tr: dict, frames: Frames | None, metrics: dict, *,
              scenario=None) -> dict:
    """Log one run's messages on `ctx` under `prefix`; returns the counts."""
    from .fox_topics import RunTopics
    dt = _dt(tr, metrics, scenario)
    topics = RunTopics(ctx, prefix, dt=dt, **_geometry(scenario))
    topics.set_reference_path(tr["xr"], tr["yr"], tr["thr"])
    # in windows of the run's clock, frames and ticks together: the file's chunks then
    # follow the time line (a viewer reads one window at a time)
    t_tick = np.round(np.asarray(tr["t"], dtype=float) * 1e9).astype(np.int64)
    n_frames = len(frames) if frames is not None else 0
    if n_frames:
        on_clock = metrics.get("runner", "in-process") == "in-process"
        t_frame = run_clock(frames, dt, on_clock)
        order = np.argsort(t_frame, kind="stable")
        t_sorted = t_frame[order]
    win = int(WINDOW_S * 1e9)
    end = max(int(t_tick[-1]) if t_tick.size else 0, int(t_frame.max()) if n_frames else 0)
    i_tick = i_frame = 0
    for w_end in range(win, end + 2 * win, win):
        if n_frames:
            j = int(np.searchsorted(t_sorted, w_end, side="left"))
            sel = order[i_frame:j].tolist()
            if sel:
                topics.publish_frames(t_frame[sel], frames.ids[sel], [frames.datas[k] for k in sel],
                                      frames.ts[sel])
            i_frame = j
        j = int(np.searchsorted(t_tick, w_end, side="left"))
        topics.publish_ticks(tr, i_tick, j)
        i_tick = j
    n = i_tick
    return {"ticks": n, "frames": n_frames}


def open_writer(path: Path, ctx):
    import foxglove
    path.parent.mkdir(parents=True, exist_ok=True)
    return foxglove.open_mcap(str(path), allow_overwrite=True, context=ctx)


def export_run(run_dir, out=None, *, scenario=None, table=None, spec=None, trace=None,
               messages=None) -> Path:
    """RUN_DIR/run.mcap (or `out`) from the run folder; trace / messages: the run's merged
    trace and bus frames when the caller has them in memory (hil run --mcap), else read."""
    import foxglove
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / MCAP_NAME
    metrics = _load_metrics(run_dir)
    tr = trace if trace is not None else read_trace(run_dir / "trace.csv")
    if messages is not None:
        frames = Frames.from_messages(messages)
    elif (run_dir / "bus.log").is_file():
        frames = Frames.read(run_dir / "bus.log")
    else:
        frames = None
    prefix = "/" + str(metrics.get("mode") or "run")
    ctx = foxglove.Context()
    tmp = out.with_name(out.name + ".part")
    writer = open_writer(tmp, ctx)
    try:
        writer.write_metadata("recording", {"kind": "run", "prefix": prefix,
                                            "clock": "run clock: tick x control period, from 0",
                                            **table_metadata(table, spec)})
        writer.write_metadata(prefix[1:], run_metadata(metrics))
        write_run(ctx, prefix, tr, frames, metrics, scenario=scenario)
    finally:
        writer.close()
    tmp.replace(out)
    return out


def is_compare_dir(d: Path) -> bool:
    return all((Path(d) / k / "trace.csv").is_file() for k in COMPARE_RUNS)


def export_compare(cmp_dir, out=None, *, scenario=None, table=None, spec=None) -> Path:
    """DIR/compare.mcap: the fuzzy, classical and float-oracle runs of `hil compare`, each
    under its own prefix (/fuzzy, /classical, /oracle)."""
    import foxglove
    cmp_dir = Path(cmp_dir)
    out = Path(out) if out is not None else cmp_dir / COMPARE_MCAP_NAME
    ctx = foxglove.Context()
    tmp = out.with_name(out.name + ".part")
    writer = open_writer(tmp, ctx)
    try:
        runs = list(COMPARE_RUNS) + (["oracle"] if (cmp_dir / "oracle_trace.npz").is_file() else [])
        writer.write_metadata("recording", {"kind": "compare", "runs": ",".join(runs),
                                            "clock": "run clock: tick x control period, from 0",
                                            **table_metadata(table, spec)})
        for mode in COMPARE_RUNS:
            d = cmp_dir / mode
            m = _load_metrics(d)
            frames = Frames.read(d / "bus.log") if (d / "bus.log").is_file() else None
            writer.write_metadata(mode, run_metadata(m))
            write_run(ctx, f"/{mode}", read_trace(d / "trace.csv"), frames, m, scenario=scenario)
        if "oracle" in runs:
            with np.load(cmp_dir / "oracle_trace.npz") as z:
                tr = {k: z[k] for k in z.files}
            writer.write_metadata("oracle", {"runner": "float oracle", "can_bus": "no bus",
                                             "ticks": str(len(tr["t"]))})
            write_run(ctx, "/oracle", tr, None, {"runner": "float oracle"}, scenario=scenario)
    finally:
        writer.close()
    tmp.replace(out)
    return out


def export(path, out=None, **kw) -> Path:
    """A run folder or a comparison's folder, whichever `path` is."""
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"{path}: no such folder (give a run's --out folder)")
    if is_compare_dir(path) and not (path / "trace.csv").is_file():
        return export_compare(path, out, **kw)
    return export_run(path, out, **kw)


# -- the command line ----------------------------------------------------------------------------

EXPORT_EPILOG = """\
RUN_DIR is what `hil run --out` wrote (trace.csv, bus.log, metrics.json) or what
`hil compare --out` wrote (fuzzy/, classical/, oracle_trace.npz). --mcap writes one MCAP
file for Foxglove: RUN_DIR/run.mcap for a run, RUN_DIR/compare.mcap for a comparison (the
runs under /fuzzy, /classical, /oracle so they overlay). Topics and the layout:
docs/foxglove.md. --csv writes RUN_DIR/plotjuggler.csv (one time column, flat names).
"""


def add_parser(sub, help_line: str) -> None:
    import argparse
    p = sub.add_parser("export", help=help_line,
                       description="Export a run (or a comparison) for robotics viewers.",
                       epilog=EXPORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--mcap", nargs="?", const=True, default=None, metavar="FILE",
                   help="write an MCAP file (default RUN_DIR/run.mcap or compare.mcap)")
    p.add_argument("--csv", nargs="?", const=True, default=None, metavar="FILE",
                   help="write a PlotJuggler-friendly CSV (default RUN_DIR/plotjuggler.csv)")
    p.add_argument("--scenario", type=Path, default=None,
                   help="the run's scenario file: the robot's size in the 3D view (default: "
                        "specs/vehicle.toml's)")
    p.add_argument("--table", type=Path, default=Path("build/paper.flut"),
                   help="the table the run used, for the metadata (kind, spec hash; default "
                        "build/paper.flut, left out if absent)")
    p.add_argument("--spec", type=Path, default=Path("specs/paper_fis.toml"),
                   help="the FIS spec, for the metadata (default specs/paper_fis.toml)")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    if args.mcap is None and args.csv is None:
        raise UserError("say what to export: --mcap and/or --csv")
    from specfmt.outputs import output_file
    for flag, value in (("--mcap", args.mcap), ("--csv", args.csv)):
        if value not in (None, True):
            output_file(value, flag)        # before any work (specfmt.outputs)
    sc = None
    if args.scenario is not None:
        from ..scenarios import load_scenario
        sc = load_scenario(args.scenario)
    if args.mcap is not None:
        t0 = time.monotonic()
        out = export(args.run_dir, None if args.mcap is True else Path(args.mcap), scenario=sc,
                     table=args.table, spec=args.spec)
        print(f"hil export: wrote {out} ({out.stat().st_size / 1e6:.1f} MB, "
              f"{time.monotonic() - t0:.1f} s)")
    if args.csv is not None:
        from .plotjuggler import write_csv
        out = write_csv(args.run_dir, None if args.csv is True else Path(args.csv))
        print(f"hil export: wrote {out}")
    return 0
