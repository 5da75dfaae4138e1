"""Before / after in one run: the planner service's state -> plan latency over Zenoh
(``benchmarks.bench_loop``'s cases) and the in-process time per plan phase
(``benchmarks.profile_plan``'s replay of recorded states), for this source tree and another one
(the "before", e.g. main's commit exported with ``git archive``), run alternately so that the
machine's load (noted per run) hits both alike. With ``--states``, the replays' plans of the same
recorded states are compared too (largest difference, and how many plans changed a discrete
outcome: iteration count, convergence, breakdown shrink, shield decision).

The other tree is given as a folder holding a ``riskgame`` package (its subpackages as the
installed layout has them: ``riskgame/models``, ``riskgame/solvers``, ...), put on PYTHONPATH for
its runs; every run starts in a folder outside both trees.

Run: ``python -m benchmarks.before_after --before DIR [--steps 300] [--states DIR [--rounds R]]
[--skip-latency]``; writes
``benchmarks/results/before_after.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.bench_loop import latency_case
from benchmarks.profile_plan import plan_difference

RESULTS = Path(__file__).resolve().parent / "results" / "before_after.json"
HERE = Path(__file__).resolve().parent


def _env(pythonpath: list[str]) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(pythonpath)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="before_after")
    ap.add_argument("--before", required=True, help="folder with the 'before' riskgame package")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--humans", type=int, nargs="+", default=[1, 3, 6])
    ap.add_argument("--states", help="folder of states-<k>.pkl (benchmarks.profile_plan --keep-states): "
                                     "also the in-process replay, before and after")
    ap.add_argument("--rounds", type=int, default=1, help="replays of the recorded states per tree (alternating)")
    ap.add_argument("--skip-latency", action="store_true", help="only the in-process replays (with --states)")
    args = ap.parse_args(argv)
    out = {"before": str(Path(args.before).resolve()), "cpu_count": os.cpu_count(), "steps": args.steps,
           "latency": [], "replay": {}}
    with tempfile.TemporaryDirectory(prefix="riskgame-ba-") as tmp:
        bench = Path(tmp) / "bench"
        shutil.copytree(HERE, bench / "benchmarks", ignore=shutil.ignore_patterns("results", "__pycache__"))
        trees = {"before": _env([str(Path(args.before).resolve()), str(bench)]), "after": _env([str(bench)])}
        run_dir = Path(tmp) / "run"
        run_dir.mkdir()
        print(f"state -> plan latency over Zenoh, before vs after, {args.steps} lock-step steps per run")
        print(f"{'humans':>6} {'':>6} {'p50 ms':>8} {'p99 ms':>8} {'fallback':>8} {'load':>5}")
        for i, k in enumerate([] if args.skip_latency else args.humans):
            order = ("before", "after") if i % 2 == 0 else ("after", "before")
            row = {"humans": k}
            for which in order:
                r = latency_case(k, args.steps, env=trees[which], cwd=str(run_dir))
                row[which] = r
                print(f"{k:>6} {which:>6} {r['latency_ms_median']:8.2f} {r['latency_ms_p99']:8.2f} "
                      f"{r['fallback_steps']:8d} {r['load_1min_before']:5.2f}", flush=True)
            out["latency"].append(row)
        if args.states:
            out["replay_rounds"] = []
            for rnd in range(args.rounds):  # alternately, so that the load hits both alike
                this = {}
                for which in ("before", "after") if rnd % 2 == 0 else ("after", "before"):
                    f = Path(tmp) / f"replay-{which}.json"
                    load = os.getloadavg()[0]
                    subprocess.run([sys.executable, "-m", "benchmarks.profile_plan", "--replay",
                                    str(Path(args.states).resolve()), "--out", str(f),
                                    "--plans-out", str(Path(tmp) / f"plans-{which}.json")], check=True,
                                   env=trees[which], cwd=str(run_dir))
                    this[which] = {"load_1min_before": load, **json.loads(f.read_text())}
                out["replay_rounds"].append(this)
            out["replay"] = out["replay_rounds"][0]
            before = json.loads((Path(tmp) / "plans-before.json").read_text())
            after = json.loads((Path(tmp) / "plans-after.json").read_text())
            out["plans"] = {}
            for k, plans in before.items():
                d = [plan_difference(a, b) for a, b in zip(plans, after[k])]
                out["plans"][k] = {"plans": len(d), "largest_difference": max(d), "identical": sum(x == 0 for x in d),
                                   "discrete_changes": sum(x == float("inf") for x in d)}
            print("in-process state -> plan bytes (profile_plan replay of the same recorded states), ms per plan")
            print(f"{'humans':>6} {'before p50':>10} {'after p50':>10} {'before p99':>10} {'after p99':>10} "
                  f"{'before cpu p50':>14} {'after cpu p50':>13} {'before cpu p99':>14} {'after cpu p99':>13}")
            for k in dict.fromkeys(args.humans):  # each scene once
                b, a = out["replay"]["before"][str(k)], out["replay"]["after"][str(k)]
                print(f"{k:>6} {b['total_ms_median']:10.2f} {a['total_ms_median']:10.2f} {b['total_ms_p99']:10.2f} "
                      f"{a['total_ms_p99']:10.2f} {b['cpu_ms_median']:14.2f} {a['cpu_ms_median']:13.2f} "
                      f"{b['cpu_ms_p99']:14.2f} {a['cpu_ms_p99']:13.2f}")
            print(f"(load 1 min before the replays: {out['replay']['before']['load_1min_before']:.2f} / "
                  f"{out['replay']['after']['load_1min_before']:.2f})")
            if args.rounds > 1:
                print(f"CPU ms per plan, median over the plans, in each of {args.rounds} alternating rounds "
                      "(before / after):")
                for k in dict.fromkeys(args.humans):  # each scene once
                    cells = [f"{r['before'][str(k)]['cpu_ms_median']:.2f} / {r['after'][str(k)]['cpu_ms_median']:.2f}"
                             for r in out["replay_rounds"]]
                    print(f"{k:>6}  " + ",  ".join(cells))
            print("per plan, before -> after: Riccati passes, LQ approximations, iterations (the replay's counts)")
            for k in dict.fromkeys(args.humans):  # each scene once
                b, a = out["replay"]["before"][str(k)], out["replay"]["after"][str(k)]
                print(f"{k:>6} passes {b['riccati_passes_mean']:.2f} -> {a['riccati_passes_mean']:.2f}, approximations "
                      f"{b.get('lq_approximations_mean', float('nan')):.2f} -> {a['lq_approximations_mean']:.2f}, "
                      f"iterations {b['inner_iterations_mean']:.2f} -> {a['inner_iterations_mean']:.2f}")
            print("the same states' plans, before vs after (ego trajectory and predictions; inf: a discrete outcome "
                  "differs)")
            for k, r in out["plans"].items():
                print(f"{k:>6} humans: largest difference {r['largest_difference']:.3g} over {r['plans']} plans "
                      f"({r['identical']} identical, {r['discrete_changes']} with another iteration count, "
                      f"convergence, shrink or shield decision)")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return out


if __name__ == "__main__":
    main()
