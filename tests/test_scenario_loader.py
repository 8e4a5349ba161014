"""The scenario loader: shipped files load, bad input is rejected naming file and field."""
import math
import textwrap

import pytest

from specfmt.scenario import load_scenario
from specfmt.specfile import SpecError

BASE = """
[run]
duration_s = 2.0
[reference]
[[reference.segment]]
duration_s = 2.0
v_r = 0.5
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def error_of(tmp_path, text) -> SpecError:
    p = write(tmp_path, text)
    with pytest.raises(SpecError) as info:
        load_scenario(p)
    assert str(p) in str(info.value)
    return info.value


@pytest.mark.parametrize("name", ["paper_mixed", "heading_opp", "lateral_offset",
                                  "tight_circle", "figure8", "short_smoke"])
def test_shipped_scenarios_load_and_cover_their_duration(name):
    sc = load_scenario(f"scenarios/{name}.toml")
    assert sc.name == name
    assert sum(s.duration_s for s in sc.segments) >= sc.run.duration_s - 1e-9
    assert all(s.v_r > 0 for s in sc.segments)


def test_paper_mixed_is_the_papers_case():
    sc = load_scenario("scenarios/paper_mixed.toml")
    assert (sc.start.x, sc.start.y, sc.start.theta, sc.start.v, sc.start.omega) == (0, 0, 0, 0, 0)
    assert sc.reference_origin() == (0.0, 0.0, 0.0)
    assert sc.noise.kind == "slip" and sc.noise.amplitude == 0.05 and sc.noise.period_s == 2.0
    omegas = {s.omega_r for s in sc.segments if s.alpha_r == 0}
    assert any(w > 0 for w in omegas) and any(w < 0 for w in omegas) and 0.0 in omegas
    assert 25 <= sc.run.duration_s <= 35


def test_defaults(tmp_path):
    sc = load_scenario(write(tmp_path, BASE))
    assert sc.run.control_rate_hz == 1000 and sc.run.substeps == 4 and sc.run.telemetry_every == 10
    assert sc.pose_sensor.rate_hz == 100 and sc.noise is None
    assert sc.vehicle.mass_kg == 30.0 and sc.plant_vehicle() == sc.vehicle
    assert sc.n_ticks == 2000 and sc.name == "s"


def test_reference_origin_is_the_body_frame_offset(tmp_path):
    sc = load_scenario(write(tmp_path, BASE + """
[start]
x = 1.0
y = 2.0
theta = 1.5707963267948966
e_x = 0.3
e_y = 0.1
e_theta = 0.2
"""))
    x, y, th = sc.reference_origin()
    # body x is world +Y, body y is world -X
    assert (x, y, th) == pytest.approx((1.0 - 0.1, 2.0 + 0.3, math.pi / 2 + 0.2))


def test_mismatch_and_drive_overrides(tmp_path):
    sc = load_scenario(write(tmp_path, BASE + """
