"""Arguments shared by the commands that join a Zenoh network."""

from __future__ import annotations

import argparse
import os

from riskgame.service.errors import UserError


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="default", help="co-simulation name (key chunk), default 'default'")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:0")
    p.add_argument("--zenoh-config", metavar="FILE", default=os.environ.get("ZENOH_CONFIG") or None,
                   help="zenoh json5 config file (deploy/); default $ZENOH_CONFIG; "
                   "--connect/--listen override its endpoints")
    p.add_argument("--mode", choices=("peer", "client"), default=None,
                   help="zenoh mode (default peer, or the config file's)")


def zenoh_config(args):
    """A zenoh.Config from the shared arguments; one-line ``UserError`` when they are wrong."""
    from riskgame.service.keys import InvalidKeyChunk, validate_chunk
    from riskgame.service.zenoh_session import ZenohConfigError, make_config

    try:
        validate_chunk("world", args.world)
        mode = args.mode or (None if args.zenoh_config else "peer")
        return make_config(mode=mode, connect=args.connect, listen=args.listen, config_file=args.zenoh_config)
    except (ZenohConfigError, InvalidKeyChunk) as exc:
        raise UserError(str(exc)) from None


def open_session(conf):
    import zenoh

    from riskgame.service.zenoh_session import _zenoh_message

    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise UserError(f"cannot open the zenoh session: {_zenoh_message(exc)}") from None
