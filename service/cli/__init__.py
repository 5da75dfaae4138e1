"""The ``riskgame`` command: one subcommand per module, argument parsing only here.

Each command module exposes ``add_parser(subparsers)`` (which registers its arguments and sets
``func``) and a ``run(args) -> int``. User errors exit 2 with one line on stderr, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from riskgame.service.errors import UserError

# subcommand modules, in the order ``--help`` lists them
COMMANDS = (
    "riskgame.service.cli.game",  # solve, verify
    "riskgame.service.cli.demo",  # demo
    "riskgame.service.cli.sim",  # sim
    "riskgame.service.cli.serve",  # serve
    "riskgame.service.cli.config",  # config
    "riskgame.service.cli.watch",  # watch
    "riskgame.service.cli.status",  # status
    "riskgame.service.cli.router",  # router
    "riskgame.service.cli.cmetric",  # cmetric
    "riskgame.service.cli.calibrate",  # calibrate
    "riskgame.service.cli.validate",  # validate-cmetric
    "riskgame.service.cli.reproduce",  # reproduce
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="riskgame",
        description="Risk-aware game-theoretic planning among human drivers (SUMO + Zenoh).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"riskgame {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `riskgame cmetric --json LOG | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"riskgame {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
