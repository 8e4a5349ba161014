"""`hil tune`: search the fuzzy scheduler's membership functions (Table 1's rules fixed) for
a spec that beats classical backstepping at matched control effort.

Free parameters. Each variable's sets keep their labels, types and the order of all their
vertices: the search moves the variable's *knots* (its distinct vertex values inside the
range) by a strictly increasing piecewise-linear map phi of the range onto itself, ends
fixed. The knot gaps are the parameters: gap_i = base_gap_i * exp(u_i), u_i in
[-ln spread, ln spread], then scaled so the gaps fill the range. Because phi is strictly
increasing, every set stays ordered and non-degenerate, two sets never become one, and
the pattern of which sets are nonzero (and which are 1) where is the base spec's: the
range stays covered exactly where the base spec covered it. u = 0 is the base spec (trial
0 of every search). A wrapped input (e_theta) is moved with phi(v + period) = phi(v) +
period; when its knots are mirror-symmetric about the middle of the range (the paper
spec's are), the map is odd and only the upper half's gaps are parameters, so S+/S-,
M+/M- stay mirror pairs and OPP centred on pi.

Objective (single, minimised; --objective): the geometric mean over the cases of
    pos:          rms_pos(fuzzy) / rms_pos(classical at the fuzzy run's effort), or
    pos+heading:  the geometric mean of that ratio and the same ratio of rms_theta,
rms_pos = RMS position error over the run, rms_theta = RMS heading error over the run,
effort = int tau^2 dt. The classical side does
not depend on the membership functions, so it is run once, at the scales of
--classical-scale for every case (the classical front), and a trial's classical error at
its effort is the front interpolated in log-log; the best trial is then checked against a
real effort-matched classical run per case (hil.run.classical.match_effort). A ratio < 1 is the
question asked ("beats classical at matched effort"); a two-objective search would spend
its budget spreading along the effort axis, which the classical front already covers, and
a ratio over cases weighs each case alike whatever its error size.

Every trial is measured by the real integer firmware against the plant, in process
(hil.run.runner.simulate_trace), with the trial's table built in memory (lut_gen's exact kind
by default: ~0.05 s). A trial whose firmware faults in any case (the trace's fault column),
whose run stops short, or whose build raises, is a failed trial: a row of trials.csv with
its reason, and the search goes on.

Optimizer (--sampler): optuna's TPE (multivariate) or CMA-ES (optuna's CmaEsSampler, which
keeps its state in the study's trials, so a resumed search continues its generation),
asked and told in batches of --batch trials evaluated on Dask (or in a loop); the sampler
is re-seeded from (seed, trials finished before the batch), so a search is the same for a
seed whatever the worker count, and a resumed one continues as if never stopped. For
CMA-ES a batch of its population size (4 + 3 ln(parameters)) wastes no trial: asked beyond
it, a generation's extra trials are not told to the optimizer. Its first batch is drawn at
random (optuna's startup trial: no trial is complete when the batch is asked); the
generations start with the second. Storage: optuna's journal file DIR/study.log; DIR/tune.json holds the settings a
resume must match.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from ..errors import UserError

STUDY_NAME = "tune"
STATE_COMPLETE, STATE_FAILED = "complete", "failed"
SAMPLERS = ("tpe", "cmaes")
OBJECTIVES = {"pos": ("rms_pos",), "pos+heading": ("rms_pos", "rms_theta")}


# ---------------------------------------------------------------- the free parameters


@dataclasses.dataclass(frozen=True)
class VarSpace:
    name: str
    lo: float                          # the interval the gaps fill (upper half if mirrored)
    hi: float
    knots: tuple[float, ...]           # base knots strictly inside (lo, hi)
    mirror: bool = False               # odd map about lo (a mirrored wrapped input)

    @property
    def base_gaps(self) -> np.ndarray:
        return np.diff(np.array((self.lo, *self.knots, self.hi)))

    def param_names(self) -> list[str]:
        return [f"{self.name}.g{i}" for i in range(len(self.knots) + 1)]


def _knots(var) -> tuple[tuple[float, ...], float, float, bool]:
    pts = set()
    for s in var.sets:
        for p in s.params:
            if var.wrap:
                p = (p - var.lo) % var.span + var.lo
            if var.lo < p < var.hi:
                pts.add(round(p, 12))
    knots = sorted(pts)
    if var.wrap:
        mid = 0.5 * (var.lo + var.hi)
        upper = [k for k in knots if k > mid]
        if sorted(round(2 * mid - k, 9) for k in knots) == [round(k, 9) for k in knots]:
            return tuple(upper), mid, var.hi, True
    return tuple(knots), var.lo, var.hi, False


def space_of(spec, names=None) -> list[VarSpace]:
    """The free parameters of `spec`: one VarSpace per variable named (default all)."""
    out = []
    for v in (*spec.inputs, *spec.outputs):
        if names is not None and v.name not in names:
            continue
        knots, lo, hi, mirror = _knots(v)
        if knots:
            out.append(VarSpace(v.name, lo, hi, knots, mirror))
    return out


def _phi(vs: VarSpace, u: np.ndarray):
    """The vertex map of variable vs for gap parameters u (log factors)."""
    g = vs.base_gaps * np.exp(u)
    g = g / g.sum() * (vs.hi - vs.lo)
    new = vs.lo + np.concatenate([[0.0], np.cumsum(g)])
    new[-1] = vs.hi
    old = np.array((vs.lo, *vs.knots, vs.hi))

    def half(x: float) -> float:
        return float(np.interp(x, old, new))

    def phi(x: float, lo: float, span: float, wrap: bool) -> float:
        if wrap:
            k = math.floor((x - lo) / span)          # which period copy x lies in
            base = x - k * span
            if base >= lo + span:                    # rounding at the top end
                base -= span
                k += 1
            return _inner(base) + k * span
        return _inner(x)

    def _inner(x: float) -> float:
        if vs.mirror:                                # odd about the middle m = vs.lo
            m = vs.lo
            return half(x) if x >= m else 2 * m - half(2 * m - x)
        if x <= vs.lo or x >= vs.hi:
            return x
        return half(x)

    return phi


def apply_params(spec, space: list[VarSpace], params: dict):
    """The spec with every free variable's vertices moved by its map (rules untouched)."""
    by_name = {vs.name: vs for vs in space}
    new_vars = {}
    for v in (*spec.inputs, *spec.outputs):
        vs = by_name.get(v.name)
        if vs is None:
            continue
        u = np.array([params.get(n, 0.0) for n in vs.param_names()], dtype=float)
        phi = _phi(vs, u)
        sets = tuple(dataclasses.replace(s, params=tuple(phi(p, v.lo, v.span, v.wrap) for p in s.params))
                     for s in v.sets)
        new_vars[v.name] = dataclasses.replace(v, sets=sets)
    return dataclasses.replace(
        spec, name=f"{spec.name}_tuned"[:40],
        inputs=tuple(new_vars.get(v.name, v) for v in spec.inputs),
        outputs=tuple(new_vars.get(v.name, v) for v in spec.outputs))


