"""protocol/robot_layout.json is cantools' reading of protocol/robot.dbc as it is, and the
processes that need no more than ids, lengths, bit layouts and VAL_ tables (the plant) start
without cantools."""
import json

from fresh_imports import modules_after

from specfmt import dbc


def test_the_saved_layout_is_cantools_reading_of_the_dbc():
    saved = json.loads(dbc.LAYOUT_PATH.read_text())
    assert saved["dbc_sha256"] == dbc.dbc_sha256(), \
        "protocol/robot.dbc changed: write its layout anew with `python -m specfmt.dbc`"
    assert {k: v for k, v in saved.items() if k != "dbc_sha256"} == dbc.read_layout(dbc.database())


def test_a_layout_of_another_dbc_is_not_used(tmp_path, monkeypatch):
    stale = json.loads(dbc.LAYOUT_PATH.read_text())
    stale["dbc_sha256"] = "0" * 64
    stale["messages"][0]["frame_id"] += 1
    monkeypatch.setattr(dbc, "LAYOUT_PATH", tmp_path / "robot_layout.json")
    dbc.LAYOUT_PATH.write_text(json.dumps(stale))
    dbc.messages.cache_clear()
    try:
        assert dbc.saved_layout() is None
        first = dbc.database().messages[0]
        assert dbc.frame_id(first.name) == first.frame_id
    finally:
        dbc.messages.cache_clear()


def test_ids_and_value_tables_are_cantools_ones():
    db = dbc.database()
    for m in db.messages:
        assert dbc.frame_id(m.name) == m.frame_id
        assert dbc.message_by_id(m.frame_id).length == m.length
        for s in m.signals:
            assert dbc.choices(m.name, s.name) == {str(n): int(v) for v, n in
                                                   (s.choices or {}).items()}


def test_the_plant_and_the_harness_wire_start_without_cantools():
    loaded = modules_after("import plant_sim.cli, plant_sim.node, plant_sim.wire, hil.bus.wire\n"
                           "plant_sim.wire.Transmitter(); plant_sim.wire.TorqueReceiver()")
    assert "plant_sim.wire" in loaded and "cantools" not in loaded
