"""Where the planner service's state -> plan time goes, phase by phase, on the scenes of
``benchmarks.bench_loop`` (highway, 3 lanes, ego in the traffic, 1 / 3 / 6 humans in the game).

A lock-step run per scene (SUMO through libsumo, the planner loop the service builds from
``riskgame serve --scenario highway --lanes 3 --max-humans k --radius 150 --theta-human 0.5``)
records every world state the planner answered. The recorded states are then planned again by a
fresh loop (the same plans: the solve is deterministic and far inside its time budget), each
state through the service's own path: ``decode_state`` (codec) -> ``PlannerLoop.step`` ->
``encode_plan``, with timers around the phases (module-level names wrapped for the replay only):

* ``codec``: decoding the state and encoding the plan (``service.codec``),
* ``estimates``: the history and the humans' thetas (``planner.loop`` up to ``plan_step``),
* ``build_game``: the game of the scene (``planner.game_builder.build_game``),
* ``risk_bound``: the breakdown bound theta* and the scaled game (``planner.core._scaled_game``),
* inside ``solve_constrained`` (the augmented-Lagrangian loop): ``quadratize`` (every player's
  Gauss-Newton model, penalties included), ``lq_game`` (building the LQ game), ``riccati``
  (the Riccati pass of an iteration, ``solvers.ileq._gains``: one per interaction component
  where the tree solves them apart, counted as one pass), ``rollout`` (the line search's forward passes), ``violations`` (the
  constraints along each outer iterate), the rest of the AL/iLEQ loop as ``solve_other``,
* ``next_bounds``: the bound carried to the next plan (``planner.core._next_bounds``),
* ``shield``: the RSS shield (``planner.shield.shield_plan``),
* ``other``: the remainder of the path (plan assembly, Python overhead).

Counts per plan: AL outer iterations, iterative LEQ iterations (all outer iterations), LQ
approximations, Riccati passes (breakdown retries included), iterations that reused the LQ game
just solved (``solvers.ileq._same_model``: no pass), line-search trials, and the plans whose last
inner solve stopped at its iteration cap (the real-time iteration goes on in the next plan).

Zenoh's share is the service latency (``bench_loop``) minus this in-process time.

``--cprofile`` adds the top functions by own time for the 6-human scene.

Run: ``python -m benchmarks.profile_plan [--steps 200]``; each scene records in its own process
(libsumo: one simulation per process); writes ``benchmarks/results/plan_profile.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "plan_profile.json"
HUMANS = (1, 3, 6)
PHASES = ("codec", "estimates", "build_game", "risk_bound", "quadratize", "lq_game", "riccati", "rollout",
          "violations", "solve_other", "next_bounds", "shield", "other")


def serve_parts(humans: int):
    """(road, planner config, theta source) exactly as ``riskgame serve`` builds them for the
    bench_loop case with ``humans`` humans."""
    from riskgame.service.cli.serve import build_service_parts

    ns = argparse.Namespace(config=None, horizon=None, max_humans=humans, radius=150.0, theta_ego=None,
                            verify_every=0, scenario="highway", lanes=3, target_lane=None, theta_human=0.5)
    return build_service_parts(ns)


def make_loop(humans: int):
    from riskgame.planner.loop import PlannerLoop

    road, cfg, source = serve_parts(humans)
    return PlannerLoop("ego", road, cfg, source, history_s=5.0)


def record(humans: int, steps: int, seed: int = 0) -> list:
    """The world states the planner answered in a lock-step run of ``steps`` steps (the plans
    drive the ego, as in ``riskgame sim highway --param ego_in_highway=true --param lanes=3``)."""
    from riskgame.planner.loop import StateRefused
    from riskgame.solvers.riccati import warm_up
    from riskgame.sumo_scenarios import CoSimulation, make_scenario, run_loop

    warm_up()
    loop = make_loop(humans)
    states = []

    def controller(ws):
        if not loop.has_ego(ws):
            return {}
        try:
            out = loop.step(ws)
        except StateRefused:
            return {}
        states.append(ws)
        return {"ego": out.plan}

    with tempfile.TemporaryDirectory(prefix="riskgame-profile-") as tmp:
        sc = make_scenario("highway", seed, out_dir=Path(tmp), ego_in_highway=True, lanes=3)
        with CoSimulation(sc, Path(tmp), seed=seed) as sim:
            run_loop(sim, controller, min(steps, sc.steps))
    return states


class PhaseTimers:
    """Wraps the plan path's module-level names with timers (restored on exit). Nested phases
    are subtracted from the phase around them, so the phases add up to the total."""

    def __init__(self):
        self.t = dict.fromkeys(PHASES, 0.0)
        self.calls = dict.fromkeys(PHASES, 0)
        self._stack: list[list] = []
        self._saved: list = []
        self.reused = 0  # iterations that reused the LQ game just solved (no Riccati pass)
        self.approximations = 0  # LQ approximations (each quadratizes every player's cost)

    def _wrap(self, phase, fn):
        def timed(*a, **k):
            frame = [0.0]
            self._stack.append(frame)
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                dt = time.perf_counter() - t0
                self._stack.pop()
                self.t[phase] += dt - frame[0]
                self.calls[phase] += 1
                if self._stack:
                    self._stack[-1][0] += dt
        return timed

    def _patch(self, module, name, phase):
        self._saved.append((module, name, getattr(module, name)))
        setattr(module, name, self._wrap(phase, getattr(module, name)))

    def __enter__(self):
        from riskgame.planner import core, loop
        from riskgame.solvers import constrained, ileq
        from riskgame.solvers.lq_game import LQGame

        self._patch(loop, "estimate_each", "estimates")
        self._patch(core, "build_game", "build_game")
        self._patch(core, "_scaled_game", "risk_bound")
        self._patch(core, "solve_constrained", "solve_other")
        self._patch(constrained, "_violations", "violations")
        self._patch(ileq, "quadratize", "quadratize")
        # step 2 of an iteration (per interaction component where the tree solves them apart)
        self._patch(ileq, "_gains" if hasattr(ileq, "_gains") else "riccati_gains", "riccati")
        self._patch(ileq, "_rollout_feedback", "rollout")
        self._patch(LQGame, "__post_init__", "lq_game")  # every LQ game built (``with_`` copies too)
        self._saved.append((ileq.NonlinearGame, "lq_approximation", ileq.NonlinearGame.lq_approximation))
        approx = ileq.NonlinearGame.lq_approximation

        def counted_approx(game, X, theta):
            self.approximations += 1
            return approx(game, X, theta)
        ileq.NonlinearGame.lq_approximation = counted_approx
        self._patch(core, "_next_bounds", "next_bounds")
        self._patch(core, "shield_plan", "shield")
        if hasattr(ileq, "_same_model"):  # a tree without it (before_after's "before") counts 0
            self._saved.append((ileq, "_same_model", ileq._same_model))
            inner = ileq._same_model

            def counted(a, b):
                same = inner(a, b)
                self.reused += same
                return same
            ileq._same_model = counted
        return self

    def __exit__(self, *exc):
        for module, name, fn in reversed(self._saved):
            setattr(module, name, fn)

    def time_other(self, fn, *a):
        return self._wrap("other", fn)(*a)


def plan_path(loop, payload: bytes):
    """The service's path for one state: decode, plan, encode. Returns (outcome, plan bytes)."""
    from riskgame.service.codec import decode_state, encode_plan

    state = decode_state(payload, limits=loop.limits)
    out = loop.step(state)
    return out, encode_plan(out.plan)


