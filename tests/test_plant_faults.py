"""Plant-side faults of a scenario's [faults]: encoder jump, pose outliers, torque-limit drop."""
import textwrap

import pytest

from plant_sim import wire
from plant_sim.model import Plant
from plant_sim.node import PlantNode
from specfmt.scenario import load_scenario
from specfmt.specfile import SpecError

BASE = """
[run]
duration_s = {dur}
[reference]
[[reference.segment]]
duration_s = {dur}
v_r = 0.5
[sensors.pose]
rate_hz = 100
seed = 3
{extra}
"""


def scenario(tmp_path, faults="", dur=1.0, extra=""):
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(BASE.format(dur=dur, extra=extra)) + ("\n[faults]\n" + faults if faults else ""))
    return load_scenario(p)


def drive(plant, torque=lambda k: (2.0, 1.5)):
    """Run the plant to the end; per tick (encoder counts, wheel angles, fix, record)."""
    out = []
    while not plant.finished:
        enc, phi, fix = plant.encoder_counts(), plant.wheel_angles(), plant.pose_fix()
        out.append((enc, phi, fix, plant.step(*torque(plant.tick))))
    return out


def test_encoder_jump_shows_in_counts_not_in_the_wheel(tmp_path):
    clean = drive(Plant(None, scenario(tmp_path)))
    sc = scenario(tmp_path, 'encoder_jump = { at_s = 0.25, counts = -1000, wheel = "left" }')
    plant = Plant(None, sc)
    faulty = drive(plant)
    mod = 1 << sc.vehicle.counter_bits
    for k, ((ec, pc, _, _), (ef, pf, _, _)) in enumerate(zip(clean, faulty)):
        assert pf == pc                                   # the wheel did not move for it
        assert ef[0] == ec[0]                             # the right counter untouched
        assert ef[1] == (ec[1] + (-1000 if k >= 250 else 0)) % mod, k
    assert plant.fault_counts()["encoder_jumps"] == 1


def test_encoder_jump_array_form_and_several_jumps(tmp_path):
    sc = scenario(tmp_path, "encoder_jump = [0.1, 500]")
    assert [(j.at_s, j.counts, j.wheel) for j in sc.faults.encoder_jumps] == [(0.1, 500, "right")]
    sc = scenario(tmp_path, 'encoder_jump = [[0.1, 7], { at_s = 0.2, counts = 9, wheel = "both" }]')
    plant = Plant(None, sc)
    base = Plant(None, scenario(tmp_path))
    rows, ref = drive(plant), drive(base)
    mod = 1 << sc.vehicle.counter_bits
    for k in (99, 100, 199, 200, 999):
        r, l = ref[k][0]
        want = (r + (7 if k >= 100 else 0) + (9 if k >= 200 else 0), l + (9 if k >= 200 else 0))
        assert rows[k][0] == (want[0] % mod, want[1] % mod), k
    assert plant.fault_counts()["encoder_jumps"] == 2


def fixes_of(sc):
    """The pose fixes of a run at rest (far from the wire's +-128 m saturation)."""
    return [f for _, _, f, _ in drive(Plant(None, sc), lambda k: (0.0, 0.0)) if f]


def test_pose_outliers_rate_magnitude_and_seed(tmp_path):
    clean = fixes_of(scenario(tmp_path, dur=20.0))
    sc = scenario(tmp_path, "pose_outlier = { probability = 0.2, magnitude_m = 0.5, seed = 11 }", dur=20.0)
    plant = Plant(None, sc)
    fixes = [f for _, _, f, _ in drive(plant, lambda k: (0.0, 0.0)) if f]
    assert len(fixes) == len(clean) == 2000
    lsb = 0.5 * 4096                                       # 0.5 m is exactly 2048 LSB
    moved = 0
    for a, b in zip(clean, fixes):
        dx, dy, dt = b.x_raw - a.x_raw, b.y_raw - a.y_raw, b.th_raw - a.th_raw
        assert dt == 0
        if dx or dy:
            assert abs(dx) == lsb and abs(dy) == lsb       # both axes, exactly M
            moved += 1
    assert moved == plant.fault_counts()["pose_outliers"]
    assert 0.17 < moved / len(fixes) < 0.23                # 2000 draws: sigma ~ 0.009
    signs = {(b.x_raw > a.x_raw, b.y_raw > a.y_raw) for a, b in zip(clean, fixes) if b != a}
    assert len(signs) == 4                                 # independent +-M per axis
    again = fixes_of(sc)
    assert again == fixes
    other = scenario(tmp_path, "pose_outlier = { probability = 0.2, magnitude_m = 0.5, seed = 12 }", dur=20.0)
    assert fixes_of(other) != fixes


