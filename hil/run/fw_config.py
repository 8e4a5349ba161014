"""The firmware's configuration for a scenario, defined once: the settings the harness gives
fw-node (the scenario's [firmware] table, its telemetry period, the lockstep's own guards),
as fw-node flags for a process (hil.run.runner.firmware_flags) and as the FirmwareConfig they
parse to, built directly, for the in-process runs and the float oracle.

A [firmware] key is a fw-node flag's name with underscores: a FirmwareConfig field (an
integer, in its CONFIG_BOUNDS), or pose_gain / pose_gain_theta (decimal gains 0..1, the
flags that set pose_gain_q16 / pose_gain_theta_q16). Keys of fw-node's other flags (the
bus, the CiA 402 profile) configure the process only.
"""
from __future__ import annotations

import dataclasses
import math

from firmware_py import fx
from firmware_py.config import CONFIG_BOUNDS, FirmwareConfig
from firmware_py.codes import MODE_NAMES

from ..errors import UserError

# Lockstep: the plant waits this long for a tick's TORQUE_CMD before counting a miss. Wall
# time means nothing in lockstep, so the guard is generous (a slow sandbox, a loaded
# machine must not change the run); the firmware's stale-encoder guard is set to twice it.
LOCKSTEP_TIMEOUT_MS = 2000.0
DECIMAL_GAINS = {"pose_gain": "pose_gain_q16", "pose_gain_theta": "pose_gain_theta_q16"}
# fw-node's flags that configure the process, not the FirmwareConfig (its bus, table, trace,
# key, the CiA 402 profile): a [firmware] key may name them, the in-process runs ignore them.
# Listed here rather than read off fw-node's parser; a test holds the list to `fw-node --help`.
PROCESS_FLAGS = frozenset({
    "allow_no_table", "auth_fail_limit", "auth_lockout_ms", "auth_window_ms", "axes_per_node",
    "bitrate", "channel", "enable_timeout_us", "expect_spec_sha256", "freshness_file",
    "interface", "key_file", "node_ids", "polarity", "profile", "rated_torque_mnm",
    "sdo_timeout_us", "sync", "table", "tpdo_timeout_us", "trace", "velocity_every"})


def settings(sc, clock: str = "lockstep",
             lockstep_timeout_ms: float = LOCKSTEP_TIMEOUT_MS) -> dict:
    """{fw-node setting: value} for the scenario, in flag order: the telemetry period, the
    lockstep's guards unless the scenario sets them, then its [firmware] table."""
    out = {"telemetry_every": sc.run.telemetry_every}
    fw = dict(sc.firmware)
    if clock == "lockstep" and "stale_ticks" not in fw:
        period_ms = sc.control_period_s * 1e3
        out["stale_ticks"] = int(math.ceil(2 * lockstep_timeout_ms / period_ms))
    if clock == "lockstep" and "lag_ticks" not in fw:
        # the plant is the clock: the firmware's own clock says nothing about its ticks (a
        # lockstep loop may run at a tenth of real time)
        out["lag_ticks"] = 0
    for key, val in sorted(fw.items()):
        out[key] = int(val) if float(val).is_integer() else val
    return out


def firmware_config(sc, mode: str, clock: str = "lockstep",
                    lockstep_timeout_ms: float = LOCKSTEP_TIMEOUT_MS) -> FirmwareConfig:
    """The FirmwareConfig a fw-node process given settings(sc, clock) as flags runs with.
    A value fw-node would refuse is a UserError naming the scenario and the key."""
    fields = {f.name for f in dataclasses.fields(FirmwareConfig)} - {"mode", "ref_end"}
    kw = {"mode": MODE_NAMES.index(mode)}
    where = f"{getattr(sc, 'path', 'scenario')}: [firmware]"
    for key, val in settings(sc, clock, lockstep_timeout_ms).items():
        if key in DECIMAL_GAINS:
            field = DECIMAL_GAINS[key]
            if field in kw:
                raise UserError(f"{where} {key}: give it or {field}, not both")
            try:
                q = fx.parse_fixed(str(val), 16)
            except ValueError as exc:
                raise UserError(f"{where} {key}: {exc}") from None
            if not 0 <= q <= fx.ONE_Q16:
                raise UserError(f"{where} {key}: {val} is outside 0..1")
            kw[field] = q
        elif key in fields:
            lo, hi, _ = CONFIG_BOUNDS[key]
            if not isinstance(val, int) or not lo <= val <= hi:
                raise UserError(f"{where} {key}: {val!r} is not an integer in {lo}..{hi}")
            if key in kw:
                raise UserError(f"{where} {key}: give it or its decimal gain, not both")
            kw[key] = val
        elif key not in PROCESS_FLAGS:
            raise UserError(f"{where} {key}: not a fw-node setting (fw-node --help)")
    return FirmwareConfig(**kw)


def needs_own_clock(sc, faults=None, bitrate=None) -> bool:
    """Does the in-process run need the plant on its own clock (hil.run.clocked)? With a bus
    bitrate, or a delay fault: in lockstep a delay only stretches time. (Here, below the
    runner, so that the fast engine asks it without importing the runner.)"""
    if bitrate is None:
        bitrate = sc.run.bus_bitrate or None
    return bool(bitrate) or bool(faults is not None and faults.active and faults.delay_ms > 0)
