"""Scene and trajectory types shared by the co-simulation, the planner and the codec.

These mirror ``riskgame.state/1`` and ``riskgame.plan/1`` in ``docs/contracts/messages.md``.
Units SI; positions in the SUMO network's x/y [m]; heading [rad] counter-clockwise from +x;
times in simulation seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class VehicleState:
    """One vehicle at one step (a ``vehicles`` entry of ``riskgame.state/1``)."""

    id: str
    role: str  # "ego" | "human"
    x: float  # [m]
    y: float  # [m]
    speed: float  # [m/s]
    heading: float  # [rad], CCW from +x
    accel: float = 0.0  # [m/s2]
    edge: str = ""
    lane_index: int = 0
    lane_pos: float = 0.0  # [m] along the lane
    lateral_offset: float = 0.0  # [m]
    length: float = 5.0  # [m]
    width: float = 1.8  # [m]


@dataclass(frozen=True)
class WorldState:
    """All vehicles of one co-simulation at one step (``riskgame.state/1``)."""

    world: str
    step: int
    time: float  # [s]
    dt: float  # [s]
    vehicles: tuple[VehicleState, ...]

    def by_id(self) -> dict[str, VehicleState]:
        return {v.id: v for v in self.vehicles}


@dataclass(frozen=True)
class TrajectoryPoint:
    """One planned or predicted sample."""

    t: float  # [s] simulation time
    x: float  # [m]
    y: float  # [m]
    speed: float  # [m/s]
    heading: float = 0.0  # [rad]
    accel: float = 0.0  # [m/s2]


@dataclass(frozen=True)
class HumanEstimate:
    """What the planner believes about one human (``humans`` entry of a plan)."""

    cmetric: float | None
    theta: float
    cls: str  # "very conservative" | "conservative" | "aggressive" | "very aggressive" | "neutral"
    window_s: float = 0.0


@dataclass(frozen=True)
class SolverReport:
    """The ``solver`` block of a plan."""

    method: str = "ileq"
    iterations: int = 0
    converged: bool = False
    solve_ms: float = 0.0
    breakdown_clamped: tuple[str, ...] = ()
    fallback: bool = False
    reason: str | None = None
    theta_game: dict = field(default_factory=dict)  # agent id -> theta the game played (after any shrinking)
    theta_bound: dict = field(default_factory=dict)  # agent id -> the scene's breakdown bound theta* (inf: none)
    bound_rebounds: int = 0  # breakdowns answered by mapping the thetas onto the bound of the game
    #   that broke down (planner/risk_scale.py; no shrink then: theta_bound is that bound)


@dataclass(frozen=True)
class ShieldReport:
    """The ``shield`` block of a plan: what the RSS safety shield (``planner/shield.py``) found.

    ``intervened``: the planned trajectory was replaced by the RSS proper response; ``rule``:
    why (``"longitudinal"``: braking for a vehicle ahead; ``"lane_change_abort"``: the lane
    change was aborted, braking may come with it); ``against``: the vehicle it answered;
    ``min_margin_m``: the smallest RSS margin of the plan sent over the checked steps and the
    vehicles the ego answers for (negative: still unsafe; None: nothing to check against);
    ``decel``: the braking of the response; ``unresolved``: even the car's emergency braking
    does not keep the gap under the worst case; ``first_danger_s``: when the replaced plan first
    became dangerous, from the plan's time.
    """

    intervened: bool = False
    rule: str | None = None  # "longitudinal" | "lane_change_abort" (None when not intervened)
    against: str | None = None  # vehicle id
    min_margin_m: float | None = None  # [m]
    decel: float = 0.0  # [m/s2] braking of the response (0: none)
    unresolved: bool = False
    first_danger_s: float | None = None  # [s]


@dataclass(frozen=True)
class Plan:
    """The ego's plan answering one state (``riskgame.plan/1``)."""

    world: str
    ego: str
    step: int
    time: float  # [s]
    dt: float  # [s]
    trajectory: tuple[TrajectoryPoint, ...]
    predictions: dict = field(default_factory=dict)  # human id -> tuple[TrajectoryPoint, ...]
    humans: dict = field(default_factory=dict)  # human id -> HumanEstimate
    theta_ego: float = 0.0
    solver: SolverReport = SolverReport()
    shield: ShieldReport | None = None  # None: not checked (a plan from before the shield)

    @property
    def horizon(self) -> int:
        return len(self.trajectory)
