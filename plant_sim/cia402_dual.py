"""One emulated CiA 402 drive with both wheels: axis A (objects 0x6000..) the right wheel,
axis B (the same objects at +0x800) the left, on one CANopen node
(protocol/dual_wheel_drive.eds; `plant-sim --profile cia402 --axes-per-node 2`).

Its PDOs, packed and unpacked from the mappings of plant_sim/cia402_profile.py:
  RPDO1  target torques A, B: taken over at the next SYNC (every cycle)
  RPDO2  controlwords A, B: the master sends them when one changes; the pair in effect
         stays until the next, and each SYNC the state machine acts on it, as a drive
         evaluates the controlword object it holds
  TPDO1  statuswords A, B, transmission type 0: at a SYNC, when either differs from the
         last pair sent (and at the first SYNC after NMT start: the master has none yet)
  TPDO2  positions A, B, every SYNC; sent after TPDO1, which also has the higher
         priority, so the master has the state before the positions close its cycle
A SYNC loss or a fault of one axis is reported in EMCY with the axis (0 = A, 1 = B) in the
first manufacturer-specific byte (byte 3)."""
from __future__ import annotations

from pathlib import Path

import canopen

from . import cia402_profile as p402
from .cia402_device import DriveNode, pack, unpack

DUAL_EDS = Path(__file__).resolve().parent.parent / "protocol" / "dual_wheel_drive.eds"


class DualAxisDrive(DriveNode):
    """A dual-axis drive node; `axes` = [A (right wheel), B (left wheel)]."""

    rpdo_bases = (p402.RPDO1_BASE, p402.RPDO2_BASE)
    names_axis_in_emcy = True

    def __init__(self, network: canopen.Network, node_id: int, eds_path, counts_per_rev: int):
        super().__init__(network, node_id, eds_path, counts_per_rev, 2)
        self.rx_torques = None       # RPDO1 received since the last SYNC
        self.rx_cws = None           # RPDO2 received since the last SYNC
        self.cws = None              # the controlwords in effect
        self.sent_sw = None          # the statuswords of the last TPDO1

    def on_rpdo(self, data, base: int) -> None:
        if not self.operational:
            return
        mapping = p402.DUAL_RPDO1_MAPPING if base == p402.RPDO1_BASE else p402.DUAL_RPDO2_MAPPING
        values = unpack(mapping, data)
        if values is None:
            self.bad_rpdo += 1
        elif base == p402.RPDO1_BASE:
            self.rx_torques = values
        else:
            self.rx_cws = values

    def apply_rpdo(self) -> None:
        """At the SYNC: the torques received since the last one, the controlwords in
        effect (new ones if they came)."""
        if self.rx_torques is not None:
            for ax, t in zip(self.axes, self.rx_torques):
                ax.target = t
            self.rx_torques = None
        if self.rx_cws is not None:
            self.cws, self.rx_cws = self.rx_cws, None
        if self.cws is not None:
            for ax, cw in zip(self.axes, self.cws):
                ax.apply(cw)

    def _forget_pdos(self) -> None:
        self.rx_torques = self.rx_cws = self.cws = self.sent_sw = None

    def tpdo_frames(self, samples) -> list[tuple[int, bytes]]:
        """TPDO1 when a statusword changed, then TPDO2, for the samples just taken
        ((position, velocity) of A, of B)."""
        out = []
        sw = tuple(ax.statusword for ax in self.axes)
        if sw != self.sent_sw:
            self.sent_sw = sw
            out.append((p402.TPDO1_BASE + self.node_id, pack(p402.DUAL_TPDO1_MAPPING, sw)))
        out.append((p402.TPDO2_BASE + self.node_id,
                    pack(p402.DUAL_TPDO2_MAPPING, [pos for pos, _ in samples])))
        return out
