"""The CAN bus timing model (hil.bus.timing): exact frame lengths, arbitration by lowest id,
a busy bus makes frames wait, an overloaded bus queues and says so; and the in-process run
on it (hil.run.clocked) through `hil run --bus-bitrate`."""
import itertools
import json
import random
from pathlib import Path

import can
import pytest

from hil.bus import timing
from hil.report import metrics
from hil.run import classical, clocked, inprocess, runner
from hil.bus.timing import TimedBus, frame_bits, stuff_bits, stuffed_region
from specfmt.scenario import load_scenario
from specfmt.specfile import SpecError

SMOKE = "scenarios/short_smoke.toml"
CLASSICAL = (20.0, 20.0, 5.0, 30.0)


def test_a_frame_of_zeros_by_hand():
    # id 0x000, DLC 0: SOF + 11 id bits + RTR + IDE + r0 + 4 DLC bits are 19 zeros, and the
    # CRC-15 of zeros is zero: 34 equal bits get a stuff bit after every 5 (the stuff bit
    # starts a run of its own, so the zeros after it need 5 again): 6 stuff bits; then CRC
    # delimiter, ACK, ACK delimiter, 7 EOF and 3 IFS bits: 34 + 6 + 13 = 53
    region = stuffed_region(0x000, b"")
    assert region == [0] * 34
    assert stuff_bits(region) == 6
    assert frame_bits(0x000, b"") == 53


def test_stuff_bits_count_the_stuff_bit_into_the_next_run():
    # 00000 -> stuff 1, then 1111 makes five 1s with the stuff bit -> stuff 0, ...
    assert stuff_bits([0] * 5 + [1] * 4 + [0] * 4 + [1] * 4) == 4
    assert stuff_bits([0, 1] * 20) == 0
    assert stuff_bits([1] * 4) == 0 and stuff_bits([1] * 5) == 1


# Lengths from can-utils' canframelen.c in its exact mode (CFL_EXACT, what `canbusload -e`
# adds up per frame), compiled and fed these frames.
CANFRAMELEN_EXACT = [
    ((0x000, "", False), 53), ((0x7FF, "", False), 50),
    ((0x000, "0000000000000000", False), 127), ((0x7FF, "FFFFFFFFFFFFFFFF", False), 126),
    ((0x110, "0102030405060708", False), 122), ((0x123, "DEADBEEF", False), 81),
    ((0x100, "A5A5A5", False), 73), ((98338420, "", True), 70), ((387682509, "56", True), 77),
]


@pytest.mark.parametrize("frame,bits", CANFRAMELEN_EXACT)
def test_frame_lengths_match_can_utils(frame, bits):
    arb, data, ext = frame
    assert frame_bits(arb, bytes.fromhex(data), extended=ext) == bits


def test_a_random_log_adds_up_to_can_utils_total():
    # 3000 random standard frames (DLC 0..8) after the 7 above: canframelen.c's exact
    # lengths of all 3007 add up to 245748 bits
    r = random.Random(1)
    frames = [(a, bytes.fromhex(d)) for (a, d, ext), _ in CANFRAMELEN_EXACT if not ext]
    for _ in range(3000):
        n = r.randrange(9)
        frames.append((r.randrange(0x800), bytes(r.randrange(256) for _ in range(n))))
    total = sum(frame_bits(a, d) for a, d in frames)
    assert total == 245748
    # and never more than the worst case the bus-load figures use
    assert all(frame_bits(a, d) <= metrics.can_frame_bits_worst(len(d)) for a, d in frames)


def test_the_byte_wise_count_is_the_bit_by_bit_one():
    """frame_bits counts a byte at a time; stuffed_region + stuff_bits walk the bits as the
    docstring says. Frames rich in long runs (0x00, 0xFF, nibbles) and random ones, both id
    lengths, remote frames."""
    r = random.Random(7)
    for _ in range(4000):
        ext, remote = r.random() < 0.3, r.random() < 0.1
        arb, n = r.getrandbits(29 if ext else 11), r.randrange(9)
        pool = (0x00, 0xFF, 0x0F, 0xF0, 0x1F, 0xF8, r.randrange(256))
        data = bytes(r.choice(pool) if r.random() < 0.6 else r.randrange(256) for _ in range(n))
        region = stuffed_region(arb, data, ext, remote, n)
        assert frame_bits(arb, data, ext, remote, n) == len(region) + stuff_bits(region) + 13


def _msg(arb, n=8):
    return can.Message(arbitration_id=arb, data=bytes(n), is_extended_id=False)


def _drain(bus, t=0):
    """Run a TimedBus alone: (id, start_ns, rx_ns) of every frame, in bus order."""
    out = []
    while True:
        if bus.start(t):
            continue
        nxt = bus.next_ns()
        if nxt is None:
            return out
        t = nxt
        if bus._current is not None and t == bus._current[3]:
            _, m, start, rx = bus.complete(t)
            out.append((m.arbitration_id, start, rx))


def test_arbitration_lowest_id_first_and_back_to_back():
    bus = TimedBus(1_000_000)
    for src, arb in (("a", 0x300), ("b", 0x100), ("c", 0x200), ("a", 0x100)):
        bus.queue(src, _msg(arb), 0)
    sent = _drain(bus)
    assert [a for a, _, _ in sent] == [0x100, 0x100, 0x200, 0x300]
    # each starts when the last one's intermission ends; received 3 bits before that
    t = 0
    for arb, start, rx in sent:
        bits = frame_bits(arb, bytes(8))
        assert start == t and rx == start + (bits - 3) * 1000
        t = start + bits * 1000


