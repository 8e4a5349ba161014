"""Back to back: firmware_py and its C twin (firmware_c) fed the same frames.

A run of the in-process harness records every call into the firmware (frames and timer
calls, with their time) and everything it gave back (frames out, trace row); `replay`
feeds the same calls to another firmware and lists where it answers differently, bit for
bit. This is how the C core is shown to be the controller that was validated in Python:
the plant's closed loop drives firmware_py, the C core must then answer each of those
inputs exactly as firmware_py did. (hil.studies.fuzz.fuzz_twins does the same with the fuzzer's
frames, both firmwares side by side.)
"""
from __future__ import annotations

import dataclasses

FIRMWARES = ("py", "c")


class Recording:
    """A firmware (Firmware or CFirmware) with every call in and out kept, in order:
    ("frame", id, data, now_us, frames out, trace row) or ("timer", None, None, now_us,
    frames out, None)."""

    def __init__(self, fw):
        self.fw = fw
        self.calls: list[tuple] = []

    def on_frame(self, arb_id, data, now_us):
        out = self.fw.on_frame(arb_id, data, now_us)
        self.calls.append(("frame", arb_id, bytes(data), now_us, tuple(out), self.fw.trace_row()))
        return out

    def on_timer(self, now_us):
        out = self.fw.on_timer(now_us)
        self.calls.append(("timer", None, None, now_us, tuple(out), None))
        return out

    def trace_row(self):
        return self.fw.trace_row()

    def __getattr__(self, name):
        return getattr(self.fw, name)


def replay(calls, fw, limit: int = 5) -> list[str]:
    """Feed recorded calls to fw; the first `limit` differences (frames out, trace rows),
    each in one line; [] when fw answered every call bit for bit as the recording."""
    bad = []
    for i, (kind, arb_id, data, now_us, out, row) in enumerate(calls):
        got = fw.on_frame(arb_id, data, now_us) if kind == "frame" else fw.on_timer(now_us)
        got_row = fw.trace_row() if kind == "frame" else None
        if tuple(got) != out:
            bad.append(f"call {i} ({kind} id={arb_id} data={data.hex() if data else ''} "
                       f"t={now_us}): frames {frames_text(got)}, expected {frames_text(out)}")
        elif got_row != row:
            bad.append(f"call {i} ({kind} id={arb_id} t={now_us}): trace row {got_row}, "
                       f"expected {row}")
        if len(bad) >= limit:
            break
    return bad


def frames_text(frames) -> str:
    return "[" + ", ".join(f"0x{a:X}:{bytes(d).hex()}" for a, d in frames) + "]"


def make_firmware(which: str, table_bytes: bytes | None, config, *, artifact=None):
    """firmware_py's Firmware ("py") or the C core ("c", from the table's bytes)."""
    if which == "c":
        from firmware_c.binding import CFirmware
        return CFirmware(table_bytes, config)
    from firmware_py.controller import Firmware
    if artifact is not None:
        return Firmware(None, config, artifact=artifact)
    return Firmware(table_bytes, config)


def record_run(sc, mode: str, table_bytes: bytes, *, faults=None, firmware: str = "py"):
    """One in-process run of scenario sc (lockstep, or on the plant's clock where
    hil.run.runner.clocked says so) with the firmware recorded; returns (recording, run)."""
    from . import setup, runner
    on_clock = runner.clocked(sc, faults)
    cfg = runner.firmware_config(sc, mode, "realtime" if on_clock else "lockstep")
    fw = make_firmware(firmware, table_bytes, cfg)
    key = None
    if sc.key_file is not None and not on_clock:
        from ..bus.secoc import read_key_file
        key = read_key_file(sc.key_file)      # both twins authenticate the scenario's run
        fw.set_key(key)
    rec = Recording(fw)
    r = setup.make_run(sc, rec, mode, own_clock=on_clock, faults=faults, key=key)
    r.run()
    return rec, r


def shortened(sc, duration_s: float):
    """The scenario cut to at most duration_s (its segments and faults as they are)."""
    if sc.run.duration_s <= duration_s:
        return sc
    return dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=duration_s))

