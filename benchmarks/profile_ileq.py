"""Where the iterative LEQ solve (solvers/ileq.py) spends its time, on the planner's own games.

A short closed-loop run per scene (SUMO through libsumo, the planning core in lock-step, as
``experiments.closed_loop``) records every game the planner solves (``solve_ileq``'s arguments).
The recorded games are then solved again, once with each Riccati kernel, with timers around the
parts of an iteration (ileq.py is not edited: its module-level names are wrapped for the replay):

* quadratization (``models.costs.quadratize``, every player's Gauss-Newton Q, l),
* building the LQ game (``LQGame`` construction inside ``NonlinearGame.lq_approximation``, the
  first one's copies included),
* the Riccati pass (``riccati_gains``; includes the passes that broke down and were retried),
* the feedback rollouts of the line search (``_rollout_feedback``: one per step-size trial),
* the rest (the solve's own bookkeeping, the initial rollout).

Counts per solve: iterations, Riccati passes, breakdown retries, iterations that reused the LQ
game just solved (``solvers.ileq._same_model``: no pass), line-search trials.

Run: ``python -m benchmarks.profile_ileq [--steps 100]``; each scene runs in its own process
(libsumo: one simulation per process); writes ``benchmarks/results/ileq_profile.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "ileq_profile.json"

#: (label, scenario, scenario params, PlannerConfig overrides)
SCENES = {
    "merge": ("merge", {"humans": 3}, {"target_lane": 0, "max_humans": 3}),
    "highway": ("highway", {"ego_in_highway": True, "lanes": 3}, {"max_humans": 6, "radius_m": 150.0}),
}
PARTS = ("quadratize", "lq_game", "riccati", "rollout")


def record(scene: str, steps: int, seed: int = 0) -> list:
    """Run the closed loop of ``scene`` for ``steps`` steps; return the games the planner solved
    as (NonlinearGame, U0, IleqSettings, rebound) in order (every inner solve of the augmented-Lagrangian
    loop, its penalties included)."""
    from riskgame.experiments.closed_loop import ILEQ, PlannerController
    from riskgame.planner.core import PlannerConfig
    from riskgame.solvers import constrained as core  # the planner's iterative solves run from here
    from riskgame.planner.estimates import FixedTheta
    from riskgame.solvers.riccati import warm_up
    from riskgame.sumo_scenarios import CoSimulation, make_scenario, run_loop
    from riskgame.sumo_scenarios.roads import road_from_geometry

    name, params, cfg_over = SCENES[scene]
    games = []
    inner = core.solve_ileq

    def recording(game, U0=None, settings=ILEQ, rebound=None):
        # the planner's rebound keeps state (the bounds it last mapped on): a copy as it was
        games.append((game, None if U0 is None else np.array(U0), settings, copy.deepcopy(rebound)))
        return inner(game, U0, settings, rebound)

    core.solve_ileq = recording
    warm_up()
    with tempfile.TemporaryDirectory(prefix="riskgame-profile-") as tmp:
        sc = make_scenario(name, seed, out_dir=Path(tmp), **params)
        road = road_from_geometry(sc.geometry)
        cfg = PlannerConfig(ileq=ILEQ, **cfg_over)
        ctrl = PlannerController(road, cfg, FixedTheta(0.5))
        with CoSimulation(sc, Path(tmp)) as sim:
            run_loop(sim, ctrl, min(steps, sc.steps))
    core.solve_ileq = inner
    return games


class _Timers:
    """Wraps ileq.py's module-level names with timers for a replay (restored on exit)."""

    def __init__(self):
        from riskgame.solvers import ileq

        self.ileq = ileq
        self.t = dict.fromkeys(PARTS, 0.0)
        self.calls = dict.fromkeys(PARTS, 0)
        self.breakdowns = 0
        self.reused = 0

    def _wrap(self, part, fn):
        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.t[part] += time.perf_counter() - t0
                self.calls[part] += 1
        return timed

    def __enter__(self):
        from riskgame.solvers.lq_game import LQGame

        m = self.ileq
        self.saved = (m.quadratize, m.riccati_gains, m._rollout_feedback, LQGame.__post_init__,
                      getattr(m, "_same_model", None))
        m.quadratize = self._wrap("quadratize", m.quadratize)
        gains = self._wrap("riccati", m.riccati_gains)

        def counted(lq):
            try:
                return gains(lq)
            except m.BreakdownError:
                self.breakdowns += 1
                raise
        m.riccati_gains = counted
        m._rollout_feedback = self._wrap("rollout", m._rollout_feedback)
        LQGame.__post_init__ = self._wrap("lq_game", LQGame.__post_init__)  # every LQ game built
        if self.saved[-1] is not None:  # iterations that reused the LQ game just solved (no pass)
            same = self.saved[-1]

            def counted_same(a, b):
                out = same(a, b)
                self.reused += out
                return out
            m._same_model = counted_same
        return self

    def __exit__(self, *exc):
        from riskgame.solvers.lq_game import LQGame

        m = self.ileq
        m.quadratize, m.riccati_gains, m._rollout_feedback, LQGame.__post_init__, same = self.saved
        if same is not None:
            m._same_model = same