def spec_text(spec) -> str:
    from specfmt.fis_spec import spec_to_toml
    return spec_to_toml(spec).replace("# Written by lut-gen.", "# Written by hil tune.", 1)


def load_text(text: str, name: str = "<trial>"):
    """A trial's spec through the spec loader (the same checks as `lut-gen build`)."""
    from specfmt.fis_spec import spec_from_dict
    import hashlib
    return spec_from_dict(tomllib.loads(text), name, sha256=hashlib.sha256(text.encode()).digest())


# ---------------------------------------------------------------- one trial (a worker task)


@dataclasses.dataclass(frozen=True)
class CaseRef:
    scenario_path: str
    case: object                        # hil.studies.sweep_cases.Case
    label: str


@dataclasses.dataclass(frozen=True)
class Settings:
    cases: tuple[CaseRef, ...]
    duration_s: float | None
    kind: str = "exact"
    vehicle: str | None = None
    link: str = "direct"
    engine: str = "reference"           # hil.engine: the same trials, bit for bit, faster


@functools.lru_cache(maxsize=16)
def _scenario(path: str):
    from specfmt.scenario import load_scenario
    return load_scenario(path)


def _case_scenario(settings: Settings, ref: CaseRef):
    from .sweep_cases import apply_case
    return apply_case(_scenario(ref.scenario_path), ref.case, settings.duration_s)


