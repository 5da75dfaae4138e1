"""How often the risk-sensitive recursion still breaks down on the scene's theta scale
(``planner/risk_scale.py``): a merge scene replanned ``--plans`` times with both players at the
ends of the paper's range, counting the plans in which the solver shrank a theta, with the bound
and the game's theta played. Not part of ``make bench`` (a behaviour figure, not a speed one).

    python -m benchmarks.risk_breakdowns [--plans 20]
"""

from __future__ import annotations

import argparse

from riskgame.models.scene import HumanEstimate, VehicleState, WorldState
from riskgame.planner.core import PlannerConfig, plan_step
from riskgame.planner.merge_gap import MergeGapSettings
from riskgame.sumo_scenarios.roads import road_for_scenario


def scene(step: int, dx: float, v_h: float) -> WorldState:
    return WorldState("w", step, step * 0.1, 0.1, (
        VehicleState("ego", "ego", 450.0 + 2.0 * step, -4.8, 20.0, 0.0),
        VehicleState("h0", "human", 450.0 + dx + 2.2 * step, -1.6, v_h, 0.0)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", type=int, default=20)
    args = ap.parse_args(argv)
    road = road_for_scenario("merge")
    for dx, v_h in ((5.0, 22.0), (-8.0, 25.0), (15.0, 18.0)):
        for theta in (-5.0, 5.0):
            # the contested merge itself: the gap choice would hold the ego back (planner/merge_gap.py)
            cfg = PlannerConfig(theta_ego=theta, target_lane=0, merge_gap=MergeGapSettings(enabled=False))
            warm, broke, bounds, played = None, 0, [], []
            for k in range(1, args.plans + 1):
                out = plan_step(scene(k, dx, v_h), "ego", road, cfg, {"h0": HumanEstimate(None, theta, "given")}, warm)
                warm, s = out.warm, out.plan.solver
                broke += bool(s.breakdown_clamped)
                bounds.append(s.theta_bound.get("ego", float("nan")))
                played.append(s.theta_game.get("ego", float("nan")))
            print(f"human at {dx:+.0f} m, {v_h:.0f} m/s, theta {theta:+.0f}: {broke}/{args.plans} plans broke down; "
                  f"ego theta* {min(bounds):.3f}-{max(bounds):.3f}, played {min(played):+.3f}..{max(played):+.3f}")


if __name__ == "__main__":
    main()
