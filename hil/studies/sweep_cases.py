"""The cases of a sweep: the --vary fields, seeded draws, and a case applied to a scenario
(the frozen Scenario object the runs use, and the scenario file `hil run` can reproduce a
case from), both through the one name map VARY_FIELDS."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..errors import UserError

# --vary name -> where the field sits in a scenario file; the last two parts are also the
# Scenario's (section attribute, field). noise.period is the name of the scenario's
# disturbance.noise.period_s; mismatch.m the plant's mass factor.
VARY_FIELDS = {
    "noise.amplitude": ("disturbance", "noise", "amplitude"),
    "noise.period": ("disturbance", "noise", "period_s"),
    "start.e_x": ("start", "e_x"),
    "start.e_y": ("start", "e_y"),
    "start.e_theta": ("start", "e_theta"),
    "mismatch.m": ("mismatch", "mass_kg"),
}


def parse_vary(text: str | None) -> dict[str, tuple[float, float]]:
    """"noise.amplitude=0:0.1,start.e_y=-0.5:0.5" -> {name: (a, b)}, uniform on [a, b]."""
    out: dict[str, tuple[float, float]] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, eq, rng = item.partition("=")
        name = name.strip()
        if name not in VARY_FIELDS:
            raise UserError(f"--vary: unknown field {name!r} (expected one of: "
                            f"{', '.join(VARY_FIELDS)})")
        if not eq:
            raise UserError(f"--vary: {name}: expected {name}=A:B")
        ab = rng.split(":")
        try:
            if len(ab) != 2:
                raise ValueError
            a, b = float(ab[0]), float(ab[1])
        except ValueError:
            raise UserError(f"--vary: {name}: expected A:B with two numbers, got {rng!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)) or a > b:
            raise UserError(f"--vary: {name}: need finite A <= B, got {rng!r}")
        if name in out:
            raise UserError(f"--vary: {name} given twice")
        out[name] = (a, b)
    return out


# ---------------------------------------------------------------- cases


@dataclasses.dataclass(frozen=True)
class Case:
    index: int
    pose_seed: int
    values: tuple[tuple[str, float], ...]     # (vary name, drawn value), in VARY_FIELDS order

    def as_columns(self) -> dict:
        row = {"case": self.index, "pose_seed": self.pose_seed}
        row.update({name: "" for name in VARY_FIELDS})
        row.update(dict(self.values))
        return row


def make_cases(n: int, seed: int, vary: dict[str, tuple[float, float]]) -> list[Case]:
    """n cases drawn from one seeded generator. Each case's draws come from its own child
    stream (SeedSequence.spawn), so case i is the same whatever n is and whichever fields
    are varied; every case also gets its own pose-sensor noise seed."""
    if n < 1:
        raise UserError(f"--mc: need at least 1 case, got {n}")
    children = np.random.SeedSequence(seed).spawn(n)
    cases = []
    for i, ss in enumerate(children):
        rng = np.random.default_rng(ss)
        # One draw per possible field, always in the same order, so adding a field to
        # --vary does not shift the others' values.
        u = rng.random(len(VARY_FIELDS))
        pose_seed = int(rng.integers(0, 2**31 - 1))
        vals = tuple((name, float(a + (b - a) * u[j]))
                     for j, name in enumerate(VARY_FIELDS) if name in vary
                     for a, b in [vary[name]])
        cases.append(Case(i, pose_seed, vals))
    return cases


def same_cases_warning(scenario, n: int, vary) -> str | None:
    """Why n cases of `scenario` would all be the same run (no --vary, and a pose sensor
    without noise for the cases' seeds to change), or None."""
    ps = scenario.pose_sensor
    if n > 1 and not vary and ps.noise_xy_m == 0 and ps.noise_theta_rad == 0:
        return (f"the {n} cases of {scenario.name} are the same run (no --vary, and its pose "
                "sensor has no noise for the case seeds to change): give --vary, or --mc 1")
    return None


def apply_case(scenario, case: Case, duration_s: float | None = None):
    """The scenario with the case's values put in (a new frozen Scenario)."""
    sc = scenario.with_seed(case.pose_seed)
    if duration_s is not None:
        sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=float(duration_s)))
    by_section: dict[str, dict] = {}
    for name, value in case.values:
        section, field = VARY_FIELDS[name][-2:]
        by_section.setdefault(section, {})[field] = value
    for section, fields in by_section.items():
        current = getattr(sc, section)
        if current is None:
            raise UserError(f"{scenario.path}: --vary sets {section}.* but the scenario has no "
                            f"[disturbance.{section}] table to vary (add one)")
        sc = dataclasses.replace(sc, **{section: dataclasses.replace(current, **fields)})
    return sc


def write_case_scenario(scenario_path, case: Case, dest, duration_s: float | None = None) -> Path:
    """The case as a scenario file of its own (so `hil run --scenario DEST` reproduces one
    row of a sweep): the original file with the case's values, pose seed and duration put
    in, and the vehicle path made absolute."""
    import tomli_w
    from specfmt.specfile import read_toml
    src = Path(scenario_path).resolve()
    doc = read_toml(src)
    veh = doc.get("vehicle")
    if isinstance(veh, str):
        doc["vehicle"] = str((src.parent / veh).resolve())
    for name, value in case.values:
        *parents, leaf = VARY_FIELDS[name]
        node = doc
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    doc.setdefault("sensors", {}).setdefault("pose", {})["seed"] = case.pose_seed
    if duration_s is not None:
        doc.setdefault("run", {})["duration_s"] = float(duration_s)
    dest = Path(dest)
    dest.write_bytes(tomli_w.dumps(doc).encode())
    return dest
