"""Named SUMO scenarios: plain-XML networks shipped as package data, routes generated per seed.

``make_scenario(name, seed, **params)`` builds (or reuses) the cached net, generates the routes
and vehicle types of one run into a run directory and returns a frozen :class:`Scenario`.
``SCENARIOS`` lists the registered factories; each one's docstring documents its parameters and
unknown parameter names are rejected.

Registered scenarios
--------------------
``merge``
    An on-ramp joining a two-lane highway through a 200 m acceleration lane (the paper's scene).
    Highway along +x, speed limit 25 m/s; main lanes centred at y = -1.6 (lane 0, the merge
    target) and y = +1.6 (lane 1), 3.2 m wide; the acceleration lane (y = -4.8) runs from
    x = 401.5 to ``merge_x`` = 596.0; the ramp (20 m/s) comes up from (200, -36.8). The ego
    (``ego``) starts on the ramp, the human ``h0`` in lane 0 timed to be beside it at the
    acceleration lane's middle; ``humans > 1`` adds background traffic ``h1...`` upstream.
``highway``
    A straight 8 km road with 2, 3 or 4 lanes (``lanes``), speed limit 30 m/s, lanes centred at
    ``y = (i - (lanes - 1) / 2) * 3.2``; about eleven vehicles placed in a block whose spacing
    follows ``density`` [veh/km/lane]. With ``ego_in_highway=True`` the block includes planned
    egos (for calibration runs), otherwise all vehicles are humans.

Positions in SUMO (``departPos``, ``lane_pos``) refer to the vehicle's front bumper.
"""

from __future__ import annotations

import dataclasses
import inspect
import shutil
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from .binaries import find_sumo
from .geometry import ScenarioGeometry, merge_geometry, read_lanes, straight_road_geometry
from .netbuild import build_net
from .population import EGO_VTYPE, driver_params, human_vtype_attributes, sample_aggressiveness

DATA_DIR = Path(__file__).resolve().parent / "data"
STEP_LENGTH = 0.1  # [s] the co-simulation's step
NETCONVERT_OPTIONS = ("--no-turnarounds", "--offset.disable-normalization")

