"""`hil tune`: the argparse side (the search is hil.studies.tune, the outputs
hil.studies.tune_report)."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from specfmt.cli_types import nonnegative_int
from specfmt.outputs import output_dir

from .sweep import _start_client, parse_scales
from ..errors import UserError

# hil.studies.tune's SAMPLERS and OBJECTIVES (not imported here: the CLI starts without numpy)
SAMPLERS = ("tpe", "cmaes")
OBJECTIVES = ("pos", "pos+heading")

_DESCRIPTION = """\
Search the fuzzy scheduler's membership functions (input and output set vertices; Table 1's
rules fixed) for a spec that beats classical backstepping at matched control effort.

Each variable's distinct vertices move by a strictly increasing map of its range onto itself
(ends fixed), so every set stays ordered and the range stays covered as in --spec; the
parameters are the log factors of the gaps between vertices (within 1/--spread..--spread).
Trial 0 is --spec itself. Objective: geometric mean over the cases of
RMS position error (fuzzy) / RMS position error (classical at the same effort, from the
classical front of each case over --classical-scale, interpolated), minimised with
optuna's TPE or CMA-ES (--sampler); --objective pos+heading adds the same ratio of the RMS
heading error (geometric mean of the two). Every trial builds its table in memory (--kind) and runs the integer
firmware against the plant, in process, on every case; a trial whose firmware faults or
whose build fails is a failed row and the search goes on. Trials run as Dask tasks on
--workers local processes, on --scheduler, or in a loop (--workers 0).

