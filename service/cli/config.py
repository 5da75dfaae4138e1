"""``riskgame config``: print the planner's settings as TOML, or check a settings file."""

from __future__ import annotations

from riskgame.service.errors import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("config", help="print the planner's default settings (TOML) or check a settings file",
                       description="Every planner, weight, solver, vehicle and shield setting with its unit. "
                                   "`riskgame serve --config FILE` reads the same format; unknown keys are errors.")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--defaults", action="store_true", help="print the defaults as a TOML file")
    g.add_argument("--check", metavar="FILE", help="read FILE and print the settings it gives")
    p.set_defaults(func=run)


def run(args) -> int:
    from riskgame.planner.config import ConfigError, defaults_toml, load_config

    if args.defaults:
        print(defaults_toml(), end="")
        return 0
    try:
        cfg = load_config(args.check)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    print(defaults_toml(cfg), end="")
    return 0