ROLE_EGO = "ego"
ROLE_HUMAN = "human"


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of a scenario, as written to the route file."""

    id: str
    role: str  # "ego" | "human"
    route: tuple[str, ...]  # edge ids
    depart_lane: int  # SUMO lane index on route[0]
    depart_pos: float  # [m] front bumper, along the lane of route[0]
    depart_speed: float | str  # [m/s], or the SUMO keyword "max" (highest safe speed)
    aggressiveness: float | None  # humans: the TRUE value in [0, 1]; egos: None


@dataclass(frozen=True)
class ScenarioFiles:
    """Files of one run. ``net`` lives in the shared cache; the rest in ``run_dir``."""

    run_dir: Path
    net: Path
    routes: Path
    cfg: Path  # opens in sumo-gui: ``sumo-gui -c <cfg>``


@dataclass(frozen=True)
class Scenario:
    """A ready-to-run scenario: files, geometry, vehicles with roles and true aggressiveness."""

    name: str
    seed: int
    params: dict[str, Any]  # the factory's parameters, as resolved (JSON-able values; do not mutate)
    geometry: ScenarioGeometry
    vehicles: tuple[VehicleSpec, ...]
    files: ScenarioFiles
    duration_s: float  # [s] suggested run length
    step_length: float = STEP_LENGTH  # [s]

    @property
    def ego_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles if v.role == ROLE_EGO)

    @property
    def human_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles if v.role == ROLE_HUMAN)

    @property
    def steps(self) -> int:
        """Number of steps of ``duration_s``."""
        return int(round(self.duration_s / self.step_length))

    def vehicle(self, vid: str) -> VehicleSpec:
        for v in self.vehicles:
            if v.id == vid:
                return v
        raise KeyError(vid)

    def true_aggressiveness(self) -> dict[str, float]:
        """Human id -> true aggressiveness (for evaluation only; never give this to a planner)."""
        return {v.id: float(v.aggressiveness) for v in self.vehicles if v.role == ROLE_HUMAN}

    def gui_command(self) -> list[str]:
        """argv that opens this run in sumo-gui."""
        return [str(find_sumo(gui=True)), "-c", str(self.files.cfg)]

    def to_dict(self) -> dict:
        """JSON-able description (written into ``run.json``)."""
        return {
            "name": self.name,
            "seed": self.seed,
            "params": dict(self.params),
            "duration_s": self.duration_s,
            "step_length": self.step_length,
            "geometry": self.geometry.to_dict(),
            "vehicles": [dataclasses.asdict(v) | {"route": list(v.route)} for v in self.vehicles],
            "files": {k: str(p) for k, p in dataclasses.asdict(self.files).items()},
        }


# --------------------------------------------------------------------------------------------
# writing a run directory


def _fmt(x: float) -> str:
    return f"{x:.2f}"


def _routes_xml(vehicles: Sequence[VehicleSpec]) -> str:
    """Route file: one vType per human (its own parameters), one shared ego vType."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<!-- generated by riskgame.sumo_scenarios -->", "<routes>"]
    attrs = " ".join(f'{k}="{v}"' for k, v in EGO_VTYPE.items())
    lines.append(f'    <vType id="ego" {attrs}/>')
    for v in vehicles:
        if v.role == ROLE_HUMAN:
            attrs = " ".join(f'{k}="{val}"' for k, val in human_vtype_attributes(v.aggressiveness).items())
            lines.append(f'    <vType id="vt_{v.id}" {attrs}/>  <!-- aggressiveness {v.aggressiveness:.4f} -->')
    # All depart at t = 0, written front to back: each vehicle is inserted behind the ones
    # already placed, so insertion never has to check a follower (with eager-insert in the cfg,
    # one blocked vehicle does not hold back the rest of its edge).
    for v in sorted(vehicles, key=lambda v: -v.depart_pos):
        vtype = "ego" if v.role == ROLE_EGO else f"vt_{v.id}"
        speed = v.depart_speed if isinstance(v.depart_speed, str) else _fmt(v.depart_speed)
        lines.append(
            f'    <vehicle id="{v.id}" type="{vtype}" depart="0.00" departLane="{v.depart_lane}" '
            f'departPos="{_fmt(v.depart_pos)}" departSpeed="{speed}">'
        )
        lines.append(f'        <route edges="{" ".join(v.route)}"/>')
        lines.append("    </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def _write_run_dir(name: str, seed: int, net: Path, vehicles: Sequence[VehicleSpec], out_dir: Path | None) -> ScenarioFiles:
    if out_dir is None:
        run_dir = Path(tempfile.mkdtemp(prefix=f"riskgame-{name}-s{seed}-"))
    else:
        run_dir = Path(out_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    routes = run_dir / f"{name}.rou.xml"
    routes.write_text(_routes_xml(vehicles))
    src = DATA_DIR / name
    view = src / f"{name}.view.xml"
    if view.is_file():
        shutil.copyfile(view, run_dir / view.name)
    tree = ET.parse(src / f"{name}.sumocfg")
    root = tree.getroot()
    root.find("input/net-file").set("value", str(net))
    root.find("input/route-files").set("value", routes.name)
    root.insert(0, ET.Comment(f" generated by riskgame.sumo_scenarios for {name}, seed {seed}; open with: sumo-gui -c {name}.sumocfg "))
    cfg = run_dir / f"{name}.sumocfg"
    tree.write(cfg, encoding="UTF-8", xml_declaration=True)
    return ScenarioFiles(run_dir=run_dir.resolve(), net=net, routes=routes.resolve(), cfg=cfg.resolve())


def _human_aggressiveness(aggressiveness: float | Sequence[float] | None, n: int, rng: np.random.Generator) -> list[float]:
    """Resolve the ``aggressiveness`` parameter into ``n`` values in [0, 1]."""
    if aggressiveness is None:
        return [float(a) for a in sample_aggressiveness(rng, n)]
    if isinstance(aggressiveness, (int, float)):
        values = [float(aggressiveness)] * n
    else:
        values = [float(a) for a in aggressiveness]
        if len(values) != n:
            raise ValueError(f"aggressiveness has {len(values)} values for {n} humans")
    for a in values:
        if not (0.0 <= a <= 1.0):
            raise ValueError(f"aggressiveness must be in [0, 1], got {a!r}")
    return values


def _json_aggressiveness(aggressiveness: float | Sequence[float] | None) -> float | list[float] | None:
    if aggressiveness is None or isinstance(aggressiveness, (int, float)):
        return None if aggressiveness is None else float(aggressiveness)
    return [float(a) for a in aggressiveness]


def _check_ids(ego_ids: Sequence[str]) -> tuple[str, ...]:
    ids = tuple(str(e) for e in ego_ids)
    for e in ids:
        if not e or any(c in e for c in "*$?#/ ") or (e[0] == "h" and e[1:].isdigit()):
            raise ValueError(f"invalid ego id {e!r} (no '*$?#/', spaces, or human-style ids 'h<n>')")
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate ego ids {ids}")
    return ids


# --------------------------------------------------------------------------------------------
# merge

MERGE_RAMP_ROUTE = ("ramp", "hw_acc", "hw_out")
MERGE_MAIN_ROUTE = ("hw_in", "hw_acc", "hw_out")
MERGE_EGO_DEPART_POS = 30.0  # [m] along the ramp (front bumper)
MERGE_EGO_DEPART_SPEED = 20.0  # [m/s] the ramp's speed limit
MERGE_EGO_SPACING = 25.0  # [m] between further egos on the ramp
MERGE_MEET_X = 500.0  # [m] h0 is timed to be beside the ego here (middle of the acceleration lane)


def _merge_net() -> Path:
    src = DATA_DIR / "merge"
    sources = {
        "--node-files": src / "merge.nod.xml",
        "--edge-files": src / "merge.edg.xml",
        "--connection-files": src / "merge.con.xml",
    }
    return build_net("merge", sources, NETCONVERT_OPTIONS)


def merge(
    seed: int = 0,
    *,
    humans: int = 1,
    aggressiveness: float | Sequence[float] | None = None,
    human_offset_m: float = 0.0,
    density: float = 12.0,
    duration_s: float = 40.0,
    ego_ids: Sequence[str] = ("ego",),
    lane_ego: str | None = None,
    ramp_humans: int = 0,
    ramp_leaders: int = 0,
    out_dir: Path | None = None,
) -> Scenario:
    """The paper's scene: the ego merges from an on-ramp into a lane where a human drives.

    Parameters
    ----------
    seed
        Seeds the sampled aggressiveness and background placement (and SUMO, via the bridge).
    humans
        Number of humans (>= 1). ``h0`` drives in the target lane (lane 0); ``h1...`` are
        background traffic placed upstream on ``hw_in`` in both lanes.
    aggressiveness
        None: sampled i.i.d. uniform on [0, 1] per human from ``seed``; a float: every human;
        a sequence: one value per human, ``h0`` first.
    human_offset_m
        [m] Where ``h0`` starts relative to the position that puts it beside the ego at
        x = 500 m (both at constant speed: the ego at 20 m/s, ``h0`` at its desired speed);
        positive = ``h0`` ahead.
    density
        [veh/km/lane] Spacing of the background traffic.
    duration_s
        [s] Suggested run length.
    ego_ids
        Zero, one or two ego ids that start on the ramp (the first 30 m along it, a second 25 m
        behind); zero only with ``lane_ego``.
    lane_ego
        An ego id that takes ``h0``'s place in the target lane (same start, at the road's speed
        limit): both merge agents are planned (the two-egos experiment), or, with no ramp ego and
        ``ramp_humans``, the ego is the one merged into. ``humans`` still counts that slot, so
        ``humans - 1`` SUMO humans remain (the background).
    ramp_humans
        SUMO humans that start on the ramp, in the ramp slots behind the ramp egos (at most two
        ramp vehicles in all), at the ramp's speed limit; ids ``h<humans>``, ``h<humans+1>``; their
        aggressiveness follows the others' (a sequence gives ``humans + ramp_humans`` values).
    ramp_leaders
        SUMO humans (0-2) that start on the ramp ahead of its first vehicle, ``MERGE_EGO_SPACING``
        apart, at their own top speed (a cautious driver's is below the limit, so the ego behind
        must keep its distance on the ramp's slope); ids after the ramp humans', aggressiveness
        as theirs (a sequence gives ``humans + ramp_humans + ramp_leaders`` values).
    out_dir
        Run directory for the generated files (default: a fresh temporary directory).
    """
    egos = _check_ids(ego_ids)
    if lane_ego is not None:
        lane_ego = _check_ids((lane_ego,))[0]
        if lane_ego in egos:
            raise ValueError(f"lane_ego {lane_ego!r} is also a ramp ego")
    if len(egos) > 2 or (not egos and lane_ego is None):
        raise ValueError(f"merge takes one or two ramp egos (none only with lane_ego), got {len(egos)}")
    if isinstance(ramp_humans, bool) or not isinstance(ramp_humans, int) or ramp_humans < 0:
        raise ValueError(f"ramp_humans must be a whole number >= 0, got {ramp_humans!r}")
    if isinstance(ramp_leaders, bool) or not isinstance(ramp_leaders, int) or not 0 <= ramp_leaders <= 2:
        raise ValueError(f"ramp_leaders must be 0, 1 or 2, got {ramp_leaders!r}")
    if len(egos) + ramp_humans > 2:
        raise ValueError(f"the ramp has room for two vehicles at the start, got {len(egos)} egos and "
                         f"ramp_humans={ramp_humans}")
    if humans < 1:
        raise ValueError(f"merge needs at least one human (h0), got humans={humans}")
    if density <= 0:
        raise ValueError(f"density must be > 0 veh/km/lane, got {density}")
    net = _merge_net()
    geom = merge_geometry(net, MERGE_MAIN_ROUTE, "ramp", "hw_acc")
    rng_a, rng_x = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    agg = _human_aggressiveness(aggressiveness, humans + ramp_humans + ramp_leaders, rng_a)

    vehicles: list[VehicleSpec] = []
    for i, e in enumerate(egos):
        vehicles.append(VehicleSpec(e, ROLE_EGO, MERGE_RAMP_ROUTE, 0, MERGE_EGO_DEPART_POS - i * MERGE_EGO_SPACING, MERGE_EGO_DEPART_SPEED, None))
    for j in range(ramp_humans):
        vehicles.append(VehicleSpec(f"h{humans + j}", ROLE_HUMAN, MERGE_RAMP_ROUTE, 0,
                                    MERGE_EGO_DEPART_POS - (len(egos) + j) * MERGE_EGO_SPACING,
                                    "max", agg[humans + j]))  # a cautious driver's top speed is below the limit
    for j in range(ramp_leaders):
        i = humans + ramp_humans + j
        vehicles.append(VehicleSpec(f"h{i}", ROLE_HUMAN, MERGE_RAMP_ROUTE, 0,
                                    MERGE_EGO_DEPART_POS + (j + 1) * MERGE_EGO_SPACING, "max", agg[i]))

    # time for the ego to reach MERGE_MEET_X at the ramp speed along the ramp (+ the junction)
    ramp = geom.ramp
    ramp_len = sum(float(np.hypot(b[0] - a[0], b[1] - a[1])) for a, b in zip(ramp.shape[:-1], ramp.shape[1:]))
    ego_path = (ramp_len - MERGE_EGO_DEPART_POS) + (ramp.acc_lane_start_x - ramp.end[0]) + (MERGE_MEET_X - ramp.acc_lane_start_x)
    t_meet = ego_path / MERGE_EGO_DEPART_SPEED
    lane_len_in = read_lanes(net)["hw_in"][0]["shape"][-1][0]  # hw_in's lanes start at x = 0
    v0 = geom.speed_limit * driver_params(agg[0]).speed_factor  # h0's desired speed [m/s]
    # the lane-0 vehicle is placed to be beside the first ramp vehicle at MERGE_MEET_X, both at
    # constant speed: h0 at its desired speed, a lane ego at the speed limit it departs with
    v_lane = v0 if lane_ego is None else geom.speed_limit
    x_h0 = float(np.clip(MERGE_MEET_X - v_lane * t_meet + human_offset_m, 10.0, lane_len_in - 5.0))
    if lane_ego is None:
        vehicles.append(VehicleSpec("h0", ROLE_HUMAN, MERGE_MAIN_ROUTE, 0, x_h0, round(v0, 2), agg[0]))
    else:
        vehicles.append(VehicleSpec(lane_ego, ROLE_EGO, MERGE_MAIN_ROUTE, 0, x_h0, round(geom.speed_limit, 2), None))

    if humans > 1:
        spacing = 1000.0 / density
        slots = []
        for lane in (0, 1):
            x = 10.0 + (spacing / 2 if lane else 0.0)
            while x < lane_len_in - 5.0:
                if not (lane == 0 and abs(x - x_h0) < 30.0):
                    slots.append((lane, x))
                x += spacing
        if humans - 1 > len(slots):
            raise ValueError(f"humans={humans} does not fit on hw_in at density {density} (room for {len(slots) + 1})")
        chosen = sorted(rng_x.choice(len(slots), size=humans - 1, replace=False))
        for k, idx in enumerate(chosen, start=1):
            lane, x = slots[idx]
            vehicles.append(VehicleSpec(f"h{k}", ROLE_HUMAN, MERGE_MAIN_ROUTE, lane, round(float(x), 2), "max", agg[k]))

    files = _write_run_dir("merge", seed, net, vehicles, out_dir)
    params = {
        "humans": humans,
        "aggressiveness": _json_aggressiveness(aggressiveness),
        "human_offset_m": human_offset_m,
        "density": density,
        "duration_s": duration_s,
        "ego_ids": list(egos),
        "lane_ego": lane_ego,
        "ramp_humans": ramp_humans,
        "ramp_leaders": ramp_leaders,
    }
    return Scenario("merge", seed, params, geom, tuple(vehicles), files, float(duration_s))


# --------------------------------------------------------------------------------------------
# highway

HIGHWAY_ROUTE = ("hw",)
HIGHWAY_BLOCK_START = 50.0  # [m] rear of the initial block of vehicles
HIGHWAY_VEHICLES = 11  # default vehicle count (egos included)


def _highway_net(lanes: int) -> Path:
    src = DATA_DIR / "highway"
    sources = {"--node-files": src / "highway.nod.xml", "--edge-files": src / "highway.edg.xml"}
    return build_net(f"highway-{lanes}lanes", sources, NETCONVERT_OPTIONS + ("--default.lanenumber", str(lanes)))


def highway(
    seed: int = 0,
    *,
    lanes: int = 4,
    humans: int | None = None,
    density: float = 20.0,
    aggressiveness: float | Sequence[float] | None = None,
    duration_s: float = 60.0,
    ego_in_highway: bool = False,
    ego_ids: Sequence[str] = ("ego",),
    out_dir: Path | None = None,
) -> Scenario:
    """A straight multi-lane highway where human behaviour (CMetric) is observed.

    Parameters
    ----------
    seed
        Seeds the sampled aggressiveness and the placement (and SUMO, via the bridge).
    lanes
        2, 3 or 4.
    humans
        Number of humans; default: 11 vehicles in total (egos included).
    density
        [veh/km/lane] Initial density: vehicles are staggered over the lanes with a spacing of
        ``1000 / density`` m between consecutive vehicles of one lane (±15 % jitter).
    aggressiveness
        None: sampled i.i.d. uniform on [0, 1] per human; a float: every human; a sequence: one
        value per human, ``h0`` first.
    duration_s
        [s] Suggested run length (the 8 km road holds a run of about 200 s).
    ego_in_highway
        If true, ``ego_ids`` are placed in the middle of the block, to be driven by a planner.
    ego_ids
        Egos, used only with ``ego_in_highway``.
    out_dir
        Run directory for the generated files (default: a fresh temporary directory).
    """
    if lanes not in (2, 3, 4):
        raise ValueError(f"lanes must be 2, 3 or 4, got {lanes}")
    if density <= 0:
        raise ValueError(f"density must be > 0 veh/km/lane, got {density}")
    egos = _check_ids(ego_ids) if ego_in_highway else ()
    n_humans = HIGHWAY_VEHICLES - len(egos) if humans is None else int(humans)
    if n_humans < 0 or n_humans + len(egos) == 0:
        raise ValueError(f"highway needs at least one vehicle, got humans={humans}")
    net = _highway_net(lanes)
    geom = straight_road_geometry(net, HIGHWAY_ROUTE)
    rng_a, rng_x = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    agg = _human_aggressiveness(aggressiveness, n_humans, rng_a)

    n = n_humans + len(egos)
    spacing = 1000.0 / density  # [m] between consecutive vehicles of one lane
    step = spacing / lanes  # [m] between consecutive slots (staggered over the lanes)
    jitter = rng_x.uniform(-0.15, 0.15, size=n) * step
    slots = [(k % lanes, HIGHWAY_BLOCK_START + k * step + jitter[k]) for k in range(n)]
    mid = n // 2
    ego_slots = list(range(mid - len(egos) // 2, mid - len(egos) // 2 + len(egos)))
    human_slots = [k for k in range(n) if k not in ego_slots]
    human_slots = [human_slots[i] for i in rng_x.permutation(len(human_slots))]

    vehicles: list[VehicleSpec] = []
    for e, k in zip(egos, ego_slots):
        lane, x = slots[k]
        vehicles.append(VehicleSpec(e, ROLE_EGO, HIGHWAY_ROUTE, lane, round(float(x), 2), "max", None))
    for i, k in enumerate(human_slots):
        lane, x = slots[k]
        vehicles.append(VehicleSpec(f"h{i}", ROLE_HUMAN, HIGHWAY_ROUTE, lane, round(float(x), 2), "max", agg[i]))

    files = _write_run_dir("highway", seed, net, vehicles, out_dir)
    params = {
        "lanes": lanes,
        "humans": n_humans,
        "density": density,
        "aggressiveness": _json_aggressiveness(aggressiveness),
        "duration_s": duration_s,
        "ego_in_highway": ego_in_highway,
        "ego_ids": list(egos),
    }
    return Scenario("highway", seed, params, geom, tuple(vehicles), files, float(duration_s))


# --------------------------------------------------------------------------------------------
# registry


@dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario factory."""

    name: str
    factory: Callable[..., Scenario]
    summary: str

    @property
    def parameters(self) -> tuple[str, ...]:
        """Accepted keyword parameters (besides ``seed``)."""
        return tuple(p for p in inspect.signature(self.factory).parameters if p != "seed")


SCENARIOS: Mapping[str, ScenarioSpec] = MappingProxyType(
    {
        "merge": ScenarioSpec("merge", merge, "on-ramp merge onto a two-lane highway, a human in the target lane"),
        "highway": ScenarioSpec("highway", highway, "straight 2/3/4-lane highway, about eleven vehicles"),
    }
)


def make_scenario(name: str, seed: int = 0, **params: Any) -> Scenario:
    """Build the registered scenario ``name`` for ``seed``.

    ``params`` are the factory's keyword parameters (see :func:`merge`, :func:`highway`);
    an unknown name raises ``ValueError`` listing the accepted ones.
    """
    try:
        spec = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; registered: {', '.join(SCENARIOS)}") from None
    unknown = sorted(set(params) - set(spec.parameters))
    if unknown:
        raise ValueError(f"scenario {name!r} does not take {', '.join(map(repr, unknown))}; it takes {', '.join(spec.parameters)}")
    return spec.factory(int(seed), **params)


