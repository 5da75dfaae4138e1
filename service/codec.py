"""JSON codec of the messages in ``docs/contracts/messages.md``, on msgspec types.

The messages are declared once, as :mod:`msgspec` structs (:class:`StateMsg`, :class:`PlanMsg`,
:class:`VerifyMsg`, :class:`StatusMsg` and their parts): field names, order, JSON types,
defaults and bounds. The encoders convert the model objects (``models.scene``) into them and write
them with msgspec; the decoders convert the parsed payload into them and build the model objects;
``docs/contracts/schema/*.json`` is generated from them (``make schema``, :func:`json_schemas`).

Every payload is one UTF-8 JSON object with ``"schema": "<name>/<major>[.<minor>]"``. Encoders
write compact ASCII JSON (non-ASCII text as ``\\uXXXX`` escapes), fields in the order of the
types, floats in the shortest form that reads back to the same float (``decode(encode(x)) == x``
exactly; the digits of Python's ``repr``, the notation msgspec's: ``1e16`` and ``0.00001`` where
``repr`` writes ``1e+16`` and ``1e-05``, the same numbers for any JSON reader).
Decoders are strict and raise only :class:`MessageError`:

* the payload is at most :data:`MAX_PAYLOAD_BYTES`, valid UTF-8, one JSON object, without
  duplicate keys, ``NaN``/``Infinity`` or numbers that overflow a float, anywhere (the envelope,
  read by :mod:`json` with hooks: msgspec keeps the last of duplicate keys and skips ignored
  fields unread);
* the schema name matches and its major version is the one this codec speaks (any minor);
* required fields are present with the right JSON type (a bool is not a number, an integer
  field takes no fraction); fields whose model type has a default are optional;
* ids are valid key chunks (:func:`riskgame.service.keys.validate_chunk`), vehicle ids unique,
  roles ``ego`` or ``human``, lists at most :data:`MAX_VEHICLES` / :data:`MAX_POINTS` long,
  trajectory times strictly increasing, counts and durations non-negative, ``dt`` positive.

Decoding a payload in the codec's own form (what every riskgame encoder writes) takes a fast
path: msgspec decodes it straight into the message type and writes it again, and equal bytes
prove it is compact ASCII JSON with each field once and finite numbers, which the full reading
above would accept as the same message; any other payload (other spacing, unknown fields,
non-ASCII escapes, every hostile one) is read the full way. The types and the rules across fields
apply either way; what is accepted and every rejection are the same (measured: a plan with 6
humans, 30 KB, 0.8 -> 0.2 ms; ``tests/service/test_codec_fast_path.py``).

Unknown fields are ignored, so a minor version may add fields. Encoders check what they write
(``check=True``: the types' bounds and the rules across fields - valid and unique ids, increasing
times), so a sender cannot emit what a receiver would drop for its form; ``check=False`` keeps
the types (JSON types, finite numbers, bounds) and skips the rules across fields.

Plausibility (``decode_state(payload, limits=...)``, a receiver's choice): with
``planner.plausibility.StateLimits`` given, a well-formed state is also checked against them
(positions within the network's extent plus a margin or a configured bound, speeds,
accelerations, dimensions, headings, lane fields within physical limits, ``time`` = ``step * dt``,
a bounded number of vehicles) and refused as ``implausible`` naming the first value outside. The
planner service decodes with the bounds of its road. Encoders check the form only: a bridge
reports what SUMO has, and each receiver judges it.

Rejection reasons (``MessageError.reason``), stable tokens for counters and tests:
``too_large``, ``not_json``, ``duplicate_key``, ``non_finite``, ``bad_schema``, ``missing_field``,
``bad_type``, ``bad_value``, ``bad_id``, ``duplicate_id``, ``non_monotone``, ``implausible``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import numbers
import re
import sys
import types
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec
from msgspec import UNSET, Meta, Struct, UnsetType, field

from riskgame.models.scene import (
    HumanEstimate,
    Plan,
    ShieldReport,
    SolverReport,
    TrajectoryPoint,
    WorldState,
)
from riskgame.planner.plausibility import StateLimits, state_problem
from riskgame.service.keys import MAX_ID_LEN, InvalidKeyChunk, is_valid_chunk, validate_chunk

STATE_SCHEMA = "riskgame.state/1"
PLAN_SCHEMA = "riskgame.plan/1"
VERIFY_SCHEMA = "riskgame.verify/1"
STATUS_SCHEMA = "riskgame.status/1"

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024  # [bytes] of one message
MAX_VEHICLES = 10_000  # vehicles of a state; predictions, humans, players of a plan
MAX_POINTS = 1_000  # samples of one trajectory
MAX_TEXT = 1_024  # [characters] of a free-text field (edge, method, reason, class)
_INT64 = 2**63 - 1
_DBL_MAX = sys.float_info.max

ROLES = ("ego", "human")
REASONS = (
    "too_large",
    "not_json",
    "duplicate_key",
    "non_finite",
    "bad_schema",
    "missing_field",
    "bad_type",
    "bad_value",
    "bad_id",
    "duplicate_id",
    "non_monotone",
    "implausible",
)


class MessageError(ValueError):
    """A message that cannot be encoded or was rejected on receipt.

    ``reason`` is one of :data:`REASONS`; ``detail`` is one line naming the field;
    ``str(err)`` is ``"<reason>: <detail>"``.
    """

    def __init__(self, reason: str, detail: str):
        detail = " ".join(str(detail).splitlines())  # one line, whatever went in
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class VerifyRoute:
    """One independent route's part of a cross-check (``routes`` of ``riskgame.verify/1``).

    ``name``: ``saddle`` (certainty-equivalence best responses, ``solvers/saddle.py``) or
    ``ipopt`` (CasADi/IPOPT best responses, ``solvers/ibr.py``); ``status`` as the report's, for
    this route alone; the figures are this route's best responses against the Riccati profile.
    """

    name: str
    status: str  # ok | disagree | failed | skipped
    reason: str | None = None  # one line: why not ok
    max_abs_gain_diff: float | None = None  # max |P_riccati - P_route| (1/s2, 1/s)
    max_abs_offset_diff: float | None = None  # [m/s2] max |alpha_riccati - alpha_route|
    nash_gap: tuple[float, ...] = ()  # per player: J^i(Riccati) - J^i(i deviates to this route's best response)
    nash_gap_rel: tuple[float, ...] = ()  # per player: nash_gap / (1 + |J^i|)
    ms: float | None = None  # [ms] wall time of this route
    ipopt_iterations: tuple[int, ...] = ()  # ipopt: per player, IPOPT iterations of its best response
    x0_cov_scale: float | None = None  # ipopt: [m2, (m/s)2] s of the identification covariance s I


@dataclass(frozen=True)
class VerifyReport:
    """One attempt of the live best-response cross-check of a plan (``riskgame.verify/1``).

    ``status`` says what happened: ``ok`` and ``disagree`` carry the figures (``disagree`` may
    lack them when one route broke down and the other did not; ``reason`` says which),
    ``failed`` and ``skipped`` carry a ``reason`` and no figures (``None``, ``()``).
    """

    world: str
    ego: str
    step: int
    max_abs_gain_diff: float | None  # max |P_riccati - P_casadi| over players, steps, entries
    max_abs_traj_diff_m: float | None  # [m] max distance between the two equilibrium trajectories
    nash_gap: tuple[float, ...]  # per player: what it gains by deviating (>= 0 up to tolerance)
    ibr_iterations: int | None  # best-response rounds (sweeps over the players)
    ms: float  # [ms] wall time of the attempt (0 when skipped)
    status: str = "ok"  # ok | disagree | failed | skipped (see VERIFY_STATUSES)
    reason: str | None = None  # one line: why not ok (what disagrees, the error, busy / too large)
    nash_gap_rel: tuple[float, ...] = ()  # per player: nash_gap / (1 + |J^i|)
    max_abs_offset_diff: float | None = None  # [m/s2] max |alpha_riccati - alpha_casadi|
    risk_diff_rel: float | None = None  # max |J^i Riccati - J^i exact (numpy)| / (1 + |J^i|)
    x0_cov_scale: float | None = None  # [m2, (m/s)2] s of the identification covariance s I
    players: int = 0  # players N of the checked game (0: unknown)
    states: int = 0  # states n of the checked game (0: unknown)
    ipopt_iterations: tuple[int, ...] = ()  # per player: IPOPT iterations of its best response
    routes: tuple[VerifyRoute, ...] = ()  # each independent route's own verdict and figures

    def route(self, name: str) -> VerifyRoute | None:
        """The route called ``name``, if the report has it."""
        return next((r for r in self.routes if r.name == name), None)


#: what an attempt of the cross-check can end with
VERIFY_STATUSES = ("ok", "disagree", "failed", "skipped")



#: what an attempt of the cross-check can end with
VERIFY_STATUSES = ("ok", "disagree", "failed", "skipped")


# ----------------------------------------------------------------------------- message types

# A key chunk (``service/keys.py``), as JSON Schema states it; the decoders check ids with
# ``is_valid_chunk`` (which also refuses non-printable Unicode, beyond a pattern's reach).
_ID_SCHEMA = {"minLength": 1, "maxLength": MAX_ID_LEN, "pattern": r"^[^@*$?#/\s\x00-\x1f\x7f][^*$?#/\s\x00-\x1f\x7f]*$",
              "description": "a Zenoh key chunk: no * $ ? # / or whitespace, not starting with @"}
Id = Annotated[str, Meta(extra_json_schema=_ID_SCHEMA)]
Number = Annotated[float, Meta(ge=-_DBL_MAX, le=_DBL_MAX)]  # finite (JSON has no NaN; msgspec writes it as null)
NonNegative = Annotated[float, Meta(ge=0.0, le=_DBL_MAX)]
Positive = Annotated[float, Meta(gt=0.0, le=_DBL_MAX)]
Count = Annotated[int, Meta(ge=0, le=_INT64)]
Text = Annotated[str, Meta(max_length=MAX_TEXT)]
Label = Annotated[str, Meta(min_length=1, max_length=MAX_TEXT)]  # a text that is not empty


def _doc(kind, text: str):
    """``kind`` with a one-line description in the JSON Schema (units first)."""
    return Annotated[kind, Meta(description=text)]


class VehicleMsg(Struct, kw_only=True):
    """One vehicle of a ``riskgame.state/1`` (the fields of ``models.scene.VehicleState``, in order)."""

    id: _doc(Id, "SUMO vehicle id")
    role: Literal["ego", "human"]
    x: _doc(Number, "[m] centre of the vehicle's box, network x")
    y: _doc(Number, "[m] centre of the vehicle's box, network y")
    speed: _doc(Number, "[m/s]")
    heading: _doc(Number, "[rad] counter-clockwise from +x")
    accel: _doc(Number, "[m/s2]") = 0.0
    edge: _doc(Text, "SUMO edge id; empty off the network") = ""
    lane_index: _doc(Annotated[int, Meta(ge=-1, le=_INT64)], "lane index on the edge; -1 off the network") = 0
    lane_pos: _doc(Number, "[m] SUMO's front-bumper position along the lane") = 0.0
    lateral_offset: _doc(Number, "[m] from the lane's centre line") = 0.0
    length: _doc(Positive, "[m]") = 5.0
    width: _doc(Positive, "[m]") = 1.8


class StateMsg(Struct, kw_only=True):
    """``riskgame.state/1``: the world at one simulation step, bridge -> planners."""

    schema: str = STATE_SCHEMA
    world: Id
    step: Count
    time: _doc(Number, "[s] simulation time (step * dt)")
    dt: _doc(Positive, "[s] step period")
    vehicles: Annotated[list[VehicleMsg], Meta(max_length=MAX_VEHICLES)]


class PointMsg(Struct, kw_only=True):
    """One sample of a planned or predicted trajectory (``models.scene.TrajectoryPoint``)."""

    t: _doc(Number, "[s] simulation time, strictly increasing along a trajectory")
    x: _doc(Number, "[m] centre of the box")
    y: _doc(Number, "[m] centre of the box")
    speed: _doc(Number, "[m/s]")
    heading: _doc(Number, "[rad]") = 0.0
    accel: _doc(Number, "[m/s2]") = 0.0


Points = Annotated[list[PointMsg], Meta(max_length=MAX_POINTS)]


class HumanMsg(Struct, kw_only=True):
    """The planner's estimate of one human (``models.scene.HumanEstimate``)."""

    cmetric: _doc(Number | None, "CMetric aggressiveness; null when not estimated")
    theta: _doc(Number, "risk parameter on the user's scale")
    cls: _doc(Label, "class, or 'neutral (<reason>)'") = field(name="class")
    window_s: _doc(NonNegative, "[s] history window of the estimate") = 0.0