def test_pose_outliers_leave_the_noise_stream_alone(tmp_path):
    extra = "noise_xy_m = 0.01\n"
    base = textwrap.dedent(BASE).replace("seed = 3\n", "seed = 3\n" + extra)
    p = tmp_path / "n.toml"
    p.write_text(base.format(dur=1.0, extra=""))
    clean = [f for _, _, f, _ in drive(Plant(None, load_scenario(p))) if f]
    p.write_text(base.format(dur=1.0, extra="") +
                 "[faults]\npose_outlier = { probability = 0.5, magnitude_m = 1.0 }\n")
    faulty = [f for _, _, f, _ in drive(Plant(None, load_scenario(p))) if f]
    same = sum(a == b for a, b in zip(clean, faulty))
    # the fixes that are not outliers are exactly the clean ones (same noise draws)
    assert 20 < same < 80
    for a, b in zip(clean, faulty):
        assert b == a or (abs(b.x_raw - a.x_raw) == 4096 and abs(b.y_raw - a.y_raw) == 4096)


@pytest.mark.parametrize("lag", ["", "[drive]\nlag_s = 0.005\n"])
def test_torque_never_exceeds_the_dropped_limit(tmp_path, lag):
    sc = scenario(tmp_path, "torque_limit_drop = { at_s = 0.3, limit_nm = 2.5 }", extra=lag)
    plant = Plant(None, sc)
    # a demand above the vehicle limit, then inside it, then a sign change
    rows = drive(plant, lambda k: (20.0, -20.0) if k < 500 else (4.0, 3.0) if k < 700 else (-1.0, 2.0))
    recs = [r for *_, r in rows]
    before = [r for r in recs if r.tick < 300]
    after = [r for r in recs if r.tick >= 300]
    assert max(abs(r.tau_r) for r in before) > 2.5            # the drop is what limits
    assert all(abs(r.tau_r) <= 2.5 and abs(r.tau_l) <= 2.5 for r in after)
    assert any(abs(r.tau_r) == 2.5 for r in after)
    limited = plant.fault_counts()["torque_limited_ticks"]
    assert 400 <= limited <= 410                               # ticks 300..699 (+ lag tail)
    assert after[-1].tau_r == pytest.approx(-1.0, abs=1e-3)    # below the limit: untouched


def test_torque_drop_flag_and_node_counters(tmp_path):
    sc = scenario(tmp_path, "torque_limit_drop = { at_s = 0.1, limit_nm = 1.0 }\n"
                            "encoder_jump = [0.05, 3]\n"
                            "pose_outlier = { probability = 1.0, magnitude_m = 0.1 }")
    node = PlantNode(sc)
    node.start(0.0)
    node.state = wire.PLANT_RUNNING        # drive the core's plant directly, as the node would
    p = node.plant
    while not p.finished:
        p.pose_fix()
        p.step(3.0, 3.0)
        if p.tick == 150:
            assert p.drive.take_flags() & 2                    # FLAGS bit 1: limited
    s = node.summary()
    assert s["encoder_jumps"] == 1 and s["pose_outliers"] == 100
    assert s["torque_limited_ticks"] == 900


def test_no_faults_same_trace(tmp_path):
    """[faults] absent, inert faults, and bus-only fields give the same plant trace."""
    ref = drive(Plant(None, scenario(tmp_path)))
    for faults in ("drop = 0.1\ndelay_ms = 3\nsilence = [0.5, 0.2]\nids = [0x101, \"0x102\"]\n"
                   "seed = 4\nkill_fw_at_s = 0.5\nbabble = \"0x7ff:500\"",
                   "pose_outlier = { probability = 0.0, magnitude_m = 1.0 }\n"
                   "torque_limit_drop = { at_s = 0.0, limit_nm = 15.0 }"):
        sc = scenario(tmp_path, faults)
        assert repr(drive(Plant(None, sc))) == repr(ref)
    sc = scenario(tmp_path, "drop = 0.1\nsilence = [0.5, 0.2]\nkill_fw_at_s = 0.5\nseed = 4\n"
                            "kill_plant_at_s = 0.25")
    assert sc.bus_faults == {"drop": 0.1, "silence": [0.5, 0.2], "seed": 4}
    assert sc.kill_fw_at_s == 0.5 and sc.kill_plant_at_s == 0.25 and sc.faults.encoder_jumps == ()
    plain = scenario(tmp_path)
    assert plain.bus_faults == {} and plain.kill_fw_at_s is None and plain.faults.pose_outlier is None
    assert plain.kill_plant_at_s is None


