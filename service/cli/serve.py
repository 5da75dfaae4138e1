"""``riskgame serve``: the planner service for one ego, or for many from one subscription
(``--ego A --ego B ...``, ``--all-egos``: :class:`~riskgame.service.planner_node.MultiPlannerService`)."""

from __future__ import annotations

import logging
import signal
import threading
from dataclasses import replace

from riskgame.service.errors import UserError
from .common import add_zenoh_args, open_session, zenoh_config

_LOG = logging.getLogger(__name__)


def add_parser(sub) -> None:
    p = sub.add_parser("serve", help="run the planner service for one ego or many",
                       description="Subscribe to the world's states, plan for each ego every step and publish "
                                   "riskgame.plan/1 per ego. Several egos share one subscription and a pool of "
                                   "planning processes. Stops on SIGINT/SIGTERM.")
    add_zenoh_args(p)
    p.add_argument("--ego", action="append", default=None, metavar="ID",
                   help="an ego's SUMO vehicle id (repeatable; default 'ego')")
    p.add_argument("--all-egos", action="store_true",
                   help="also plan for every ego that appears in the states (role 'ego') and that no other "
                        "planner serves yet")
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="several egos: planning processes (default: one per core, at most one per ego)")
    p.add_argument("--threads", action="store_true",
                   help="several egos: plan in threads of this process instead of processes (for comparison)")
    p.add_argument("--scenario", default="merge", help="scenario whose road the planner models (default merge)")
    p.add_argument("--lanes", type=int, default=None, help="lanes of the highway scenario")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="planner settings (TOML; `riskgame config --defaults` prints every key); "
                        "the options below override it")
    p.add_argument("--theta-ego", type=float, default=None, help="the ego's risk parameter (default 0)")
    p.add_argument("--theta-human", type=float, default=None,
                   help="a fixed theta for every human instead of the CMetric estimate")
    p.add_argument("--target-lane", type=int, default=None,
                   help="lane the ego should reach (default: 0 in merge, keep lane otherwise)")
    p.add_argument("--max-humans", type=int, default=None, help="humans in the game (default 3)")
    p.add_argument("--radius", type=float, default=None, help="[m] humans within this radius (default 80)")
    p.add_argument("--horizon", type=int, default=None, help="planning horizon in 0.1 s steps (default 30)")
    p.add_argument("--verify-every", type=int, default=0,
                   help="cross-check every k-th plan by an independent route (default 0: never)")
    p.add_argument("--dump-games", metavar="DIR", default=None,
                   help="write every LQ game solved (riskgame.lq_game/1, one file per step; `riskgame solve` "
                        "reads them); one ego per process only")
    p.add_argument("--verify-max-states", type=int, default=None, metavar="N",
                   help="skip the cross-check of games with more states (default 32: up to 7 humans)")
    p.add_argument("--verify-budget", type=float, default=None, metavar="SECONDS",
                   help="cancel a cross-check running longer than this (default 120)")
    p.add_argument("--verify-ipopt-max-states", type=int, default=None, metavar="N",
                   help="run the cross-check's CasADi/IPOPT route on games up to N states (default 8: the ego and "
                        "one human, about 4 s a check; 12 takes about a minute; 0: never); larger games are "
                        "checked by the saddle route alone")
    p.set_defaults(func=run)


def theta_factory(args):
    """A picklable callable making the theta source of the arguments (one per planning process)."""
    from functools import partial

    from riskgame.planner.estimates import FixedTheta

    if args.theta_human is not None:
        return partial(FixedTheta, args.theta_human)
    from riskgame.planner.cmetric_source import CMetricTheta
    return CMetricTheta.default


