"""``riskgame reproduce``: the paper's experiments in closed loop, swept on Dask (``experiments/``)."""

from __future__ import annotations

import shlex
import sys

from riskgame.service.errors import UserError


def add_parser(sub) -> None:
    from riskgame.experiments.runner import EXPERIMENTS, GRID_NAMES

    p = sub.add_parser("reproduce", help="run one of the paper's experiments (or all) and write its report",
                       description="Run an experiment's grid of closed-loop SUMO runs on Dask (a local cluster by "
                                   "default), cache each run's metrics, and write CSV, PNG and report.md to "
                                   "OUT/NAME/. Experiments: " + ", ".join(EXPERIMENTS) + ".")
    p.add_argument("name", metavar="NAME", choices=list(EXPERIMENTS) + ["all"], help="experiment, or 'all'")
    p.add_argument("--mode", choices=("closed-loop", "equilibrium", "two-egos"), default="closed-loop",
                   help="closed-loop: the ego among SUMO's humans (default); equilibrium: both merge agents follow "
                        "the game's feedback equilibrium, noise sampled (the paper's setting): merge-distance and "
                        "merge-yield become equilibrium-merge, baseline becomes equilibrium-baseline; two-egos: the "
                        "SUMO merge with both agents planned (merge-distance, merge-yield -> two-egos-merge)")
    p.add_argument("--grid", choices=GRID_NAMES, default="tiny",
                   help="grid size (default tiny; 'sample': a small spread of the full grid, safety only)")
    p.add_argument("--runs", type=int, default=None, metavar="N", help="runs per cell (default: the grid's)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://host:8786 (default: a local "
                   "cluster)")
    p.add_argument("--workers", type=int, default=2, metavar="W",
                   help="local cluster: worker processes, one thread each (default 2)")
    p.add_argument("--isolate", action="store_true", help="run every cell in a fresh subprocess")
    p.add_argument("--map", metavar="FILE", help="risk map JSON for the estimates, the humans' true theta and the "
                   "classes (default: the shipped map)")
    p.add_argument("--out", default="out/reproduce", metavar="DIR", help="output folder (default out/reproduce)")
    p.add_argument("--cache", metavar="DIR", help="cell cache (default OUT/cache); a rerun resumes from it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


MODE_NAMES = {  # --mode: the closed-loop experiment's name -> the experiment run in that mode
    "equilibrium": {"merge-distance": "equilibrium-merge", "merge-yield": "equilibrium-merge",
                    "baseline": "equilibrium-baseline", "equilibrium-merge": "equilibrium-merge",
                    "equilibrium-baseline": "equilibrium-baseline"},
    "two-egos": {"merge-distance": "two-egos-merge", "merge-yield": "two-egos-merge",
                 "two-egos-merge": "two-egos-merge"},
}


def run(args) -> int:
    from pathlib import Path

    from riskgame.experiments.runner import EXPERIMENTS, reproduce
    from riskgame.experiments.sweep import SweepError

    if args.runs is not None and args.runs < 1:
        raise UserError("--runs must be at least 1")
    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    if args.scheduler and not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise UserError(f"--scheduler {args.scheduler!r}: expected an address like tcp://host:8786")
    if not args.verbose:  # dask's INFO lines (cluster start and stop) would bury the progress bar
        import logging

        import distributed  # noqa: F401 - configures its loggers on import; quieten them after

        logging.getLogger("distributed").setLevel(logging.WARNING)
    risk_map = None
    if args.map:
        from riskgame.models.risk_map import load_risk_map

        try:
            risk_map = load_risk_map(args.map)
        except (OSError, ValueError) as exc:
            raise UserError(f"--map {args.map}: {' '.join(str(exc).split())}") from None
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    if args.mode != "closed-loop":
        table = MODE_NAMES[args.mode]
        if args.name == "all":
            names = sorted(set(table.values()))
        elif args.name in table:
            names = [table[args.name]]
        else:
            raise UserError(f"--mode {args.mode}: {args.name!r} has no {args.mode} form; "
                            f"use one of {', '.join(sorted(table))}")
    lacking = [n for n in names if args.grid not in EXPERIMENTS[n].grids()]
    if lacking:
        raise UserError(f"--grid {args.grid} is not defined for {', '.join(lacking)}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror}") from None
    command = "riskgame " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "riskgame reproduce"
    try:
        summaries = reproduce(names, args.grid, out, runs=args.runs, cache=Path(args.cache) if args.cache else None,
                              scheduler=args.scheduler, workers=args.workers, isolate=args.isolate,
                              progress=not args.no_progress, command=command, risk_map=risk_map,
                              risk_map_source=f"--map {args.map}" if args.map else None)
    except SweepError as exc:
        print(f"riskgame reproduce: {exc}; the other cells are cached, rerun to resume", file=sys.stderr)
        return 1
    except OSError as exc:
        if "scheduler" in str(exc).lower() or "connect" in str(exc).lower():
            raise UserError(f"--scheduler {args.scheduler}: {exc}") from None
        raise
    for name, s in summaries.items():
        verdicts = ", ".join(f"{k}={v}" for k, v in s.items() if k.startswith("verdict")) or "illustration"
        print(f"{name}: {verdicts} ({s['cells']} cells, {s['cell_wall_s']:.0f} s of runs) -> {out / name / 'report.md'}")
    print(f"index: {out / 'index.md'}")
    return 0