def build_artifact(spec, kind: str = "exact", vehicle: str | None = None):
    """The firmware's artifact for spec, built in memory (no file, no verify pass)."""
    from firmware_py.lut import load_artifact
    from lut_gen import artifact
    from lut_gen.rules_compile import compile_kind
    from specfmt.vehicle import DEFAULT_VEHICLE, load_vehicle
    veh = load_vehicle(vehicle or DEFAULT_VEHICLE)
    data, _ = compile_kind(spec, kind, artifact.calibration(veh, spec.classical, 1000.0))
    art = load_artifact(data)
    art.flut_bytes = data           # what the C core reads (the fast engine, hil.engine)
    return art


def run_case(settings: Settings, ref: CaseRef, artifact, gains=None) -> dict:
    """One closed-loop run of the integer firmware: the row metrics of hil.studies.sweep_rows."""
    from ..run import runner
    from ..report.analysis import ticks_run
    from .sweep_rows import trace_metrics
    sc = _case_scenario(settings, ref)
    tr = runner.simulate_trace(sc, gains, artifact=artifact, link=settings.link,
                               engine=settings.engine)
    m = trace_metrics(tr, sc.control_period_s, sc.vehicle.torque_limit_nm, n_ticks=sc.n_ticks)
    m["ticks_run"] = ticks_run(tr)
    m["n_ticks"] = int(sc.n_ticks)
    # written against the trace's fault column, so a firmware that stops in a controlled
    # way (and keeps tracing) is caught as well as one whose trace ends at the fault
    m["faulted"] = bool(np.any(np.asarray(tr["fault"], dtype=float) != 0))
    return m


def run_failure(m: dict) -> str:
    """Why a run does not count as a good run ('' if it does)."""
    if m["faulted"] or m.get("fw_fault"):
        return f"firmware fault {m.get('fw_fault') or '?'}"
    if m["ticks_run"] < m["n_ticks"]:
        return f"run stopped at tick {m['ticks_run']} of {m['n_ticks']}"
    for k in ("rms_pos_total", "tracking.e_theta.rms_total", "effort.effort_int_tau2"):
        v = m.get(k)
        if v is None or not math.isfinite(v):
            return f"{k} is not finite"
    return ""