def test_a_frame_waits_while_the_bus_is_busy_and_does_not_preempt():
    bus = TimedBus(500_000)
    bus.queue("a", _msg(0x400), 0)
    assert bus.start(0)
    bus.queue("b", _msg(0x001), 10_000)          # during the 0x400 frame
    assert not bus.start(10_000)
    sent = _drain(bus, 10_000)
    assert [a for a, _, _ in sent] == [0x400, 0x001]
    first_bits = frame_bits(0x400, bytes(8))
    assert sent[1][1] == first_bits * 2000       # 2 us a bit at 500 kbit/s
    assert bus.max_wait_ns[0x001] == first_bits * 2000 - 10_000


def test_a_bus_over_100_percent_queues_and_reports_it():
    bus = TimedBus(125_000)
    t = 0
    for k in range(200):                          # 2 frames every ms: ~1.9x capacity
        t = k * 1_000_000
        while True:
            nxt = bus.next_ns()
            if nxt is None or nxt > t:
                break
            if bus._current is not None and nxt == bus._current[3]:
                bus.complete(nxt)
            else:
                bus.start(nxt)
        bus.queue("a", _msg(0x110), t)
        bus.queue("b", _msg(0x100, 6), t)
        bus.start(t)
    rep = bus.report(t + 1_000_000)
    assert rep["overloaded"]
    assert rep["offered_load"] > 1.5 and rep["busy_fraction"] <= 1.0
    assert rep["still_queued"] > 100 and rep["max_queue"] >= rep["still_queued"]
    # the higher id loses every arbitration: its frames wait longest
    assert rep["max_wait_us"]["WHEEL_ENC"] > 50_000


@pytest.fixture(scope="module")
def smoke():
    return load_scenario(SMOKE)


def _clocked(sc, bitrate, faults=None):
    from firmware_py.controller import Firmware
    art = classical.ScaledClassical(None, CLASSICAL, vehicle=sc.vehicle)
    fw = Firmware(None, runner.firmware_config(sc, "classical", "realtime"), artifact=art)
    r = clocked.clocked_run(sc, fw, "classical", bitrate=bitrate, faults=faults)
    r.run()
    return r


def test_without_a_bitrate_the_plant_clock_gives_the_lockstep_bytes(smoke):
    art = classical.ScaledClassical(None, CLASSICAL, vehicle=smoke.vehicle)
    lock, _, _ = runner.simulate(smoke, "classical", artifact=art)
    r = _clocked(smoke, None)
    assert r.torque_frames()[:smoke.n_ticks] == lock.torque_frames()[:smoke.n_ticks]
    assert r.plant.summary()["misses"] == 0


def test_at_1_mbit_the_recorder_shows_the_bus_and_nothing_is_late(smoke):
    r = _clocked(smoke, 1_000_000)
    assert r.plant.summary()["misses"] == 0 and r.plant.plant.tick == smoke.n_ticks
    msgs = r.messages
    # frames are stamped when received: no two overlap on the bus
    for a, b in itertools.pairwise(msgs):
        assert b.timestamp * 1e9 - a.timestamp * 1e9 >= timing.message_bits(b) * 1000 - 1
    # POSE_FIX (0x120) and WHEEL_ENC (0x110) are queued at the same instant: WHEEL_ENC
    # wins, and then the torque it triggers (0x100) beats the waiting POSE_FIX too
    names = [m.arbitration_id for m in msgs]
    i = names.index(0x120)
    assert names[i - 2:i] == [0x110, 0x100]
    rep = r.bus_report()
    assert 0.15 < rep["busy_fraction"] < 0.35 and not rep["overloaded"]


def test_an_overloaded_bus_makes_the_loop_miss_and_is_reported(smoke, tmp_path, capsys):
    art = classical.ScaledClassical(None, CLASSICAL, vehicle=smoke.vehicle)
    res = runner.run_inprocess(SMOKE, "classical", artifact=art, out=tmp_path, bitrate=125_000)
    m = json.loads((tmp_path / "metrics.json").read_text())
    bt = m["bus_timing"]
    assert bt["overloaded"] and bt["offered_load"] > 1 and bt["still_queued"] > 0
    assert m["timing"]["deadline_misses"] > smoke.n_ticks // 2
    assert "did not carry the traffic" in capsys.readouterr().err
    assert res["metrics"]["clock"] == "plant clock"


def test_bus_bitrate_is_a_scenario_field(tmp_path):
    text = Path(SMOKE).read_text().replace("duration_s = 2.0", "duration_s = 2.0\nbus_bitrate = 500000", 1)
    p = tmp_path / "s.toml"
    p.write_text(text)
    assert load_scenario(p).run.bus_bitrate == 500000
    p.write_text(text.replace("500000", "5"))
    with pytest.raises(SpecError, match="bus_bitrate"):
        load_scenario(p)


def test_hil_run_bus_bitrate_flag_is_checked(tmp_path, capsys):
    from hil.cli import main
    rc = main(["run", "--scenario", SMOKE, "--interface", "virtual", "--bus-bitrate", "5",
               "--out", str(tmp_path)])
    assert rc == 2 and "--bus-bitrate" in capsys.readouterr().err


def test_recorded_logs_report_the_exact_load_beside_the_worst_case(smoke, tmp_path):
    from hil.report import buslog
    art = classical.ScaledClassical(None, CLASSICAL, vehicle=smoke.vehicle)
    runner.run_inprocess(SMOKE, "classical", artifact=art, out=tmp_path)
    msgs = buslog.read_log(tmp_path / "bus.log")
    load = buslog.bus_load_per_tick(msgs, smoke.n_ticks, smoke.control_period_s)
    assert 0.5 * load["bus_load"] < load["bus_load_exact"] < load["bus_load"]
    assert buslog.exact_bits(msgs) == sum(timing.message_bits(m) for m in msgs)