ThetaMap = Annotated[dict[str, Number | None], Meta(max_length=MAX_VEHICLES)]


class SolverMsg(Struct, kw_only=True):
    """What the game solver did (``models.scene.SolverReport``)."""

    method: Label = "ileq"
    iterations: Count = 0
    converged: bool = False
    solve_ms: _doc(NonNegative, "[ms]") = 0.0
    breakdown_clamped: Annotated[list[Label], Meta(max_length=MAX_VEHICLES)] = []
    fallback: bool = False
    reason: Text | None = None
    theta_game: _doc(ThetaMap | None | UnsetType, "player id -> theta the game played (null: NaN)") = UNSET
    theta_bound: _doc(ThetaMap | None | UnsetType, "player id -> breakdown bound theta* (null: none)") = UNSET
    bound_rebounds: _doc(Count | UnsetType, "breakdowns answered by mapping the thetas onto the bound of the "
                                            "game that broke down") = UNSET


class ShieldMsg(Struct, kw_only=True):
    """What the safety shield did to the plan (``models.scene.ShieldReport``)."""

    intervened: bool = False
    rule: Label | None = None
    against: Text | None = None
    min_margin_m: _doc(Number | None, "[m] smallest RSS margin of the plan sent") = None
    decel: _doc(NonNegative, "[m/s2] braking of the response") = 0.0
    unresolved: bool = False
    first_danger_s: _doc(Number | None, "[s] from the plan's time") = None


