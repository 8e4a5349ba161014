"""The MCAP recording of a run (hil.report.mcap_export, hil.report.fox_topics), read back
with the `mcap` library's reader: every topic there, one message per tick and per frame, the
values those of trace.csv and of cantools' decoding of bus.log, valid schema names, the
metadata."""
from __future__ import annotations

import json
import math
import random
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from hil.bus import wire
from hil.report import buslog
from hil.cli import main
from hil.report.fox_topics import TICK_TOPICS

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "short_smoke.toml"
# 300 ticks (straight, then a ramp into an arc): enough for three runs in one file, and the
# float oracle (~7 ms a tick) is run on it, not on SMOKE's 2000
SHORT = ROOT / "tests" / "data" / "sandbox_smoke.toml"
FOXGLOVE_SCHEMAS = {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.PosesInFrame"}


def read_mcap(path):
    """{topic: [(log_time, decoded)]}, {topic: (schema name, schema encoding, message
    encoding, schema data)}, {metadata name: dict}."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    msgs, chans, meta = defaultdict(list), {}, {}
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, ch, m in r.iter_messages(log_time_order=True):
            chans[ch.topic] = (schema.name, schema.encoding, ch.message_encoding, schema.data)
            if ch.message_encoding == "json":
                msgs[ch.topic].append((m.log_time, json.loads(m.data)))
            else:
                msgs[ch.topic].append((m.log_time, m.data))
        for md in r.iter_metadata():
            meta[md.name] = dict(md.metadata)
        stats = r.get_summary().statistics
    return msgs, chans, meta, stats


def decode_proto(chans, topic, data):
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory
    name, enc, _, sdata = chans[topic]
    dec = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=name, encoding=enc, data=sdata))
    return dec(data)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, paper_flut):
    out = tmp_path_factory.mktemp("mcap_run") / "run"
    assert main(["run", "--scenario", str(SMOKE), "--interface", "virtual", "--table",
                 str(paper_flut), "--spec", str(ROOT / "specs" / "paper_fis.toml"),
                 "--out", str(out), "--no-progress", "--mcap"]) == 0
    return out


@pytest.fixture(scope="module")
def recording(run_dir):
    return read_mcap(run_dir / "run.mcap")


@pytest.fixture(scope="module")
def trace(run_dir):
    from hil.report.trace import read_csv
    return read_csv(run_dir / "trace.csv")


def test_every_topic_there_with_a_message_per_tick_and_per_frame(run_dir, recording, trace):
    msgs, chans, _, stats = recording
    metrics = json.loads((run_dir / "metrics.json").read_text())
    n_ticks = len(trace["tick"])
    assert n_ticks == metrics["ticks"] == 2000
    for name in ("tf", *TICK_TOPICS):
        assert len(msgs[f"/fuzzy/{name}"]) == n_ticks, name
    frames = buslog.read_log(run_dir / "bus.log")
    assert len(msgs["/fuzzy/can/raw"]) == len(frames)
    decoded = {t.rsplit("/", 1)[1]: len(v) for t, v in msgs.items()
               if t.startswith("/fuzzy/can/") and t != "/fuzzy/can/raw"}
    assert decoded == metrics["bus"]["frames"]          # every frame name, every frame
    for name in ("scene", "trail", "reference_path"):
        assert msgs[f"/fuzzy/{name}"], name
    assert stats.message_count == sum(len(v) for v in msgs.values())


def test_series_equal_the_trace_on_the_run_clock(recording, trace):
    msgs, _, _, _ = recording
    t_ns = np.round(trace["t"] * 1e9).astype(np.int64).tolist()
    for topic, fields in TICK_TOPICS.items():
        got = msgs[f"/fuzzy/{topic}"]
        assert [lt for lt, _ in got] == t_ns
        assert [m["tick"] for _, m in got] == trace["tick"].astype(int).tolist()
        for name, col, _ in fields:
            vals = [m[name] for _, m in got]
            want = trace[col].tolist()
            assert [v if v is not None else math.nan for v in vals] == pytest.approx(
                want, abs=0, rel=0, nan_ok=True), (topic, name)


def test_transforms_are_the_robot_and_reference_poses(recording, trace):
    msgs, chans, _, _ = recording
    got = msgs["/fuzzy/tf"]
    for i in (0, 1, 777, len(got) - 1):
        tfs = decode_proto(chans, "/fuzzy/tf", got[i][1]).transforms
        robot, ref = tfs
        assert (robot.parent_frame_id, robot.child_frame_id) == ("world", "fuzzy/base_link")
        assert (ref.child_frame_id) == "fuzzy/reference"
        assert (robot.translation.x, robot.translation.y) == (trace["x"][i], trace["y"][i])
        assert (ref.translation.x, ref.translation.y) == (trace["xr"][i], trace["yr"][i])
        th = 2 * math.atan2(robot.rotation.z, robot.rotation.w)
        assert math.remainder(th - trace["theta"][i], 2 * math.pi) == pytest.approx(0, abs=1e-12)
        assert robot.timestamp.seconds * 10**9 + robot.timestamp.nanos == got[i][0]


def test_frames_raw_and_decoded_as_cantools_reads_the_log(run_dir, recording):
    msgs, _, _, _ = recording
    frames = buslog.read_log(run_dir / "bus.log")
    raw = msgs["/fuzzy/can/raw"]
    # in-process: the log is on the run's clock already
    assert [lt for lt, _ in raw] == [round(m.timestamp * 1e9) for m in frames]
    assert [(r["id"], r["data"]) for _, r in raw] == [
        (m.arbitration_id, bytes(m.data).hex().upper()) for m in frames]
    by_name = defaultdict(list)
    for m in frames:
        name, sig = wire.decode(m, check_crc=False)
        by_name[name].append((round(m.timestamp * 1e9), sig))
    for name, want in by_name.items():
        got = msgs[f"/fuzzy/can/{name}"]
        assert [(lt, m) for lt, m in got] == want, name


def test_schema_names_and_encodings(recording):
    msgs, chans, _, _ = recording
    import foxglove.messages as fm
    for topic, (name, enc, menc, data) in chans.items():
        if name.startswith("foxglove."):
            assert name in FOXGLOVE_SCHEMAS and hasattr(fm, name.split(".", 1)[1]), name
            assert (enc, menc) == ("protobuf", "protobuf"), topic
        else:
            assert (enc, menc) == ("jsonschema", "json"), topic
            props = json.loads(data)["properties"]
            for _, m in msgs[topic][:50]:
                assert set(m) <= set(props), (topic, set(m) - set(props))
    assert {chans[f"/fuzzy/{t}"][0] for t in ("tf", "scene", "trail", "reference_path")} \
        == FOXGLOVE_SCHEMAS
    from specfmt.dbc import database
    for m in database().messages:
        if f"/fuzzy/can/{m.name}" in chans:
            assert chans[f"/fuzzy/can/{m.name}"][0] == f"robot_dbc.{m.name}"


def test_scene_has_the_robot_and_the_reference(recording):
    msgs, chans, _, _ = recording
    scene = decode_proto(chans, "/fuzzy/scene", msgs["/fuzzy/scene"][0][1])
    ents = {e.id: e for e in scene.entities}
    assert set(ents) == {"robot", "reference_point", "reference_path"}
    assert ents["robot"].frame_id == "fuzzy/base_link" and ents["robot"].frame_locked
    assert len(ents["robot"].cubes) == 3            # body and two wheels
    assert ents["reference_point"].frame_id == "fuzzy/reference"
    trail = decode_proto(chans, "/fuzzy/trail", msgs["/fuzzy/trail"][-1][1])
    pts = trail.entities[0].lines[0].points
    assert len(pts) > 50 and (pts[0].x, pts[0].y) == (0.0, 0.0)


def test_metadata_says_what_ran(recording, paper_flut):
    from firmware_py.lut import load_artifact
    _, _, meta, _ = recording
    art = load_artifact(paper_flut.read_bytes())
    assert meta["recording"]["table_kind"] == art.kind
    assert meta["recording"]["table_spec_sha256"] == art.spec_sha256.hex()
    assert len(meta["recording"]["spec_sha256"]) == 64
    run = meta["fuzzy"]
    assert (run["scenario"], run["mode"], run["can_bus"], run["ticks"]) == (
        "short_smoke", "fuzzy", "in-process virtual", "2000")


def test_export_of_the_folder_is_the_same_file(run_dir, tmp_path, paper_flut, capsys):
    out = tmp_path / "again.mcap"
    assert main(["export", str(run_dir), "--mcap", str(out), "--table", str(paper_flut),
                 "--spec", str(ROOT / "specs" / "paper_fis.toml"),
                 "--scenario", str(SMOKE)]) == 0
    assert out.read_bytes() == (run_dir / "run.mcap").read_bytes()


def test_plotjuggler_csv(run_dir, tmp_path, trace):
    from hil.report.trace import read_csv
    out = tmp_path / "pj.csv"
    assert main(["export", str(run_dir), "--csv", str(out)]) == 0
    head = out.read_text().splitlines()[0].split(",")
    assert head[0] == "time" and "errors/e_x" in head and "gains/k_y" in head
    got = read_csv(out)
    assert got["time"].tolist() == trace["t"].tolist()
    assert got["errors/e_y"].tolist() == trace["ey"].tolist()


@pytest.mark.parametrize("argv, says", [
    (["export", "no/such/run", "--mcap"], "no such folder"),
    (["export", "."], "--mcap and/or --csv"),
])
def test_export_user_errors(argv, says, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_export_of_a_folder_without_a_trace(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--mcap"]) == 2
    assert "trace.csv not found" in capsys.readouterr().err


def test_can_decode_equals_cantools_on_random_payloads():
    from hil.bus.can_decode import decode_columns
    from specfmt.dbc import database
    rnd = random.Random(7)
    ids, datas = [], []
    for m in database().messages:
        for _ in range(200):
            ids.append(m.frame_id)
            datas.append(bytes(rnd.randrange(256) for _ in range(m.length)))
    ids.append(0x7FF)               # not in the DBC: raw only
    datas.append(b"\1\2")
    ids.append(wire.frame_id(wire.TORQUE_CMD))     # wrong length: raw only
    datas.append(b"\1\2")
    got = decode_columns(ids, datas)
    assert sum(len(rows) for _, rows, _ in got) == len(ids) - 2
    for name, rows, values in got:
        msg = database().get_message_by_name(name)
        for j, k in enumerate(rows):
            want = msg.decode(datas[k], decode_choices=False, scaling=True)
            assert {s: values[s][j].item() for s in values} == want, name


def test_process_run_frames_go_on_the_run_clock():
    """Frames stamped on the wall clock (a run of processes) are placed by the WHEEL_ENC of
    each tick: anchors at k x dt, frames between them in proportion, before the first at 0."""
    from hil.report.mcap_export import Frames, run_clock
    enc, tq, st = (wire.frame_id(n) for n in (wire.WHEEL_ENC, wire.TORQUE_CMD, wire.FW_STATUS))
    ts = [1000.0, 1000.5, 1001.0, 1001.2, 1003.0, 1004.0, 1004.5]
    ids = [st, enc, tq, enc, tq, enc, st]
    t = run_clock(Frames(ts, ids, [b""] * len(ts)), 1e-3, on_run_clock=False)
    assert t.tolist() == [0, 0, round(0.5 / 0.7 * 1e6), 1_000_000,
                          round((1 + 1.8 / 2.8) * 1e6), 2_000_000, 2_000_000 + 500_000_000]


def test_compare_folder_overlays_three_runs(tmp_path, paper_flut):
    """A comparison's folder: fuzzy, classical and the float oracle in one file, each under
    its prefix, with frames of their own and transforms in frames of their own."""
    from hil.run import runner
    from hil.studies import oracle
    from hil.report.mcap_export import export
    spec = ROOT / "specs" / "paper_fis.toml"
    for mode in ("fuzzy", "classical"):
        runner.run_inprocess(SHORT, mode, table=paper_flut, out=tmp_path / mode, spec=spec)
    assert oracle.main([str(SHORT), str(spec), str(tmp_path / "oracle_trace.npz")]) == 0
    path = export(tmp_path, table=paper_flut, spec=spec)
    assert path == tmp_path / "compare.mcap"
    msgs, chans, meta, _ = read_mcap(path)
    assert set(meta) == {"recording", "fuzzy", "classical", "oracle"}
    for p in ("fuzzy", "classical", "oracle"):
        assert len(msgs[f"/{p}/errors"]) == 300, p
        tf = decode_proto(chans, f"/{p}/tf", msgs[f"/{p}/tf"][5][1])
        assert tf.transforms[0].child_frame_id == f"{p}/base_link"
    assert not any(t.startswith("/oracle/can/") for t in msgs)
    assert len(msgs["/classical/can/raw"]) == len(buslog.read_log(tmp_path / "classical" / "bus.log"))
    kf = [m["k_y"] for _, m in msgs["/fuzzy/gains"]]
    kc = [m["k_y"] for _, m in msgs["/classical/gains"]]
    assert len(set(kc)) == 1 and len(set(kf)) > 10      # constant vs scheduled gains


def test_layout_file_is_the_generated_one_and_names_recorded_topics(recording):
    from hil.report.foxglove_layout import layout_json, topics_named
    text = (ROOT / "docs" / "foxglove-layout.json").read_text()
    assert text == layout_json()        # regenerate: python -m hil.report.foxglove_layout
    named = topics_named(json.loads(text))
    msgs, _, _, _ = recording
    assert {"/fuzzy/scene", "/fuzzy/errors", "/fuzzy/can/TORQUE_CMD"} <= named
    for topic in named:                 # /classical and /oracle: the same names in a compare
        run, rest = topic[1:].split("/", 1)
        assert run in ("fuzzy", "classical", "oracle") and f"/fuzzy/{rest}" in msgs, topic
        assert not (run == "oracle" and rest.startswith("can/")), topic
