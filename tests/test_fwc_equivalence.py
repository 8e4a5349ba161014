"""The C twin of the firmware (firmware_c) against firmware_py, back to back, bit for bit:
every scenario in scenarios/ (fuzzy with each artifact kind, and classical), runs with bus
faults, the fuzzer's frames with an armed stress run beside them, and mangled tables. A
run of the in-process harness records every call into firmware_py and every answer; the
C core, fed the same calls, must give the same frames and trace rows, and end with the
same counters and fault codes. Durations are cut short here; `make fuzz` and
bench/firmware_c.py run the long forms."""
from __future__ import annotations

import random
import struct
import zlib
from pathlib import Path

import pytest

from firmware_c.binding import CFirmware, available, firmware_counters
from firmware_py import controller as ctl
from firmware_py import wire as fw_wire
from hil.run import fw_twin, runner
from hil.studies.fuzz import fuzz_twins
from specfmt.scenario import load_scenario

OK, WHY = available()
pytestmark = pytest.mark.skipif(not OK, reason=f"firmware_c not built: {WHY}")

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
SHORT_S = 1.2


def _build(tmp_path_factory, kind: str) -> bytes:
    from lut_gen.cli import main as lut_main
    out = tmp_path_factory.mktemp(f"table_{kind}") / f"paper_{kind}.flut"
    assert lut_main(["build", str(ROOT / "specs" / "paper_fis.toml"), "-o", str(out),
                     "--kind", kind]) == 0
    return out.read_bytes()


class _Tables(dict):
    """Every artifact kind of the paper's fuzzy system, each built when first asked for
    (rules is the default build, shared with the other test modules)."""

    def __init__(self, paper_flut, factory):
        super().__init__()
        self._flut, self._factory = paper_flut, factory

    def __missing__(self, kind):
        self[kind] = (self._flut.read_bytes() if kind == "rules"
                      else _build(self._factory, kind))
        return self[kind]

    def items(self):
        return [(k, self[k]) for k in ("rules", "surface", "exact")]


@pytest.fixture(scope="module")
def tables(paper_flut, tmp_path_factory) -> dict:
    return _Tables(paper_flut, tmp_path_factory)


def _check_run(sc, mode, table, faults=None):
    rec, _ = fw_twin.record_run(sc, mode, table, faults=faults)
    clock = "realtime" if runner.clocked(sc, faults) else "lockstep"
    c = CFirmware(table, runner.firmware_config(sc, mode, clock))
    if rec.fw.auth is not None:           # a scenario with key_file: both twins keyed
        from hil.bus.secoc import read_key_file
        c.set_key(read_key_file(sc.key_file))
        assert rec.fw.auth.accepted > 0
    assert fw_twin.replay(rec.calls, c) == []
    assert c.counters() == firmware_counters(rec.fw)
    assert c.auth_counters() == (rec.fw.auth and rec.fw.auth.counters())
    assert c.fault_history == rec.fw.fault_history
    return rec


@pytest.mark.parametrize("kind,mode", [("rules", "fuzzy"), ("surface", "fuzzy"),
                                       ("exact", "fuzzy"), ("rules", "classical")])
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_every_scenario_gives_the_same_frames(path, kind, mode, tables):
    sc = load_scenario(path)
    # the faults demo keeps its length (its faults come late); the others are cut short
    sc = sc if sc.name == "faults_demo" else fw_twin.shortened(sc, SHORT_S)
    rec = _check_run(sc, mode, tables[kind])
    ticks = [c for c in rec.calls if c[5] is not None]
    torques = [f for c in rec.calls for f in c[4] if f[0] == fw_wire.TORQUE_CMD]
    assert len(ticks) >= sc.n_ticks - 1 and len(torques) >= len(ticks)
    assert any(f[0] == fw_wire.FW_TELEM_K for c in rec.calls for f in c[4])


