"""The run log of a co-simulation: ``trajectories.csv``, ``events.csv``, ``collisions.csv``,
``run.json`` (and, with the SSM device on, SUMO's ``ssm.xml``).

``trajectories.csv``
    Every vehicle at every step, one row each, header::

        step,time,id,role,x,y,speed,heading,accel,edge,lane_index,lane_pos,lateral_offset,length,width,aggressiveness

    Units and conventions as in :class:`riskgame.models.scene.VehicleState` (x, y = centre of the
    vehicle box [m]; heading [rad] CCW from +x; lane_pos = SUMO's front-bumper position along the
    lane [m]). ``aggressiveness`` is the human's TRUE value in [0, 1], empty for egos. Fixed
    precision (mm, mm/s, 1e-5 rad), so equal runs give byte-identical files.
``events.csv``
    ``step,time,kind,vehicle,detail`` with ``kind`` one of ``departure``, ``arrival``,
    ``collision``, ``teleport``, ``fallback``, ``resume``.
``collisions.csv``
    One row per contact (added compatibly: older logs lack the file, ``read_collisions`` then
    returns nothing), header::

        step,time,collider,victim,collider_role,victim_role,attribution,type,lane,pos,collider_speed,victim_speed

    ``attribution`` is ``ego_caused`` (an ego is the collider), ``into_ego`` (a non-ego hits an
    ego) or ``other``; ``type`` is SUMO's collision type (``collision``, ``frontal``, ``side``,
    ...); ``pos`` [m] along ``lane``; speeds [m/s] at contact.
``run.json``
    Scenario (including each human's true aggressiveness), seed, bridge settings, SUMO command
    line and counters (``collisions`` and, of them, ``collisions_ego_caused``,
    ``collisions_into_ego``, ``collisions_other``); written at the start, refreshed at a flush at
    most once per wall-clock second, and on close.
``ssm.xml``
    SUMO's SSM device output for the egos (``BridgeConfig(ssm=True)``): one ``<conflict>`` per
    encounter that crossed a threshold, with ``minTTC``, ``maxDRAC``, ``PET``; read it with
    :func:`read_ssm`. Complete only after the simulation is closed.

Rows are buffered and flushed every ``flush_every`` steps (and on close), so an interrupted run
keeps everything up to its last flush; ``run.json`` says ``"status": "running"`` until closed.
"""

from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, fields
from itertools import chain
from operator import attrgetter
from pathlib import Path

import numpy as np

from riskgame.models.json_file import write_json
from riskgame.models.scene import WorldState

TRAJECTORY_COLUMNS = (
    "step", "time", "id", "role", "x", "y", "speed", "heading", "accel", "edge",
    "lane_index", "lane_pos", "lateral_offset", "length", "width", "aggressiveness",
)  # fmt: skip
EVENT_COLUMNS = ("step", "time", "kind", "vehicle", "detail")
EVENT_KINDS = ("departure", "arrival", "collision", "teleport", "fallback", "resume")
COLLISION_COLUMNS = ("step", "time", "collider", "victim", "collider_role", "victim_role", "attribution", "type",
                     "lane", "pos", "collider_speed", "victim_speed")  # fmt: skip
ATTRIBUTIONS = ("ego_caused", "into_ego", "other")

# RunLogWriter._fleet_rows: the fields of a VehicleState in row order, the row's per-step part
_row_fields = attrgetter("id", "role", "x", "y", "speed", "heading", "accel", "edge", "lane_index", "lane_pos",
                         "lateral_offset", "length", "width")  # fmt: skip
_NF = 13
_PER_STEP_FORMAT = "%.3f,%.3f,%.3f,%.5f,%.3f,%s,%s,%.3f,%.3f"  # x .. lateral_offset
_STR, _FLOAT = frozenset((str,)), frozenset((float,))

TRAJECTORIES_CSV = "trajectories.csv"
EVENTS_CSV = "events.csv"
COLLISIONS_CSV = "collisions.csv"
RUN_JSON = "run.json"
SSM_XML = "ssm.xml"