def build_service_parts(args):
    """(road, planner config, theta source) from the arguments."""
    from dataclasses import replace

    from riskgame.planner.config import ConfigError, load_config
    from riskgame.planner.core import PlannerConfig
    from riskgame.sumo_scenarios.roads import road_for_scenario

    try:
        base = load_config(args.config) if args.config else PlannerConfig()
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    given = {"horizon": args.horizon, "max_humans": args.max_humans, "radius_m": args.radius,
             "theta_ego": args.theta_ego}
    given = {k: v for k, v in given.items() if v is not None}
    if given.get("horizon", 1) < 1 or given.get("max_humans", 0) < 0 or given.get("radius_m", 1.0) <= 0 \
            or args.verify_every < 0:
        raise UserError("--horizon must be >= 1, --max-humans >= 0, --radius > 0, --verify-every >= 0")
    try:
        road = road_for_scenario(args.scenario, args.lanes)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    target = args.target_lane if args.target_lane is not None else base.target_lane
    if target is None and args.scenario == "merge":
        target = 0
    if target is not None and not 0 <= target < len(road.lane_y):
        raise UserError(f"--target-lane {target}: the road has lanes 0..{len(road.lane_y) - 1}")
    cfg = replace(base, target_lane=target, **given)
    return road, cfg, theta_factory(args)()


def run(args) -> int:
    from riskgame.service.keys import InvalidKeyChunk, validate_chunk

    road, cfg, source = build_service_parts(args)
    conf = zenoh_config(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    from riskgame.service.verify_worker import VerifySettings

    verify = VerifySettings()
    try:
        if args.verify_max_states is not None:
            verify = replace(verify, max_states=args.verify_max_states)
        if args.verify_budget is not None:
            verify = replace(verify, budget_s=args.verify_budget)
        if args.verify_ipopt_max_states is not None:
            verify = replace(verify, ipopt_max_states=args.verify_ipopt_max_states)
    except ValueError:
        raise UserError("--verify-max-states must be >= 1, --verify-budget > 0 and --verify-ipopt-max-states >= 0") \
            from None
    egos = args.ego or ([] if args.all_egos else ["ego"])
    if args.workers < 0:
        raise UserError("--workers must be >= 0")
    if len(egos) == 1 and not args.all_egos:
        return _serve_one(conf, stop, egos[0], args, road, cfg, source, verify)
    from riskgame.service.planner_node import MultiPlannerService, MultiServiceConfig

    if args.dump_games:
        raise UserError("--dump-games serves one ego per process; drop the extra --ego or --all-egos")
    try:
        multi = MultiServiceConfig(world=args.world, egos=tuple(egos), all_egos=args.all_egos, workers=args.workers,
                                   threads=args.threads, verify_every=args.verify_every, verify=verify)
        for ego in egos:
            validate_chunk("ego", ego)
    except (InvalidKeyChunk, ValueError) as exc:
        raise UserError(str(exc)) from None
    with open_session(conf) as session:
        with MultiPlannerService(session, multi, road, cfg, theta_factory(args)) as service:
            names = ", ".join(repr(e) for e in egos)
            more = (" and every other ego that appears" if egos else "every ego that appears") if args.all_egos else ""
            for ego in egos:
                print(f"riskgame serve: planning for ego {ego!r} in world {args.world!r}", flush=True)
            print(f"riskgame serve: {names}{more} in world {args.world!r}, one subscription, "
                  f"{service.planners} planning {'threads' if args.threads else 'processes'}", flush=True)
            service.run(stop)
            statuses = service.status()
    for ego, st in statuses.items():
        c = st["counters"]
        print(f"riskgame serve: {ego}: stopped after {c['plans']} plans ({c['fallback_plans']} fallback), "
              f"solve median {c['solve_ms_median']:.1f} ms", flush=True)
    return 0


def _serve_one(conf, stop, ego, args, road, cfg, source, verify) -> int:
    from riskgame.service.keys import InvalidKeyChunk
    from riskgame.service.planner_node import PlannerService, ServiceConfig

    try:
        svc_cfg = ServiceConfig(world=args.world, ego=ego, verify_every=args.verify_every, verify=verify,
                                dump_games=args.dump_games)
    except InvalidKeyChunk as exc:
        raise UserError(str(exc)) from None
    with open_session(conf) as session:
        try:
            service = PlannerService(session, svc_cfg, road, cfg, source)
        except InvalidKeyChunk as exc:
            raise UserError(str(exc)) from None
        with service:
            print(f"riskgame serve: planning for ego {ego!r} in world {args.world!r}", flush=True)
            service.run(stop)
            st = service.status()["counters"]
    print(f"riskgame serve: stopped after {st['plans']} plans ({st['fallback_plans']} fallback), "
          f"solve median {st['solve_ms_median']:.1f} ms", flush=True)
    return 0
