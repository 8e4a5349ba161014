"""`hil sweep`: the argparse side (the work is in sweep.py, sweep_cases.py, sweep_rows.py
and sweep_report.py)."""
from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from pathlib import Path

import numpy as np

from specfmt.cli_types import nonnegative_int
from specfmt.outputs import output_dir

from ..report import analysis
from ..run.classical import MATCH_TOL, check_scales, gains_of
from ..errors import UserError
from ..studies.sweep import Settings, _artifact, local_worker_config, simulate_inprocess, sweep
from ..studies.sweep_cases import (VARY_FIELDS, apply_case, make_cases, parse_vary,
                                   same_cases_warning, write_case_scenario)
from ..studies.sweep_rows import ROLES, read_rows


def parse_scales(text: str) -> tuple[float, ...]:
    """"LO:HI:N" -> N scales spaced geometrically from LO to HI (gains live on a log scale:
    the step from 0.25 to 0.5 matters as much as the one from 2 to 4)."""
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise UserError(f"--classical-scale: expected LO:HI:N (e.g. 0.25:4:9), got {text!r}") from None
    if not (0 < lo < hi and math.isfinite(hi)):
        raise UserError(f"--classical-scale: need 0 < LO < HI, got {text!r}")
    if not 2 <= n <= 1000:
        raise UserError(f"--classical-scale: N must be 2..1000, got {n}")
    return tuple(float(f"{v:.12g}") for v in np.geomspace(lo, hi, n))   # 2.0, not 1.9999999999999998


def _start_client(args):
    """(client, cluster) for the Dask path, or (None, None) for the serial loop."""
    if args.serial or (args.workers == 0 and not args.scheduler):
        return None, None
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UserError("Dask is not installed: pip install 'dask[distributed]' "
                        "(or run with --serial)") from None
    if args.scheduler:
        try:
            return Client(args.scheduler, timeout=args.connect_timeout), None
        except (OSError, TimeoutError) as exc:
            raise UserError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
    import dask
    with dask.config.set(local_worker_config()):    # the workers take the config they start with
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=40)
    return Client(cluster), cluster


_DESCRIPTION = """\
Run the fixed-point firmware against the plant, in process and in lockstep, for --mc
seeded cases of a scenario (values drawn uniformly from --vary), each with:
  fuzzy     the fuzzy-scheduled gains (tables)
  paper     classical backstepping at the table's [classical] gains (scale 1; the
            paper's Kc = [20 20 5], Kd = 30 in specs/paper_fis.toml)
  front     classical at every scale of --classical-scale (Kc and Kd times the scale)
  matched   classical at the scale whose control effort int tau^2 dt equals the fuzzy
            run's (bisection on the scale, within --match-tol)
Each case is one Dask task (its runs in one process) on a LocalCluster of --workers
processes (started and stopped here), on an existing cluster (--scheduler), or a plain
loop (--serial); all give the same rows.

Writes DIR/runs.csv (one row per run: case values, controller, every metric; appended as
runs finish, so Ctrl-C leaves what was done, then sorted when the sweep completes),
DIR/summary.md (fuzzy/classical ratios: median, 5/95 %, share of cases fuzzy wins),
DIR/pareto.png (error vs effort) and DIR/roa.png (convergence over e_y(0) x e_theta(0)).
A run that fails is a row with its error text; the sweep goes on."""


