"""The CiA 301 / CiA 402 values the emulated drives speak, taken from the standard's own
tables and never from the firmware's: the firmware encodes and decodes with its table
(firmware_py.cia402), the drive with this one, so a wrong entry on either side shows up as
a failed HIL run instead of a silent round trip.

- Device-control states, and the statusword bits that identify them: canopen's CiA 402
  profile (canopen.profiles.p402.State402.SW_MASK). A state is its name there.
- Controlword commands: the same profile's CW_* codes.
- Object indexes (protocol/wheel_drive.eds) and COB-ID bases (CiA 301 predefined
  connection set): written out here from the standards; tests/test_cia402_profile.py checks
  them against the EDS, canopen and the standard's statusword table.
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

# --- object dictionary (protocol/wheel_drive.eds) -----------------------------------------

TPDO2_COMM = 0x1801             # sub 2: transmission type (n = every n-th SYNC)
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
ENCODER_RESOLUTION = 0x608F     # sub 1: encoder increments

# --- COB-IDs (CiA 301 predefined connection set) ------------------------------------------

NMT_ID = 0x000
SYNC_ID = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
SDO_RX_BASE = 0x600             # client -> server (the drive's SDO requests)
HEARTBEAT_BASE = 0x700          # also the boot-up message

EMCY_SYNC_LOSS = 0x8100         # CiA 301: communication, generic (no SYNC within 0x2000 ms)