class RunLogWriter:
    """Writes the three files of a run into ``log_dir`` (created if needed)."""

    def __init__(self, log_dir: Path, aggressiveness: Mapping[str, float], flush_every: int = 10):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._agg = {k: f"{v:.4f}" for k, v in aggressiveness.items()}
        self._flush_every = max(1, int(flush_every))
        self._traj = open(self.log_dir / TRAJECTORIES_CSV, "w", newline="")
        self._events = open(self.log_dir / EVENTS_CSV, "w", newline="")
        self._traj.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        self._events_csv = csv.writer(self._events, lineterminator="\n")
        self._events_csv.writerow(EVENT_COLUMNS)
        self._collisions = open(self.log_dir / COLLISIONS_CSV, "w", newline="")
        self._collisions_csv = csv.writer(self._collisions, lineterminator="\n")
        self._collisions_csv.writerow(COLLISION_COLUMNS)
        self._meta: dict = {}
        self._meta_dirty = False
        self._fleet: tuple | None = None  # see _fleet_rows
        self._steps_since_flush = 0
        self.closed = False

    def write_state(self, ws: WorldState) -> bool:
        """Append one row per vehicle of ``ws``; True if this flushed the files."""
        rows = self._fleet_rows(ws)
        self._traj.write(rows if rows is not None else self._rows(ws))
        self._steps_since_flush += 1
        if self._steps_since_flush >= self._flush_every:
            self.flush()
            return True
        return False

    def _rows(self, ws: WorldState) -> str:
        """The rows of ``ws`` (the reference text)."""
        agg = self._agg
        head = f"{ws.step},{ws.time:.3f},"
        return "".join(
            f"{head}{v.id},{v.role},{v.x:.3f},{v.y:.3f},{v.speed:.3f},{v.heading:.5f},{v.accel:.3f},"
            f"{v.edge},{v.lane_index},{v.lane_pos:.3f},{v.lateral_offset:.3f},{v.length:.2f},{v.width:.2f},"
            f"{agg.get(v.id, '') if v.role != 'ego' else ''}\n"
            for v in ws.vehicles
        )

    def _fleet_rows(self, ws: WorldState) -> str | None:
        """:meth:`_rows` in one formatting call, for the same vehicles as the last state (None:
        not for this state).

        The fixed part of each row (id, role, length, width, aggressiveness) is written once per
        fleet into a format of the step's rows; per step the format gets the step's head and
        the other fields ("%.3f" % x is the text of f"{x:.3f}", "%s" % v that of f"{v}"). Only
        for exact str ids and roles and exact float lengths and widths, neither 0 nor NaN (so
        equal means the same text), and texts without "%"-trouble; else None.
        """
        try:
            flat = list(chain.from_iterable(map(_row_fields, ws.vehicles)))
            ids, roles, lengths, widths = flat[0::_NF], flat[1::_NF], flat[11::_NF], flat[12::_NF]
            if not (_STR.issuperset(map(type, ids)) and _STR.issuperset(map(type, roles))
                    and _FLOAT.issuperset(map(type, lengths)) and _FLOAT.issuperset(map(type, widths))):  # fmt: skip
                return None
            fleet = self._fleet
            if fleet is None or fleet[0] != ids or fleet[1] != roles or fleet[2] != lengths or fleet[3] != widths:
                fleet = self._fleet = self._fleet_format(ids, roles, lengths, widths)
                if fleet is None:
                    return None
            head = f"{ws.step},{ws.time:.3f},"
            if "%" in head or "\0" in head:
                return None
            del flat[12::13], flat[11::12], flat[1::11], flat[0::10]  # leaves x .. lateral_offset
            return fleet[4].replace("\0", head) % tuple(flat)
        except Exception:  # the reference path meets it again and reports it
            return None

    def _fleet_format(self, ids: list, roles: list, lengths: list, widths: list) -> tuple | None:
        """(ids, roles, lengths, widths, the rows' format with "\\0" for the head), or None."""
        if not all(x == x and x != 0 for x in lengths + widths):  # NaN never equal; -0.0 == 0.0
            return None
        rows = []
        for vid, role, length, width in zip(ids, roles, lengths, widths):
            before = f"{vid},{role},"
            after = f",{length:.2f},{width:.2f},{self._agg.get(vid, '') if role != 'ego' else ''}\n"
            if "\0" in before or "\0" in after:
                return None
            rows.append(f"\0{before.replace('%', '%%')}{_PER_STEP_FORMAT}{after.replace('%', '%%')}")
        return ids, roles, lengths, widths, "".join(rows)

    def event(self, step: int, time: float, kind: str, vehicle: str, detail: str) -> None:
        """Append one event row (``kind`` from ``EVENT_KINDS``)."""
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r}")
        self._events_csv.writerow((step, f"{time:.3f}", kind, vehicle, detail))

    def collision(self, step: int, time: float, collider: str, victim: str, collider_role: str, victim_role: str,
                  attribution: str, kind: str, lane: str, pos: float, collider_speed: float, victim_speed: float) -> None:
        """Append one row of ``collisions.csv`` (``attribution`` from ``ATTRIBUTIONS``)."""
        if attribution not in ATTRIBUTIONS:
            raise ValueError(f"unknown collision attribution {attribution!r}")
        self._collisions_csv.writerow((step, f"{time:.3f}", collider, victim, collider_role, victim_role, attribution,
                                       kind, lane, f"{pos:.3f}", f"{collider_speed:.3f}", f"{victim_speed:.3f}"))

    def set_meta(self, meta: dict) -> None:
        """Replace the content of ``run.json`` (written at the next flush)."""
        self._meta = meta
        self._meta_dirty = True

    def flush(self) -> None:
        if self.closed:
            return
        self._traj.flush()
        self._events.flush()
        self._collisions.flush()
        if self._meta_dirty:
            write_json(self.log_dir / RUN_JSON, self._meta, indent=2, sort_keys=True)
            self._meta_dirty = False
        self._steps_since_flush = 0

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        self._traj.close()
        self._events.close()
        self._collisions.close()
        self.closed = True


