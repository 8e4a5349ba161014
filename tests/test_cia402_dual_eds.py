"""protocol/dual_wheel_drive.eds, read by the python canopen library, agrees with what the
firmware (--axes-per-node 2) packs, unpacks, writes and checks, and with what the drive
emulation (plant_sim/cia402_dual.py) packs and unpacks: the mappings as tuples, and frames
of each side decoded and encoded by canopen's own PDO maps built from the EDS."""
from __future__ import annotations

import canopen
import pytest

from firmware_py import cia402 as fw
from plant_sim import cia402_profile as dp
from plant_sim.cia402_device import pack, unpack
from plant_sim.cia402_dual import DUAL_EDS
from specfmt.vehicle import load_vehicle

NODE = 5
# every axis object either side uses, as axis A's index
AXIS_OBJECTS = (0x6040, 0x6041, 0x605A, 0x605E, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072,
                0x6076, 0x6077, 0x608F, 0x6502)


@pytest.fixture(scope="module")
def od():
    return canopen.import_od(str(DUAL_EDS), node_id=NODE)


@pytest.fixture(scope="module")
def pdo_maps(od):
    """canopen's PDO maps of the EDS (a RemoteNode on an unconnected network)."""
    net = canopen.Network()
    node = canopen.RemoteNode(NODE, od)
    net.add_node(node)
    node.rpdo.read(from_od=True)
    node.tpdo.read(from_od=True)
    return {"RPDO1": node.rpdo.map[1], "RPDO2": node.rpdo.map[2],
            "TPDO1": node.tpdo.map[1], "TPDO2": node.tpdo.map[2]}


def encode(pdo_map, values) -> bytes:
    """The frame canopen packs for these values of the map's objects."""
    pdo_map.data = bytearray(len(pdo_map.data))     # a map that received holds bytes
    for var, v in zip(pdo_map.map, values):
        var.raw = v
    return bytes(pdo_map.data)


def mapping(od, index):
    rec = od[index]
    return tuple((v >> 16, (v >> 8) & 0xFF, v & 0xFF)
                 for v in (rec[sub].default for sub in range(1, rec[0].default + 1)))


@pytest.mark.parametrize("map_index,fw_mapping,drive_mapping", [
    (0x1600, fw.DUAL_RPDO1_MAPPING, dp.DUAL_RPDO1_MAPPING),
    (0x1601, fw.DUAL_RPDO2_MAPPING, dp.DUAL_RPDO2_MAPPING),
    (0x1A00, fw.DUAL_TPDO1_MAPPING, dp.DUAL_TPDO1_MAPPING),
    (0x1A01, fw.DUAL_TPDO2_MAPPING, dp.DUAL_TPDO2_MAPPING)])
def test_pdo_mappings_are_the_firmwares_and_the_drives(od, map_index, fw_mapping, drive_mapping):
    assert mapping(od, map_index) == fw_mapping == drive_mapping
    for index, _, bits in fw_mapping:
        assert od[index].pdo_mappable and len(od[index]) == bits, hex(index)


def test_the_cycle_is_one_4_byte_rpdo_and_one_8_byte_tpdo(od):
    assert sum(b for _, _, b in fw.DUAL_RPDO1_MAPPING) == 32
    assert sum(b for _, _, b in fw.DUAL_TPDO2_MAPPING) == 64
    assert [i for i, _, _ in fw.DUAL_RPDO1_MAPPING] == [0x6071, 0x6871]
    assert [i for i, _, _ in fw.DUAL_TPDO2_MAPPING] == [0x6064, 0x6864]


def test_cob_ids_and_transmission_types(od, pdo_maps):
    ids = fw.cob_ids(NODE, 2)
    assert {k: m.cob_id for k, m in pdo_maps.items()} == {
        "RPDO1": ids["RPDO1"], "RPDO2": ids["RPDO2"], "TPDO1": ids["TPDO1"], "TPDO2": ids["TPDO2"]}
    assert (ids["RPDO2"], ids["TPDO1"], ids["TPDO2"]) == (
        dp.RPDO2_BASE + NODE, dp.TPDO1_BASE + NODE, dp.TPDO2_BASE + NODE)
    assert od[0x1014].default == ids["EMCY"] and od[0x1005].default == fw.SYNC_ID
    # synchronous RPDOs, positions every SYNC, statuswords synchronous acyclic (on a change)
    assert {k: m.trans_type for k, m in pdo_maps.items()} == {
        "RPDO1": 1, "RPDO2": 1, "TPDO1": 0, "TPDO2": 1}
    assert all(m.enabled for m in pdo_maps.values())
    # device control has the higher priority of the two TPDOs (it must not queue behind
    # the positions that close the firmware's cycle)
    assert ids["TPDO1"] < ids["TPDO2"]


def test_axis_b_objects_are_axis_a_at_0x800(od):
    for index in AXIS_OBJECTS:
        a, b = od[index], od[index + fw.AXIS_OFFSET]
        assert b.name == a.name, hex(index)
        if hasattr(a, "subindices"):
            assert [(s.name, s.data_type, s.default) for s in a.values()] == \
                [(s.name, s.data_type, s.default) for s in b.values()], hex(index)
        else:
            assert (b.data_type, b.writable, b.readable, b.pdo_mappable, b.default) == \
                (a.data_type, a.writable, a.readable, a.pdo_mappable, a.default), hex(index)
    assert dp.AXIS_OFFSET == fw.AXIS_OFFSET == 0x800