class PlanMsg(Struct, kw_only=True):
    """``riskgame.plan/1``: the ego's plan for one state, planner -> bridge and viewers."""

    schema: str = PLAN_SCHEMA
    world: Id
    ego: Id
    step: Count
    time: _doc(Number, "[s]")
    dt: _doc(Positive, "[s]")
    horizon: _doc(Count | UnsetType, "number of trajectory points (if given, must match)") = UNSET
    trajectory: Annotated[list[PointMsg], Meta(min_length=1, max_length=MAX_POINTS)]
    predictions: _doc(Annotated[dict[str, Points], Meta(max_length=MAX_VEHICLES)], "human id -> points") = {}
    humans: _doc(Annotated[dict[str, HumanMsg], Meta(max_length=MAX_VEHICLES)], "human id -> estimate") = {}
    theta_ego: Number = 0.0
    solver: SolverMsg = field(default_factory=SolverMsg)
    shield: ShieldMsg | None | UnsetType = UNSET


class RouteMsg(Struct, kw_only=True):
    """One route of a ``riskgame.verify/1`` (:class:`VerifyRoute`, without its name: the key)."""

    status: Literal["ok", "disagree", "failed", "skipped"]
    reason: Text | None | UnsetType = UNSET
    max_abs_gain_diff: NonNegative | UnsetType = UNSET
    max_abs_offset_diff: _doc(NonNegative | UnsetType, "[m/s2]") = UNSET
    nash_gap: Annotated[list[Number], Meta(max_length=MAX_VEHICLES)] | UnsetType = UNSET
    nash_gap_rel: Annotated[list[Number], Meta(max_length=MAX_VEHICLES)] | UnsetType = UNSET
    ms: _doc(NonNegative | UnsetType, "[ms] wall time of the route") = UNSET
    ipopt_iterations: Annotated[list[Count], Meta(max_length=MAX_VEHICLES)] | UnsetType = UNSET
    x0_cov_scale: NonNegative | UnsetType = UNSET


class VerifyMsg(Struct, kw_only=True):
    """``riskgame.verify/1``: one attempt of the live best-response cross-check (:class:`VerifyReport`)."""

    schema: str = VERIFY_SCHEMA
    world: Id
    ego: Id
    step: Count
    status: Literal["ok", "disagree", "failed", "skipped"] = "ok"
    max_abs_gain_diff: NonNegative | UnsetType = UNSET
    max_abs_traj_diff_m: _doc(NonNegative | UnsetType, "[m]") = UNSET
    nash_gap: Annotated[list[Number], Meta(max_length=MAX_VEHICLES)] | UnsetType = UNSET
    ibr_iterations: Count | UnsetType = UNSET
    ms: _doc(NonNegative | UnsetType, "[ms] wall time of the attempt") = UNSET
    reason: Text | None | UnsetType = UNSET
    nash_gap_rel: Annotated[list[Number], Meta(max_length=MAX_VEHICLES)] | UnsetType = UNSET
    max_abs_offset_diff: _doc(NonNegative | UnsetType, "[m/s2]") = UNSET
    risk_diff_rel: NonNegative | UnsetType = UNSET
    x0_cov_scale: NonNegative | UnsetType = UNSET
    players: Count | UnsetType = UNSET
    states: Count | UnsetType = UNSET
    ipopt_iterations: Annotated[list[Count], Meta(max_length=MAX_VEHICLES)] | UnsetType = UNSET
    routes: _doc(Annotated[dict[Label, RouteMsg], Meta(max_length=16)] | UnsetType,
                 "route name (saddle, ipopt) -> that route's verdict and figures") = UNSET


class StatusMsg(Struct, kw_only=True):
    """``riskgame.status/1``: a planner's or bridge's status queryable."""

    schema: str = STATUS_SCHEMA
    role: _doc(Label, "planner | bridge")
    world: Id
    id: _doc(Id, "the ego of a planner; a name for a bridge")
    uptime_s: _doc(NonNegative, "[s]")
    config: dict[str, Any]
    counters: dict[str, Any]


