"""What every emulated CiA 402 drive is made of, whatever its PDOs: the device-control
state machine of an axis (`DriveAxis`) and the CANopen node around one or two axes
(`DriveNode`: a python canopen LocalNode for the dictionary, the SDO server and the NMT
slave state, plus EMCY and what NMT does to the axes). The PDO layouts are the drives'
own: plant_sim/cia402_drive.py (one axis per node), plant_sim/cia402_dual.py (two)."""
from __future__ import annotations

import canopen
from canopen.sdo import SdoAbortedError

from . import cia402_profile as p402

SYNC_LOSS_TIMEOUT = 0x2000      # ms, shared by the node's axes
STOP_GAIN = 0x2001              # mN*m per rad/s, shared by the node's axes
STILL_RAD_S = 0.01              # a braking wheel slower than this is taken as stopped


class DriveAxis:
    """One axis: the controlword and target torque in effect, the CiA 402 device-control
    state they lead to, and the torque the axis gives its wheel. Its objects are the
    node's at 0x6000 + `offset` (0x800 for the second axis of a node)."""

    def __init__(self, drive: DriveNode, index: int):
        self.drive = drive
        self.index = index
        self.offset = index * p402.AXIS_OFFSET
        self.state = p402.SWITCH_ON_DISABLED    # NOT READY passes by itself at power-up
        self.cw = 0                  # the controlword in effect
        self.target = 0              # the target torque in effect (per mille)
        self.fault_code = 0

    def _u(self, index: int, sub: int = 0, signed: bool = False) -> int:
        return self.drive._u(index + self.offset, sub, signed)

    @property
    def mode(self) -> int:
        return self._u(p402.MODES_OF_OPERATION, signed=True)

    @property
    def rated_mnm(self) -> int:
        return self._u(p402.RATED_TORQUE)

    @property
    def statusword(self) -> int:
        return p402.STATUSWORD_OF[self.state]

    def apply(self, cw: int) -> None:
        """At a SYNC: act on the controlword (the previous one in effect gives the edge of
        fault reset)."""
        prev, self.cw = self.cw, cw
        st = self.state
        if st == p402.FAULT:
            if cw & p402.CW_FAULT_RESET and not prev & p402.CW_FAULT_RESET:
                self.state = p402.SWITCH_ON_DISABLED
                self.fault_code = 0
                self.drive.emcy(0, self.index)       # error reset
            return
        if st == p402.FAULT_REACTION_ACTIVE or cw & p402.CW_FAULT_RESET:
            return
        if not cw & 0x02:                          # disable voltage
            self.state = p402.SWITCH_ON_DISABLED
        elif cw & 0x06 == p402.CW_QUICK_STOP:
            if st == p402.OPERATION_ENABLED:
                self.state = p402.QUICK_STOP_ACTIVE
            elif st in (p402.READY_TO_SWITCH_ON, p402.SWITCHED_ON):
                self.state = p402.SWITCH_ON_DISABLED
        elif cw & 0x0F == p402.CW_SHUTDOWN:
            if st in (p402.SWITCH_ON_DISABLED, p402.SWITCHED_ON, p402.OPERATION_ENABLED):
                self.state = p402.READY_TO_SWITCH_ON
        elif cw & 0x0F == p402.CW_SWITCH_ON:       # also disable operation
            if st in (p402.READY_TO_SWITCH_ON, p402.OPERATION_ENABLED):
                self.state = p402.SWITCHED_ON
        elif cw & 0x0F == p402.CW_ENABLE_OPERATION:
            if st == p402.SWITCHED_ON:
                self.state = p402.OPERATION_ENABLED
            elif st == p402.READY_TO_SWITCH_ON:
                self.state = p402.SWITCHED_ON

    def fault(self, code: int) -> None:
        if self.state in (p402.FAULT, p402.FAULT_REACTION_ACTIVE):
            return
        self.state = p402.FAULT_REACTION_ACTIVE
        self.fault_code = code
        self.drive.emcy(code, self.index)

    def wheel_torque(self, wheel_speed: float) -> float:
        """The torque over the coming period (N*m) for the state in effect."""
        rated = self.rated_mnm
        max_nm = self._u(p402.MAX_TORQUE) * rated / 1e6
        if self.state == p402.OPERATION_ENABLED and self.mode == p402.MODE_CST:
            return max(-max_nm, min(max_nm, self.target * rated / 1e6))
        if self.state in (p402.QUICK_STOP_ACTIVE, p402.FAULT_REACTION_ACTIVE):
            if abs(wheel_speed) < STILL_RAD_S:
                self.state = (p402.SWITCH_ON_DISABLED if self.state == p402.QUICK_STOP_ACTIVE
                              else p402.FAULT)
                return 0.0
            brake = -self.drive._u(STOP_GAIN) / 1000.0 * wheel_speed
            return max(-max_nm, min(max_nm, brake))
        return 0.0


