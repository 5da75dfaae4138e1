"""``riskgame cmetric``: score the drivers of a trajectory file (CMetric -> theta -> class)."""

from __future__ import annotations

import json
import sys

from riskgame.service.errors import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("cmetric", help="score drivers of a trajectory log, SUMO FCD or NGSIM file",
                       description="CMetric of every vehicle, its theta = M(zeta) and class: the estimator the "
                                   "planner runs online (models.cmetric.score_log: windows ending at the last step, "
                                   "every --stride before it; the driver definition takes the confidence-weighted "
                                   "mean). Below the confidence threshold: theta 0, 'neutral (not enough context)'.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("log", nargs="?", help="a co-simulation log (folder or trajectories.csv)")
    src.add_argument("--fcd", metavar="FILE", help="SUMO FCD output (sumo --fcd-output)")
    src.add_argument("--ngsim", metavar="FILE", help="NGSIM vehicle-trajectory CSV (feet, 10 Hz)")
    p.add_argument("--definition", choices=("driver", "paper"), default=None,
                   help="driver (local graphs, lane-relative indicators, confidence) or paper (Chandra et al. "
                        "exactly); default: the definition the risk map was fitted on, as the planner")
    p.add_argument("--radius", type=float, default=None,
                   help="graph radius [m] of the chosen definition (default: driver 50, paper 20)")
    p.add_argument("--window", type=float, default=5.0, help="window [s] (default 5, as the planner)")
    p.add_argument("--stride", type=float, default=1.0, help="window stride [s] (default 1)")
    p.add_argument("--map", metavar="FILE", help="risk map JSON (default: the shipped map)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: {'estimator': {definition, window_s, ...}, 'vehicles': {id: ...}}")
    p.set_defaults(func=run)


def run(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    from riskgame.models.behaviour import score_file
    from riskgame.models.cmetric import CMetricParams
    from riskgame.models.risk_map import default_risk_map, load_risk_map
    from riskgame.models.trajectory_io import TrajectoryFormatError

    if args.fcd:
        path, kind = args.fcd, "fcd"
    elif args.ngsim:
        path, kind = args.ngsim, "ngsim"
    else:
        path, kind = args.log, "log"
        if Path(path).is_dir():
            path = str(Path(path) / "trajectories.csv")
    if not args.window > 0 or not args.stride > 0:
        raise UserError("--window and --stride must be positive")
    if args.radius is not None and not args.radius > 0:
        raise UserError("--radius must be positive")
    if not Path(path).is_file():
        raise UserError(f"{path}: no such file")
    try:
        risk_map = load_risk_map(args.map) if args.map else default_risk_map()
    except (ValueError, OSError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    params = CMetricParams(definition=args.definition or risk_map.cmetric_definition)
    if args.radius is not None:
        params = replace(params, **({"radius": args.radius} if params.definition == "driver" else {"mu": args.radius}))
    try:
        scores = score_file(path, kind, args.window, stride_s=args.stride, risk_map=risk_map, params=params)
    except (TrajectoryFormatError, ValueError, OSError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    estimator = {"definition": params.definition, "window_s": args.window, "stride_s": args.stride,
                 "radius_m": params.local_radius, "min_confidence": params.min_confidence,
                 "map_definition": risk_map.cmetric_definition}
    if params.definition != risk_map.cmetric_definition:
        print(f"riskgame cmetric: warning: the risk map was fitted on the {risk_map.cmetric_definition} "
              f"definition; theta and class of {params.definition} zetas through it are not calibrated", file=sys.stderr)
    if args.json:
        json.dump({"estimator": estimator, "vehicles": scores}, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(f"definition {params.definition}, window {args.window:g} s, stride {args.stride:g} s, radius "
          f"{params.local_radius:g} m, min confidence {params.min_confidence:g}")
    print(f"{'vehicle':<12} {'cmetric':>8} {'theta':>7}  {'class':<28} {'conf':>5} {'windows':>7}")
    for vid, s in scores.items():
        z = "-" if s["cmetric"] is None else f"{s['cmetric']:.2f}"
        print(f"{vid:<12} {z:>8} {s['theta']:7.2f}  {s['class']:<28} {s['confidence']:5.2f} {s['windows']:7d}")
    return 0
