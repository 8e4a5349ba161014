"""protocol/wheel_drive.eds, read by the python canopen library, agrees with what the
firmware's CiA 402 profile packs, unpacks, writes and checks, and with the vehicle spec."""
from __future__ import annotations

import canopen
import pytest

from firmware_py import cia402 as p
from plant_sim.cia402_drive import DEFAULT_EDS
from specfmt.vehicle import load_vehicle

NODE = 5


@pytest.fixture(scope="module")
def od():
    return canopen.import_od(str(DEFAULT_EDS), node_id=NODE)


def mapping(od, index):
    rec = od[index]
    n = rec[0].default
    out = []
    for sub in range(1, n + 1):
        v = rec[sub].default
        out.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
    return tuple(out)


@pytest.mark.parametrize("map_index,fw_mapping", [
    (0x1600, p.RPDO1_MAPPING), (0x1A00, p.TPDO1_MAPPING), (0x1A01, p.TPDO2_MAPPING)])
def test_pdo_mappings_are_the_firmwares(od, map_index, fw_mapping):
    assert mapping(od, map_index) == fw_mapping
    for index, sub, bits in fw_mapping:
        obj = od[index]
        assert obj.pdo_mappable, hex(index)
        assert len(obj) == bits, hex(index)            # canopen: size in bits


def test_pdo_lengths_match_the_frames_the_firmware_parses(od):
    assert sum(b for _, _, b in p.TPDO1_MAPPING) == 8 * 6     # parse_tpdo1 wants 6 bytes
    assert sum(b for _, _, b in p.TPDO2_MAPPING) == 8 * 4
    assert sum(b for _, _, b in p.RPDO1_MAPPING) == 8 * 4
    assert len(p.rpdo1_frame(NODE, 0x0F, -1)[1]) == 4


def test_cob_ids_with_the_node_id(od):
    ids = p.cob_ids(NODE)
    assert od[0x1400][1].default == ids["RPDO1"]
    assert od[0x1800][1].default == ids["TPDO1"]
    assert od[0x1801][1].default == ids["TPDO2"]
    assert od[0x1014].default == ids["EMCY"]
    assert od[0x1005].default == p.SYNC_ID
    # synchronous PDOs: RPDO acted on at the SYNC, TPDO1 every SYNC
    assert od[0x1400][2].default == 1 and od[0x1800][2].default == 1


def test_data_types_signedness_and_access(od):
    signed = {p.POSITION_ACTUAL: True, p.VELOCITY_ACTUAL: True, p.TARGET_TORQUE: True,
              p.MODES_OF_OPERATION: True, p.STATUSWORD: False, p.CONTROLWORD: False}
    for index, is_signed in signed.items():
        assert od[index].data_type in (canopen.objectdictionary.SIGNED_TYPES if is_signed
                                       else canopen.objectdictionary.UNSIGNED_TYPES), hex(index)
    assert not od[p.STATUSWORD].writable and od[p.CONTROLWORD].writable
    assert od[p.TARGET_TORQUE].writable and not od[p.POSITION_ACTUAL].writable


def test_every_object_the_firmware_configures_exists_with_its_size(od):
    m = p.Cia402Master(p.Cia402Config(node_ids=(2, 3)))
    for kind, index, sub, value, size in m.drives[0].steps:
        obj = od[index] if sub == 0 and not hasattr(od[index], "subindices") else od[index][sub]
        assert len(obj) == 8 * size, f"0x{index:04X}:{sub}"
        if kind == "write":
            assert obj.writable, f"0x{index:04X}:{sub}"
        else:
            assert obj.readable, f"0x{index:04X}:{sub}"


def test_cst_is_a_supported_mode_and_the_device_is_a_402_drive(od):
    assert od[0x6502].default & (1 << 9)               # bit 9: cyclic synchronous torque
    assert od[0x1000].default & 0xFFFF == 402


def test_default_scaling_is_the_vehicle_spec():
    """The EDS defaults, the profile's defaults and specs/vehicle.toml describe one drive:
    15 N*m torque limit = 1500 per mille of 10 N*m rated; 65536 counts per revolution."""
    od = canopen.import_od(str(DEFAULT_EDS), node_id=NODE)
    v = load_vehicle()
    cfg = p.Cia402Config()
    assert od[p.RATED_TORQUE].default == cfg.rated_torque_mnm
    assert od[p.MAX_TORQUE].default == cfg.max_torque_permille
    assert cfg.max_torque_permille * cfg.rated_torque_mnm == round(v.torque_limit_nm * 1e6)
    assert od[p.ENCODER_RESOLUTION][1].default == cfg.counts_per_rev == v.counts_per_rev
    assert od[0x2000].default == round(v.watchdog_ms)    # SYNC loss timeout = drive watchdog