def replay(humans: int, states: list, timers: bool = True) -> dict:
    """Plan ``states`` again with a fresh loop; per-state phase times [ms] and totals."""
    from riskgame.service import codec

    loop = make_loop(humans)
    payloads = [codec.encode_state(s) for s in states]
    rows, plans = [], []
    for payload in payloads:
        if timers:
            with PhaseTimers() as tm:
                saved = codec.decode_state, codec.encode_plan
                codec.decode_state = tm._wrap("codec", saved[0])
                codec.encode_plan = tm._wrap("codec", saved[1])
                try:
                    t0, c0 = time.perf_counter(), time.process_time()
                    out, _ = tm.time_other(plan_path, loop, payload)
                    total, cpu = time.perf_counter() - t0, time.process_time() - c0
                finally:
                    codec.decode_state, codec.encode_plan = saved
            t1 = time.perf_counter()
            loop.finish()  # after the plan is out, as the service does
            after = time.perf_counter() - t1
            c = out.constrained
            rows.append({"total_ms": 1e3 * total, "cpu_ms": 1e3 * cpu, "after_plan_ms": 1e3 * after,
                         **{f"{p}_ms": 1e3 * tm.t[p] for p in PHASES},
                         "outer": c.outer if c else 0, "inner_iterations": c.iterations if c else 0,
                         "riccati_passes": tm.calls["riccati"], "line_search_trials": tm.calls["rollout"],
                         "lq_approximations": tm.approximations, "reused_models": tm.reused,
                         "inner_limit": bool(c and c.inner is not None and c.inner.reason == "iteration limit"),
                         "players": len(out.spec.ids) if out.spec else 0,
                         "shield_intervened": bool(out.plan.shield and out.plan.shield.intervened)})
        else:
            t0, c0 = time.perf_counter(), time.process_time()
            out, _ = plan_path(loop, payload)
            rows.append({"total_ms": 1e3 * (time.perf_counter() - t0), "cpu_ms": 1e3 * (time.process_time() - c0)})
            loop.finish()
        plans.append(out.plan)
    return {"rows": rows, "plans": plans}