def test_a_multiple_device_module_of_two_cst_drives(od):
    assert od[0x1000].default == 0xFFFF0192            # more than one device, the first 402
    assert od[0x67FF].default == od[0x6FFF].default == 0x00020192
    assert od[0x6502].default & od[0x6D02].default & (1 << 9)     # CST on both axes


def test_every_object_the_firmware_configures_exists_with_its_size(od):
    m = fw.Cia402Master(fw.Cia402Config(axes_per_node=2))
    (drive,) = m.drives
    touched = set()
    for kind, index, sub, value, size in drive.steps:
        obj = od[index] if sub == 0 and not hasattr(od[index], "subindices") else od[index][sub]
        assert len(obj) == 8 * size, f"0x{index:04X}:{sub}"
        assert obj.writable if kind == "write" else obj.readable, f"0x{index:04X}:{sub}"
        touched.add(index)
    # both axes are configured and checked, the statuswords read
    for index in (0x6060, 0x6072, 0x6061, 0x6076, 0x608F, 0x6041):
        assert {index, index + 0x800} <= touched, hex(index)
    assert fw.TPDO2_COMM not in touched            # no velocity PDO rate to set


def test_firmware_frames_decode_in_canopen(pdo_maps):
    r1 = pdo_maps["RPDO1"]
    cob, data = fw.dual_rpdo1_frame(NODE, -1500, 733)
    r1.on_message(cob, data, 0)
    assert cob == r1.cob_id and [v.raw for v in r1.map] == [-1500, 733]
    r2 = pdo_maps["RPDO2"]
    cob, data = fw.dual_rpdo2_frame(NODE, 0x0F, 0x80)
    r2.on_message(cob, data, 0)
    assert cob == r2.cob_id and [v.raw for v in r2.map] == [0x0F, 0x80]


@pytest.mark.parametrize("positions", [(0, 1), (-1, 1 << 20), (-(1 << 31), (1 << 31) - 1)])
def test_canopen_tpdos_parse_in_the_firmware(pdo_maps, positions):
    assert fw.parse_dual_tpdo1(encode(pdo_maps["TPDO1"], (0x0237, 0x0218))) == (0x0237, 0x0218)
    data = encode(pdo_maps["TPDO2"], positions)
    assert fw.parse_dual_tpdo2(data) == positions
    assert fw.parse_dual_tpdo2(data[:6]) is None


def test_the_drive_emulations_frames_as_canopen_packs_them(pdo_maps):
    t1, t2 = pdo_maps["TPDO1"], pdo_maps["TPDO2"]
    for m, mp, values in ((t1, dp.DUAL_TPDO1_MAPPING, (0x0240, 0x0237)),
                          (t2, dp.DUAL_TPDO2_MAPPING, (-7, (1 << 31) - 1))):
        m.on_message(m.cob_id, pack(mp, values), 0)
        assert tuple(v.raw for v in m.map) == values
    for name, mp, values in (("RPDO1", dp.DUAL_RPDO1_MAPPING, (-1500, 1)),
                             ("RPDO2", dp.DUAL_RPDO2_MAPPING, (0x06, 0x8F))):
        assert unpack(mp, encode(pdo_maps[name], values)) == values
    assert unpack(dp.DUAL_RPDO1_MAPPING, b"\0\0\0") is None


def test_the_mapping_is_fixed_in_the_emulated_drive():
    """The EDS declares the PDO parameters read-only: the drive answers a remapping with an
    SDO abort instead of silently sending something else."""
    from plant_sim.cia402_drive import _Outbox
    from plant_sim.cia402_dual import DualAxisDrive
    net = canopen.Network(_Outbox())
    d = DualAxisDrive(net, NODE, DUAL_EDS, 65536)
    net.notify(0x600 + NODE, bytearray(fw.sdo_download(NODE, 0x1A01, 1, 0x606C0020, 4)[1]), 0)
    kind, index, sub, _ = fw.parse_sdo_response(net.bus.frames[-1][1])
    assert (kind, index, sub) == ("abort", 0x1A01, 1)
    assert int.from_bytes(d.node.get_data(0x1A01, 1), "little") == 0x60640020


def test_default_scaling_is_the_vehicle_spec(od):
    v = load_vehicle()
    cfg = fw.Cia402Config(axes_per_node=2)
    for off in (0, fw.AXIS_OFFSET):
        assert od[fw.RATED_TORQUE + off].default == cfg.rated_torque_mnm
        assert od[fw.MAX_TORQUE + off].default == cfg.max_torque_permille
        assert od[fw.ENCODER_RESOLUTION + off][1].default == cfg.counts_per_rev == v.counts_per_rev
    assert cfg.max_torque_permille * cfg.rated_torque_mnm == round(v.torque_limit_nm * 1e6)
    assert od[0x2000].default == round(v.watchdog_ms)    # one SYNC watchdog for both axes