@pytest.mark.parametrize("items", [
    {"drop": "0.05", "dup": "0.05", "reorder": "0.05", "corrupt": "0.05"},
    {"delay_ms": "3", "drop": "0.02"},                   # the plant on its own clock
    {"babble": "0x123:300", "silence": "0.6:0.2"},
], ids=("lossy", "delayed", "babble-silence"))
def test_runs_with_bus_faults_give_the_same_frames(items, tables):
    from hil.bus import faults
    sc = fw_twin.shortened(load_scenario(ROOT / "scenarios" / "short_smoke.toml"), 1.5)
    rec = _check_run(sc, "fuzzy", tables["rules"], faults=faults.parse_bus_faults(items, seed=3))
    assert rec.fw.drops + rec.fw.lost + rec.fw.foreign + rec.fw.faults > 0   # faults bit


@pytest.mark.parametrize("kind", ["rules", "surface", "exact", None])
def test_fuzzed_frames_get_the_same_answers(kind, tables):
    res = fuzz_twins(11, 20000 if kind == "rules" else 4000,
                             tables[kind] if kind else None)
    assert res["differences"] == []
    assert res["drops"] > 0 and (kind is None or res["ticks"] > 0)


def _armed_stress(rng, n):
    """Frames that keep the node armed and push its arithmetic: reference segments at the
    wire's extremes, wheels at up to the glitch limit, lost frames (counter jumps), pose
    fixes near and far, re-arms after each fault."""
    from hil.bus import wire
    enc = wire.Encoder()
    er = el = 0
    t = 0
    seq = 0

    def arm():
        nonlocal seq
        yield enc.encode("FW_CMD", CMD=wire.CMD_REARM, MODE=0)
        yield enc.encode("FW_CMD", CMD=wire.CMD_RESET_REF, MODE=0)
        seq = 0
        yield enc.encode("REF_ORIGIN", X=rng.uniform(-100, 100), Y=rng.uniform(-100, 100),
                         TH=rng.uniform(-3, 3))
        for _ in range(rng.randint(1, 4)):
            yield from segment()
        yield enc.encode("FW_CMD", CMD=wire.CMD_ARM, MODE=rng.randrange(2))

    def segment():
        nonlocal seq
        big = rng.random() < 0.5
        yield enc.encode("REF_SEG_A", SEQ=seq, DUR=rng.choice((1, 5, 65535)) if big else 200,
                         V_R=rng.uniform(-7.9, 7.9), W_R=rng.uniform(-7.9, 7.9))
        yield enc.encode("REF_SEG_B", SEQ=seq, A_R=rng.uniform(-7.9, 7.9) if big else 0,
                         ALPHA_R=rng.uniform(-7.9, 7.9) if big else 0)
        seq = (seq + 1) & 0xF

    vr = vl = 0
    for i in range(n):
        if i % 80 == 0:
            for m in arm():
                yield m, t
        t += rng.choice((1000,) * 20 + (1013, 3000))
        r = rng.random()
        if r < 0.8:
            k = rng.choice((1,) * 8 + (2, 5))
            for _ in range(k - 1):
                enc.encode("WHEEL_ENC")               # frames lost on the way
            # wheel speeds (counts per period) in a random walk, now and then a glitch
            vr = max(-60, min(60, vr + rng.randint(-2, 2)))
            vl = max(-60, min(60, vl + rng.randint(-2, 2)))
            glitch = rng.choice((0, 4000, -9000)) if rng.random() < 0.01 else 0
            er = (er + k * vr + glitch) % (1 << 24)
            el = (el + k * vl) % (1 << 24)
            yield enc.encode("WHEEL_ENC", ENC_R=er, ENC_L=el), t
        elif r < 0.9:
            far = rng.random() < 0.2
            yield enc.encode("POSE_FIX", X=rng.uniform(-120, 120) if far else rng.uniform(-.1, .1),
                             Y=rng.uniform(-120, 120) if far else rng.uniform(-.1, .1),
                             TH=rng.uniform(-3.1, 3.1)), t
        elif r < 0.93:
            yield from ((m, t) for m in segment())


