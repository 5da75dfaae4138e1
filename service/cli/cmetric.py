"""``riskgame cmetric``: score the drivers of a trajectory file (CMetric -> theta -> class)."""

from __future__ import annotations

import json
import sys

from riskgame.service.errors import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("cmetric", help="score drivers of a trajectory log, SUMO FCD or NGSIM file",
                       description="CMetric (Chandra et al. IROS 2020) of every vehicle, its theta = M(zeta) "
                                   "and class. A vehicle present longer than the window gets the mean of its "
                                   "windowed scores.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("log", nargs="?", help="a co-simulation log (folder or trajectories.csv)")
    src.add_argument("--fcd", metavar="FILE", help="SUMO FCD output (sumo --fcd-output)")
    src.add_argument("--ngsim", metavar="FILE", help="NGSIM vehicle-trajectory CSV (feet, 10 Hz)")
    p.add_argument("--window", type=float, default=5.0, help="window [s] (default 5)")
    p.add_argument("--stride", type=float, default=1.0, help="window stride [s] (default 1)")
    p.add_argument("--map", metavar="FILE", help="risk map JSON (default: the shipped map)")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by vehicle id")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from riskgame.models.behaviour import score_file
    from riskgame.models.risk_map import load_risk_map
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
    if not Path(path).is_file():
        raise UserError(f"{path}: no such file")
    try:
        risk_map = load_risk_map(args.map) if args.map else None
        scores = score_file(path, kind, args.window, stride_s=args.stride, risk_map=risk_map)
    except (TrajectoryFormatError, ValueError, OSError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    if args.json:
        json.dump(scores, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(f"{'vehicle':<12} {'cmetric':>8} {'theta':>7}  {'class':<20} {'windows':>7}")
    for vid, s in scores.items():
        z = "-" if s["cmetric"] is None else f"{s['cmetric']:.2f}"
        print(f"{vid:<12} {z:>8} {s['theta']:7.2f}  {s['class']:<20} {s['windows']:7d}")
    return 0