def plan_numbers(plan) -> dict:
    """What two trees' plans are compared by (``benchmarks.before_after``): the ego's trajectory
    (x, y, speed, heading, accel per point), each prediction's (x, y), and the discrete outcomes."""
    s, sh = plan.solver, plan.shield
    return {"trajectory": [[p.x, p.y, p.speed, p.heading, p.accel] for p in plan.trajectory],
            "predictions": {h: [[p.x, p.y] for p in pts] for h, pts in sorted(plan.predictions.items())},
            "discrete": [s.iterations, s.converged, s.fallback, list(s.breakdown_clamped),
                         sh.rule if sh and sh.intervened else None]}


def plan_difference(a: dict, b: dict) -> float:
    """Largest absolute difference of two ``plan_numbers`` [m, m/s, rad, m/s2]; inf when a discrete
    outcome or the set of predictions differs."""
    if a["discrete"] != b["discrete"] or set(a["predictions"]) != set(b["predictions"]):
        return math.inf
    pairs = [(a["trajectory"], b["trajectory"])] + [(a["predictions"][h], b["predictions"][h]) for h in a["predictions"]]
    if any(np.shape(x) != np.shape(y) for x, y in pairs):
        return math.inf
    return max((float(np.max(np.abs(np.subtract(x, y)))) for x, y in pairs if len(x)), default=0.0)


def summarize(rows: list) -> dict:
    tot = np.array([r["total_ms"] for r in rows])
    cpu = np.array([r["cpu_ms"] for r in rows])
    out = {"plans": len(rows), "total_ms_median": float(np.median(tot)), "total_ms_p90": float(np.percentile(tot, 90)),
           "total_ms_p99": float(np.percentile(tot, 99)), "total_ms_mean": float(tot.mean()),
           "cpu_ms_median": float(np.median(cpu)), "cpu_ms_p99": float(np.percentile(cpu, 99))}
    if "codec_ms" in rows[0]:
        for p in PHASES:
            v = np.array([r[f"{p}_ms"] for r in rows])
            out[f"{p}_ms_mean"] = float(v.mean())
            out[f"{p}_share"] = float(v.sum() / tot.sum())
        for key in ("outer", "inner_iterations", "riccati_passes", "line_search_trials", "lq_approximations",
                    "reused_models", "players"):
            v = np.array([r.get(key, 0) for r in rows], dtype=float)
            out[f"{key}_mean"] = float(v.mean())
            out[f"{key}_max"] = int(v.max())
        for key in ("outer", "inner_iterations", "riccati_passes"):  # plans per count
            vals, counts = np.unique([r[key] for r in rows], return_counts=True)
            out[f"{key}_histogram"] = {str(int(v)): int(c) for v, c in zip(vals, counts)}
        out["inner_limit_plans"] = int(sum(r.get("inner_limit", False) for r in rows))
        out["shield_interventions"] = int(sum(r["shield_intervened"] for r in rows))
    return out


def cprofile_top(humans: int, states: list, top: int = 25) -> list:
    import cProfile
    import pstats

    loop = make_loop(humans)
    from riskgame.service import codec

    payloads = [codec.encode_state(s) for s in states]
    pr = cProfile.Profile()
    pr.enable()
    for p in payloads:
        plan_path(loop, p)
    pr.disable()
    st = pstats.Stats(pr)
    rows = []
    for (file, line, fn), (cc, nc, tt, ct, _) in st.stats.items():
        rows.append({"function": f"{Path(file).name}:{line}:{fn}", "calls": nc,
                     "own_ms_per_plan": 1e3 * tt / len(states), "cum_ms_per_plan": 1e3 * ct / len(states)})
    rows.sort(key=lambda r: -r["own_ms_per_plan"])
    return rows[:top]