def replay(games: list, kernel: str) -> dict:
    """Solve the recorded games again with the Riccati kernel forced to ``kernel``."""
    from riskgame.solvers import riccati
    from riskgame.solvers.ileq import solve_ileq

    saved = riccati.STRUCTURED_MIN_N, riccati.STRUCTURED_MAX_FILL
    if kernel == "dense":
        riccati.STRUCTURED_MIN_N = 10 ** 9
    else:
        riccati.STRUCTURED_MIN_N, riccati.STRUCTURED_MAX_FILL = 0, 1.0
    rows = []
    try:
        for game, U0, settings, rebound in games:
            rebound = copy.deepcopy(rebound)  # each replay from the state it was recorded in
            with _Timers() as tm:
                t0 = time.perf_counter()
                res = solve_ileq(game, U0, settings, rebound)
                total = time.perf_counter() - t0
            rows.append({"players": len(game.costs), "n": int(game.x0.size), "T": game.T, "total_s": total,
                         "iterations": res.iterations, "converged": res.converged,
                         "riccati_passes": tm.calls["riccati"], "breakdown_retries": tm.breakdowns,
                         "reused_models": tm.reused,
                         "line_search_trials": tm.calls["rollout"],
                         **{f"{p}_s": tm.t[p] for p in PARTS}})
    finally:
        riccati.STRUCTURED_MIN_N, riccati.STRUCTURED_MAX_FILL = saved
    return summarize(rows)


def summarize(rows: list) -> dict:
    tot = np.array([r["total_s"] for r in rows])
    out = {"solves": len(rows), "players": sorted({r["players"] for r in rows}),
           "solve_ms_median": 1e3 * float(np.median(tot)), "solve_ms_p90": 1e3 * float(np.percentile(tot, 90)),
           "converged_share": float(np.mean([r["converged"] for r in rows]))}
    for key in ("iterations", "riccati_passes", "breakdown_retries", "line_search_trials", "reused_models"):
        v = np.array([r[key] for r in rows], dtype=float)
        out[f"{key}_mean"] = float(v.mean())
        out[f"{key}_max"] = int(v.max())
    its = max(1.0, sum(r["iterations"] for r in rows))
    out["line_search_trials_per_iteration"] = sum(r["line_search_trials"] for r in rows) / its
    T = tot.sum()
    for p in PARTS:
        s = sum(r[f"{p}_s"] for r in rows)
        out[f"{p}_share"] = s / T
        calls = sum(r["riccati_passes"] if p == "riccati" else r["line_search_trials"] if p == "rollout"
                    else r["iterations"] + r["breakdown_retries"] for r in rows)  # approximations
        out[f"{p}_ms_per_call"] = 1e3 * s / max(calls, 1)
    out["other_share"] = 1.0 - sum(out[f"{p}_share"] for p in PARTS)
    return out


def one_scene(scene: str, steps: int) -> dict:
    games = record(scene, steps)
    return {"scene": scene, "steps": steps, "dense": replay(games, "dense"),
            "structured": replay(games, "structured")}


def print_scene(r: dict) -> None:
    print(f"\n{r['scene']}: {r['dense']['solves']} planner solves over {r['steps']} steps, "
          f"players per game {r['dense']['players']}")
    d = r["dense"]
    print(f"  per solve: {d['iterations_mean']:.1f} iterations (max {d['iterations_max']}), "
          f"{d['riccati_passes_mean']:.1f} Riccati passes ({d['breakdown_retries_mean']:.2f} breakdown retries, "
          f"{d['reused_models_mean']:.2f} iterations reusing the model just solved), "
          f"{d['line_search_trials_per_iteration']:.2f} line-search trials per iteration; "
          f"converged {100 * d['converged_share']:.0f} %")
    print(f"  {'kernel':<11} {'solve ms':>9} {'p90':>7}   " + "  ".join(f"{p:>16}" for p in PARTS + ("other",)))
    for k in ("dense", "structured"):
        s = r[k]
        parts = [f"{100 * s[p + '_share']:5.1f}% {s[p + '_ms_per_call']:6.3f}ms" for p in PARTS]
        print(f"  {k:<11} {s['solve_ms_median']:9.2f} {s['solve_ms_p90']:7.2f}   " + "  ".join(parts)
              + f"  {100 * s['other_share']:5.1f}%")
    print("  (share of the solve time; ms per call: per LQ approximation for quadratize and lq_game, per pass "
          "for riccati, per trial for rollout)")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="profile_ileq")
    ap.add_argument("--steps", type=int, default=100, help="closed-loop steps per scene (0.1 s each)")
    ap.add_argument("--one", choices=sorted(SCENES), help=argparse.SUPPRESS)  # internal: one scene, JSON out
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        Path(args.out).write_text(json.dumps(one_scene(args.one, args.steps)))
        return {}
    out = {"load_before": os.getloadavg(), "scenes": []}
    print(f"iterative LEQ profile; machine load {out['load_before'][0]:.2f} (1 min, {os.cpu_count()} cores)")
    for scene in SCENES:
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "scene.json"
            subprocess.run([sys.executable, "-m", "benchmarks.profile_ileq", "--one", scene,
                            "--steps", str(args.steps), "--out", str(f)], check=True)
            r = json.loads(f.read_text())
        out["scenes"].append(r)
        print_scene(r)
    out["load_after"] = os.getloadavg()
    print(f"machine load after: {out['load_after'][0]:.2f}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return out


if __name__ == "__main__":
    main()
