"""The merged per-tick trace of a run (DIR/trace.csv): the plant's true state, the analytic
reference, the true body-frame error, the firmware's estimate, gains and torques, and V0.

Inputs are the two node traces of docs/contracts.md as dicts of column -> array (read from
their CSV files, or collected in-process): the firmware's integers (Q16 of SI) and the
plant's floats (SI)."""
from __future__ import annotations

import csv
import functools
from pathlib import Path

import numpy as np

from firmware_py.controller import TRACE_COLUMNS as FW_COLUMNS  # noqa: F401 (the owners' lists)
from plant_sim.model import TickRecord

from . import lyapunov
from .metrics import wrap_angle

Q16 = 65536.0

# Order of DIR/trace.csv. e_* are the true errors (plant pose vs analytic reference, in the
# robot's body frame), fw_* what the firmware believed; tau_* are the commands the firmware
# sent, tau_*_applied what the drives delivered.
COLUMNS = (
    "tick", "t", "x", "y", "theta", "xr", "yr", "thr", "ex", "ey", "eth",
    "fw_x", "fw_y", "fw_th", "fw_ex", "fw_ey", "fw_eth",
    "kx", "ky", "kth", "kd", "vc", "wc", "v", "omega",
    "tau_r", "tau_l", "tau_r_applied", "tau_l_applied", "slip_vx", "disp_x", "missed",
    "state", "fault", "V0", "V0dot",
)

# The node traces' columns (docs/contracts.md) are their owners': fw-node's trace and the
# plant's TickRecord.
PLANT_COLUMNS = TickRecord.COLUMNS


def read_csv(path, columns=None) -> dict[str, np.ndarray]:
    """A header-first numeric CSV as column -> float64 array. A last row cut off by a node
    that died while writing it (no line end) is left out; any other bad row is an error."""
    path = Path(path)
    with path.open(newline="") as f:
        text = f.read()
    if text and not text.endswith("\n") and "\n" in text:
        text = text[:text.rindex("\n") + 1]
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise ValueError(f"{path}: empty trace")
    head = rows[0]
    if columns is not None:
        missing = [c for c in columns if c not in head]
        if missing:
            raise ValueError(f"{path}: missing columns {missing}")
    data = np.array(rows[1:], dtype=float).reshape(-1, len(head))
    return {name: data[:, i] for i, name in enumerate(head)}


def write_csv(trace: dict, path, columns=COLUMNS) -> None:
    """Fixed column order and float formatting (repr round-trips): same run, same bytes."""
    path = Path(path)
    n = len(trace[columns[0]])
    cols = [np.asarray(trace[c]) for c in columns]
    with path.open("w", newline="") as f:
        f.write(",".join(columns) + "\n")
        for i in range(n):
            f.write(",".join(_fmt(c[i]) for c in cols) + "\n")


def _fmt(v) -> str:
    fv = float(v)
    if fv.is_integer() and abs(fv) < 2**53:
        return str(int(fv))
    return repr(fv)


def body_error(x, y, th, xr, yr, thr):
    """e = R(theta)^T (q_r - q), e_theta wrapped to (-pi, pi] (docs/contracts.md)."""
    dx, dy = xr - x, yr - y
    c, s = np.cos(th), np.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(thr - th)


def reference_poses(reference, t: np.ndarray, dt: float):
    """(xr, yr, thr) of reference.at(t) at every t. Where t are whole ticks of dt (every
    run's trace) and the reference is a specfmt Reference, from the poses at every tick
    computed once per reference (Reference.tick_poses: the same bits as at() at each tick,
    batched; one at() call costs more than a tick of the fast engine, and a sweep's or
    tune's runs of one case share the reference)."""
    from specfmt.reference import Reference
    t = np.asarray(t, dtype=float)
    if isinstance(reference, Reference) and t.size:
        k = np.rint(t / dt).astype(np.int64)
        if k.min() >= 0 and np.array_equal(k * dt, t):
            poses = _tick_poses(_exact(reference.segments, reference.origin), reference.segments,
                                reference.origin, float(dt), int(k.max()) + 1)
            return poses[0][k], poses[1][k], poses[2][k]
    ref = [reference.at(float(x)) for x in t]
    n = t.size
    return (np.array([r.x for r in ref]).reshape(n), np.array([r.y for r in ref]).reshape(n),
            np.array([r.theta for r in ref]).reshape(n))


