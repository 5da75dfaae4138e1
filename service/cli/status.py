"""``riskgame status``: ask every status queryable of a world (router, bridge, planners)."""

from __future__ import annotations

import json
import sys

from .common import add_zenoh_args, open_session, zenoh_config


def add_parser(sub) -> None:
    p = sub.add_parser("status", help="print the status of a world's router, bridge and planners",
                       description="Query riskgame/<world>/**/status and print one line per answer "
                                   "(exit 1 if nothing answers).")
    add_zenoh_args(p)
    p.add_argument("--timeout", type=float, default=2.0, help="[s] wait this long for answers (default 2)")
    p.add_argument("--json", action="store_true", help="print the statuses as one JSON list")
    p.set_defaults(func=run)


def status_key(world: str) -> str:
    from riskgame.service import keys

    return f"{keys.PREFIX}/{keys.validate_chunk('world', world)}/**/status"


def collect(session, world: str, timeout: float) -> tuple[list[dict], list[str]]:
    """(decoded statuses, one-line errors) from every queryable under ``status_key(world)``."""
    from riskgame.service.codec import MessageError, decode_status

    statuses, errors = [], []
    for reply in session.get(status_key(world), timeout=timeout):
        if reply.ok is None:
            errors.append(" ".join(reply.err.payload.to_bytes().decode("utf-8", "replace").split()))
            continue
        try:
            status = decode_status(reply.ok.payload.to_bytes())
        except MessageError as exc:
            errors.append(f"{reply.ok.key_expr}: {exc}")
            continue
        status["key"] = str(reply.ok.key_expr)
        statuses.append(status)
    order = {"router": 0, "bridge": 1, "planner": 2}
    statuses.sort(key=lambda s: (order.get(s["role"], 3), s["id"]))
    return statuses, errors


def _rejected(c: dict) -> str:
    rej = c.get("rejected") or {}
    return ", rejected " + " ".join(f"{k}={v}" for k, v in sorted(rej.items())) if rej else ""


def _verify(c: dict) -> str:
    """The cross-check counts and the latest result, when the planner runs the check."""
    if "verify_ok" not in c:
        return ""
    counts = "/".join(str(c.get(f"verify_{k}", 0)) for k in ("ok", "disagree", "failed", "skipped"))
    last = c.get("verify_latest") or {}
    latest = f", latest step {last['step']} {last.get('status', 'ok')}" if last else ""
    return f", verify ok/disagree/failed/skipped {counts}{latest}"


def format_status(s: dict) -> str:
    """One line for a person."""
    c = s["counters"]
    head = f"{s['role']:8s} {s['id']:<12s} up {s['uptime_s']:7.1f} s"
    if s["role"] == "router":
        who = ", ".join(sorted(str(x.get("identity") or "?") for x in c.get("clients", []))) or "none"
        alive = ", ".join(a.split("/", 2)[-1] for a in c.get("alive", [])) or "none"
        return f"{head}  {c.get('links', 0)} links ({who}); alive: {alive}"
    if s["role"] == "bridge":
        lat = ""
        if "plan_latency_ms_median" in c:
            lat = f", plan latency {c['plan_latency_ms_median']:.1f}/{c['plan_latency_ms_p99']:.1f} ms median/p99"
        return (f"{head}  step {c.get('steps', '?')}, {c.get('plans_received', 0)} plans received, "
                f"{c.get('plans_applied', 0)} applied, {c.get('fallback_steps', 0)} fallback ego-steps, "
                f"{c.get('plan_timeouts', 0)} timeouts, {c.get('collisions', 0)} collisions{lat}{_rejected(c)}")
    if s["role"] == "planner":
        absent = f", {c['ego_absent']} before the ego appeared" if c.get("ego_absent") else ""
        return (f"{head}  {c.get('states', 0)} states{absent}, {c.get('plans', 0)} plans "
                f"({c.get('fallback_plans', 0)} fallback), solve {c.get('solve_ms_median', 0.0):.1f}/"
                f"{c.get('solve_ms_p99', 0.0):.1f} ms median/p99{_verify(c)}{_rejected(c)}")
    return f"{head}  {json.dumps(c, sort_keys=True)}"


def run(args) -> int:
    from riskgame.service.errors import UserError

    if not args.timeout > 0:
        raise UserError("--timeout must be positive")
    conf = zenoh_config(args)
    with open_session(conf) as session:
        statuses, errors = collect(session, args.world, args.timeout)
    if args.json:
        print(json.dumps(statuses, indent=2, sort_keys=True))
    else:
        for s in statuses:
            print(format_status(s))
    for e in errors:
        print(f"riskgame status: {e}", file=sys.stderr)
    if not statuses:
        print(f"riskgame status: nothing answered on {status_key(args.world)} within {args.timeout:g} s",
              file=sys.stderr)
        return 1
    return 0