Resumable: DIR/study.log is optuna's journal; run the same command again (a larger
--budget continues the search). Writes DIR/trials.csv, DIR/best.toml (a spec for lut-gen
build), DIR/front.png (tuned fuzzy trials and front beside the classical front), and
DIR/best_k0.toml (best.toml with [classical] = its own gains at e = 0, K(0): `hil compare
--spec` of it runs classical along K(0)), DIR/checks.json and DIR/summary.md (verdict, the best
spec against real effort-matched classical runs, at the paper's gain proportions and at the
best spec's own K(0), on the tuned cases, the --holdout scenarios and --fresh cases)."""


def add_parser(sub, help_line: str) -> None:
    p = sub.add_parser("tune", help=help_line,
                       description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n"
                              "  hil tune --scenario scenarios/paper_mixed.toml --mc 4 --seed 1 \\\n"
                              "      --budget 300 --workers 2 --out out/tune\n"
                              "  hil tune --scenario scenarios/short_smoke.toml --budget 8 --workers 0 "
                              "--out /tmp/t\n"
                              "  hil tune --scenario scenarios/paper_mixed.toml --duration 10 --budget 40 \\\n"
                              "      --holdout scenarios/heading_opp.toml --holdout scenarios/figure8.toml \\\n"
                              "      --out out/tune-holdout")
    p.add_argument("--scenario", action="append", required=True, metavar="S",
                   help="scenario to tune on (repeatable)")
    p.add_argument("--mc", type=int, default=1, metavar="N",
                   help="seeded cases per scenario (pose-noise seed and --vary draws, as hil sweep; "
                        "default 1)")
    p.add_argument("--seed", type=int, default=0, metavar="K",
                   help="seed of the cases and of the optimizer (default 0)")
    p.add_argument("--vary", default="", metavar="FIELD=A:B,...",
                   help="fields drawn per case, as hil sweep --vary (default none)")
    p.add_argument("--budget", type=int, required=True, metavar="TRIALS",
                   help="finished trials the search stops at (counting those already in DIR)")
    p.add_argument("--spec", default="specs/paper_fis.toml", metavar="SPEC",
                   help="base spec: its rules, set types and vertex order (default %(default)s)")
    p.add_argument("--free", default="ex,ey,eth,kx,ky,kth,kd", metavar="VARS",
                   help="variables whose vertices move (default: all, %(default)s)")
    p.add_argument("--spread", type=float, default=4.0, metavar="F",
                   help="each vertex gap may shrink or grow by up to this factor before the gaps "
                        "are rescaled to the range (default %(default)s)")
    p.add_argument("--batch", type=int, default=4, metavar="N",
                   help="trials asked of the optimizer at once and run in parallel (default "
                        "%(default)s; a search is the same for a seed and batch whatever --workers)")
    p.add_argument("--kind", default="exact", choices=("exact", "rules"),
                   help="table kind each trial builds in memory (default %(default)s, ~0.05 s; "
                        "rules ~1 s)")
    p.add_argument("--sampler", default="tpe", choices=SAMPLERS,
                   help="optuna sampler: tpe (multivariate TPE, default) or cmaes (CMA-ES; a --batch "
                        "of its population size, 4 + 3 ln(parameters), wastes no trial)")
    p.add_argument("--objective", default="pos", choices=OBJECTIVES,
                   help="per case, RMS position error ratio fuzzy / classical at matched effort (pos, "
                        "default), or the geometric mean of it and the RMS heading error ratio "
                        "(pos+heading)")
    p.add_argument("--classical-scale", default="0.125:8:13", metavar="LO:HI:N",
                   help="classical front per case: gains x N scales geometric from LO to HI "
                        "(default %(default)s); also the first bracket of the matched-effort check")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override every tuning scenario's run.duration_s")
    p.add_argument("--holdout", action="append", default=[], metavar="S",
                   help="scenario to check the best spec on after the search (repeatable)")
    p.add_argument("--holdout-duration", type=float, default=None, metavar="S",
                   help="override the held-out scenarios' run.duration_s")
    p.add_argument("--fresh", type=int, default=0, metavar="N",
                   help="after the search, check the best spec on N fresh cases of each --scenario "
                        "(drawn as the tuned ones, with --vary, from --fresh-seed; default 0: none)")
    p.add_argument("--fresh-seed", type=int, default=None, metavar="K",
                   help="seed of the --fresh cases (default: --seed + 1000); must differ from --seed")
    p.add_argument("--no-check", action="store_true",
                   help="skip the best spec's real matched-effort runs on the tuned cases")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for --scheduler (default 10)")
    p.add_argument("--workers", type=nonnegative_int, default=os.cpu_count() or 1, metavar="N",
                   help=f"local Dask worker processes (default one per core, {os.cpu_count()}); "
                        "0 = a loop in this process")
    p.add_argument("--out", required=True, metavar="DIR", help="output and storage folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from ..engine import add_flag
    add_flag(p)
    p.set_defaults(func=_cmd, serial=False)


def _scenarios(paths, what: str):
    from specfmt.scenario import load_scenario
    from specfmt.specfile import SpecError

    from ..scenarios import check_firmware_rate
    out = []
    for s in paths:
        try:
            out.append((str(Path(s).resolve()), load_scenario(s)))
            check_firmware_rate(out[-1][1], s)
        except SpecError as exc:
            raise UserError(f"{what}: {exc}") from None
        except OSError as exc:
            raise UserError(f"{what} {s}: {exc.strerror or exc}") from None
    return out


def _duration(v, flag):
    if v is not None and not 0 < v <= 3600:
        raise UserError(f"{flag}: need 0 < S <= 3600, got {v}")
    return v


def make_search(args):
    from specfmt.fis_spec import load_spec
    from specfmt.specfile import SpecError

    from ..studies import tune
    from ..studies.sweep_cases import apply_case, make_cases, parse_vary, same_cases_warning
    if args.budget < 1:
        raise UserError(f"--budget: need at least 1 trial, got {args.budget}")
    if args.mc < 1:
        raise UserError(f"--mc: need at least 1 case, got {args.mc}")
    if not 1 <= args.batch <= 256:
        raise UserError(f"--batch: need 1..256, got {args.batch}")
    if not 0 <= args.fresh <= 1000:
        raise UserError(f"--fresh: need 0..1000 cases, got {args.fresh}")
    if args.fresh_seed is not None and args.fresh_seed == args.seed:
        raise UserError(f"--fresh-seed {args.fresh_seed}: the tuned cases' seed; fresh cases need another")
    if not 1 < args.spread <= 100:
        raise UserError(f"--spread: need 1 < F <= 100, got {args.spread}")
    _duration(args.duration, "--duration")
    _duration(args.holdout_duration, "--holdout-duration")
    scales = parse_scales(args.classical_scale)
    vary = parse_vary(args.vary)
    try:
        spec = load_spec(args.spec)
    except SpecError as exc:
        raise UserError(str(exc)) from None
    if spec.classical:
        from firmware_py.lut_table import GAIN_NAMES

        from ..run.classical import check_scales
        check_scales([spec.classical[g] for g in GAIN_NAMES if g in spec.classical], scales)
    names = {v.name for v in (*spec.inputs, *spec.outputs)}
    free = [n.strip() for n in args.free.split(",") if n.strip()]
    bad = [n for n in free if n not in names]
    if bad or not free:
        raise UserError(f"--free: expected names from {', '.join(sorted(names))}, got {args.free!r}")
    space = tune.space_of(spec, set(free))
    if not space:
        raise UserError(f"--free {args.free}: these variables have no vertex inside their range to move")
    refs = []
    for path, sc in _scenarios(args.scenario, "--scenario"):
        same = same_cases_warning(sc, args.mc, vary)
        if same:
            print(f"hil tune: warning: {same}", file=sys.stderr)
        for c in make_cases(args.mc, args.seed, vary):
            apply_case(sc, c, args.duration)        # a bad --vary for this scenario fails here
            refs.append(tune.CaseRef(path, c, f"{sc.name}#{c.index}"))
    settings = tune.Settings(cases=tuple(refs), duration_s=args.duration, kind=args.kind,
                             engine=args.engine)
    return tune.Search(out=output_dir(args.out, "--out"), base_spec=spec, space=space, settings=settings,
                       scales=scales, seed=args.seed, spread=args.spread, batch=args.batch,
                       sampler=args.sampler, objective=args.objective, meta={"vary": args.vary})


def fresh_refs(args) -> tuple[list, int]:
    """--fresh cases of every --scenario: --vary drawn from --fresh-seed, labelled apart."""
    from ..studies import tune
    from ..studies.sweep_cases import make_cases, parse_vary
    seed = args.seed + 1000 if args.fresh_seed is None else args.fresh_seed
    refs = []
    for path, sc in _scenarios(args.scenario, "--scenario"):
        for c in make_cases(args.fresh, seed, parse_vary(args.vary)):
            refs.append(tune.CaseRef(path, c, f"{sc.name}#fresh{seed}.{c.index}"))
    return refs, seed


def _cmd(args) -> int:
    import dataclasses

    from ..studies import tune, tune_report
    search = make_search(args)
    holdout = _scenarios(args.holdout, "--holdout")

    def log(msg):
        if not args.quiet:
            print(f"hil tune: {msg}", file=sys.stderr, flush=True)

    client, cluster = _start_client(args)
    try:
        study = tune.search_run(search, args.budget, client=client, progress=not args.quiet, log=log)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    best = tune.best_trial(study)
    checks, held = {}, {}
    if best is not None:
        text = tune.spec_text(tune.spec_of_trial(search, best))
        base_text = tune.spec_text(search.base_spec)

        def three_ways(settings, refs, what):
            return {"what": what, "duration_s": settings.duration_s,
                    "best": tune_report.matched_check(settings, refs, text, search.scales, log),
                    "best_k0": tune_report.matched_check(settings, refs, text, search.scales, log,
                                                         own_k0=True),
                    "base": tune_report.matched_check(settings, refs, base_text, search.scales, log)}
        if not args.no_check:
            checks["tuned"] = tune_report.matched_check(search.settings, search.settings.cases, text,
                                                        search.scales, log)
            checks["tuned_k0"] = tune_report.matched_check(search.settings, search.settings.cases,
                                                           text, search.scales, log, own_k0=True)
        if holdout:
            from ..studies.sweep_cases import Case
            hs = dataclasses.replace(search.settings, duration_s=args.holdout_duration)
            refs = [tune.CaseRef(p, Case(0, sc.pose_sensor.seed, ()), sc.name)   # as the file says
                    for p, sc in holdout]
            held["holdout"] = three_ways(hs, refs, "Each scenario as its file says (its own seed)")
        if args.fresh:
            refs, seed = fresh_refs(args)
            held["fresh"] = three_ways(search.settings, refs,
                                       f"{args.fresh} cases per scenario drawn with --vary from seed {seed}")
            held["fresh"]["refs"] = refs
    res = tune_report.write_outputs(search, study, checks, held, log)
    rows = res["rows"]
    failed = sum(1 for r in rows if r["state"] == tune.STATE_FAILED)
    line = f"{len(rows)} trials ({failed} failed)"
    if best is not None:
        line += f", best trial {best.number}: objective {best.value:.4f}"
    print(f"{line} -> {search.out}/trials.csv, best.toml, best_k0.toml, checks.json, front.png, "
          "summary.md, cases/")
    return 0