@pytest.mark.parametrize("ref_end", ctl.REF_END_POLICIES)
def test_armed_stress_gets_the_same_answers(ref_end, tables):
    cfg = ctl.FirmwareConfig(stale_ticks=1000, lag_ticks=3, ref_end=ref_end, pose_gate_mm=0,
                             pose_spread_ticks=3, speed_window=5, telemetry_every=7,
                             max_counts_per_tick=3000)
    for kind in ("rules", "exact"):
        py, c = ctl.Firmware(tables[kind], cfg), CFirmware(tables[kind], cfg)
        rng = random.Random(ref_end + kind)
        for i, (msg, t) in enumerate(_armed_stress(rng, 6000)):
            d = bytes(msg.data)
            assert c.on_frame(msg.arbitration_id, d, t) == py.on_frame(msg.arbitration_id, d, t), i
            assert c.trace_row() == py.trace_row(), i
            if i % 13 == 0:
                assert c.on_timer(t) == py.on_timer(t), i
        assert c.counters() == firmware_counters(py)
        assert c.fault_history == py.fault_history
        assert py.ticks > 1000 and py.sat.count > 0 and len(set(py.fault_history)) >= 3


def _reseal(b: bytearray) -> bytes:
    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])))
    return bytes(b)


def test_mangled_tables_are_refused_alike(tables):
    """Every mangling of a good table: refused by both (the node DISARMED, fault
    BAD_TABLE) or accepted by both and then answering alike."""
    rng = random.Random(4)
    seen = {True: 0, False: 0}
    for kind, good in tables.items():
        for i in range(60 if kind != "surface" else 15):
            b = bytearray(good)
            op = i % 4
            if op == 0:                                     # truncated or padded
                b = b[:rng.randrange(len(b))] if rng.random() < 0.8 else b + b"\0" * 4
                data = bytes(b)
            elif op == 1:                                   # a flipped bit, CRC left stale
                p = rng.randrange(len(b))
                b[p] ^= 1 << rng.randrange(8)
                data = bytes(b)
            else:                                           # a changed byte, CRC resealed
                p = rng.randrange(64 if op == 2 else len(b) - 4)
                b[p] = rng.randrange(256)
                data = _reseal(b)
            py, c = ctl.Firmware(data), CFirmware(data)
            assert (py.table_error is None) == (c.table_error is None), (kind, i, py.table_error)
            assert c.fault == py.fault and c.state == py.state
            seen[py.table_error is None] += 1
            if py.table_error is None:
                assert fuzz_twins(i, 800, data)["differences"] == []
    assert seen[False] > 50 and seen[True] > 0


def test_wrong_spec_hash_and_foreign_tables_are_refused(tables):
    good = tables["rules"]
    sha = good[20:52]
    assert CFirmware(good, expect_spec_sha256=sha).table_error is None
    other = bytes(32)
    for fw in (ctl.Firmware(good, expect_spec_sha256=other), CFirmware(good, expect_spec_sha256=other)):
        assert fw.table_error and fw.fault == ctl.FAULT_BAD_TABLE
    for data in (None, b"", b"FLUT" + bytes(100)):
        assert ctl.Firmware(data).table_error and CFirmware(data).table_error
    with pytest.raises(ValueError):
        CFirmware(good, ctl.FirmwareConfig(queue_depth=0))


def test_the_in_process_run_steps_the_c_core(paper_flut, tmp_path):
    """hil's in-process runner with firmware "c": the same firmware and plant traces as
    with firmware_py, and the metrics say which firmware ran."""
    import json
    sc = fw_twin.shortened(load_scenario(ROOT / "scenarios" / "short_smoke.toml"), 1.0)
    res = {}
    for which in ("py", "c"):
        out = tmp_path / which
        runner.run_inprocess(sc, "fuzzy", table=paper_flut, out=out, link="direct",
                             firmware=which)
        res[which] = out
    for name in ("fw_trace.csv", "plant_trace.csv"):
        assert (res["c"] / name).read_bytes() == (res["py"] / name).read_bytes()
    metrics = json.loads((res["c"] / "metrics.json").read_text())
    assert "firmware_c" in json.dumps(metrics)
    with pytest.raises(runner.UserError, match="classical runs at other gains"):
        from hil.run.classical import ScaledClassical
        art = runner.load_artifact(paper_flut)
        runner.simulate(sc, "classical", artifact=ScaledClassical(art, (1, 1, 1, 1)),
                        table=paper_flut, firmware="c")


