"""The game build's shared parts (``planner/game_builder.py``): frozen terms and constraints built
from equal hashable arguments are one object across plans, anything with an array is built anew,
and the games built either way are the same."""

import numpy as np

from riskgame.models.constraints import Bound, Spacing
from riskgame.models.costs import Hinge, Path, Proximity
from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.planner import game_builder
from riskgame.planner.core import PlannerConfig

ROAD = RoadModel(lane_y=(-1.6, 1.6, 4.8), lane_width=3.2, speed_limit=30.0)
CFG = PlannerConfig(max_humans=3, radius_m=150.0)


def state(step: int, dx: float = 0.0) -> WorldState:
    """The ego and three humans at 25 m/s, every gap long enough (no recovery slack)."""
    cars = (("ego", "ego", 100.0, -1.6), ("a", "human", 170.0, -1.6), ("b", "human", 60.0, 1.6),
            ("c", "human", 150.0, 1.6))
    vs = tuple(VehicleState(vid, role, x + dx, y, 25.0, 0.0) for vid, role, x, y in cars)
    return WorldState("w", step, step * 0.1, 0.1, vs)


def build(ws: WorldState):
    c = CFG
    return game_builder.build_game(ws, "ego", ROAD, {}, 0.0, horizon=c.horizon, dt=c.dt, radius_m=c.radius_m,
                                   max_humans=c.max_humans, target_lane=None, v_ref=None, accel_std=c.accel_std,
                                   lat_accel_std=c.lat_accel_std, human_accel_std=c.human_accel_std,
                                   human_lat_accel_std=c.human_lat_accel_std, weights=c.weights, spacing=c.spacing,
                                   vehicle=c.vehicle)


def shared_parts(spec) -> list:
    terms = [t for cost in spec.game.costs for t in cost.terms if isinstance(t, (Hinge, Proximity))]
    return terms + [c for cons in spec.constraints for c in cons if isinstance(c, (Bound, Spacing))]


def test_the_next_plans_game_shares_its_edges_pairs_and_bounds_and_is_the_same_game():
    a, b = build(state(0)), build(state(1, dx=2.5))  # every car 2.5 m further: the same pairs
    pa, pb = shared_parts(a), shared_parts(b)
    assert len(pa) == len(pb) > 4 * len(a.ids)
    assert all(x is y for x, y in zip(pa, pb))
    assert not any(getattr(c, "slack", None) is not None for c in pa)
    assert a.game.A is b.game.A and a.game.W is b.game.W and not a.game.A.flags.writeable
    # a part built anew from the same arguments equals the shared one
    for x in pa:
        fields = {f: getattr(x, f) for f in x.__dataclass_fields__}
        fresh = type(x)(**fields)
        assert fresh is not x and all(np.array_equal(getattr(fresh, f), v) for f, v in fields.items())
    # what changes with the state is not shared: the humans' speed references, the paths
    assert not any(x is y for x, y in zip(a.game.costs[1].terms[:3], b.game.costs[1].terms[:3]))


def test_a_part_with_an_array_is_built_anew():
    n = 8
    xs, ys = np.array([0.0, 50.0]), np.array([0.0, 1.0])
    p1, p2 = game_builder._term(Path, n, 0, xs, ys, 1.0), game_builder._term(Path, n, 0, xs, ys, 1.0)
    assert p1 is not p2 and np.array_equal(p1.path_x, p2.path_x)
    h1 = game_builder._term(Hinge, n, 1, 1.0, 2.0, 2.0, 0, np.inf, 5.0)
    h2 = game_builder._term(Hinge, n, 1, 1.0, 2.0, 2.0, 0, np.inf, 5.0)
    assert h1 is h2
    assert game_builder._term(Hinge, n, 1, 1.0, 2.5, 2.5, 0, np.inf, 5.0) is not h1
