"""The control tick with a real .flut artifact read by firmware_py.lut.

The artifact is build/paper.flut when it exists (`lut-gen build specs/paper_fis.toml -o
build/paper.flut`, about 15 s); otherwise a coarse one is compiled here from the same spec
with lut_gen's evaluator and writer (a small uniform grid: a second, not a tolerance).
Either way it is the real format through the real reader.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_py import controller as ctl
from firmware_py import lut, node, wire
from test_fw_support import FloatPlant, Sender, arm, run_closed_loop

ROOT = Path(__file__).resolve().parent.parent
LSB = 2.0 ** -16


def coarse_artifact() -> bytes:
    from lut_gen import artifact, tables
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec
    from specfmt.vehicle import load_vehicle
    spec = load_spec(ROOT / "specs" / "paper_fis.toml")
    fis = FIS.from_spec(spec)
    axes = [np.linspace(v.lo, v.hi, n) for v, n in zip(spec.inputs, (7, 7, 13))]
    grid = np.meshgrid(*axes, indexing="ij")
    vals = fis.evaluate(*grid)                     # (N, outputs)
    shape = tuple(len(a) for a in axes)
    out = []
    for j, o in enumerate(spec.outputs):
        f = tables.frac_bits_for(o.lo, o.hi)
        raw = np.floor(vals[:, j].reshape(shape) * (1 << f) + 0.5).astype(np.int16)
        out.append(tables.Table(o.name, (0, 1, 2), [tables.q16(a) for a in axes], raw, f))
    calib = artifact.calibration(load_vehicle(), spec.classical, 1000.0)
    return artifact.pack(spec, out, calib)


@pytest.fixture(scope="module")
def table_bytes(paper_flut):
    return paper_flut.read_bytes()


def test_real_artifact_arms_with_the_vehicle_calibration(table_bytes):
    fw = ctl.Firmware(table_bytes)
    assert fw.table_error is None and fw.fault == ctl.FAULT_NONE
    c = fw.cal.values
    assert c["wheel_radius_m"] == round(0.1 * 2 ** 24) and c["half_track_m"] == round(0.4 * 2 ** 24)
    assert c["mass_kg"] == 30 << 16 and c["counts_per_rev"] == 65536
    assert c["control_period_us"] == 1000
    assert fw.cal.classical == (20 << 16, 20 << 16, 5 << 16, 30 << 16)
    s = Sender()
    arm(fw, s, mode=ctl.MODE_FUZZY)
    assert fw.state == ctl.STATE_ARMED


def test_fuzzy_tick_uses_the_table_at_the_error(table_bytes):
    fw, s = ctl.Firmware(table_bytes), Sender()
    art = lut.load_artifact(table_bytes)
    arm(fw, s, segments=((60000, 0.5, 0.2),), mode=ctl.MODE_FUZZY, origin=(0.3, -0.2, 1.0))
    col = {c: i for i, c in enumerate(ctl.TRACE_COLUMNS)}
    for k in range(5):
        fw.on_frame(wire.WHEEL_ENC, s.frame(wire.WHEEL_ENC, ENC_R=7 * k, ENC_L=3 * k), k * 1000)
        r = fw.trace_row()
        assert r[col["state"]] == ctl.STATE_ARMED
        want = art.gains(r[col["ex"]], r[col["ey"]], r[col["eth"]])
        assert tuple(r[col["kx"]:col["kd"] + 1]) == want
    assert want != fw.cal.classical            # a big error: gains differ from the classical


@pytest.mark.parametrize("mode", [ctl.MODE_FUZZY, ctl.MODE_CLASSICAL])
def test_closed_loop_with_the_real_table(table_bytes, mode):
    fw, s = ctl.Firmware(table_bytes), Sender()
    arm(fw, s, segments=((1000, 0.0, 0.0, 0.5, 0.0), (2000, 0.5, 0.0, 0.0, 0.2)), mode=mode,
        origin=(0.0, 0.05, 0.0))
    rows = run_closed_loop(fw, FloatPlant(), s, 3000)
    assert fw.state == ctl.STATE_ARMED and fw.overflows == 0
    col = {c: i for i, c in enumerate(ctl.TRACE_COLUMNS)}
    assert max(abs(r[col["ex"]]) + abs(r[col["ey"]]) for r in rows[-300:]) * LSB < 5e-3


@pytest.mark.parametrize("damage", ["flip", "truncate", "magic"])
def test_damaged_table_is_bad_table(table_bytes, damage):
    data = bytearray(table_bytes)
    if damage == "flip":
        data[len(data) // 2] ^= 0x10
    elif damage == "truncate":
        data = data[:-7]
    else:
        data[0:4] = b"XXXX"
    fw = ctl.Firmware(bytes(data))
    assert fw.fault == ctl.FAULT_BAD_TABLE and "TableError" in fw.table_error
    arm(fw, Sender())
    assert fw.state == ctl.STATE_DISARMED


def test_node_loads_the_table_file(table_bytes, tmp_path):
    p = tmp_path / "paper.flut"
    p.write_bytes(table_bytes)
    args = node.build_parser().parse_args(["--table", str(p)])
    fw = node.load_firmware(args, node.config_from_args(args))
    assert fw.table_error is None


def test_the_fallback_artifact_is_valid():
    fw = ctl.Firmware(coarse_artifact())
    assert fw.table_error is None
    assert fw.artifact.gains(0, 0, 0) == lut.load_artifact(coarse_artifact()).gains(0, 0, 0)