#: the message types by schema, for the JSON Schema files
MESSAGES = {STATE_SCHEMA: StateMsg, PLAN_SCHEMA: PlanMsg, VERIFY_SCHEMA: VerifyMsg, STATUS_SCHEMA: StatusMsg}
#: the figures an ``ok`` report must carry (the fields of the original message)
_VERIFY_REQUIRED = ("max_abs_gain_diff", "max_abs_traj_diff_m", "nash_gap", "ibr_iterations", "ms")
#: the value type of each map field, by its name (to name the key of a bad value)
_MAP_VALUES = {"predictions": Points, "humans": HumanMsg, "routes": RouteMsg, "theta_game": Number | None, "theta_bound": Number | None}
#: the allowed values of each enumerated field, by its name (for the message)
_CHOICES = {"role": ROLES, "status": VERIFY_STATUSES}
#: msgspec's decoder of each message type (:func:`_read_canonical`)
_DECODERS = {kind: msgspec.json.Decoder(kind) for kind in (StateMsg, PlanMsg, VerifyMsg)}


# ---------------------------------------------------------------------------------- encoders

_ENCODER = msgspec.json.Encoder()
_NON_ASCII = re.compile(r"[^\x00-\x7f]")
_encode_str = json.encoder.encode_basestring_ascii


def encode_state(state: WorldState, *, check: bool = True) -> bytes:
    """``riskgame.state/1`` bytes of ``state``; raises :class:`MessageError` if invalid."""
    msg = _to_msg(state, StateMsg, STATE_SCHEMA)
    if check:
        _state_rules(msg)
    return _write(msg, STATE_SCHEMA)


def encode_plan(plan: Plan, *, check: bool = True) -> bytes:
    """``riskgame.plan/1`` bytes of ``plan``; raises :class:`MessageError` if invalid.

    ``horizon`` is the number of trajectory points; ``solver.theta_game`` / ``theta_bound`` are
    written when not empty (a non-finite value as null); ``shield`` when the plan has one."""
    solver = plan.solver
    obj = {"world": plan.world, "ego": plan.ego, "step": plan.step, "time": plan.time, "dt": plan.dt,
           "horizon": len(plan.trajectory), "trajectory": plan.trajectory, "predictions": plan.predictions,
           "humans": plan.humans, "theta_ego": plan.theta_ego,
           "solver": {"method": solver.method, "iterations": solver.iterations, "converged": solver.converged,
                      "solve_ms": solver.solve_ms, "breakdown_clamped": solver.breakdown_clamped,
                      "fallback": solver.fallback, "reason": solver.reason}}  # fmt: skip
    for key in ("theta_game", "theta_bound"):
        values = getattr(solver, key)
        if values:
            obj["solver"][key] = {k: _finite_or_none(v) for k, v in values.items()}
    if solver.bound_rebounds:
        obj["solver"]["bound_rebounds"] = solver.bound_rebounds
    if plan.shield is not None:  # optional (absent: the plan was not checked by a shield)
        obj["shield"] = plan.shield
    msg = _to_msg(obj, PlanMsg, PLAN_SCHEMA)
    if check:
        _plan_rules(msg)
    return _write(msg, PLAN_SCHEMA)


def encode_verify(report: VerifyReport, *, check: bool = True) -> bytes:
    """``riskgame.verify/1`` bytes of ``report``; raises :class:`MessageError` if invalid.

    Absent figures (``None``, empty, 0 players/states) are left out of the message, so a receiver
    that predates ``status`` drops a ``failed`` or ``skipped`` report as incomplete instead of
    reading it as a success; ``status`` is always written.
    """
    obj = {"world": report.world, "ego": report.ego, "step": report.step, "status": report.status}
    optional = {
        "max_abs_gain_diff": report.max_abs_gain_diff,
        "max_abs_traj_diff_m": report.max_abs_traj_diff_m,
        "nash_gap": report.nash_gap or None,
        "ibr_iterations": report.ibr_iterations,
        "ms": report.ms,
        "reason": report.reason,
        "nash_gap_rel": report.nash_gap_rel or None,
        "max_abs_offset_diff": report.max_abs_offset_diff,
        "risk_diff_rel": report.risk_diff_rel,
        "x0_cov_scale": report.x0_cov_scale,
        "players": report.players or None,
        "states": report.states or None,
        "ipopt_iterations": report.ipopt_iterations or None,
        "routes": {r.name: _route_obj(r) for r in report.routes} or None,
    }
    obj.update({k: v for k, v in optional.items() if v is not None})
    msg = _to_msg(obj, VerifyMsg, VERIFY_SCHEMA)
    if check:
        _verify_rules(msg)
    return _write(msg, VERIFY_SCHEMA)


def _route_obj(route: VerifyRoute) -> dict:
    """The fields of one route (absent figures left out, as in the report)."""
    obj = {"status": route.status}
    for key in ("reason", "max_abs_gain_diff", "max_abs_offset_diff", "nash_gap", "nash_gap_rel", "ms",
                "ipopt_iterations", "x0_cov_scale"):
        value = getattr(route, key)
        if value is not None and value != ():
            obj[key] = value
    return obj


def encode_status(status: Mapping[str, object], *, check: bool = True) -> bytes:
    """``riskgame.status/1`` bytes of a status dict.

    ``status`` holds ``role`` (``"planner"``, ``"bridge"``), ``world``, ``id`` (the ego of a
    planner; a name for a bridge), ``uptime_s`` [s], ``config`` and ``counters`` (JSON objects);
    ``schema`` is added (if given, it must be :data:`STATUS_SCHEMA`). Every key of ``status`` is
    written (``config`` and ``counters`` are free-form: :mod:`json` writes them, naming the path
    of a NaN; msgspec would write it as null).
    """
    if not isinstance(status, Mapping):
        raise MessageError("bad_type", f"status: expected a mapping, got {type(status).__name__}")
    if status.get("schema", STATUS_SCHEMA) != STATUS_SCHEMA:
        raise MessageError("bad_schema", f"schema: {_show(status['schema'])} is not {STATUS_SCHEMA!r}")
    obj = {"schema": STATUS_SCHEMA, **{k: v for k, v in status.items() if k != "schema"}}
    return _dump(obj, decode_status if check else None)


