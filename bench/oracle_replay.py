"""Where the fixed-point firmware and the float oracle part, tick by tick, on one scenario.

    .venv/bin/python bench/oracle_replay.py SCENARIO [--ticks N] [--table build/paper.flut]
                                            [--rounding 16,20,24] [--spec specs/paper_fis.toml]

- replay (open loop): the plant driven by the fixed point's own torques (so both sides see the
  same encoder counts and pose fixes every tick), the float controller fed those inputs with
  the table's gains read in float (the same gains function on both sides); per quantity the
  largest difference, its tick, and the first tick where the torques part by more than the
  wire's 1 mN*m, with the error and gain differences there (in Q16 LSB).
- rounding (closed loop, the FIS's gains): the float loop with its body error (e_x, e_y,
  e_theta) rounded to 2**-B before the gains and the laws, and with only its torques rounded
  to the wire's mN*m, each against the float loop itself: how far one of the fixed point's
  roundings alone moves the float robot.

Prints one line per figure; writes nothing. A diagnosis, not a target: docs/metrics.md
gives lateral_offset's figures and the commands.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.run import runner  # noqa: E402
from hil.studies import oracle  # noqa: E402
from plant_sim.model import Plant  # noqa: E402

Q = 65536.0
COLS = ("x", "y", "th", "xr", "yr", "thr", "ex", "ey", "eth", "kx", "ky", "kth", "kd",
        "vc", "wc", "v", "w", "tau_r", "tau_l")
ANGLES = ("th", "thr", "eth")


def table_gains(artifact):
    def gains(ex, ey, eth):
        k = artifact.gains(abs(round(ex * Q)), abs(round(ey * Q)), round(eth * Q))
        return tuple(v / Q for v in k)
    return gains


def replay(sc, artifact, n: int) -> None:
    _, fw, pl = runner.simulate(sc, "fuzzy", artifact=artifact, engine="fast")
    n = min(n, len(fw["tick"]))
    plant = Plant(None, sc)
    ctl = oracle.controller_for(sc, table_gains(artifact))
    rows = []
    for k in range(n):
        fix = plant.pose_fix()
        if fix is not None:
            ctl.pose_fix(fix.x, fix.y, fix.theta)
        ctl.tick(*plant.encoder_counts())
        rows.append(dict(ctl.row))
        plant.step(pl["tau_r_cmd"][k], pl["tau_l_cmd"][k])
    f = {c: np.asarray(fw[c][:n], dtype=float) / Q for c in COLS}
    o = {c: np.array([r[c] for r in rows]) for c in COLS}
    diff = {}
    for c in COLS:
        d = f[c] - o[c]
        diff[c] = np.abs((d + np.pi) % (2 * np.pi) - np.pi) if c in ANGLES else np.abs(d)
        i = int(np.argmax(diff[c]))
        print(f"replay {c:5s}: max difference {diff[c][i]:.3e} at tick {i}")
    dt = np.maximum(diff["tau_r"], diff["tau_l"])
    if (dt > 1e-3).any():
        i = int(np.argmax(dt > 1e-3))
        print(f"replay: torques first part by more than 1 mN*m at tick {i}: fixed "
              f"({f['tau_r'][i]:.4f}, {f['tau_l'][i]:.4f}), float ({o['tau_r'][i]:.4f}, "
              f"{o['tau_l'][i]:.4f}) N*m; e_x, e_y differ by "
              f"{(f['ex'][i] - o['ex'][i]) * Q:.2f}, {(f['ey'][i] - o['ey'][i]) * Q:.2f} LSB, "
              f"k_x by {f['kx'][i] - o['kx'][i]:.3g}, v_c by {f['vc'][i] - o['vc'][i]:.3g} m/s")
    lim = sc.vehicle.torque_limit_nm
    sat = (np.abs(f["tau_r"]) >= lim) | (np.abs(f["tau_l"]) >= lim)
    print(f"replay: torque difference RMS {np.sqrt(np.mean(dt * dt)):.3f} N*m over {n} ticks "
          f"on the same inputs; a wheel at the {lim:g} N*m limit in {int(sat.sum())} of them")


def _loop(sc, ctl, n):
    """The closed loop of oracle.run, only the true positions kept."""
    plant = Plant(None, sc)
    xs, ys = [], []
    for _ in range(n):
        fix = plant.pose_fix()
        if fix is not None:
            ctl.pose_fix(fix.x, fix.y, fix.theta)
        rec = plant.step(*ctl.tick(*plant.encoder_counts()))
        xs.append(rec.x)
        ys.append(rec.y)
    return np.array(xs), np.array(ys)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--ticks", type=int, default=None, help="default: the whole scenario")
    ap.add_argument("--table", default=str(ROOT / "build" / "paper.flut"))
    ap.add_argument("--spec", default=str(ROOT / "specs" / "paper_fis.toml"))
    ap.add_argument("--rounding", default="16,20,24",
                    help="fractional bits of the body error to try, comma-separated; '' for none")
    args = ap.parse_args()
    sc = runner.load_scenario(args.scenario)
    artifact = runner.load_artifact(args.table)
    n = sc.n_ticks if args.ticks is None else min(args.ticks, sc.n_ticks)
    replay(sc, artifact, n)
    if not args.rounding:
        return 0
    from lut_gen.mamdani import FIS
    from specfmt.fis_spec import load_spec
    gains = oracle.fuzzy_gains(FIS.from_spec(load_spec(args.spec)))
    bx, by = _loop(sc, oracle.controller_for(sc, gains), n)
    tries = [(f"body error rounded to Q{b}", int(b), False) for b in args.rounding.split(",")]
    tries.append(("torques rounded to mN*m", None, True))
    for label, bits, mnm in tries:
        ctl = oracle.controller_for(sc, gains)
        if bits is not None:
            ctl.round_error = lambda v, s=float(1 << bits): math.floor(v * s + 0.5) / s
        if mnm:
            ctl.round_torque = lambda v: math.floor(v * 1000 + 0.5) / 1000
        x, y = _loop(sc, ctl, n)
        print(f"rounding: {label}: the float robot moves "
              f"{np.hypot(x - bx, y - by).max() * 1e3:.3f} mm (max over {n} ticks)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