@pytest.mark.parametrize("faults,field", [
    ("encoder_jmp = [0.1, 5]", "faults.encoder_jmp"),
    ("encoder_jump = [0.1]", "faults.encoder_jump"),
    ("encoder_jump = [0.1, 0]", "faults.encoder_jump.counts"),
    ("encoder_jump = [0.1, 2.5]", "faults.encoder_jump.counts"),
    ("encoder_jump = [5.0, 10]", "faults.encoder_jump.at_s"),
    ("encoder_jump = [1.0, 10]", "faults.encoder_jump.at_s"),      # = the end of the run
    ("encoder_jump = [-0.1, 10]", "faults.encoder_jump.at_s"),
    ("encoder_jump = [0.1, 16777216]", "faults.encoder_jump.counts"),
    ('encoder_jump = { at_s = 0.1, counts = 5, wheel = "middle" }', "faults.encoder_jump.wheel"),
    ("encoder_jump = { at_s = 0.1, count = 5 }", "faults.encoder_jump.count"),
    ("encoder_jump = [[0.1, 5], { at_s = 0.2 }]", "faults.encoder_jump[1].counts"),
    ("encoder_jump = 3", "faults.encoder_jump"),
    ("pose_outlier = { probability = 1.5, magnitude_m = 1 }", "faults.pose_outlier.probability"),
    ("pose_outlier = { probability = 0.5 }", "faults.pose_outlier.magnitude_m"),
    ("pose_outlier = { probability = 0.5, magnitude_m = 0 }", "faults.pose_outlier.magnitude_m"),
    ("pose_outlier = { probability = 0.5, magnitude_m = 1, seed = -1 }", "faults.pose_outlier.seed"),
    ("pose_outlier = { probability = 0.5, magnitude_m = 1, sigma = 1 }", "faults.pose_outlier.sigma"),
    ("pose_outlier = 0.5", "faults.pose_outlier"),
    ("torque_limit_drop = { at_s = 0.5 }", "faults.torque_limit_drop.limit_nm"),
    ("torque_limit_drop = { at_s = 0.5, limit_nm = 20 }", "faults.torque_limit_drop.limit_nm"),
    ("torque_limit_drop = { at_s = 0.5, limit_nm = -1 }", "faults.torque_limit_drop.limit_nm"),
    ("torque_limit_drop = { limit_nm = 1 }", "faults.torque_limit_drop.at_s"),
    ("drop = true", "faults.drop"),
    ("silence = { t0 = 1 }", "faults.silence"),
    ("ids = [[1]]", "faults.ids"),
    ("delay_ms = nan", "faults.delay_ms"),
    ('kill_fw_at_s = "soon"', "faults.kill_fw_at_s"),
    ("kill_fw_at_s = 9.0", "faults.kill_fw_at_s"),
    ("kill_plant_at_s = -1", "faults.kill_plant_at_s"),
])
def test_bad_faults_fields_name_the_field(tmp_path, faults, field):
    with pytest.raises(SpecError) as info:
        scenario(tmp_path, faults)
    assert info.value.field == field
    assert str(tmp_path / "s.toml") in str(info.value)


def test_pose_outlier_without_pose_fixes_is_an_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(BASE.format(dur=1.0, extra="")).replace("rate_hz = 100", "rate_hz = 0")
                 + "[faults]\npose_outlier = { probability = 0.5, magnitude_m = 1 }\n")
    with pytest.raises(SpecError) as info:
        load_scenario(p)
    assert info.value.field == "faults.pose_outlier"


def test_faults_demo_scenario_loads():
    sc = load_scenario("scenarios/faults_demo.toml")
    assert sc.n_ticks == 3000
    assert sc.faults.pose_outlier.probability == 0.1
    assert sc.faults.torque_limit_drop.limit_nm == 0.8 < sc.vehicle.torque_limit_nm