def _to_msg(obj: object, kind: type, schema: str):
    """``obj`` (a model object, or a dict of fields and model objects) as the message type ``kind``,
    its JSON types and bounds checked; numpy scalars and other numbers are taken as Python's."""
    try:
        return msgspec.convert(obj, kind, from_attributes=True)
    except (msgspec.ValidationError, RecursionError):
        pass
    try:
        plain = _plain(obj)  # numpy scalars (not float, int or bool subclasses) as Python scalars
        return msgspec.convert(plain, kind, from_attributes=True)
    except RecursionError:
        raise MessageError("bad_type", f"{schema}: nested too deeply") from None
    except msgspec.ValidationError as exc:
        path = _safe_non_finite_path(plain)  # first, as a receiver's JSON reader would refuse it
        if path:
            raise MessageError("non_finite", f"{schema}: {path} is not finite") from None
        raise _validation_error(exc, plain) from None


def _plain(value: object) -> object:
    """``value`` with numbers as exact Python scalars and model objects as namespaces (what
    :func:`msgspec.convert` takes), everything else as it was."""
    if isinstance(value, bool | str) or value is None:
        return value
    if type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return types.SimpleNamespace(**{f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)})
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Iterable) and not isinstance(value, bytes | bytearray):
        return [_plain(v) for v in value]  # a list, tuple, generator (the old encoders took any iterable)
    return value


def _write(msg: Struct, schema: str) -> bytes:
    """Compact ASCII JSON of ``msg``."""
    try:
        data = _ENCODER.encode(msg)
    except UnicodeEncodeError:  # a lone surrogate in a text: json writes it as an escape
        data = json.dumps(msgspec.to_builtins(msg), separators=(",", ":"), allow_nan=False).encode("ascii")
    if not data.isascii():  # non-ASCII text, only inside strings: as json's \uXXXX escapes
        data = _NON_ASCII.sub(lambda m: _encode_str(m.group())[1:-1], data.decode("utf-8")).encode("ascii")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise MessageError("too_large", f"{schema}: {len(data)} bytes, limit {MAX_PAYLOAD_BYTES}")
    return data


def _finite_or_none(v: object) -> object:
    """A number as itself, a non-finite one as None (null); anything else for the type check to refuse."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return v
    return v if math.isfinite(v) else None


# ---------------------------------------------------------------------------------- decoders


def decode_state(payload: bytes, limits: StateLimits | None = None) -> WorldState:
    """The :class:`WorldState` in a ``riskgame.state/1`` payload; raises :class:`MessageError`.

    ``limits``: also refuse a well-formed state outside these plausibility bounds (reason
    ``implausible``, the detail naming the value and the bound); None: the form only."""
    msg = _read(payload, STATE_SCHEMA, StateMsg)
    _state_rules(msg)
    # msgspec builds the frozen dataclasses (the fields of VehicleMsg are VehicleState's) without
    # their __init__, the cost of which is most of a state's decoding otherwise
    state = msgspec.convert(msg, WorldState, from_attributes=True)
    if limits is not None:
        problem = state_problem(state, limits)
        if problem is not None:
            raise MessageError("implausible", problem)
    return state


def decode_plan(payload: bytes) -> Plan:
    """The :class:`Plan` in a ``riskgame.plan/1`` payload; raises :class:`MessageError`.

    ``horizon``, if present, must equal the number of trajectory points (``Plan.horizon``).
    """
    msg = _read(payload, PLAN_SCHEMA, PlanMsg)
    _plan_rules(msg)
    s, sh = msg.solver, msg.shield
    solver = SolverReport(method=s.method, iterations=s.iterations, converged=s.converged, solve_ms=s.solve_ms,
                          breakdown_clamped=tuple(s.breakdown_clamped), fallback=s.fallback, reason=s.reason,
                          theta_game=_theta_map(s.theta_game, math.nan), theta_bound=_theta_map(s.theta_bound, math.inf),
                          bound_rebounds=0 if s.bound_rebounds is UNSET else s.bound_rebounds)
    shield = None if sh is None or sh is UNSET else ShieldReport(
        intervened=sh.intervened, rule=sh.rule, against=sh.against, min_margin_m=sh.min_margin_m, decel=sh.decel,
        unresolved=sh.unresolved, first_danger_s=sh.first_danger_s)  # fmt: skip
    return Plan(
        world=msg.world, ego=msg.ego, step=msg.step, time=msg.time, dt=msg.dt,
        trajectory=_trajectory(msg.trajectory),
        predictions=msgspec.convert(msg.predictions, _PREDICTIONS, from_attributes=True),
        humans=msgspec.convert(msg.humans, _HUMANS, from_attributes=True),
        theta_ego=msg.theta_ego, solver=solver, shield=shield,
    )  # fmt: skip


def decode_verify(payload: bytes) -> VerifyReport:
    """The :class:`VerifyReport` in a ``riskgame.verify/1`` payload; raises :class:`MessageError`.

    A message without ``status`` is an ``ok`` report (the original form): its figures are
    required, as they are for every ``ok``; ``disagree`` may carry them, ``failed`` and
    ``skipped`` need a ``reason``.
    """
    msg = _read(payload, VERIFY_SCHEMA, VerifyMsg)
    _verify_rules(msg)

    def opt(value, absent=None):
        return absent if value is UNSET else value

    return VerifyReport(
        world=msg.world, ego=msg.ego, step=msg.step,
        max_abs_gain_diff=opt(msg.max_abs_gain_diff), max_abs_traj_diff_m=opt(msg.max_abs_traj_diff_m),
        nash_gap=tuple(opt(msg.nash_gap, ())), ibr_iterations=opt(msg.ibr_iterations), ms=opt(msg.ms, 0.0),
        status=msg.status, reason=opt(msg.reason), nash_gap_rel=tuple(opt(msg.nash_gap_rel, ())),
        max_abs_offset_diff=opt(msg.max_abs_offset_diff), risk_diff_rel=opt(msg.risk_diff_rel),
        x0_cov_scale=opt(msg.x0_cov_scale), players=opt(msg.players, 0), states=opt(msg.states, 0),
        ipopt_iterations=tuple(opt(msg.ipopt_iterations, ())),
        routes=tuple(VerifyRoute(
            name=name, status=r.status, reason=opt(r.reason), max_abs_gain_diff=opt(r.max_abs_gain_diff),
            max_abs_offset_diff=opt(r.max_abs_offset_diff), nash_gap=tuple(opt(r.nash_gap, ())),
            nash_gap_rel=tuple(opt(r.nash_gap_rel, ())), ms=opt(r.ms), ipopt_iterations=tuple(opt(r.ipopt_iterations, ())),
            x0_cov_scale=opt(r.x0_cov_scale)) for name, r in opt(msg.routes, {}).items()),
    )  # fmt: skip


def decode_status(payload: bytes) -> dict:
    """The fields of a ``riskgame.status/1`` payload as a dict; raises :class:`MessageError`."""
    obj = _load(payload, STATUS_SCHEMA)
    msg = _convert(obj, StatusMsg)
    _ids((("world", msg.world), ("id", msg.id)))
    return {"schema": obj["schema"], "role": msg.role, "world": msg.world, "id": msg.id,
            "uptime_s": msg.uptime_s, "config": msg.config, "counters": msg.counters}


def _read(payload: bytes, schema: str, kind: type):
    """The message of type ``kind`` in ``payload``: the envelope by :func:`_load`, the fields by msgspec;
    a payload in this codec's own form by :func:`_read_canonical` (the same message, a fifth of the time)."""
    msg = _read_canonical(payload, kind)
    if msg is not None:
        _schema({"schema": msg.schema}, schema)
        return msg
    return _convert(_load(payload, schema), kind)