def _exact(segments, origin) -> str:
    """The cache's key for a reference: its numbers as repr spells them, so that references
    equal under == but not bit for bit (0.0 and -0.0 in the origin or a rate, which carry
    into the poses' signed zeros) are two entries, and a run's poses do not depend on which
    reference a process met first."""
    return repr((segments, origin))


@functools.lru_cache(maxsize=16)
def _tick_poses(exact: str, segments, origin, dt: float, n: int):
    """The reference's (x, y, theta) at t = k * dt, k < n (exact: _exact's key)."""
    from specfmt.reference import Reference
    out = Reference(segments, origin).tick_poses(dt, n)
    for a in out:
        a.flags.writeable = False
    return out


def merge(fw: dict, plant: dict, reference, dt: float, *,
          through_plant_end: bool = True, faults_seen=()) -> dict[str, np.ndarray]:
    """Join the two node traces on tick and add the analytic reference, the true error and
    the Lyapunov monitor's V0, V0'. `reference` has .at(t) -> (x, y, theta, ...) as
    specfmt.reference.Reference.

    The plant is the run's clock: a tick is a plant tick. The merged trace has one row per
    plant tick from the firmware's first traced tick to its last, and on to the plant's end
    when `through_plant_end` (a run that was not cut short) and the firmware did not fault
    (a faulted firmware stops tracing at its fault; `faults_seen`, the fault codes the
    firmware reported, covers a fault it raised without a trace row, between ticks, where
    the trace ends at its last row as at a traced fault). A tick the firmware did not trace (its
    sensor frame lost, duplicated or late on the bus: it ran no control step) holds the
    firmware's last row: its estimate, gains and command are what was in force. A tick
    traced twice keeps its first row, unless a later one is a fault's: a frame that faults
    before its control step (ENCODER_JUMP) traces the fault under the last tick's number,
    and the fault must not be lost from the merged trace (the run would read as cut
    short, not faulted)."""
    ft = np.asarray(fw["tick"], dtype=np.int64)
    pt = np.asarray(plant["tick"], dtype=np.int64)
    uniq, first = np.unique(ft, return_index=True)
    faulty = np.asarray(fw["fault"], dtype=float) != 0
    for i in np.nonzero(faulty)[0]:
        j = np.searchsorted(uniq, ft[i])
        if not faulty[first[j]]:
            first[j] = i
    if uniq.size == 0 or pt.size == 0:
        keep = np.zeros(pt.size, dtype=bool)
    else:
        end = int(uniq[-1])
        faulted = bool(np.any(faulty)) or bool(len(faults_seen))
        if through_plant_end and not faulted:
            end = max(end, int(pt.max()))
        keep = (pt >= uniq[0]) & (pt <= end)
    pi = np.nonzero(keep)[0]
    fi = first[np.searchsorted(uniq, pt[pi], side="right") - 1] if pi.size else pi
    n = pi.size
    out: dict[str, np.ndarray] = {"tick": pt[pi].astype(float)}
    p = {k: np.asarray(v, dtype=float)[pi] for k, v in plant.items()}
    f = {k: np.asarray(v, dtype=float)[fi] for k, v in fw.items()}
    out["t"] = p["t"]
    out["x"], out["y"], out["theta"] = p["x"], p["y"], p["theta"]
    out["xr"], out["yr"], out["thr"] = reference_poses(reference, out["t"], dt)
    out["ex"], out["ey"], out["eth"] = body_error(out["x"], out["y"], out["theta"],
                                                  out["xr"], out["yr"], out["thr"])
    for src, dst in (("x", "fw_x"), ("y", "fw_y"), ("th", "fw_th"), ("ex", "fw_ex"),
                     ("ey", "fw_ey"), ("eth", "fw_eth"), ("kx", "kx"), ("ky", "ky"),
                     ("kth", "kth"), ("kd", "kd"), ("vc", "vc"), ("wc", "wc"),
                     ("tau_r", "tau_r"), ("tau_l", "tau_l")):
        out[dst] = f[src] / Q16
    out["v"], out["omega"] = p["v"], p["omega"]
    out["tau_r_applied"], out["tau_l_applied"] = p["tau_r"], p["tau_l"]
    out["slip_vx"], out["disp_x"], out["missed"] = p["slip_vx"], p["disp_x"], p["missed"]
    out["state"], out["fault"] = f["state"], f["fault"]
    mon = lyapunov.monitor(out["ex"], out["ey"], out["eth"], out["kx"], out["ky"], out["kth"], dt)
    out["V0"], out["V0dot"] = mon["V0"], mon["V0dot"]
    return out
