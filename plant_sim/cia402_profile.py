"""The CiA 301 / CiA 402 values the emulated drives speak, taken from the standard's own
tables and never from the firmware's: the firmware encodes and decodes with its table
(firmware_py.cia402), the drive with this one, so a wrong entry on either side shows up as
a failed HIL run instead of a silent round trip.

- Device-control states, and the statusword bits that identify them: canopen's CiA 402
  profile (canopen.profiles.p402.State402.SW_MASK). A state is its name there.
- Controlword commands: the same profile's CW_* codes.
- Object indexes (protocol/wheel_drive.eds, protocol/dual_wheel_drive.eds), the dual-axis
  drive's PDO mappings and COB-ID bases (CiA 301 predefined connection set): written out
  here from the standards; tests/test_cia402_profile.py and tests/test_cia402_dual_eds.py
  check them against the EDS files, canopen and the standard's statusword table.
"""
from __future__ import annotations

from canopen.profiles.p402 import OperationMode, State402

# --- device control (CiA 402) ------------------------------------------------------------

NOT_READY = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY_TO_SWITCH_ON = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
FAULT = "FAULT"
STATES = (NOT_READY, SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED,
          QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE, FAULT)

SW_VOLTAGE_ENABLED = 0x0010     # bit 4: the power stage has voltage
SW_REMOTE = 0x0200              # bit 9: the drive takes its commands from the bus
_UNPOWERED = (NOT_READY, SWITCH_ON_DISABLED)

# The statusword a drive reports in each state: the state's identifying bits (the value
# of its (mask, value) in canopen's table), bit 4 once the power stage is on, bit 9 always.
STATUSWORD_OF = {s: State402.SW_MASK[s][1] | SW_REMOTE
                 | (0 if s in _UNPOWERED else SW_VOLTAGE_ENABLED) for s in STATES}

CW_FAULT_RESET = 0x80           # bit 7, acts on its rising edge
CW_QUICK_STOP = State402.CW_QUICK_STOP             # 0x02 under mask 0x06
CW_SHUTDOWN = State402.CW_SHUTDOWN                 # 0x06 under mask 0x0F
CW_SWITCH_ON = State402.CW_SWITCH_ON               # 0x07 under mask 0x0F
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED  # 0x0F under mask 0x0F

MODE_CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE

# --- object dictionary (protocol/wheel_drive.eds, protocol/dual_wheel_drive.eds) ----------

TPDO2_COMM = 0x1801             # sub 2: transmission type (n = every n-th SYNC)
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
ENCODER_RESOLUTION = 0x608F     # sub 1: encoder increments

# CiA 402 multi-axis device: the second axis' objects are the first's + 0x800
AXIS_OFFSET = 0x800

# The dual-axis drive's PDOs, (index, sub-index, bits) in frame order; what the emulation
# packs and unpacks (tests/test_cia402_dual_eds.py holds them against the EDS)
DUAL_RPDO1_MAPPING = ((TARGET_TORQUE, 0, 16), (TARGET_TORQUE + AXIS_OFFSET, 0, 16))
DUAL_RPDO2_MAPPING = ((CONTROLWORD, 0, 16), (CONTROLWORD + AXIS_OFFSET, 0, 16))
DUAL_TPDO1_MAPPING = ((STATUSWORD, 0, 16), (STATUSWORD + AXIS_OFFSET, 0, 16))
DUAL_TPDO2_MAPPING = ((POSITION_ACTUAL, 0, 32), (POSITION_ACTUAL + AXIS_OFFSET, 0, 32))
SIGNED_OBJECTS = (POSITION_ACTUAL, TARGET_TORQUE)    # of either axis

# --- COB-IDs (CiA 301 predefined connection set) ------------------------------------------

NMT_ID = 0x000
SYNC_ID = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
RPDO2_BASE = 0x300
SDO_RX_BASE = 0x600             # client -> server (the drive's SDO requests)
HEARTBEAT_BASE = 0x700          # also the boot-up message

EMCY_SYNC_LOSS = 0x8100         # CiA 301: communication, generic (no SYNC within 0x2000 ms)