def _read_canonical(payload: bytes, kind: type):
    """The message of type ``kind`` in ``payload`` if the payload is exactly what :func:`_write`
    writes for it (every riskgame sender's form), else None (then :func:`_load` decides).

    msgspec decodes the payload into ``kind`` (JSON types, bounds) and the message is written
    again: equal bytes mean the payload is compact ASCII JSON with each field once, no unknown
    field, no duplicate key, no ``NaN``/``Infinity``/overflow and every float in its shortest form,
    which :func:`_load` and :func:`_convert` accept as the same message (the shortest digits of a
    float read back to that float in any correct reader). Anything else (other spacing or order,
    unknown fields, non-ASCII escapes, every hostile payload) goes the full way, so what is
    accepted and every rejection stay the same."""
    if not isinstance(payload, bytes) or len(payload) > MAX_PAYLOAD_BYTES:
        return None
    try:
        msg = _DECODERS[kind].decode(payload)
        again = _ENCODER.encode(msg)
    except (msgspec.DecodeError, UnicodeEncodeError, OverflowError, RecursionError):  # ValidationError included
        return None
    return msg if again == payload else None


def _convert(obj: dict, kind: type):
    try:
        return msgspec.convert(obj, kind)
    except msgspec.ValidationError as exc:
        raise _validation_error(exc, obj) from None


_POINTS = tuple[TrajectoryPoint, ...]
_PREDICTIONS = dict[str, _POINTS]
_HUMANS = dict[str, HumanEstimate]


def _trajectory(points: list[PointMsg]) -> tuple[TrajectoryPoint, ...]:
    """The points as the model's (msgspec builds the frozen dataclasses without their ``__init__``;
    the fields of :class:`PointMsg` are :class:`TrajectoryPoint`'s, checked already)."""
    return msgspec.convert(points, _POINTS, from_attributes=True)


def _theta_map(values: dict | None | UnsetType, none_is: float) -> dict:
    """``solver.theta_game`` / ``theta_bound`` as the model holds them (null: ``none_is``)."""
    if values is None or values is UNSET:
        return {}
    return {k: none_is if v is None else v for k, v in values.items()}


# --------------------------------------------------------------------- rules across fields


# is_valid_chunk, remembered: the same vehicles' ids come step after step (the regex is most of the check)
_valid_id = functools.lru_cache(maxsize=1 << 16)(is_valid_chunk)


def _ids(pairs: Iterable[tuple[str, str]]) -> None:
    """Refuse the first ``(where, id)`` that is not a key chunk (``bad_id``)."""
    for where, value in pairs:
        if not _valid_id(value):
            try:
                validate_chunk(where, value)
            except InvalidKeyChunk as exc:
                raise MessageError("bad_id", str(exc)) from None


def _state_rules(msg: StateMsg) -> None:
    """Valid and unique ids."""
    ids = [v.id for v in msg.vehicles]
    if not (_valid_id(msg.world) and all(map(_valid_id, ids))):
        _ids((("world", msg.world), *((f"vehicles[{i}].id", vid) for i, vid in enumerate(ids))))
    if len(set(ids)) != len(ids):
        seen: set[str] = set()
        for i, vid in enumerate(ids):
            if vid in seen:
                raise MessageError("duplicate_id", f"vehicles[{i}].id: {_show(vid)} appears twice")
            seen.add(vid)


def _increasing(points: list[PointMsg], where: str) -> None:
    previous = -math.inf
    for i, p in enumerate(points):
        if not p.t > previous:
            raise MessageError("non_monotone", f"{where}[{i}].t: {p.t!r} does not exceed the previous {previous!r}")
        previous = p.t


def _plan_rules(msg: PlanMsg) -> None:
    """Valid ids (world, ego, the keys of ``predictions`` and ``humans``), increasing times, the horizon."""
    _ids((("world", msg.world), ("ego", msg.ego)))
    _increasing(msg.trajectory, "trajectory")
    if msg.horizon is not UNSET and msg.horizon != len(msg.trajectory):
        raise MessageError("bad_value", f"horizon: {msg.horizon} but trajectory has {len(msg.trajectory)} points")
    _ids((("predictions key", h) for h in msg.predictions))
    for human, points in msg.predictions.items():
        _increasing(points, f"predictions[{_show(human)}]")
    _ids((("humans key", h) for h in msg.humans))