[mismatch]
mass_kg = 1.2
[drive]
torque_limit_nm = 10.0
"""))
    assert sc.vehicle.torque_limit_nm == 10.0 and sc.vehicle.mass_kg == 30.0
    assert sc.plant_vehicle().mass_kg == pytest.approx(36.0)
    assert sc.plant_vehicle().torque_limit_nm == 10.0


def test_unknown_top_level_field(tmp_path):
    e = error_of(tmp_path, "durration = 3\n" + BASE)
    assert e.field == "durration" and "unknown field" in e.problem


def test_unknown_nested_field_is_named_with_its_path(tmp_path):
    e = error_of(tmp_path, BASE + "[disturbance.noise]\nkind = 'slip'\namplitde = 0.1\nperiod_s = 2\n")
    assert e.field == "disturbance.noise.amplitde"


def test_unknown_segment_field_names_the_segment(tmp_path):
    e = error_of(tmp_path, BASE + "[[reference.segment]]\nduration_s = 1\nv_r = 0.5\nomega = 1\n")
    assert e.field == "reference.segment[1].omega"


def test_nan_rejected(tmp_path):
    e = error_of(tmp_path, BASE.replace("v_r = 0.5", "v_r = nan"))
    assert e.field == "reference.segment[0].v_r" and "finite" in e.problem


def test_string_where_number_expected(tmp_path):
    e = error_of(tmp_path, BASE.replace("duration_s = 2.0\n[reference]", "duration_s = 'long'\n[reference]"))
    assert e.field == "run.duration_s"


def test_omega_step_rejected_unless_allowed(tmp_path):
    text = BASE + "[[reference.segment]]\nduration_s = 1\nv_r = 0.5\nomega_r = 0.5\n"
    e = error_of(tmp_path, text)
    assert e.field == "reference.segment[1].omega_r" and "alpha_r" in e.problem
    ok = load_scenario(write(tmp_path, text.replace("[reference]", "[reference]\nallow_steps = true"), "ok.toml"))
    assert len(ok.segments) == 2


def test_segments_shorter_than_run(tmp_path):
    e = error_of(tmp_path, BASE.replace("duration_s = 2.0\n[reference]", "duration_s = 3.0\n[reference]"))
    assert e.field == "reference.segment" and "shorter" in e.problem


def test_duration_not_whole_ms(tmp_path):
    e = error_of(tmp_path, BASE.replace("duration_s = 2.0\nv_r", "duration_s = 2.0005\nv_r"))
    assert e.field == "reference.segment[0].duration_s"


def test_bad_noise_kind_and_bad_shape(tmp_path):
    e = error_of(tmp_path, BASE + "[disturbance.noise]\nkind = 'wobble'\namplitude = 0.1\nperiod_s = 2\n")
    assert e.field == "disturbance.noise.kind"
    e = error_of(tmp_path, "[run]\nduration_s = 2\n[reference]\nshape = 'square'\n")
    assert e.field == "reference.shape"


def test_pose_rate_must_divide_control_rate(tmp_path):
    e = error_of(tmp_path, BASE + "[sensors.pose]\nrate_hz = 300\n")
    assert e.field == "sensors.pose.rate_hz"


def test_firmware_table_numbers_only(tmp_path):
    sc = load_scenario(write(tmp_path, BASE + "[firmware]\nstale_ticks = 5\npose_gain = 0.25\n"))
    assert dict(sc.firmware) == {"stale_ticks": 5, "pose_gain": 0.25}
    e = error_of(tmp_path, BASE + "[firmware]\nstale_ticks = 'five'\n")
    assert e.field == "firmware.stale_ticks"


def test_missing_file_and_bad_vehicle(tmp_path):
    with pytest.raises(SpecError, match="file not found"):
        load_scenario(tmp_path / "nope.toml")
    e = error_of(tmp_path, 'vehicle = "missing.toml"\n' + BASE)
    assert e.field == "vehicle" and "missing.toml" in e.problem


def test_directory_and_binary_files_give_one_plain_line(tmp_path):
    with pytest.raises(SpecError) as e:
        load_scenario(tmp_path)
    assert str(e.value) == f"{tmp_path}: is a directory, not a TOML file"
    binary = tmp_path / "b.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(SpecError) as e:
        load_scenario(binary)
    assert str(e.value).startswith(f"{binary}: not a text file") and "codec" not in str(e.value)


def test_generated_shapes_are_continuous_and_whole_ms(tmp_path):
    for shape in ("shape = 'circle'\nv_r = 0.5\nradius_m = -2.0",
                  "shape = 'figure8'\nv_r = 0.5\nradius_m = 1.5",
                  "shape = 'sinusoid'\nv_r = 0.5\nomega_amp = 0.4\nperiod_s = 5"):
        sc = load_scenario(write(tmp_path, f"[run]\nduration_s = 30\n[reference]\n{shape}\n"))
        segs = sc.segments
        assert sum(s.duration_s for s in segs) == pytest.approx(30.0)
        for a, b in zip(segs, segs[1:]):
            assert a.end_velocities() == pytest.approx((b.v_r, b.omega_r), abs=1e-9)
        assert all(abs(s.duration_s * 1000 - round(s.duration_s * 1000)) < 1e-9 for s in segs)


def test_reference_origin_heading_is_wrapped_for_the_wire(tmp_path):
    sc = load_scenario(write(tmp_path, BASE + "[start]\ntheta = 3.0\ne_theta = 1.0\n"))
    assert sc.reference_origin()[2] == pytest.approx(4.0 - 2 * math.pi)
