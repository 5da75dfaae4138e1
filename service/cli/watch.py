"""``riskgame watch``: print the plans of a running world, for a person watching a run, and each
cross-check result (``riskgame.verify/1``) as it arrives: the latest one is the last
``verify`` line."""

from __future__ import annotations

import json
import signal
import sys
import threading

from .common import add_zenoh_args, open_session, zenoh_config


def add_parser(sub) -> None:
    p = sub.add_parser("watch", help="print live plans (theta per human, solve time, fallbacks) and cross-checks",
                       description="Subscribe to every ego's plans in a world and print one line per plan, "
                                   "and one line per cross-check result (ok, disagree, failed, skipped).")
    add_zenoh_args(p)
    p.add_argument("--every", type=int, default=1, help="print every k-th plan per ego (default 1)")
    p.add_argument("--record", metavar="FILE", help="also append each plan's summary to FILE (JSON lines)")
    p.add_argument("--count", type=int, default=0, help="stop after this many plans (default: run until Ctrl-C)")
    p.set_defaults(func=run)


def plan_summary(plan) -> dict:
    """The fields a person (or the demo's summary) wants from one plan."""
    s = plan.solver
    return {"ego": plan.ego, "step": plan.step, "time": plan.time, "solve_ms": s.solve_ms,
            "iterations": s.iterations, "converged": s.converged, "fallback": s.fallback, "reason": s.reason,
            "breakdown_clamped": list(s.breakdown_clamped), "theta_ego": plan.theta_ego,
            "humans": {h: {"theta": e.theta, "cmetric": e.cmetric, "class": e.cls} for h, e in plan.humans.items()}}


def format_line(sm: dict) -> str:
    hs = " ".join(f"{h}:θ={e['theta']:+.2f}({e['class']})" for h, e in sm["humans"].items()) or "no humans"
    flag = " FALLBACK " + str(sm["reason"]) if sm["fallback"] else ("" if sm["converged"] else f" [{sm['reason']}]")
    clamp = f" shrunk={','.join(sm['breakdown_clamped'])}" if sm["breakdown_clamped"] else ""
    return (f"{sm['ego']} step {sm['step']:5d} t={sm['time']:6.1f}s  {sm['solve_ms']:6.1f} ms "
            f"it={sm['iterations']:2d}  {hs}{clamp}{flag}")


def verify_wildcard(world: str) -> str:
    """``riskgame/<world>/verify/*``: every ego's cross-check results."""
    from riskgame.service import keys

    return f"{keys.PREFIX}/{keys.validate_chunk('world', world)}/verify/*"


def format_verify(rep) -> str:
    """One line for a cross-check result (a ``VerifyReport``): the verdict, the worst figures, then
    each route's own (``saddle``, ``ipopt``) when the report has them."""
    size = f" N={rep.players} n={rep.states}" if rep.players else ""
    head = f"{rep.ego} step {rep.step:5d} verify {rep.status.upper():8s}{size}"
    figures = ""
    if rep.max_abs_gain_diff is not None:
        gap = max(rep.nash_gap_rel, key=abs) if rep.nash_gap_rel else max(rep.nash_gap, key=abs, default=0.0)
        kind = "rel" if rep.nash_gap_rel else "abs"
        its = f", IPOPT it={','.join(map(str, rep.ipopt_iterations))}" if rep.ipopt_iterations and not rep.routes else ""
        figures = f"  gain diff {rep.max_abs_gain_diff:.1e}, Nash gap {gap:.1e} {kind}{its}"
    took = f", {rep.ms / 1e3:.1f} s" if rep.ms else ""
    routes = "".join(f"  | {format_route(r)}" for r in rep.routes)
    routes_say_why = any(r.status in ("disagree", "failed") for r in rep.routes)  # their reasons are the report's
    why = f"  ({rep.reason})" if rep.reason and not routes_say_why else ""
    return f"{head}{figures}{took}{routes}{why}"


def format_route(route) -> str:
    """One route of a cross-check result (a ``VerifyRoute``), e.g. ``ipopt OK gain 1.3e-10 gap
    1.9e-16 it=13,14 4.9 s`` or ``ipopt SKIPPED (too large: 12 states > 8)``."""
    text = f"{route.name} {route.status.upper()}"
    if route.max_abs_gain_diff is not None:
        gap = max(route.nash_gap_rel, key=abs, default=0.0)
        text += f" gain {route.max_abs_gain_diff:.1e} gap {gap:.1e}"
    if route.ipopt_iterations:
        text += f" it={','.join(map(str, route.ipopt_iterations))}"
    if route.ms:
        text += f" {route.ms:.0f} ms" if route.ms < 1e3 else f" {route.ms / 1e3:.1f} s"
    return text + (f" ({route.reason})" if route.reason else "")


class PlanRecorder:
    """Collects plan summaries from a Zenoh session (used by ``watch`` and the demo)."""

    def __init__(self, session, world: str, on_plan=None):
        from riskgame.service import keys
        from riskgame.service.codec import decode_plan
        from riskgame.service.counters import RejectCounter
        from riskgame.service.zenoh_session import declare_decoding_subscriber

        self.summaries: list[dict] = []
        self.rejects = RejectCounter()
        self._lock = threading.Lock()
        self._on_plan = on_plan
        self._sub = declare_decoding_subscriber(session, keys.plan_wildcard(world), decode_plan, self._handle,
                                                self.rejects)

    def _handle(self, plan, sample) -> None:
        sm = plan_summary(plan)
        with self._lock:
            self.summaries.append(sm)
        if self._on_plan is not None:
            self._on_plan(sm)

    def snapshot(self) -> list[dict]:
        with self._lock:
            return list(self.summaries)

    def close(self) -> None:
        self._sub.undeclare()


def run(args) -> int:
    conf = zenoh_config(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    record = open(args.record, "a", encoding="utf-8") if args.record else None
    seen = {"n": 0}

    def on_plan(sm):
        seen["n"] += 1
        if sm["step"] % max(1, args.every) == 0 or sm["fallback"]:
            print(format_line(sm), flush=True)
        if record:
            record.write(json.dumps(sm) + "\n")
            record.flush()
        if args.count and seen["n"] >= args.count:
            stop.set()

    from riskgame.service.codec import decode_verify
    from riskgame.service.counters import RejectCounter
    from riskgame.service.zenoh_session import declare_decoding_subscriber

    def on_verify(rep, sample) -> None:
        print(format_verify(rep), flush=True)
        if record:
            record.write(json.dumps({"verify": {"ego": rep.ego, "step": rep.step, "status": rep.status,
                                                "reason": rep.reason, "max_abs_gain_diff": rep.max_abs_gain_diff,
                                                "nash_gap_rel": list(rep.nash_gap_rel), "ms": rep.ms,
                                                "players": rep.players, "states": rep.states,
                                                "ipopt_iterations": list(rep.ipopt_iterations),
                                                "routes": {r.name: {"status": r.status, "reason": r.reason,
                                                                    "max_abs_gain_diff": r.max_abs_gain_diff,
                                                                    "nash_gap_rel": list(r.nash_gap_rel), "ms": r.ms}
                                                           for r in rep.routes}}}) + "\n")
            record.flush()

    with open_session(conf) as session:
        rec = PlanRecorder(session, args.world, on_plan)
        ver = declare_decoding_subscriber(session, verify_wildcard(args.world), decode_verify, on_verify,
                                          RejectCounter())
        print(f"riskgame watch: world {args.world!r}, waiting for plans (Ctrl-C stops)", file=sys.stderr, flush=True)
        stop.wait()
        ver.undeclare()
        rec.close()
    if record:
        record.close()
    return 0
