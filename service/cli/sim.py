"""``riskgame sim``: run a scenario's co-simulation bridge on a Zenoh network."""

from __future__ import annotations

import json
import signal
import sys
import threading
from pathlib import Path

from riskgame.service.errors import UserError
from .common import add_zenoh_args, open_session, zenoh_config


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="run a SUMO scenario and its bridge over Zenoh",
                       description="Step a SUMO scenario through libsumo, publish riskgame.state/1 every step "
                                   "and drive the egos by the plans they receive.")
    p.add_argument("scenario", help="scenario name (merge, highway)")
    add_zenoh_args(p)
    p.add_argument("--steps", type=int, default=None, help="steps of 0.1 s (default: the scenario's duration)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="wait for each step's plan (default; reproducible)")
    pace.add_argument("--realtime", dest="lockstep", action="store_false", help="wall-clock pacing, latest plan wins")
    p.add_argument("--rate", type=float, default=1.0,
                   help="real time: simulated seconds per wall-clock second (default 1)")
    p.add_argument("--max-rate", type=float, default=None, metavar="RATE",
                   help="lock-step: run at most RATE simulated seconds per wall-clock second (default: no limit)")
    p.add_argument("--plan-timeout", type=float, default=2.0, help="[s] lock-step wait per step (default 2)")
    p.add_argument("--wait-planners", type=float, default=0.0, metavar="SECONDS",
                   help="before the first step, wait up to this long for each ego's planner (default 0)")
    p.add_argument("--log", metavar="DIR", help="write the run log here (default: a temporary folder)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario parameter, e.g. humans=3 or lanes=4 (repeatable)")
    p.add_argument("--ego-driver", choices=("plan", "sumo"), default="plan",
                   help="who drives the egos: 'plan' (the plans received, default) or 'sumo' (SUMO's own models: the "
                        "reference ego on the same seed; plans are ignored)")
    p.add_argument("--ssm", action="store_true",
                   help="equip the egos with SUMO's SSM device (TTC, DRAC, PET; ssm.xml in the log folder)")
    p.add_argument("--gui", action="store_true", help="run sumo-gui (through traci) instead of libsumo; needs a display")
    p.add_argument("--fcd-output", metavar="FILE", help="write SUMO's floating car data (FCD) output to FILE")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(func=run)


def parse_params(items: list[str]) -> dict:
    import json

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"--param {item!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run(args) -> int:
    import tempfile

    from riskgame.sumo_scenarios.bridge import BridgeConfig, CoSimulation, NoDisplayError, SimulationError, display_problem
    from riskgame.sumo_scenarios.scenarios import make_scenario

    from riskgame.service.bridge_node import BridgeNode, PacingConfig

    if args.steps is not None and args.steps < 1:
        raise UserError("--steps must be at least 1")
    if args.gui and display_problem() is not None:
        raise UserError(f"--gui: sumo-gui needs a display and there is {display_problem()}; run without --gui, "
                        "or under xvfb-run")
    fcd = None
    if args.fcd_output:
        fcd = Path(args.fcd_output).resolve()
        if not fcd.parent.is_dir():
            raise UserError(f"--fcd-output {args.fcd_output}: folder {fcd.parent} does not exist")
    conf = zenoh_config(args)
    log_dir = Path(args.log) if args.log else Path(tempfile.mkdtemp(prefix=f"riskgame-{args.scenario}-"))
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log {log_dir}: {exc.strerror}") from None
    try:
        scenario = make_scenario(args.scenario, args.seed, out_dir=log_dir, **parse_params(args.param))
    except (ValueError, TypeError) as exc:
        raise UserError(str(exc)) from None
    steps = args.steps or scenario.steps
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if not args.rate > 0 or not args.plan_timeout > 0 or not (args.max_rate is None or args.max_rate > 0):
        raise UserError("--rate, --max-rate and --plan-timeout must be positive")
    pacing = PacingConfig(lockstep=args.lockstep, plan_timeout_s=args.plan_timeout, realtime_factor=args.rate,
                          lockstep_max_rate=args.max_rate,
                          wait_for_planners_s=args.wait_planners)
    bridge = BridgeConfig(world=args.world, ego_driver=args.ego_driver, ssm=args.ssm, gui=args.gui,
                          fcd_output=str(fcd) if fcd else None)
    with open_session(conf) as session:
        try:
            sim = CoSimulation(scenario, log_dir, bridge, seed=args.seed)
        except NoDisplayError as exc:
            raise UserError(f"--gui: {exc}") from None
        with sim:
            with BridgeNode(session, sim, args.world, pacing) as node:
                print(f"riskgame sim: {args.scenario} seed {args.seed}, {steps} steps, "
                      f"{'lock-step' if args.lockstep else 'real time'}, egos driven by "
                      f"{'plans' if args.ego_driver == 'plan' else 'SUMO (reference)'}"
                      f"{', SSM on' if args.ssm else ''}, {sim.backend}, log {log_dir}", flush=True)
                bar = None
                if args.progress:
                    from tqdm import tqdm
                    bar = tqdm(total=steps, unit="step", file=sys.stderr)
                try:
                    node.run(steps, stop, progress=bar.update if bar else None)
                except SimulationError as exc:
                    raise UserError(f"{exc} (log so far: {log_dir})") from None
                finally:
                    if bar:
                        bar.close()
                status = node.status()
                st = status["counters"]
    (log_dir / "bridge_status.json").write_text(json.dumps(status, indent=2) + "\n")
    print(f"riskgame sim: done: {st['steps']} steps, {st['plans_applied']} planned ego-steps, "
          f"{st['fallback_steps']} fallback ego-steps, {st['collisions']} collisions "
          f"({st['collisions_ego_caused']} caused by an ego, {st['collisions_into_ego']} into an ego, "
          f"{st['collisions_other']} others); log {log_dir}", flush=True)
    from riskgame.experiments.run_report import format_safety, safety_figures

    for ego in scenario.ego_ids:
        print(f"  {ego}:", flush=True)
        print("\n".join(format_safety(safety_figures(log_dir, ego), indent="    ")), flush=True)
    return 0
