"""The engines of in-process runs: `reference` (hil.run.inprocess: firmware and plant_sim's
PlantNode stepped frame by frame in Python, every frame a python-can Message) and `fast`
(hil/engine/lockstep.c: the same lockstep loop, the C firmware core and plant_sim's model
written again in C, a whole run in one call; ~50x less CPU a tick).

The fast engine is the reference's run, not a model of it: the firmware is the C core
(firmware_c, bit-exact to firmware_py), the plant's float operations are plant_sim's in
the same order, and the link keeps the reference's frame order, so its traces and torque
frames are the reference's bit for bit (tests/test_engine_fast.py, on every scenario).
What it does not carry: bus faults, a plant on its own clock (bitrate, delays), listeners
(log files, live views), python-can's virtual interface, the CiA 402 profile. A run that
needs one of them, or a machine without gcc, runs on the reference engine; `why_not` says
why, and `simulate` says it once per process on stderr.

    from hil import engine
    run, fw, plant = engine.simulate(sc, "fuzzy", artifact)    # runner.simulate's result
"""
from __future__ import annotations

import sys

ENGINES = ("fast", "reference")
DEFAULT = "fast"
_said: set[str] = set()


def table_bytes(artifact) -> bytes | None:
    """The .flut bytes the C core reads for an artifact firmware_py runs: the loaded file's
    (hil.run.runner.load_artifact and hil.studies.tune keep them as `flut_bytes`), with the
    calibration of a ScaledClassical written in; None where there are none (an artifact
    built another way, or a calibration-only one)."""
    from ..run.classical import ScaledClassical
    if isinstance(artifact, ScaledClassical):
        base = artifact._base
        raw = getattr(base, "flut_bytes", None) if base is not None else None
        if raw is None:
            return None
        from .native import with_calibration
        return with_calibration(raw, artifact.calibration)
    return getattr(artifact, "flut_bytes", None)


def why_not(sc, artifact, *, faults=None, bitrate=None, link="direct", listeners=(),
            live=None) -> str:
    """Why this run cannot go on the fast engine ('' if it can)."""
    from ..run.fw_config import needs_own_clock as clocked
    if faults is not None and faults.active:
        return "bus faults run on the reference engine"
    if clocked(sc, faults, bitrate):
        return "a run on the plant's own clock (bus bitrate) runs on the reference engine"
    if link != "direct":
        return f"the {link} link runs on the reference engine"
    if listeners or live is not None:
        return "a run with listeners (log files, live views) runs on the reference engine"
    if table_bytes(artifact) is None:
        return "the artifact has no table bytes for the C core"
    from . import native
    ok, why = native.available()
    if not ok:
        return f"the fast engine is not available ({why})"
    return native.unsupported(sc)


def add_flag(p) -> None:
    """--engine, for the commands whose in-process runs only need traces."""
    p.add_argument("--engine", default=DEFAULT, choices=ENGINES,
                   help="in-process runs on the fast engine (the C firmware core and plant_sim's "
                        "model in C, one call a run; default) or the reference one "
                        "(firmware_py and plant_sim in Python, frame by frame): same traces, "
                        "bit for bit; a run the fast engine cannot carry (bus faults, a bus "
                        "bitrate, --link virtual, no gcc) runs on the reference engine, "
                        "said once on stderr")


def note_fallback(why: str) -> None:
    """One line on stderr per reason and process: the run goes on the reference engine."""
    if why not in _said:
        _said.add(why)
        print(f"hil: engine fast: {why}; running on the reference engine", file=sys.stderr)


class FastRun:
    """What callers of runner.simulate read off a hil.run.core.Run, for a fast run."""

    def __init__(self, sc, result):
        from firmware_py.controller import TRACE_COLUMNS
        self.sc = sc
        self.result = result
        self.link = None
        self.messages = None
        self.interrupted = False
        self.fw = _Counters(result.fw_counters, result.fault_history)
        self.fw_columns = TRACE_COLUMNS

    def torque_frames(self) -> list[bytes]:
        return [bytes(r) for r in self.result.torque]


class _Counters:
    def __init__(self, counters, history):
        self.__dict__.update(counters)
        self.fault_history = history


def simulate(sc, mode: str, artifact, config=None):
    """One lockstep run on the fast engine: (FastRun, fw trace dict, plant trace dict), the
    dicts as runner.simulate gives them (float arrays by column)."""
    import numpy as np

    from firmware_py.controller import TRACE_COLUMNS

    from ..run import fw_config
    from ..report import trace as trace_mod
    from . import native
    if config is None:
        config = fw_config.firmware_config(sc, mode, "lockstep")
    try:
        res = native.run(sc, mode, table_bytes(artifact), config)
    except native.TableRejected as exc:
        from ..errors import UserError
        raise UserError(f"the firmware rejected the table: {exc}") from None
    fw = {c: res.fw_rows[:, i].astype(float) for i, c in enumerate(TRACE_COLUMNS)}
    from plant_sim.model import TickRecord
    cols = {c: i for i, c in enumerate(TickRecord.COLUMNS)}    # lockstep.c's row order
    plant = {c: np.array(res.plant_rows[:, cols[c]], dtype=float) for c in trace_mod.PLANT_COLUMNS}
    return FastRun(sc, res), fw, plant

