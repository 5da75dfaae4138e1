"""``riskgame validate-cmetric``: CMetric against simulated drivers whose aggressiveness is known.

SUMO populations (``highway`` over lane counts and densities, ``merge``) and a second, independent
simulator (highway-env, optional ``validation`` extra), scored per condition beside the trivial
baselines and a learned combination (``experiments/cmetric_validation.py``). The runs are cells of
the project's sweep engine (Dask, as ``riskgame reproduce``), cached in ``OUT/cache``. Writes a JSON
of every human's point, a scatter PNG and a markdown report.
"""

from __future__ import annotations

import json
import shlex
import time
from pathlib import Path

from riskgame.service.errors import UserError

HAND_WRITTEN = "<!-- hand-written: kept when the report is regenerated -->"
FULL_SEEDS = 6  # seeds per condition of --full


def add_parser(sub) -> None:
    p = sub.add_parser("validate-cmetric", help="CMetric vs the true aggressiveness of simulated drivers",
                       description="SUMO (highway over lanes and densities, merge) and highway-env drivers of known "
                                   "aggressiveness; per condition Spearman rho and the tercile AUC of zeta, the paper "
                                   "definition, the trivial baselines and a learned combination.")
    p.add_argument("--seeds-per-condition", type=int, default=2, help="seeds of each condition (default 2)")
    p.add_argument("--full", action="store_true", help=f"the full set: {FULL_SEEDS} seeds per condition")
    p.add_argument("--sources", default="sumo-highway,sumo-merge,highway-env",
                   help="populations, comma-separated (default all: sumo-highway,sumo-merge,highway-env)")
    p.add_argument("--lanes", default=None, help="lane counts of sumo-highway and highway-env, e.g. 2,3 (default 2,3,4)")
    p.add_argument("--densities", default=None,
                   help="densities [veh/km/lane] of sumo-highway and highway-env (default 15,40 and 15,35)")
    p.add_argument("--definition", choices=("driver", "paper"), default="driver",
                   help="CMetric definition under test (default driver; the paper one is scored beside it)")
    p.add_argument("--duration", type=float, default=60.0, help="[s] simulated per SUMO run (default 60)")
    p.add_argument("--no-fastlane", action="store_true", help="skip the fast-lane scene")
    p.add_argument("--jobs", type=int, default=1,
                   help="Dask worker processes of the local cluster, one run at a time each (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler, e.g. tcp://host:8786 (default: a local cluster of --jobs workers)")
    p.add_argument("--cache", metavar="DIR", help="cell cache (default OUT/cache); a rerun reuses the runs whose "
                                                   "settings and scoring code are unchanged")
    p.add_argument("--out", default="out/validation", help="folder for the JSON and PNG (default out/validation)")
    p.add_argument("--report", metavar="FILE", default=None,
                   help="markdown report to write (e.g. docs/cmetric_validation.md; default <out>/report.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import os
    from dataclasses import asdict

    from riskgame.experiments.cmetric_validation import (SCHEMA, SOURCES, ValidationSettings, evaluate, plan_runs,
                                                         plot_validation, report_markdown, sweep_validation)
    from riskgame.experiments.highwayenv_population import available

    if args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    if not args.duration > 0:
        raise UserError("--duration must be positive")
    if args.seeds_per_condition < 1:
        raise UserError("--seeds-per-condition must be at least 1")
    sources = [s.strip() for s in args.sources.split(",") if s.strip()]
    unknown = [s for s in sources if s not in SOURCES]
    if unknown or not sources:
        raise UserError(f"--sources {args.sources!r}: known sources are {', '.join(SOURCES)}")
    skipped = None
    if "highway-env" in sources and (why := available()) is not None:
        sources.remove("highway-env")
        skipped = why
        print(f"riskgame validate-cmetric: skipping highway-env: {why}", flush=True)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror}") from None
    seeds = FULL_SEEDS if args.full else args.seeds_per_condition
    grid = {}
    try:
        if args.lanes:
            lanes = [int(x) for x in args.lanes.split(",")]
            grid.update(sumo_lanes=lanes, he_lanes=lanes)
        if args.densities:
            dens = [float(x) for x in args.densities.split(",")]
            grid.update(sumo_densities=dens, he_densities=dens)
    except ValueError:
        raise UserError("--lanes and --densities: expected comma-separated numbers") from None
    if any(n not in (2, 3, 4) for n in grid.get("sumo_lanes", ())):
        raise UserError("--lanes: each lane count must be 2, 3 or 4")
    if any(not d > 0 for d in grid.get("sumo_densities", ())):
        raise UserError("--densities must be positive")
    runs = plan_runs(seeds, sources=sources, **grid)
    settings = ValidationSettings(duration_s=args.duration, definition=args.definition)
    print(f"riskgame validate-cmetric: {len(runs)} runs ({', '.join(sources)}), definition {args.definition}, "
          f"--jobs {args.jobs}", flush=True)
    t0 = time.perf_counter()
    records, fastlane, stats = sweep_validation(runs, settings, fastlane=not args.no_fastlane, jobs=args.jobs,
                                                cache_dir=Path(args.cache) if args.cache else out / "cache",
                                                scheduler=args.scheduler, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    if stats.cached:
        print(f"  {stats.cached} of {stats.cells} cells from the cache", flush=True)
    result = evaluate(records)
    parts = ["riskgame", "validate-cmetric"] + (["--full"] if args.full else
                                                ["--seeds-per-condition", str(args.seeds_per_condition)])
    parts += (["--lanes", args.lanes] if args.lanes else []) + (["--densities", args.densities] if args.densities else [])
    parts += ["--sources", args.sources, "--definition", args.definition, "--duration", f"{args.duration:g}",
              "--jobs", str(args.jobs), "--out", args.out]
    if args.no_fastlane:
        parts.append("--no-fastlane")
    if args.report:
        parts += ["--report", args.report]
    command = " ".join(shlex.quote(p) for p in parts)
    json_path = out / "cmetric_validation.json"
    fig_path = out / "cmetric_validation.png"
    json_path.write_text(json.dumps({"schema": SCHEMA, "command": command, "settings": asdict(settings),
                                     "skipped": skipped, "fastlane": fastlane, "result": result.to_json(),
                                     "wall_s": wall, "runs": records}, indent=1) + "\n")
    plot_validation(records, result, fig_path)
    report = Path(args.report) if args.report else out / "report.md"
    report.parent.mkdir(parents=True, exist_ok=True)

    def rel(p: Path) -> str:
        try:
            return os.path.relpath(p.resolve(), report.parent.resolve())
        except ValueError:
            return str(p)

    text = report_markdown(result, runs, settings, command, wall, rel(fig_path), rel(json_path), skipped, fastlane)
    if report.is_file():  # keep the hand-written analysis below the marker of an earlier report
        old = report.read_text()
        if HAND_WRITTEN in old:
            text = text.rstrip("\n") + "\n\n" + old[old.index(HAND_WRITTEN):]
    report.write_text(text)

    def f(x):
        return "n/a" if x is None else f"{x:.2f}"

    print(f"  {'condition':<38} {'n':>4}  zeta rho/AUC   best baseline rho/AUC   targets")
    for cond, c in result.conditions.items():
        z = c["scores"]["zeta"]
        if cond.endswith("(all)"):
            print(f"  {cond:<38} {c['n']:4d}  {f(z['rho'])} / {f(z['auc'])}   (pooled)")
            continue
        v = result.verdict(cond)
        ok = "met" if v["rho_target"] and v["auc_target"] and v["beats_baselines"] else "NOT met"
        print(f"  {cond:<38} {c['n']:4d}  {f(z['rho'])} / {f(z['auc'])}    {f(v['best_baseline_rho'])} / "
              f"{f(v['best_baseline_auc'])}            {ok}")
    if fastlane:
        print("  fast lane, AUC of zeta for its drivers (0.5 = lane not scored): "
              + ", ".join(f"{k} {f(v['auc_fast_lane'])}" for k, v in fastlane.items()))
    print(f"  json: {json_path}\n  figure: {fig_path}\n  report: {report}\n  wall time {wall:.0f} s")
    return 0