class DriveNode:
    """A CANopen node with `n_axes` CiA 402 axes: the dictionary from its EDS (through
    canopen), SDO and NMT from the library, EMCY, and what leaving OPERATIONAL does. A
    subclass adds its PDOs: on_rpdo, apply_rpdo (at the SYNC), tpdo_frames (after it)."""

    names_axis_in_emcy = False      # a multi-axis node says which axis in EMCY byte 3

    def __init__(self, network: canopen.Network, node_id: int, eds_path, counts_per_rev: int,
                 n_axes: int):
        od = canopen.import_od(str(eds_path), node_id)
        self._cache: dict = {}
        self.node = canopen.LocalNode(node_id, od)
        network.add_node(self.node)
        self.node_id = node_id
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self.axes = [DriveAxis(self, k) for k in range(n_axes)]
        self.counts_per_rev = counts_per_rev
        self._set_resolution()
        self.sync_timeout_ms = self._u(SYNC_LOSS_TIMEOUT)
        self.syncs = 0               # SYNCs since NMT start
        self.last_sync = None        # wall time of the last SYNC
        self.emcy_sent: list[int] = []
        self.bad_rpdo = 0

    def _set_resolution(self) -> None:
        # the emulated drive measures in the plant's encoder counts
        for ax in self.axes:
            self.node.set_data(p402.ENCODER_RESOLUTION + ax.offset, 1,
                               self.counts_per_rev.to_bytes(4, "little"))

    # --- the dictionary ------------------------------------------------------------------

    def _on_write(self, index, subindex, od, data):
        self._cache.clear()                  # stored after this returns; read again then
        for ax in self.axes:
            if index == p402.MODES_OF_OPERATION + ax.offset:
                mode = int.from_bytes(data, "little", signed=True)
                if mode not in (0, p402.MODE_CST):
                    raise SdoAbortedError(0x06090030)     # value range: only CST is supported
                self.node.data_store.setdefault(p402.MODES_DISPLAY + ax.offset, {})[0] = bytes(data)
        self._check_write(index, subindex, data)

    def _on_read(self, index, subindex, od):
        """An SDO read of a statusword: the axis' state now (the dictionary holds none)."""
        for ax in self.axes:
            if index == p402.STATUSWORD + ax.offset:
                return ax.statusword
        return None

    def _check_write(self, index, subindex, data) -> None:
        """A subclass refuses (SdoAbortedError) what its PDOs cannot do."""

    def _u(self, index: int, sub: int = 0, signed: bool = False) -> int:
        """A dictionary value, cached until the next write (canopen's lookup costs ~20 us,
        and the SYNC path reads a handful of values every period)."""
        key = (index, sub, signed)
        v = self._cache.get(key)
        if v is None:
            v = int.from_bytes(self.node.get_data(index, sub), "little", signed=signed)
            self._cache[key] = v
        return v

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    # --- NMT and EMCY -----------------------------------------------------------------------

    def _forget_pdos(self) -> None:
        """A subclass drops what its RPDOs brought since the last SYNC."""

    def left_operational(self) -> None:
        """NMT took the drive out of OPERATIONAL (no more PDOs): power stage off, as with
        abort connection option code 2 (disable voltage); after a reset command, boot."""
        self.syncs = 0
        self.last_sync = None
        self._forget_pdos()
        for ax in self.axes:
            if ax.state not in (p402.FAULT, p402.FAULT_REACTION_ACTIVE):
                ax.state = p402.SWITCH_ON_DISABLED
        if self.node.nmt.state == "INITIALISING":           # reset node / communication
            for ax in self.axes:
                ax.state = p402.SWITCH_ON_DISABLED
                ax.fault_code = 0
            self.node.data_store.clear()
            self._cache.clear()
            self._set_resolution()
            self.node.set_data(SYNC_LOSS_TIMEOUT, 0, self.sync_timeout_ms.to_bytes(2, "little"))
            self.node.nmt.state = "PRE-OPERATIONAL"
            self.node.network.send_message(p402.HEARTBEAT_BASE + self.node_id, b"\x00")

    def emcy(self, code: int, axis: int) -> None:
        """EMCY `code` (0: error reset) of `axis`; the error register says whether any axis
        of the node is in fault (generic + communication/current bits)."""
        register = 0x11 if any(ax.fault_code for ax in self.axes) else 0
        self.node.set_data(0x1001, 0, bytes((register,)), check_writable=False)
        self.node.emcy.send(code, register, bytes((axis,)) if self.names_axis_in_emcy else b"")
        self.emcy_sent.append(code)


def pack(mapping, values) -> bytes:
    """A PDO's bytes from its mapping ((index, sub, bits), ...) and the values in order."""
    out = b""
    for (_, _, bits), v in zip(mapping, values):
        out += (v & ((1 << bits) - 1)).to_bytes(bits // 8, "little")
    return out


def unpack(mapping, data) -> tuple[int, ...] | None:
    """The values of a PDO (signed where the object is, p402.SIGNED_OBJECTS), None if the
    frame's length is not the mapping's."""
    if len(data) * 8 != sum(bits for _, _, bits in mapping):
        return None
    out, at = [], 0
    for index, _, bits in mapping:
        n = bits // 8
        signed = (index - 0x6000) % p402.AXIS_OFFSET + 0x6000 in p402.SIGNED_OBJECTS
        out.append(int.from_bytes(bytes(data[at:at + n]), "little", signed=signed))
        at += n
    return tuple(out)
