"""The CANopen CiA 402 drive profile: the firmware as the master of the wheel drives in
cyclic synchronous torque mode (CST, 0x6060 = 10). Integer-only, like the rest of firmware_py.

This is an adapter around the controller core (`controller.Firmware`), not a second
controller: the drives' position actual values (0x6064, int32 counts) become the encoder
counts of one control tick, and the tick's wheel torques (Q16 N*m) become the target
torques (0x6071, per mille of the rated torque 0x6076). The harness frames of
protocol/robot.dbc (reference segments, FW_CMD, POSE_FIX, FW_STATUS, telemetry) stay on the
same bus and go to and from the core unchanged.

Two layouts (`Cia402Config.axes_per_node`), each with its object dictionary, checked by
tests/test_cia402_eds.py and tests/test_cia402_dual_eds.py:

One axis per node, two drives (protocol/wheel_drive.eds), each:
    RPDO1 0x200+id  controlword 0x6040 (u16), target torque 0x6071 (i16)    every SYNC
    TPDO1 0x180+id  statusword 0x6041 (u16), position actual 0x6064 (i32)   every SYNC
    TPDO2 0x280+id  velocity actual 0x606C (i32, counts/s)                  every Nth SYNC

Two axes on one drive (protocol/dual_wheel_drive.eds; axis A the right wheel, axis B the
left, its objects at +0x800):
    RPDO1 0x200+id  target torque 0x6071, 0x6871 (i16 each)                 every SYNC
    TPDO2 0x280+id  position actual 0x6064, 0x6864 (i32 each)               every SYNC
    RPDO2 0x300+id  controlword 0x6040, 0x6840                 when either changes
    TPDO1 0x180+id  statusword 0x6041, 0x6841        at the SYNC after either changed
  The drive keeps the controlword in effect until another comes, so device control costs
  nothing while nothing changes; the statusword PDO's lower COB-ID puts a state change
  ahead of the positions that close the cycle. No velocity PDO.

Both: EMCY 0x080+id (error code u16, error register u8, 5 bytes vendor data; a dual-axis
drive names the axis in the first of them), SDO 0x600+id / 0x580+id, expedited only
(every object used fits 4 bytes).

Start-up (`Cia402Master`): per node an SDO sequence writes, for each of its axes, 0x6060 =
10 and the max torque 0x6072, and the cycle period 0x1006 (one axis per node: also the
TPDO2 rate 0x1801:02), and reads back 0x6061 (must be 10), the rated torque 0x6076 and the
encoder resolution 0x608F (must equal the calibration: a drive that disagrees would be
driven with the wrong scale, so it is refused with a message naming the object); a
dual-axis drive's statuswords are read last (their PDO only comes on a change). Unanswered
SDOs are retried (a drive that boots later is waited for). Then NMT start (0x01) for each
node, and the SYNC producer runs.

The clock: the firmware is the SYNC producer. Each cycle: SYNC; the drives sample and
answer with their PDOs; when every drive's position PDO of that SYNC is in, one control
tick runs and the RPDOs go out; FW_CMD frames received during the cycle are handed
to the core after the RPDOs, so that an ARM takes effect from the next SYNC on (the plant
emulation starts its scenario clock on the first SYNC after FW_STATUS(ARMED): both sides
count the same tick 0). With `lockstep=True` the drives' answers pace the SYNC: the next
one goes out when a cycle is complete (or after `tpdo_timeout_us`), at once while ARMED (a
deterministic HIL run as fast as the bus allows), not sooner than one control period later
otherwise. Without it (real drives), SYNC is produced every control period on the clock
given in, and a cycle whose TPDOs are not in by the next SYNC is missed.

Drive state machine (CiA 402 device control, statusword 0x6041): the drives are switched
to OPERATION ENABLED only for an ARM (shutdown 0x06, switch on 0x07, enable operation
0x0F), back to SWITCHED ON on DISARM (disable operation 0x07). ARM/REARM is held until
both axes report OPERATION ENABLED (or `enable_timeout_us` passes: FAULT). Any EMCY with a
non-zero error code, or an axis leaving OPERATION ENABLED while ARMED, puts the core into
FAULT (code FAULT_DRIVE): every target torque is zero from then on and the axes get quick
stop 0x02. REARM sends fault reset 0x80 (a rising edge of bit 7) to faulted axes and
enables them again.

Scaling (all integers from the calibration, `Cia402Config`):
    per mille = round(tau_q16 * 10**6 / (rated_torque_mnm * 2**16)), saturated to
                +-max_torque_permille, by a reciprocal computed once (error < 2**-12 LSB);
    encoder   = (polarity * position_actual) mod 2**counter_bits, the drive's position unit
                being one encoder count (0x608F: counts_per_rev increments per revolution).
"""
# The profile's modules: codec (ids, objects, frames), config (Cia402Config, TorqueScale),
# master (Drive, Axis, Cia402Master), adapter (Cia402Firmware), flags (fw-node's --profile cia402
# flags); its I/O loop is fw-node's one loop (busio.run). The names below are the
# profile's API.
from __future__ import annotations

from .codec import *  # noqa: F403 (the wire constants and frame functions)
from .config import Cia402Config, TorqueScale  # noqa: F401
from .master import Axis, Cia402Master, Drive  # noqa: F401
from .adapter import Cia402Firmware  # noqa: F401
from .flags import SYNC_MODES, add_arguments, config_from_args  # noqa: F401
from ..busio import POLL_MS, run  # noqa: F401 (the one node loop, both profiles)