def evaluate(settings: Settings, text: str) -> dict:
    """One trial: load the spec text, build its table in memory, run every case. Never
    raises: a failure is {"error": text} with what was measured so far."""
    out = {"cases": [], "error": ""}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        spec = load_text(text)
        art = build_artifact(spec, settings.kind, settings.vehicle)
        out["build_s"] = time.perf_counter() - t0
        out["build_cpu_s"] = time.process_time() - c0
        t1, c1 = time.perf_counter(), time.process_time()
        for ref in settings.cases:
            m = run_case(settings, ref, art)
            out["cases"].append({"effort": m["effort.effort_int_tau2"], "rms_pos": m["rms_pos_total"],
                                 "rms_theta": m["tracking.e_theta.rms_total"],
                                 "fw_fault": m.get("fw_fault") or ""})
            why = run_failure(m)
            if why:
                out["error"] = f"{ref.label}: {why}"
                break
        out["run_s"] = time.perf_counter() - t1
        out["run_cpu_s"] = time.process_time() - c1     # CPU time: less sensitive to a loaded machine
    except Exception as exc:                   # noqa: BLE001 - a failing trial is a row
        out["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())[:500]
    return out


# ---------------------------------------------------------------- the classical front


def classical_point(settings: Settings, ref: CaseRef, base_text: str, scale: float) -> dict:
    from ..run.classical import gains_of, scaled
    art = _base_artifact(base_text, settings.kind, settings.vehicle)
    try:
        m = run_case(settings, ref, art, scaled(gains_of(art), scale))
    except Exception as exc:                   # noqa: BLE001
        return {"scale": scale, "error": f"{type(exc).__name__}: {exc}"[:500]}
    return {"scale": scale, "effort": m["effort.effort_int_tau2"], "rms_pos": m["rms_pos_total"],
            "rms_theta": m["tracking.e_theta.rms_total"], "error": run_failure(m)}


@functools.lru_cache(maxsize=2)
def _base_artifact(text: str, kind: str, vehicle):
    return build_artifact(load_text(text), kind, vehicle)


def classical_at(front: list[dict], effort: float, key: str = "rms_pos") -> tuple[float, bool]:
    """Classical RMS error `key` at `effort` on one case's front (log-log interpolation
    between the good points; outside them the nearest end, flagged False)."""
    pts = sorted((p["effort"], p[key]) for p in front if not p.get("error"))
    if not pts:
        return math.nan, False
    if min(p[1] for p in pts) <= 0:          # an error of 0 (no heading error at all): no log-log
        return math.nan, False
    e = np.log([p[0] for p in pts])
    r = np.log([p[1] for p in pts])
    inside = bool(e[0] <= math.log(effort) <= e[-1])
    return float(np.exp(np.interp(math.log(effort), e, r))), inside


def score(result: dict, fronts: list[list[dict]], objective: str = "pos") -> dict:
    """The trial's objective from its per-case results: geometric mean over the cases of
    each case's ratio (`ratio`: of rms_pos, or with pos+heading the geometric mean of the
    rms_pos and rms_theta ratios; both kept as ratio_pos, ratio_theta)."""
    ratios, inside, why = [], True, ""
    for c, front in zip(result["cases"], fronts):
        logs, case_inside = [], True
        for key in OBJECTIVES[objective]:
            cl, ok = classical_at(front, c["effort"], key)
            c[f"classical_{key}"] = cl
            if c[key] > 0 and cl > 0:
                c[f"ratio_{key[4:]}"] = c[key] / cl
                logs.append(math.log(c[key] / cl))
            else:                                # nan (no front) or an error of 0: no ratio
                c[f"ratio_{key[4:]}"] = math.nan
                logs.append(math.nan)
                why = why or f"no {key} ratio against the classical front (fuzzy {c[key]!r}, classical {cl!r})"
            case_inside &= ok
        c["in_front_range"] = case_inside
        inside &= case_inside
        c["ratio"] = math.exp(sum(logs) / len(logs))
        ratios.append(c["ratio"])
    return {"value": float(np.exp(np.mean(np.log(ratios)))), "in_front_range": inside, "why": why,
            "effort_mean": float(np.mean([c["effort"] for c in result["cases"]])),
            "rms_pos_mean": float(np.mean([c["rms_pos"] for c in result["cases"]])),
            "rms_theta_mean": float(np.mean([c["rms_theta"] for c in result["cases"]]))}


# ---------------------------------------------------------------- execution


def run_tasks(client, fn, arg_list: list[tuple]) -> list:
    """fn(*args) for each args, on Dask (client) or in a loop; results in input order."""
    if client is None:
        return [fn(*a) for a in arg_list]
    token = os.urandom(4).hex()
    futs = [client.submit(fn, *a, key=f"tune-{token}-{i}", pure=False) for i, a in enumerate(arg_list)]
    try:
        out = []
        for f in futs:
            try:
                out.append(f.result())
            except Exception as exc:         # noqa: BLE001 - a lost worker: that trial failed
                out.append({"cases": [], "error": f"task lost: {type(exc).__name__}: {exc}"[:500]})
        return out
    except BaseException:
        client.cancel(futs)
        raise


@dataclasses.dataclass
class Search:
    out: Path
    base_spec: object
    space: list[VarSpace]
    settings: Settings
    scales: tuple[float, ...]
    seed: int = 0
    spread: float = 4.0
    batch: int = 4
    sampler: str = "tpe"
    objective: str = "pos"
    meta: dict = dataclasses.field(default_factory=dict)

    def settings_record(self) -> dict:
        return {"base_spec_sha256": self.base_spec.sha256.hex(), "seed": self.seed,
                "spread": self.spread, "batch": self.batch, "scales": list(self.scales),
                "kind": self.settings.kind, "duration_s": self.settings.duration_s,
                "cases": [r.label for r in self.settings.cases],
                "free": [vs.name for vs in self.space], "sampler": self.sampler,
                "objective": self.objective, **self.meta}


# what a tune.json written before a setting existed meant by it
RECORD_DEFAULTS = {"sampler": "tpe", "objective": "pos"}


def _storage(out: Path):
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    return JournalStorage(JournalFileBackend(str(out / "study.log")))


def _sampler(kind: str, seed: int, first: int):
    import optuna
    s = (seed * 1_000_003 + first) % (2**32)
    if kind == "cmaes":
        # x0 is the middle of the box, u = 0: the base spec; sigma0 a sixth of the box
        return optuna.samplers.CmaEsSampler(seed=s, n_startup_trials=1, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=s, multivariate=True, constant_liar=True)


def open_study(search: Search):
    """The study in DIR (created, or resumed when DIR/tune.json matches the settings)."""
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = search.out
    out.mkdir(parents=True, exist_ok=True)
    rec_path = out / "tune.json"
    rec = search.settings_record()
    if rec_path.exists():
        old = json.loads(rec_path.read_text())
        diff = [k for k in rec if old.get(k, RECORD_DEFAULTS.get(k)) != json.loads(json.dumps(rec[k]))]
        if diff:
            raise UserError(f"{out} holds a search with other settings ({', '.join(diff)}); "
                            "resume with the same flags or use another --out")
    else:
        rec_path.write_text(json.dumps(rec, indent=2) + "\n")
    study = optuna.create_study(study_name=STUDY_NAME, storage=_storage(out), direction="minimize",
                                load_if_exists=True, sampler=_sampler(search.sampler, search.seed, 0))
    return study


def classical_fronts(search: Search, client, log) -> list[list[dict]]:
    """Per case, the classical runs at every scale (DIR/classical.json; computed once)."""
    path = search.out / "classical.json"
    if path.exists():
        fronts = json.loads(path.read_text())["fronts"]
        # a front written before rms_theta was recorded: the heading objective needs it
        if all("rms_theta" in p for f in fronts for p in f if not p.get("error")) \
                or search.objective == "pos":
            return fronts
    text = spec_text(search.base_spec)
    args = [(search.settings, ref, text, s) for ref in search.settings.cases for s in search.scales]
    log(f"classical front: {len(args)} runs ({len(search.settings.cases)} cases x {len(search.scales)} scales)")
    pts = run_tasks(client, classical_point, args)
    n = len(search.scales)
    fronts = [pts[i * n:(i + 1) * n] for i in range(len(search.settings.cases))]
    path.write_text(json.dumps({"cases": [r.label for r in search.settings.cases], "fronts": fronts},
                               indent=1) + "\n")
    return fronts


def _suggest(trial, space: list[VarSpace], spread: float) -> dict:
    b = math.log(spread)
    return {n: trial.suggest_float(n, -b, b) for vs in space for n in vs.param_names()}


def search_run(search: Search, budget: int, client=None, progress=True, log=None) -> "object":
    """Run the search until the study holds `budget` finished trials; returns the study.
    Trials a killed search left RUNNING are marked failed and their points asked again."""
    from optuna.trial import TrialState
    log = log or (lambda m: print(f"hil tune: {m}", file=sys.stderr, flush=True))
    study = open_study(search)
    fronts = classical_fronts(search, client, log)
    # a trial a killed search left RUNNING: failed without a result (so no row), point asked again
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)
        study.enqueue_trial(t.params)
    if not study.trials:
        study.enqueue_trial({n: 0.0 for vs in search.space for n in vs.param_names()})

    def finished() -> list:
        return [t for t in study.get_trials(deepcopy=False) if "result" in t.user_attrs]

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=budget, initial=min(budget, len(finished())), desc="tune", unit="trial",
                   file=sys.stderr)
    try:
        while len(finished()) < budget:
            n = min(search.batch, budget - len(finished()))
            study.sampler = _sampler(search.sampler, search.seed, len(finished()))
            trials = [study.ask() for _ in range(n)]
            texts = []
            for tr in trials:
                params = _suggest(tr, search.space, search.spread)
                texts.append(spec_text(apply_params(search.base_spec, search.space, params)))
            results = run_tasks(client, evaluate, [(search.settings, t) for t in texts])
            for tr, res in zip(trials, results):
                if not res["error"]:
                    res.update(score(res, fronts, search.objective))
                    why = res.pop("why")
                    if not math.isfinite(res["value"]):
                        res["error"] = why or "no classical front to compare with"
                tr.set_user_attr("result", json.loads(json.dumps(res, default=float)))
                if res["error"]:
                    study.tell(tr, state=TrialState.FAIL)
                else:
                    study.tell(tr, res["value"])
            if bar is not None:
                bar.update(n)
                done = [t for t in study.trials if t.state == TrialState.COMPLETE]
                if done:
                    bar.set_postfix(best=f"{min(t.value for t in done):.4f}")
    finally:
        if bar is not None:
            bar.close()
    return study


