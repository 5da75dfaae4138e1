"""The RSS shield in closed loop: the same SUMO cells with the shield on and off.

Run: ``python -m benchmarks.shield_closed_loop [SEEDS...]`` (default seeds 0 1 2; about 20 s per
run on 2 cores); prints one JSON line per run and a summary, writes
``benchmarks/results/shield_closed_loop.json``. Not part of ``make bench`` (it drives SUMO).

Cells (``experiments.closed_loop.run_closed_loop``, 30 s each, humans and ego at theta 0):
a dense 3-lane highway (20 humans, 35 veh/km/lane, the ego in the traffic) and a merge with 8
humans at 30 veh/km/lane. "off" sends the game's plans unchecked: the planner config has no
``shield`` field yet, so the planning core's default shield settings are switched off in this
process (the planning loop's ``plan_step``, with ``PlannerConfig.shield`` replaced).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

from riskgame.experiments import closed_loop
from riskgame.planner import core
from riskgame.planner import loop as loop_module
from riskgame.planner.shield import ShieldConfig

RESULTS = Path(__file__).resolve().parent / "results" / "shield_closed_loop.json"
CELLS = {
    "highway": {"scenario": "highway", "scenario_params": {"lanes": 3, "humans": 20, "density": 35.0,
                                                          "duration_s": 30.0, "ego_in_highway": True},
                "target_lane": None},
    "merge": {"scenario": "merge", "scenario_params": {"humans": 8, "density": 30.0, "duration_s": 30.0},
              "target_lane": 0},
}


class _Count:
    """Wraps the closed loop's ``plan_step`` to count the shield's interventions."""

    def __init__(self, plan_step):
        self.plan_step, self.plans, self.interventions, self.unresolved, self.now = plan_step, 0, 0, 0, 0
        self.rules: dict[str, int] = {}

    def __call__(self, *args, **kwargs):
        out = self.plan_step(*args, **kwargs)
        self.plans += 1
        sh = out.shield
        if sh is not None and sh.intervened:
            self.interventions += 1
            self.unresolved += int(sh.unresolved)
            self.now += int(sh.first_danger_s is not None and sh.first_danger_s <= 0.1)  # the next step changes
            self.rules[sh.rule] = self.rules.get(sh.rule, 0) + 1
        return out


def run(cell: str, seed: int, shield: bool) -> dict:
    settings = ShieldConfig(enabled=shield)

    def shielded(state, ego, road, config, *args, **kwargs):
        return core.plan_step(state, ego, road, replace(config, shield=settings), *args, **kwargs)

    count = _Count(shielded)
    loop_module.plan_step = count  # the planning loop every adapter (closed_loop included) runs
    try:
        params = {"seed": seed, "theta_ego": 0.0, "humans_theta": {"kind": "fixed", "theta": 0.0}, "v_ref": None,
                  **CELLS[cell]}
        res = closed_loop.run_closed_loop(params)
    finally:
        loop_module.plan_step = core.plan_step
    keep = ("collisions", "ego_collisions", "merged", "merge_before_ramp_end", "ego_distance_m")
    return {"cell": cell, "seed": seed, "shield": shield, **{k: res[k] for k in keep}, "plans": count.plans,
            "interventions": count.interventions, "interventions_now": count.now, "unresolved": count.unresolved,
            "rules": count.rules}


def main(argv=None) -> list:
    seeds = [int(s) for s in (argv or [])] or [0, 1, 2]
    rows = []
    for seed in seeds:
        for cell in CELLS:
            for shield in (True, False):
                rows.append(run(cell, seed, shield))
                print(json.dumps(rows[-1]), flush=True)
    print(f"\n{'cell':<8} {'shield':<6} {'ego-caused':>10} {'all':>5} {'distance_m':>11} {'interv./plans':>14} {'now':>5}")
    for cell in CELLS:
        for shield in (True, False):
            rs = [r for r in rows if r["cell"] == cell and r["shield"] == shield]
            print(f"{cell:<8} {'on' if shield else 'off':<6} {sum(r['ego_collisions'] for r in rs):>10} "
                  f"{sum(r['collisions'] for r in rs):>5} {sum(r['ego_distance_m'] for r in rs) / len(rs):11.1f} "
                  f"{sum(r['interventions'] for r in rs):>6}/{sum(r['plans'] for r in rs):<7} "
                  f"{sum(r['interventions_now'] for r in rs):>5}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