# --------------------------------------------------------------------------------------------
# reading


@dataclass(frozen=True)
class TrajectoryTable:
    """Columns of ``trajectories.csv`` as arrays, each of shape ``[N]`` (N rows, step order).

    ``aggressiveness`` is NaN for egos.
    """

    step: np.ndarray  # int64
    time: np.ndarray  # float64 [s]
    id: np.ndarray  # str
    role: np.ndarray  # str
    x: np.ndarray  # float64 [m] centre
    y: np.ndarray  # float64 [m] centre
    speed: np.ndarray  # float64 [m/s]
    heading: np.ndarray  # float64 [rad]
    accel: np.ndarray  # float64 [m/s2]
    edge: np.ndarray  # str
    lane_index: np.ndarray  # int64
    lane_pos: np.ndarray  # float64 [m] front bumper along the lane
    lateral_offset: np.ndarray  # float64 [m]
    length: np.ndarray  # float64 [m]
    width: np.ndarray  # float64 [m]
    aggressiveness: np.ndarray  # float64, NaN for egos

    def __post_init__(self):
        n = len(self.step)
        for f in fields(self):
            a = getattr(self, f.name)
            if a.shape != (n,):
                raise ValueError(f"column {f.name} has shape {a.shape}, expected ({n},)")

    def __len__(self) -> int:
        return len(self.step)

    def ids(self) -> tuple[str, ...]:
        """Vehicle ids in order of first appearance."""
        _, first = np.unique(self.id, return_index=True)
        return tuple(str(self.id[i]) for i in sorted(first))

    def select(self, mask: np.ndarray) -> TrajectoryTable:
        """Rows where ``mask`` (bool ``[N]``) is true."""
        return TrajectoryTable(**{f.name: getattr(self, f.name)[mask] for f in fields(self)})

    def vehicle(self, vid: str) -> TrajectoryTable:
        """Rows of one vehicle, in step order."""
        return self.select(self.id == vid)


_INT_COLS = {"step", "lane_index"}
_STR_COLS = {"id", "role", "edge"}


def _log_file(path: Path, name: str) -> Path:
    p = Path(path)
    return p / name if p.is_dir() else p