# ---------------------------------------------------------------- reading a study back


def trial_rows(study, search: Search) -> list[dict]:
    """One row per finished trial (stale ones left out), in trial order."""
    from optuna.trial import TrialState
    rows = []
    pnames = [n for vs in search.space for n in vs.param_names()]
    for t in study.get_trials(deepcopy=False):
        if "result" not in t.user_attrs:          # running, or left running by a killed search
            continue
        res = t.user_attrs.get("result", {"cases": [], "error": "no result recorded"})
        row = {"trial": t.number, "state": STATE_COMPLETE if t.state == TrialState.COMPLETE else STATE_FAILED,
               "value": t.value if t.state == TrialState.COMPLETE else "",
               "effort_mean": res.get("effort_mean", ""), "rms_pos_mean": res.get("rms_pos_mean", ""),
               "rms_theta_mean": res.get("rms_theta_mean", ""),
               "in_front_range": int(res["in_front_range"]) if "in_front_range" in res else "",
               "build_s": res.get("build_s", ""), "run_s": res.get("run_s", ""),
               "error": res.get("error", "")}
        for j, ref in enumerate(search.settings.cases):
            c = res["cases"][j] if j < len(res["cases"]) else {}
            for k in ("effort", "rms_pos", "rms_theta", "ratio_pos", "ratio_theta", "ratio"):
                row[f"{ref.label}.{k}"] = c.get(k, "")
        for n in pnames:
            row[f"p.{n}"] = t.params.get(n, "")
        rows.append(row)
    return rows


def write_trials_csv(rows: list[dict], path: Path) -> None:
    import csv
    if not rows:
        path.write_text("trial,state\n")
        return
    cols = list(rows[0])
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else (repr(float(r[c])) if isinstance(r.get(c), float)
                                                     else r.get(c, "")) for c in cols])


def best_trial(study):
    from optuna.trial import TrialState
    done = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    return min(done, key=lambda t: (t.value, t.number)) if done else None


def spec_of_trial(search: Search, t):
    return apply_params(search.base_spec, search.space, t.params)