def print_table(res: dict) -> None:
    print(f"{'humans':>6} {'plans':>5} {'median':>7} {'mean':>7} {'p99':>7} {'cpu p50':>7} {'cpu p99':>7}  "
          + " ".join(f"{p[:9]:>9}" for p in PHASES) + "   outer  inner")
    for r in res["cases"]:
        s = r["summary"]
        print(f"{r['humans']:>6} {s['plans']:>5} {s['total_ms_median']:7.2f} {s['total_ms_mean']:7.2f} "
              f"{s['total_ms_p99']:7.2f} {s['cpu_ms_median']:7.2f} {s['cpu_ms_p99']:7.2f}  "
              + " ".join(f"{s[p + '_ms_mean']:9.3f}" for p in PHASES)
              + f"   {s['outer_mean']:5.2f} {s['inner_iterations_mean']:6.2f}")
    print("(ms per plan: the phases are means of the wall time; total median / mean / p99 of the in-process "
          "state -> plan bytes, wall and this process's CPU time)")
    print("per plan: AL outer iterations, iterative LEQ iterations, LQ approximations (quadratizations), "
          "Riccati passes, iterations that reused the model just solved, line-search trials (rollouts):")
    for r in res["cases"]:
        s = r["summary"]
        print(f"  {r['humans']} humans: outer {s['outer_mean']:.2f} {s['outer_histogram']}, iterations "
              f"{s['inner_iterations_mean']:.2f} {s['inner_iterations_histogram']} (at the cap in "
              f"{s['inner_limit_plans']} plans), approximations {s['lq_approximations_mean']:.2f}, Riccati passes "
              f"{s['riccati_passes_mean']:.2f} {s['riccati_passes_histogram']}, reused {s['reused_models_mean']:.2f}, "
              f"trials {s['line_search_trials_mean']:.2f}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="profile_plan")
    ap.add_argument("--steps", type=int, default=200, help="lock-step steps per scene (0.1 s each)")
    ap.add_argument("--cprofile", action="store_true", help="add the top functions of the 6-human scene")
    ap.add_argument("--states", help=argparse.SUPPRESS)  # internal: record one scene into this pickle
    ap.add_argument("--humans", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--keep-states", metavar="DIR", help="keep the recorded states (pickles) in DIR")
    ap.add_argument("--replay", metavar="DIR", help="only replay the states recorded in DIR (states-<k>.pkl) "
                                                    "and write the summaries to --out (benchmarks.before_after)")
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--plans-out", help=argparse.SUPPRESS)  # internal (--replay): the plans, for a comparison
    args = ap.parse_args(argv)
    if args.states:
        Path(args.states).write_bytes(pickle.dumps(record(args.humans, args.steps)))
        return {}
    if args.replay:
        from riskgame.solvers.riccati import warm_up

        warm_up()
        res, plans = {}, {}
        for k in HUMANS:
            states = pickle.loads((Path(args.replay) / f"states-{k}.pkl").read_bytes())
            replay(k, states[:5])  # warm: every path taken once
            r = replay(k, states)
            res[k] = summarize(r["rows"])
            plans[k] = [plan_numbers(p) for p in r["plans"]]
        Path(args.out).write_text(json.dumps(res))
        if args.plans_out:
            Path(args.plans_out).write_text(json.dumps(plans))
        return res
    from riskgame.solvers.riccati import warm_up

    warm_up()
    out = {"load_before": os.getloadavg(), "cpu_count": os.cpu_count(), "steps": args.steps, "cases": []}
    print(f"state -> plan profile (in process); machine load {out['load_before'][0]:.2f} "
          f"(1 min, {os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep_states or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for k in HUMANS:
            f = folder / f"states-{k}.pkl"
            if not f.exists():
                subprocess.run([sys.executable, "-m", "benchmarks.profile_plan", "--states", str(f),
                                "--humans", str(k), "--steps", str(args.steps)], check=True)
            states = pickle.loads(f.read_bytes())
            r = replay(k, states)
            out["cases"].append({"humans": k, "summary": summarize(r["rows"])})
            if args.cprofile and k == HUMANS[-1]:
                out["cprofile_6_humans"] = cprofile_top(k, states)
    out["load_after"] = os.getloadavg()
    print_table(out)
    if "cprofile_6_humans" in out:
        print("top functions by own time, 6 humans (ms per plan):")
        for r in out["cprofile_6_humans"][:15]:
            print(f"  {r['own_ms_per_plan']:7.3f} own {r['cum_ms_per_plan']:7.3f} cum  {r['calls']:>7}  {r['function']}")
    print(f"machine load after: {out['load_after'][0]:.2f}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return out


if __name__ == "__main__":
    main()
