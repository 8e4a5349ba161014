"""Bus fault injection: each fault does what it says, and a seed reproduces it."""
import pytest

from hil.errors import UserError
from hil.bus.faults import BusFaults, parse_bus_faults, parse_fault_args


def run(spec_items, n=2000, seed=1, arb_id=0x110, dt=0.001):
    bf = BusFaults(parse_bus_faults(spec_items, seed=seed))
    out = []
    for i in range(n):
        t = i * dt
        bf.offer(t, arb_id, i.to_bytes(4, "little"))
        out += [(t, a, d) for a, d in bf.due(t)]
    out += [(n * dt + 10, a, d) for a, d in bf.due(n * dt + 10)]
    return bf, out


def test_clean_path_delivers_everything_in_order():
    bf, out = run({})
    assert [int.from_bytes(d, "little") for _, _, d in out] == list(range(2000))


def test_drop_rate_and_reproducibility():
    bf, out = run({"drop": "0.1"})
    assert 150 < bf.count.dropped < 250
    assert len(out) == 2000 - bf.count.dropped
    _, again = run({"drop": "0.1"})
    assert again == out
    _, other = run({"drop": "0.1"}, seed=2)
    assert other != out


def test_delay_holds_frames_back():
    _, out = run({"delay_ms": "5"}, n=100)
    first_t, _, first = out[0]
    assert int.from_bytes(first, "little") == 0 and first_t >= 0.005 - 1e-12


def test_dup_and_reorder_and_corrupt():
    bf, out = run({"dup": "0.05"})
    assert len(out) == 2000 + bf.count.duplicated > 2000
    bf, out = run({"reorder": "0.05"})
    seq = [int.from_bytes(d, "little") for _, _, d in out]
    assert sorted(seq) == list(range(2000)) and seq != list(range(2000))
    assert bf.count.reordered > 0
    bf, out = run({"corrupt": "0.05"})
    changed = sum(int.from_bytes(d, "little") != i for i, (_, _, d) in enumerate(out))
    assert changed == bf.count.corrupted > 0


def test_silence_window_and_id_filter():
    bf, out = run({"silence": "0.5:0.25"})
    assert bf.count.silenced == 250
    assert all(not (0.5 <= t < 0.75) for t, _, _ in out)
    bf, out = run({"drop": "1", "ids": "0x100"})      # other ids pass untouched
    assert len(out) == 2000 and bf.count.dropped == 0


def test_babble_floods_a_foreign_id():
    bf, out = run({"babble": "0x7ff:500"}, n=1000)
    foreign = [a for t, a, _ in out if a == 0x7FF and t < 1.0]
    assert 490 <= len(foreign) <= 510


@pytest.mark.parametrize("bad", [{"drop": "2"}, {"drop": "x"}, {"silence": "3"},
                                 {"babble": "0x900:10"}, {"delay_ms": "-1"}])
def test_bad_values_are_user_errors(bad):
    with pytest.raises(UserError):
        parse_bus_faults(bad)


def test_fault_args_parse():
    assert parse_fault_args(["drop=0.1", "silence=1:2"]) == {"drop": "0.1", "silence": "1:2"}
    with pytest.raises(UserError, match="NAME=VALUE"):
        parse_fault_args(["drop"])


def test_babble_can_start_later():
    spec = parse_bus_faults({"babble": "0x001:1000:0.5"})
    assert spec.babble == (0x001, 1000.0) and spec.babble_from_s == 0.5
    bf, out = run({"babble": "0x001:1000:0.5"}, n=1000)
    ts = [t for t, a, _ in out if a == 0x001 and t < 1.0]
    assert ts and min(ts) >= 0.5 and 495 <= len(ts) <= 505
    with pytest.raises(UserError, match="T0"):
        parse_bus_faults({"babble": "0x001:1000:x"})