def add_parser(sub, help_line: str) -> None:
    p = sub.add_parser(
        "sweep",
        help=help_line,
        description=_DESCRIPTION,
        epilog="examples:\n"
               "  hil sweep --scenario scenarios/paper_mixed.toml --mc 20 --seed 1 \\\n"
               "      --vary noise.amplitude=0.02:0.08,start.e_y=-0.2:0.2\n"
               "  hil sweep --scenario scenarios/short_smoke.toml --mc 4 --serial --out /tmp/sw\n"
               "  hil sweep --scenario scenarios/paper_mixed.toml --scheduler tcp://10.0.0.5:8786\n"
               f"\n--vary fields: {', '.join(VARY_FIELDS)}\n"
               "  (noise.period = disturbance.noise.period_s, mismatch.m = the plant's mass factor)",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, metavar="S", help="scenario file (scenarios/*.toml)")
    p.add_argument("--spec", default=None, metavar="SPEC",
                   help="FIS spec the tables are built from when --table is not given "
                        "(default specs/paper_fis.toml)")
    p.add_argument("--table", default=None, metavar="FLUT",
                   help="compiled tables (.flut); default: built from --spec into DIR/ when "
                        "--spec is given, else build/paper.flut")
    p.add_argument("--classical-scale", default="0.25:4:9", metavar="LO:HI:N",
                   help="classical gain scales for the Pareto front, N values spaced "
                        "geometrically from LO to HI (default 0.25:4:9); its ends are also "
                        "the first bracket of the effort matching")
    p.add_argument("--mc", type=int, default=20, metavar="N", help="number of cases (default 20)")
    p.add_argument("--seed", type=int, default=0, metavar="K",
                   help="seed of the case draws and pose-noise seeds (default 0)")
    p.add_argument("--vary", default="", metavar="FIELD=A:B,...",
                   help="fields drawn uniformly per case (default: none, cases then differ "
                        "only in the pose-sensor noise seed)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="use an existing Dask scheduler, e.g. tcp://HOST:8786 (its workers "
                        "need this package installed and the scenario and table files at "
                        "the same absolute paths)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for --scheduler (default 10)")
    p.add_argument("--workers", type=nonnegative_int, default=os.cpu_count() or 1, metavar="N",
                   help=f"local Dask worker processes, 1 thread each (default: one per core, "
                        f"{os.cpu_count()}); 0 = serial")
    p.add_argument("--serial", action="store_true", help="run in a plain loop in this process")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default out/<scenario name>/sweep)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override the scenario's run.duration_s (shorter runs for a quick look)")
    p.add_argument("--controllers", default=",".join(ROLES), metavar="LIST",
                   help="which runs each case gets, from fuzzy,paper,front,matched (default: "
                        "all; fuzzy always runs). E.g. fuzzy,paper for a quick convergence map")
    p.add_argument("--match-tol", type=float, default=MATCH_TOL, metavar="F",
                   help=f"effort matching tolerance, relative (default {MATCH_TOL:g} = "
                        f"{MATCH_TOL * 100:g} %%, as hil compare)")
    p.add_argument("--converge-m", type=float, default=analysis.CONVERGE_M, metavar="M",
                   help="a run converged if it ran to the end without a firmware fault and "
                        "max |e_x|, |e_y| over its last 10 %% are within this (default "
                        "%(default)s m; hil compare reports convergence the same way) ...")
    p.add_argument("--converge-rad", type=float, default=analysis.CONVERGE_RAD, metavar="RAD",
                   help="... and max |e_theta| within this (default %(default)s rad)")
    p.add_argument("--transient-s", type=float, default=analysis.TRANSIENT_S, metavar="S",
                   help="start-up window for delay and settling time "
                        f"(default {analysis.TRANSIENT_S:g} s, as hil run)")
    p.add_argument("--link", default="direct", choices=("direct", "virtual"),
                   help="how frames travel between the in-process nodes: direct (a FIFO, "
                        "default) or virtual (python-can's virtual bus); same torque bytes, "
                        "the FIFO is faster")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from ..engine import add_flag
    add_flag(p)
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from specfmt.scenario import load_scenario
    from specfmt.specfile import SpecError

    from ..scenarios import check_firmware_rate

    try:
        scenario = load_scenario(args.scenario)
        check_firmware_rate(scenario, args.scenario)
    except SpecError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"--scenario: {exc}") from None
    out = output_dir(args.out or Path("out") / scenario.name / "sweep", "--out")
    scales = parse_scales(args.classical_scale)
    vary = parse_vary(args.vary)
    if args.mc < 1:
        raise UserError(f"--mc: need at least 1 case, got {args.mc}")
    if args.duration is not None and not 0 < args.duration <= 3600:
        raise UserError(f"--duration: need 0 < S <= 3600, got {args.duration}")
    if not 0 < args.match_tol < 0.5:
        raise UserError(f"--match-tol: need 0 < F < 0.5, got {args.match_tol}")
    roles = tuple(r.strip() for r in args.controllers.split(",") if r.strip())
    unknown = [r for r in roles if r not in ROLES]
    if unknown or not roles:
        raise UserError(f"--controllers: expected names from {', '.join(ROLES)}, got {args.controllers!r}")
    roles = tuple(r for r in ROLES if r in roles or r == "fuzzy")
    cases = make_cases(args.mc, args.seed, vary)
    for c in cases:
        apply_case(scenario, c, args.duration)      # a bad --vary for this scenario fails here
    table = _table(args, out)
    same = same_cases_warning(scenario, args.mc, vary)    # once every refusal is past
    if same:
        print(f"hil sweep: warning: {same}", file=sys.stderr)
    client, cluster = _start_client(args)
    try:
        base = gains_of(_artifact(str(table)))      # the table's [classical] gains, scale 1
        check_scales(base, scales)                  # (before any run)
        settings = Settings(scenario_path=str(Path(args.scenario).resolve()),
                            simulate=functools.partial(simulate_inprocess, table_path=str(table),
                                                       link=args.link, engine=args.engine),
                            scales=scales, classical=base, duration_s=args.duration, roles=roles,
                            match_tol=args.match_tol,
                            converge_m=args.converge_m, converge_rad=args.converge_rad,
                            transient_s=args.transient_s)
        # every case as a scenario file of its own: `hil run --scenario DIR/cases/case-N.toml`
        # reproduces that case's fuzzy run (or classical at s = 1) over a real bus
        (out / "cases").mkdir(parents=True, exist_ok=True)
        for c in cases:
            write_case_scenario(args.scenario, c, out / "cases" / f"case-{c.index}.toml",
                                args.duration)
        meta = {"scenario": scenario.name, "table": str(table), "vary": args.vary,
                "seed": args.seed, "torque_limit_nm": scenario.vehicle.torque_limit_nm,
                "scales": ", ".join(f"{s:.3g}" for s in scales), "match_tol": args.match_tol,
                "classical": base, "same_cases": bool(same)}
        runs = sweep(settings, cases, out, client=client, progress=not args.quiet, meta=meta)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    rows = read_rows(runs)
    errors = sum(1 for r in rows if r.get("error"))
    print(f"{len(rows)} runs ({errors} failed) -> {out}/runs.csv, summary.md, pareto.png, roa.png")
    return 0


def _table(args, out: Path) -> Path:
    """The .flut to run: --table; else built from --spec into DIR/; else build/paper.flut."""
    if args.table or not args.spec:
        p = Path(args.table or "build/paper.flut")
        if not p.is_file():
            raise UserError(f"--table {p}: no such file (build it: lut-gen build "
                            f"{args.spec or 'specs/paper_fis.toml'} -o {p}, or pass --spec)")
        return p.resolve()
    spec = Path(args.spec)
    if not spec.is_file():
        raise UserError(f"--spec {spec}: no such file")
    out.mkdir(parents=True, exist_ok=True)
    dest = out / (spec.stem + ".flut")
    import subprocess
    lut_gen = Path(sys.executable).with_name("lut-gen")
    argv = ([str(lut_gen)] if lut_gen.exists() else [sys.executable, "-m", "lut_gen"])
    done = subprocess.run(argv + ["build", str(spec), "-o", str(dest)], capture_output=True,
                          text=True)
    if done.returncode != 0:
        last = ((done.stderr or done.stdout).strip().splitlines() or ["no output"])[-1]
        raise UserError(f"lut-gen build {spec} failed: {last.removeprefix('lut-gen: error: ')}")
    return dest.resolve()