def _rule_base(b: bytes):
    """(offset, count) of a rules/exact table's rule records (7 bytes each)."""
    n_cal = struct.unpack_from("<H", b, 14)[0]
    off = 64 + 3 * 16 + n_cal * 40
    n_pieces, n_rules = struct.unpack_from("<HH", b, off)
    return off + 16 + 3 * 12 + 4 * 24 + n_pieces * 20, n_rules


@pytest.mark.parametrize("kind", ["rules", "exact"])
def test_rule_bases_off_the_grid_get_the_same_answers(kind, tables):
    """firmware_c finds a rule by index when the rule base is the full grid of antecedents
    at fixed strides (as lut-gen writes it) and visits every rule otherwise: the same rules
    reordered, and with one antecedent named twice (another missing), must answer as
    firmware_py does."""
    good = tables[kind]
    off, n = _rule_base(good)
    recs = [good[off + 7 * k: off + 7 * k + 7] for k in range(n)]
    assert len({r[:3] for r in recs}) == n                # the grid, as built
    reordered = bytearray(good)
    reordered[off:off + 7 * n] = b"".join(reversed(recs))
    twice = bytearray(good)
    twice[off + 7 * (n - 1): off + 7 * (n - 1) + 3] = recs[0][:3]
    for data in (_reseal(reordered), _reseal(twice)):
        assert ctl.Firmware(data).table_error is None and CFirmware(data).table_error is None
        res = fuzz_twins(5, 3000, data)
        assert res["differences"] == [] and res["ticks"] > 0


def test_a_wheel_enc_of_the_wrong_length_is_a_counted_length_drop_in_both(tables):
    """As every other malformed frame: dropped with reason "length", not "ignored"."""
    from hil.bus import wire
    cfg = ctl.FirmwareConfig(stale_ticks=1000)
    twins = {"py": ctl.Firmware(tables["rules"], cfg), "c": CFirmware(tables["rules"], cfg)}
    good = wire.Encoder().encode("WHEEL_ENC", ENC_R=5, ENC_L=7)
    for name, fw in twins.items():
        answers = [fw.on_frame(good.arbitration_id, bytes(good.data)[:n], 1000 * n)
                   for n in range(8)]
        k = firmware_counters(fw) if name == "py" else fw.counters()
        assert answers == [[]] * 8 and k["drop_reasons"]["length"] == 8, name
        assert k["drops"] == 8 and k["ignored"] == 0 and k["foreign"] == 0, name
    assert firmware_counters(twins["py"]) == twins["c"].counters()


def test_a_calibration_value_beyond_the_firmwares_range_is_refused_by_both(tables):
    """2**34 kg (2**50 in Q16): firmware_c bounds every calibration value by 2**47 in its Q
    format; firmware_py refuses it too, so both stay DISARMED with BAD_TABLE."""
    b = bytearray(tables["rules"])
    at = bytes(b).index(b"mass_kg\0") + 32           # lut.CALIB: name[24], Q, pad[7], int64
    for raw, refused in ((30 << 16, False), (1 << 50, True), (-(1 << 50), True)):
        b[at:at + 8] = struct.pack("<q", raw)
        data = _reseal(b)
        py, c = ctl.Firmware(data), CFirmware(data)
        assert (py.table_error is not None) == (c.table_error is not None) == refused, raw
        assert py.fault == c.fault == (ctl.FAULT_BAD_TABLE if refused else 0)
