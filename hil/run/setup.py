"""An in-process run set up from a scenario, defined once: which clock it needs, the
firmware's config for it (hil.run.fw_config, built directly, not by fw-node's parser), the
firmware (firmware_py, or firmware_c's core through its binding) with the scenario's key,
and the run of the right clock over the right Link (hil.run.core); the table file read and
checked (load_artifact) for all of them.

    own_clock, config = run_config(sc, mode, faults, bitrate)
    fw, key = make_firmware(sc, config, artifact, table=..., firmware="py")
    r = make_run(sc, fw, mode, own_clock=own_clock, faults=faults, bitrate=bitrate, key=key)
"""
from __future__ import annotations

from pathlib import Path

from . import fw_config
from ..errors import UserError

# With bus faults a lost frame is expected, not a hiccup: the plant gives up on a tick soon
FAULTY_LOCKSTEP_TIMEOUT_MS = 50.0


def bitrate_of(sc, bitrate=None):
    """The bus's bitrate: the one given, else the scenario's run.bus_bitrate (0: None)."""
    return (sc.run.bus_bitrate or None) if bitrate is None else bitrate


def run_config(sc, mode: str, faults, bitrate=None):
    """(own_clock, FirmwareConfig). With bus faults the stale guard is twice the faulty
    lockstep timeout, not the clean run's generous one: a silence is a STALE_ENCODER
    (docs/safety.md), not the counts it piled up. In process the firmware's time is
    simulated, never a slow host."""
    own_clock = fw_config.needs_own_clock(sc, faults, bitrate_of(sc, bitrate))
    timeout = FAULTY_LOCKSTEP_TIMEOUT_MS if faults.active else fw_config.LOCKSTEP_TIMEOUT_MS
    return own_clock, fw_config.firmware_config(sc, mode, "realtime" if own_clock else "lockstep",
                                                timeout)


def make_firmware(sc, config, artifact, *, table=None, firmware: str = "py"):
    """(firmware, key): firmware_py's Firmware on the artifact, or ("c") firmware_c's core
    from the table file; the scenario's key set in it (None without key_file)."""
    if firmware == "c":
        fw = c_firmware(table, config, artifact)
    else:
        from firmware_py.controller import Firmware
        fw = Firmware(None, config, artifact=artifact)
    if fw.table_error:
        raise UserError(f"the firmware rejected the table: {fw.table_error}")
    key = None
    if sc.key_file is not None:
        from ..bus.secoc import read_key_file
        key = read_key_file(sc.key_file)
        fw.set_key(key)
    return fw, key


def make_run(sc, fw, mode: str, *, own_clock: bool, link: str = "direct", listeners=(),
             faults=None, bitrate=None, key=None):
    """The run: on the plant's clock (hil.run.clocked) over the bus of bitrate_of(sc, bitrate),
    or in lockstep (hil.run.inprocess) over the `link` ("direct" or "virtual")."""
    if own_clock:
        if key is not None:
            raise UserError("key_file: the bus-timing model (run.bus_bitrate) does not "
                            "authenticate yet; run without run.bus_bitrate")
        from .clocked import clocked_run
        return clocked_run(sc, fw, mode, bitrate=bitrate_of(sc, bitrate), listeners=listeners,
                           faults=faults)
    from .inprocess import lockstep_run
    return lockstep_run(sc, fw, mode, link=link, listeners=listeners, faults=faults, key=key)


def check_table(table) -> Path:
    p = Path(table)
    if not p.is_file():
        raise UserError(f"table {p} not found; build it with `lut-gen build specs/paper_fis.toml -o {p}`")
    return p


def load_artifact(table):
    from firmware_py.lut import load_artifact as _load
    p = check_table(table)
    data = p.read_bytes()
    try:
        art = _load(data)
    except Exception as exc:  # noqa: BLE001 - a bad table is the user's to fix
        raise UserError(f"table {p} is unusable: {exc}") from None
    art.flut_bytes = data       # what the C core reads (the fast engine, hil.engine)
    return art


def c_firmware(table, config, artifact=None):
    """The C core (firmware_c.binding.CFirmware) of the table file; UserError where it
    cannot be built, or for an artifact that is no file's (classical gains set in process)."""
    from firmware_c.binding import CFirmware, available

    from .classical import ScaledClassical
    if isinstance(artifact, ScaledClassical):
        raise UserError("the C firmware reads the table file: classical runs at other gains "
                        "than the table's calibration run on firmware_py")
    ok, why = available()
    if not ok:
        raise UserError(f"the C firmware: {why}")
    fw = CFirmware(check_table(table).read_bytes(), config)
    if fw.table_error:
        raise UserError(f"the C firmware rejected the table {table}: {fw.table_error}")
    return fw
