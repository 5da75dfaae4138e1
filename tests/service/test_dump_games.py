"""`riskgame serve --dump-games DIR`: the LQ games the planner solves, written as riskgame.lq_game/1
and solved again by `riskgame solve` (the contract's "any approximation can be written out")."""

import json
import subprocess
import sys

from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner.core import PlannerConfig
from riskgame.planner.estimates import FixedTheta
from riskgame.planner.loop import PlannerLoop
from riskgame.service.planner_node import plan_for


def test_a_dumped_game_is_solved_by_riskgame_solve(tmp_path):
    from riskgame.sumo_scenarios.roads import road_for_scenario

    road = road_for_scenario("merge")
    loop = PlannerLoop("ego", road, PlannerConfig(target_lane=0, theta_ego=1.0), FixedTheta(-1.0))
    state = WorldState("w", 3, 0.3, 0.1, (VehicleState("ego", "ego", 450.0, -4.8, 20.0, 0.0),
                                          VehicleState("h0", "human", 458.0, -1.6, 22.0, 0.0)))
    res = plan_for(loop, "w", state, reset=False, check=False, dump_games=str(tmp_path))
    assert res.payload is not None and not res.fallback
    [path] = list(tmp_path.glob("w-ego-000003.json"))
    game = json.loads(path.read_text())
    assert game["format"] == "riskgame.lq_game/1" and len(game["players"]) == 2
    out = subprocess.run([sys.executable, "-m", "riskgame.service.cli", "solve", str(path), "--method", "riccati",
                          "-o", str(tmp_path / "sol.json")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "sol.json").read_text())["method"] == "riccati"


def test_dump_games_with_several_egos_is_a_one_line_error():
    out = subprocess.run([sys.executable, "-m", "riskgame.service.cli", "serve", "--ego", "a", "--ego", "b",
                          "--dump-games", "/tmp/x"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--dump-games" in out.stderr and "Traceback" not in out.stderr
