"""``riskgame calibrate``: regenerate the zeta -> theta map from planner-driven highway runs, or
(``--source population``) from SUMO's humans of known aggressiveness.

Runs the grid of ``experiments/calibration.py`` on the sweep engine (``experiments/sweep.py``: a
Dask cluster of ``--jobs`` worker processes, or ``--scheduler``; cached per run in ``--cache`` so an
interrupted calibration resumes), fits the map, writes it with
its provenance, a Fig. 3a-like PNG (training runs hollow, held-out seeds filled) and a JSON of
every point, and prints slope, intercept, R^2 and the class boundaries.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from riskgame.service.errors import UserError


def _default_map_path() -> Path:
    import riskgame.models as models

    return Path(models.__file__).resolve().parent / "data" / "risk_map_default.json"


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="regenerate the zeta -> theta risk map from planner-driven runs",
                       description="The planner drives the ego on the highway scenario with a fixed theta per run "
                                   "over a grid of thetas and traffic conditions; the ego's CMetric zeta and its "
                                   "theta give the map theta = beta1 zeta + beta0 and its KMeans classes "
                                   "(Chandra et al. ICRA 2022, Fig. 3a). --source population fits the map on SUMO's "
                                   "human drivers instead, whose aggressiveness is known "
                                   "(experiments/population_calibration.py): the shipped map.")
    p.add_argument("--source", choices=("planner", "population"), default="planner",
                   help="planner: planner-driven runs over --grid (default); population: SUMO humans of known "
                        "aggressiveness on the highway (2-4 lanes, two densities) and the merge, seeds from 300")
    p.add_argument("--seeds-per-condition", type=int, default=6,
                   help="--source population: seeds per traffic condition; the last is held out (default 6)")
    p.add_argument("--other-simulator", action="store_true",
                   help="--source population: also score highway-env drivers (never fitted)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="risk map JSON to write (default: the shipped map, models/data/risk_map_default.json)")
    p.add_argument("--figure", metavar="FILE", default=None, help="PNG to write (default: --out with .png)")
    p.add_argument("--points", metavar="FILE", default=None,
                   help="JSON of every run's point and statistics (default: --out with .points.json)")
    p.add_argument("--jobs", type=int, default=1,
                   help="runs in parallel: Dask worker processes of a local cluster (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="an existing Dask scheduler, e.g. tcp://host:8786, instead of a local cluster")
    p.add_argument("--isolate", action="store_true", help="run every cell in a fresh subprocess")
    p.add_argument("--grid", choices=("small", "full", "dense"), default="small",
                   help="small: 5 thetas x 4 traffic conditions, 40 s runs (~6 min at --jobs 2); "
                        "full: 11 thetas x 8 conditions, 60 s runs (~30 min at --jobs 2); "
                        "dense: 11 thetas x 6 seeds in the lane-changes traffic (3 lanes, 20 humans, 30 veh/km/lane)")
    p.add_argument("--cache", metavar="DIR", default=None,
                   help="one JSON per run; runs found here are not repeated (default out/calibration/cells, "
                        "with --source population out/calibration/population)")
    p.add_argument("--duration", type=float, default=None, help="[s] simulated per run (default: the grid's)")
    p.add_argument("--thetas", metavar="LIST", default=None, help="comma-separated thetas instead of the grid's")
    p.add_argument("--conditions", metavar="LIST", default=None,
                   help="traffic conditions LANES:DENSITY:SEED,... instead of the grid's (e.g. 2:40:0,3:25:1)")
    p.add_argument("--test-seeds", metavar="LIST", default=None,
                   help="comma-separated seeds held out of the fit (default: the grid's; 'none' for none)")
    p.add_argument("--no-lane-choice", action="store_true",
                   help="the ego keeps its lane (plan_step with target_lane=None only)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _grid(args):
    import dataclasses

    from riskgame.experiments.calibration import GRIDS

    grid = GRIDS[args.grid]
    settings = grid.settings
    if args.duration is not None:
        if not args.duration > 0:
            raise UserError("--duration must be positive")
        settings = dataclasses.replace(settings, duration_s=float(args.duration))
    if args.no_lane_choice:
        settings = dataclasses.replace(settings, lane_choice=False)
    thetas = grid.thetas
    if args.thetas:
        try:
            thetas = tuple(float(t) for t in args.thetas.split(","))
        except ValueError:
            raise UserError(f"--thetas {args.thetas!r}: expected comma-separated numbers") from None
        if any(not -5.0 <= t <= 5.0 for t in thetas):
            raise UserError("--thetas must lie in [-5, 5]")
    conditions = grid.conditions
    if args.conditions:
        try:
            conditions = tuple((int(l), float(d), int(sd)) for l, d, sd in
                               (c.split(":") for c in args.conditions.split(",")))
        except ValueError:
            raise UserError(f"--conditions {args.conditions!r}: expected LANES:DENSITY:SEED,...") from None
        if any(l not in (2, 3, 4) or not d > 0 for l, d, _ in conditions):
            raise UserError("--conditions: lanes must be 2, 3 or 4 and density positive")
    test_seeds = grid.test_seeds
    if args.test_seeds is not None:
        try:
            test_seeds = () if args.test_seeds.lower() == "none" else tuple(int(x) for x in args.test_seeds.split(","))
        except ValueError:
            raise UserError(f"--test-seeds {args.test_seeds!r}: expected comma-separated integers or 'none'") from None
    return dataclasses.replace(grid, thetas=thetas, settings=settings, conditions=conditions, test_seeds=test_seeds)


def _command(args) -> str:
    """The command line that regenerates this map (from the parsed arguments, not sys.argv)."""
    parts = ["riskgame calibrate", f"--grid {args.grid}", f"--jobs {args.jobs}"]
    for flag, value in (("--out", args.out), ("--figure", args.figure), ("--points", args.points),
                        ("--cache", args.cache), ("--duration", args.duration), ("--thetas", args.thetas),
                        ("--conditions", args.conditions), ("--test-seeds", args.test_seeds),
                        ("--scheduler", args.scheduler)):
        if value is not None:
            parts.append(f"{flag}={value}" if str(value).startswith("-") else f"{flag} {shlex.quote(str(value))}")
    if args.no_lane_choice:
        parts.append("--no-lane-choice")
    if args.isolate:
        parts.append("--isolate")
    return " ".join(parts)


def format_result(cal, run, out: Path, figure: Path, points: Path) -> str:
    s = cal.summary
    m = cal.risk_map
    lines = [f"riskgame calibrate: {len(run.records)} runs ({run.computed} computed, {run.cached} cached"
             + (f", {len(run.failed)} FAILED" if run.failed else "") + f") in {run.wall_s:.0f} s"]
    lines.append(f"  theta = {m.beta1:+.4f} * zeta {m.beta0:+.4f}   R^2 = {m.r2:.4f}   "
                 f"({s['n_train']} training runs, zeta {s['zeta_range_train'][0]:.3f}..{s['zeta_range_train'][1]:.3f})")
    if s["spearman_train"] is not None:
        lines.append(f"  Spearman(zeta, theta) on the training runs: {s['spearman_train']:+.3f}")
    if s["test"]:
        t = s["test"]
        r2 = "n/a" if t["r2"] is None else f"{t['r2']:.4f}"
        acc = "n/a" if t.get("class_accuracy") is None else f"{t['class_accuracy']:.2f}"
        lines.append(f"  held-out seeds: {t['n']} runs, R^2 {r2}, theta RMSE {t['rmse_theta']:.3f}, "
                     f"{t.get('classes_n', 0)}-class accuracy {acc} (true class: the one whose mean theta is nearest)")
    bounds = ", ".join(f"{b:.3f}" for b in m.thresholds)
    lines.append(f"  class boundaries (zeta): {bounds}")
    for name, (z, th) in zip(m.classes, m.centers):
        lines.append(f"    {name:<18} centre zeta {z:.3f}, mean theta {th:+.2f}")
    lines.append("  per theta: theta  zeta(mean±sd)  lane changes  leader gap [m]  speed [m/s]  collisions")
    for b in s["by_theta"]:
        gap = "-" if b["leader_distance_median"] is None else f"{b['leader_distance_median']:.1f}"
        lines.append(f"    {b['theta']:+5.1f}  {b['zeta_mean']:.3f}±{b['zeta_std']:.3f}  {b['lane_changes_mean']:6.2f}"
                     f"  {gap:>6}  {b['speed_mean']:6.2f}  {b['collisions']}")
    lines.append("  per traffic condition: lanes density seed  zeta range       dzeta/dtheta  Spearman  lane changes"
                 "  collisions")
    for c in s["by_condition"]:
        sl = "-" if c["dzeta_dtheta"] is None else f"{c['dzeta_dtheta']:+.4f}"
        sp = "-" if c["spearman"] is None else f"{c['spearman']:+.2f}"
        lines.append(f"    {c['lanes']:5d} {c['density']:7g} {c['seed']:4d}{'*' if c['test'] else ' '} "
                     f"{c['zeta_min']:.3f}..{c['zeta_max']:.3f}   {sl:>9}   {sp:>7}  {c['lane_changes']:6d}  "
                     f"{c['collisions']:6d}")
    if s["dzeta_dtheta_within_conditions"] is not None:
        lines.append(f"  within conditions: dzeta/dtheta = {s['dzeta_dtheta_within_conditions']:+.4f} "
                     f"(the paper's line implies {1 / -0.76:+.2f}); * = held-out seed")
    for w in s["warnings"]:
        lines.append(f"  WARNING: {w}")
    for key, err in run.failed:
        lines.append(f"  failed run {key}: {err}")
    lines.append(f"  map: {out}\n  figure: {figure}\n  points: {points}")
    return "\n".join(lines)


def _population_command(args) -> str:
    parts = ["riskgame calibrate --source population", f"--seeds-per-condition {args.seeds_per_condition}",
             f"--jobs {args.jobs}"]
    if args.other_simulator:
        parts.append("--other-simulator")
    for flag, value in (("--out", args.out), ("--figure", args.figure), ("--points", args.points),
                        ("--cache", args.cache), ("--duration", args.duration), ("--scheduler", args.scheduler)):
        if value is not None:
            parts.append(f"{flag} {shlex.quote(str(value))}")
    return " ".join(parts)


def _fmt(x, spec=".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def format_population(cal, n_runs: int, stats, out: Path, figure: Path, points: Path) -> str:
    s, m = cal.summary, cal.risk_map
    lines = [f"riskgame calibrate --source population: {n_runs} runs ({stats.computed} computed, {stats.cached} "
             f"cached) in {stats.wall_s:.0f} s; CMetric {m.cmetric_definition}, humans with confidence >= "
             f"{s['min_confidence']:g} ({s['humans_below_confidence']} below it left out)",
             f"  theta = {m.beta1:+.4f} * zeta {m.beta0:+.4f}   R^2 = {m.r2:.4f}   ({s['train']['n']} humans)"]
    for name, key in (("fitted humans", "train"), ("held-out SUMO humans", "test"),
                      ("highway-env drivers (never fitted)", "other_simulator")):
        t = s.get(key)
        if not t or not t.get("n"):
            continue
        lines.append(f"  {name}: n {t['n']}, R^2 {_fmt(t['r2'])}, theta RMSE {t['rmse_theta']:.2f}, Spearman(zeta, a) "
                     f"{_fmt(t['spearman_zeta_a'])}, 4-class accuracy {t['class_accuracy']:.2f} (largest class "
                     f"{t['class_chance']:.2f}), side accuracy {t['side_accuracy']:.2f}")
    lines.append("  class boundaries (zeta): " + ", ".join(f"{b:.3f}" for b in m.thresholds))
    for name, (z, th) in zip(m.classes, m.centers):
        lines.append(f"    {name:<18} centre zeta {z:.3f}, mean theta {th:+.2f}")
    lines.append(f"  map: {out}\n  figure: {figure}\n  points: {points}")
    return "\n".join(lines)


def run_population_source(args, out: Path, figure: Path, points: Path) -> int:
    from riskgame.experiments.figures import plot_risk_map
    from riskgame.experiments.population_calibration import run_population

    if args.seeds_per_condition < 2:
        raise UserError("--seeds-per-condition must be at least 2 (the last repetition is held out)")
    if args.duration is not None and not args.duration > 0:
        raise UserError("--duration must be positive")
    if args.other_simulator:
        from riskgame.experiments.highwayenv_population import available

        if (why := available()) is not None:
            raise UserError(f"--other-simulator: {why}")
    from riskgame.experiments.sweep import SweepError

    print(f"riskgame calibrate --source population: {args.seeds_per_condition} seeds per traffic condition, "
          f"--jobs {args.jobs}, cache {args.cache}", flush=True)
    try:
        cal, runs, stats, records = run_population(
            args.seeds_per_condition, other_simulator=args.other_simulator, jobs=args.jobs, cache_dir=args.cache,
            scheduler=args.scheduler, progress=not args.no_progress, command=_population_command(args),
            duration_s=60.0 if args.duration is None else args.duration)
    except ValueError as exc:
        raise UserError(f"cannot fit the map: {exc}") from None
    except SweepError as exc:
        raise UserError(f"runs failed: {exc}") from None
    cal.risk_map.save(out)
    plot_risk_map(cal.risk_map, cal.train, cal.test, figure)
    points.write_text(json.dumps({"schema": "riskgame.population_calibration_points/1", "summary": cal.summary,
                                  "runs": [{"run": r["run"], "humans": [{k: h[k] for k in
                                                                         ("id", "aggressiveness", "zeta",
                                                                          "confidence", "windows")}
                                                                        for h in r["humans"]]}
                                           for r in records]}, indent=1) + "\n")
    print(format_population(cal, len(runs), stats, out, figure, points))
    return 0


def run(args) -> int:

    from riskgame.experiments.calibration import fit_calibration, run_grid
    from riskgame.experiments.figures import plot_risk_map

    if args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    if not args.verbose:  # dask's INFO lines (cluster start and stop) would bury the progress and the result
        import logging

        import distributed  # noqa: F401 - configures its loggers on import; quieten them after

        logging.getLogger("distributed").setLevel(logging.WARNING)
    grid = _grid(args)
    out = Path(args.out) if args.out else _default_map_path()
    figure = Path(args.figure) if args.figure else out.with_suffix(".png")
    points = Path(args.points) if args.points else out.with_suffix(".points.json")
    for p in (out, figure, points):
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{p.parent}: {exc.strerror}") from None
    if args.source == "population":
        args.cache = args.cache or "out/calibration/population"
        return run_population_source(args, out, figure, points)
    args.cache = args.cache or "out/calibration/cells"
    cells = grid.cells()
    print(f"riskgame calibrate: grid {grid.name}: {len(grid.thetas)} thetas x {len(grid.conditions)} traffic "
          f"conditions = {len(cells)} runs of {grid.settings.duration_s:g} s, --jobs {args.jobs}, cache {args.cache}",
          flush=True)
    run_ = run_grid(cells, grid.settings, args.cache, workers=args.jobs, scheduler=args.scheduler,
                    isolate=args.isolate, progress=not args.no_progress)
    command = _command(args)
    try:
        cal = fit_calibration(run_.records, grid.test_seeds, command=command, grid=grid.to_json())
    except ValueError as exc:
        raise UserError(f"cannot fit the map: {exc}") from None
    cal.risk_map.save(out)
    plot_risk_map(cal.risk_map, cal.train, cal.test, figure)
    points.write_text(json.dumps({"schema": "riskgame.calibration_points/1", "grid": grid.to_json(),
                                  "summary": cal.summary,
                                  "runs": [{k: r[k] for k in ("cell", "zeta", "windows", "parts", "driving",
                                                              "lane_changes_chosen", "planner", "bridge", "wall_s")}
                                           for r in run_.records]}, indent=1) + "\n")
    print(format_result(cal, run_, out, figure, points))
    return 1 if run_.failed else 0