def _verify_rules(msg: VerifyMsg) -> None:
    """Valid ids; an ``ok`` report carries the original figures, ``failed`` and ``skipped`` a reason."""
    _ids((("world", msg.world), ("ego", msg.ego)))
    if msg.status == "ok":
        for key in _VERIFY_REQUIRED:
            if getattr(msg, key) is UNSET:
                raise MessageError("missing_field", f"{key}: required field missing")
    if msg.status in ("failed", "skipped") and not (isinstance(msg.reason, str) and msg.reason):
        raise MessageError("missing_field", f"reason: a {msg.status} report needs one")
    for name, route in ({} if msg.routes is UNSET else msg.routes).items():
        if route.status in ("failed", "skipped") and not (isinstance(route.reason, str) and route.reason):
            raise MessageError("missing_field", f"routes[{_show(name)}].reason: a {route.status} route needs one")


# ------------------------------------------------------------------ msgspec's errors, as ours

_AT = re.compile(r"^(?P<what>.*?)(?: - at `(?P<path>\$[^`]*)`)?$", re.S)
_PATH_PART = re.compile(r"\.([^.\[]+)|\[(\d+)\]|\[(\.\.\.)\]")
_EXPECTED_GOT = re.compile(r"^Expected `(?P<want>[^`]+)`, got `(?P<got>[^`]+)`$")
_BOUND = re.compile(r"^Expected `(?P<kind>int|float)` (?P<op>>=|>|<=|<) (?P<bound>\S+)$")
_LENGTH = re.compile(r"^Expected `(?P<kind>str|array|object)` of length (?P<op>>=|<=) (?P<bound>\d+)$")
_MISSING_FIELD = re.compile(r"^Object missing required field `(?P<name>[^`]+)`$")
_ENUM = re.compile(r"^Invalid enum value (?P<value>.+)$")
_JSON_TYPES = {"float": "a number", "int": "an integer", "str": "a string", "bool": "a boolean", "array": "an array",
               "object": "an object", "null": "null"}
_JSON_KINDS = {"float": "number", "int": "number", "str": "string", "bool": "boolean"}


def _validation_error(exc: msgspec.ValidationError, root: object, prefix: str = "") -> MessageError:
    """The :class:`MessageError` of msgspec's ``exc`` about ``root`` (what was converted): the
    reason, and the path in the codec's form (``vehicles[0].x``, ``humans['h3'].cmetric``) with
    the value where it helps."""
    text = " ".join(str(exc).splitlines())
    m = _AT.match(text)
    what, raw_path = (m.group("what"), m.group("path") or "$") if m else (text, "$")
    parts: list[object] = []
    value: object = root
    for name, index, unknown in _PATH_PART.findall(raw_path[1:]):
        if unknown:  # a value of a map: msgspec does not say which; find it again
            mapping, kind = value, _MAP_VALUES.get(str(parts[-1]) if parts else "")
            if isinstance(mapping, Mapping) and kind is not None:
                where = _render(prefix, parts)
                for key, item in mapping.items():
                    try:
                        msgspec.convert(item, kind, from_attributes=True)
                    except msgspec.ValidationError as inner:
                        return _validation_error(inner, item, f"{where}[{_show(key)}]")
            parts.append("[...]")
            value = _MISSING
            continue
        part: object = int(index) if index else name
        parts.append(part)
        value = _at(value, part)
    return _message(what, _render(prefix, parts), value)


def _render(prefix: str, parts: list) -> str:
    """``prefix`` and the path ``parts`` in the codec's form: ``vehicles[0].x``."""
    out = prefix
    for p in parts:
        out = f"{out}[{p}]" if isinstance(p, int) else out + p if p == "[...]" else _join(out, p)
    return out


def _at(value: object, part: object) -> object:
    """``value[part]`` / ``value.part`` (what a path names), or :data:`_MISSING`."""
    try:
        if isinstance(part, int):
            return value[part]  # type: ignore[index]
        if isinstance(value, Mapping):
            return value.get(part, _MISSING)
        return getattr(value, "cls" if part == "class" else str(part), _MISSING)
    except (TypeError, IndexError, KeyError):
        return _MISSING


def _message(what: str, path: str, value: object) -> MessageError:
    """The error of msgspec's message ``what`` about ``value`` at ``path`` ("" for the message itself)."""
    shown = "" if value is _MISSING else f"{_show(value)} "
    where = path or "payload"
    if m := _MISSING_FIELD.match(what):
        return MessageError("missing_field", f"{_join(path, m['name'])}: required field missing")
    if m := _EXPECTED_GOT.match(what):
        want = " or ".join(_JSON_TYPES.get(w, f"`{w}`") for w in m["want"].split(" | "))
        got = m["got"] if value is _MISSING else _kind(value)
        return MessageError("bad_type", f"{where}: expected {want}, got {_JSON_KINDS.get(got, got)}")
    if m := _BOUND.match(what):
        if m["kind"] == "float" and abs(float(m["bound"])) == _DBL_MAX:
            return MessageError("non_finite", f"{where}: {shown}is not a finite number")
        return MessageError("bad_value", f"{where}: {shown}is not {m['op']} {m['bound']}")
    if m := _LENGTH.match(what):
        size = f"{len(value)} " if isinstance(value, str | list | tuple | Mapping) else ""
        unit = "characters" if m["kind"] == "str" else "entries"
        if m["op"] == "<=":
            return MessageError("too_large", f"{where}: {size}{unit}, limit {m['bound']}")
        return MessageError("bad_value", f"{where}: empty")
    if m := _ENUM.match(what):
        choices = _CHOICES.get(where.rpartition(".")[2])
        return MessageError("bad_value", f"{where}: {m['value']} is not one of {', '.join(choices)}" if choices
                            else f"{where}: {m['value']} is not allowed")
    if what == "Number out of range":
        return MessageError("non_finite", f"{where}: integer too large for a float")
    return MessageError("bad_value", f"{where}: {what}")


# --------------------------------------------------------------------------- the envelope

_MISSING = object()
_VERSION = re.compile(r"(\d+)(?:\.(\d+))?")


class _NonFinite:
    """What the parser puts in place of ``NaN``, ``Infinity`` or an overflowing literal."""

    __slots__ = ("text",)

    def __init__(self, text: str):
        self.text = text[:40]


class _DuplicateKey(Exception):
    pass


def _unique_pairs(pairs: list[tuple[str, object]]) -> dict:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return obj