def read_trajectory_log(path: str | Path) -> TrajectoryTable:
    """Read ``trajectories.csv`` (``path``: the file or its log directory)."""
    with open(_log_file(Path(path), TRAJECTORIES_CSV), newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        if tuple(header) != TRAJECTORY_COLUMNS:
            raise ValueError(f"unexpected trajectories.csv header: {header}")
        rows = list(reader)
    cols = list(zip(*rows)) if rows else [()] * len(TRAJECTORY_COLUMNS)
    data = {}
    for name, col in zip(TRAJECTORY_COLUMNS, cols):
        if name in _INT_COLS:
            data[name] = np.array(col, dtype=np.int64)
        elif name in _STR_COLS:
            data[name] = np.array(col, dtype=str)
        elif name == "aggressiveness":
            data[name] = np.array([float(c) if c else np.nan for c in col], dtype=np.float64)
        else:
            data[name] = np.array(col, dtype=np.float64)
    return TrajectoryTable(**data)


@dataclass(frozen=True)
class Event:
    """One row of ``events.csv``."""

    step: int
    time: float  # [s]
    kind: str
    vehicle: str
    detail: str


def read_events(path: str | Path) -> tuple[Event, ...]:
    """Read ``events.csv`` (``path``: the file or its log directory)."""
    with open(_log_file(Path(path), EVENTS_CSV), newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        if tuple(header) != EVENT_COLUMNS:
            raise ValueError(f"unexpected events.csv header: {header}")
        return tuple(Event(int(s), float(t), k, v, d) for s, t, k, v, d in reader)


def read_run_json(path: str | Path) -> dict:
    """Read ``run.json`` (``path``: the file or its log directory)."""
    return json.loads(_log_file(Path(path), RUN_JSON).read_text())


@dataclass(frozen=True)
class Collision:
    """One row of ``collisions.csv``."""

    step: int
    time: float  # [s]
    collider: str
    victim: str
    collider_role: str
    victim_role: str
    attribution: str  # ego_caused | into_ego | other
    type: str  # SUMO's collision type
    lane: str
    pos: float  # [m] along the lane
    collider_speed: float  # [m/s]
    victim_speed: float  # [m/s]


def read_collisions(path: str | Path) -> tuple[Collision, ...]:
    """Read ``collisions.csv`` (``path``: the file or its log directory); () if the log has none
    (logs written before the file existed)."""
    f = _log_file(Path(path), COLLISIONS_CSV)
    if not f.is_file():
        return ()
    with open(f, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        if tuple(header) != COLLISION_COLUMNS:
            raise ValueError(f"unexpected collisions.csv header: {header}")
        return tuple(Collision(int(s), float(t), c, v, cr, vr, a, k, ln, float(p), float(cs), float(vs))
                     for s, t, c, v, cr, vr, a, k, ln, p, cs, vs in reader)


@dataclass(frozen=True)
class SsmConflict:
    """One ``<conflict>`` of SUMO's SSM output (NaN where SUMO wrote ``NA``)."""

    ego: str  # the equipped vehicle
    foe: str
    begin: float  # [s]
    end: float  # [s]
    min_ttc: float  # [s] minimum time-to-collision of the encounter
    min_ttc_time: float  # [s] when
    max_drac: float  # [m/s2] maximum deceleration rate to avoid a crash
    pet: float  # [s] post-encroachment time


def _na(text: str | None) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def read_ssm(path: str | Path) -> tuple[SsmConflict, ...]:
    """Read SUMO's SSM output (``path``: ``ssm.xml`` or its log directory); () if there is none."""
    f = _log_file(Path(path), SSM_XML)
    if not f.is_file():
        return ()
    out = []
    for _, el in ET.iterparse(f):
        if el.tag != "conflict":
            continue
        ttc, drac, pet = el.find("minTTC"), el.find("maxDRAC"), el.find("PET")
        out.append(SsmConflict(
            ego=el.get("ego", ""), foe=el.get("foe", ""), begin=_na(el.get("begin")), end=_na(el.get("end")),
            min_ttc=_na(None if ttc is None else ttc.get("value")), min_ttc_time=_na(None if ttc is None else ttc.get("time")),
            max_drac=_na(None if drac is None else drac.get("value")), pet=_na(None if pet is None else pet.get("value"))))
        el.clear()
    return tuple(out)