def _load(payload: bytes, schema: str) -> dict:
    """Parse and check the envelope: size, UTF-8, JSON object, schema name and major version."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError("too_large", f"payload: {len(payload)} bytes, limit {MAX_PAYLOAD_BYTES}")
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageError("not_json", f"payload: not UTF-8 (byte {exc.start})") from None
    non_finite: list[_NonFinite] = []

    def constant(name: str) -> _NonFinite:  # NaN, Infinity, -Infinity: not JSON (RFC 8259)
        non_finite.append(_NonFinite(name))
        return non_finite[-1]

    def number(literal: str) -> float | _NonFinite:
        value = float(literal)
        if math.isfinite(value):
            return value
        non_finite.append(_NonFinite(literal))  # e.g. 1e400
        return non_finite[-1]

    try:
        obj = json.loads(text, parse_constant=constant, parse_float=number, object_pairs_hook=_unique_pairs)
    except _DuplicateKey as exc:
        raise MessageError("duplicate_key", f"payload: key {_show(exc.args[0])} appears twice") from None
    except json.JSONDecodeError as exc:
        raise MessageError("not_json", f"payload: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except ValueError:  # the only other ValueError: an integer beyond Python's digit limit
        raise MessageError("not_json", "payload: integer literal too long") from None
    except RecursionError:
        raise MessageError("too_large", "payload: nested too deeply") from None
    if non_finite:  # anywhere, also in fields this codec ignores
        path = _safe_non_finite_path(obj) or "payload"
        raise MessageError("non_finite", f"{path}: {non_finite[0].text} is not a finite number")
    if not isinstance(obj, dict):
        raise MessageError("bad_type", f"payload: expected a JSON object, got {_kind(obj)}")
    _schema(obj, schema)
    return obj


def _schema(obj: dict, expected: str) -> None:
    if "schema" not in obj:
        raise MessageError("missing_field", f"schema: required field missing (expected {expected!r})")
    got = obj["schema"]
    if not isinstance(got, str):
        raise MessageError("bad_type", f"schema: expected a string, got {_kind(got)}")
    name, _, version = got.rpartition("/")
    want_name, _, want_major = expected.rpartition("/")
    if name != want_name:
        raise MessageError("bad_schema", f"schema: {_show(got)} is not {expected!r}")
    match = _VERSION.fullmatch(version)
    if match is None or match.group(1) != want_major:
        raise MessageError(
            "bad_schema", f"schema: {_show(got)} has an unsupported version (this codec reads {expected!r})"
        )


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _show(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 4] + "...'"


def _kind(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    return "object"



def _dump(obj: dict, check: Callable[[bytes], object] | None) -> bytes:
    """Compact ASCII JSON of ``obj``, then (``check``) the decoder's verdict on it."""
    schema = obj["schema"]
    try:
        text = json.dumps(
            obj, allow_nan=False, ensure_ascii=True, separators=(",", ":"), default=_json_default
        )
    except ValueError as exc:  # NaN/infinity, or a circular reference
        path = _safe_non_finite_path(obj)
        if path:
            raise MessageError("non_finite", f"{schema}: {path} is not finite") from None
        raise MessageError("bad_type", f"{schema}: not JSON-serializable: {exc}") from None
    except (TypeError, RecursionError) as exc:
        raise MessageError("bad_type", f"{schema}: not JSON-serializable: {exc}") from None
    data = text.encode("ascii")
    if check is not None:
        check(data)
    return data


def _json_default(value: object) -> object:
    """Scalars json does not know (numpy's), as Python scalars; anything else is a TypeError."""
    if type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serializable")


def _safe_non_finite_path(obj: object) -> str:
    try:
        return _non_finite_path(obj)
    except RecursionError:  # nested too deeply (or circular): name no path
        return ""


def _non_finite_path(obj: object, path: str = "") -> str:
    """Path of the first NaN/infinity inside ``obj``, ``""`` if none (for the messages)."""
    if isinstance(obj, _NonFinite) or isinstance(obj, float) and not math.isfinite(obj):
        return path or "payload"
    if isinstance(obj, numbers.Real) and not isinstance(obj, numbers.Integral):
        if not math.isfinite(float(obj)):  # numpy float32 NaN and the like
            return path or "payload"
    if isinstance(obj, types.SimpleNamespace):  # a model object, as _plain gives it
        obj = vars(obj)
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list | tuple) else ()
    for key, value in items:
        found = _non_finite_path(value, f"{path}[{key}]" if not isinstance(key, str) else _join(path, key))
        if found:
            return found
    return ""




# --------------------------------------------------------------------------------- JSON Schema


def json_schemas() -> dict[str, dict]:
    """JSON Schema (draft 2020-12) of each message, by schema name, generated from the types.

    ``schema`` is required and names the message (any minor version); the rest is msgspec's
    schema of the type. Written to ``docs/contracts/schema/<name>.json`` by ``make schema``
    (``python -m riskgame.service.codec --write-schema DIR``)."""
    out = {}
    for name, kind in MESSAGES.items():
        base, _, major = name.rpartition("/")
        schema = msgspec.json.schema(kind)
        top = schema["$defs"][kind.__name__]
        top["properties"]["schema"] = {"type": "string", "pattern": f"^{re.escape(base)}/{major}(\\.[0-9]+)?$",
                                       "description": f"{name}, any minor version"}
        top["required"] = ["schema", *top.get("required", [])]
        out[name] = {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": f"{base}.json",
                     "title": name, **schema}
    return out


def write_json_schemas(folder: str) -> list[str]:
    """Write :func:`json_schemas` as ``<folder>/<name>.json`` (``riskgame.state.json``, ...); the paths."""
    from pathlib import Path

    from riskgame.models.json_file import write_json

    return [str(write_json(Path(folder) / f"{name.rpartition('/')[0]}.json", schema, indent=2))
            for name, schema in json_schemas().items()]


if __name__ == "__main__":  # python -m riskgame.service.codec --write-schema docs/contracts/schema
    import argparse

    parser = argparse.ArgumentParser(description="Write the JSON Schema of the messages, generated from their types.")
    parser.add_argument("--write-schema", metavar="DIR", required=True, help="folder of the .json files")
    for path in write_json_schemas(parser.parse_args().write_schema):
        print(path)
