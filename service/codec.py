"""JSON codec of the messages in ``docs/contracts/messages.md``.

Every payload is one UTF-8 JSON object with ``"schema": "<name>/<major>[.<minor>]"``. Encoders
write floats by ``repr`` (so ``decode(encode(x)) == x`` exactly), ASCII only, compact. Decoders
are strict and raise only :class:`MessageError`:

* the payload is at most :data:`MAX_PAYLOAD_BYTES`, valid UTF-8, one JSON object, without
  duplicate keys, ``NaN``/``Infinity`` or numbers that overflow a float;
* the schema name matches and its major version is the one this codec speaks (any minor);
* required fields are present with the right JSON type (a bool is not a number, an integer
  field takes no fraction); fields whose model type has a default are optional;
* ids are valid key chunks (:func:`riskgame.service.keys.validate_chunk`), vehicle ids unique,
  roles ``ego`` or ``human``, lists at most :data:`MAX_VEHICLES` / :data:`MAX_POINTS` long,
  trajectory times strictly increasing, counts and durations non-negative, ``dt`` positive.

Unknown fields are ignored, so a minor version may add fields. Encoders run the decoder on their
own output (``check=True``), so a sender cannot emit what a receiver would drop for its form.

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

import json
import math
import numbers
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from itertools import chain
from operator import attrgetter

from riskgame.models.scene import (
    HumanEstimate,
    Plan,
    ShieldReport,
    SolverReport,
    TrajectoryPoint,
    VehicleState,
    WorldState,
)
from riskgame.planner.plausibility import StateLimits, state_problem
from riskgame.service.keys import InvalidKeyChunk, is_valid_chunk, validate_chunk

STATE_SCHEMA = "riskgame.state/1"
PLAN_SCHEMA = "riskgame.plan/1"
VERIFY_SCHEMA = "riskgame.verify/1"
STATUS_SCHEMA = "riskgame.status/1"

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024  # [bytes] of one message
MAX_VEHICLES = 10_000  # vehicles of a state; predictions, humans, players of a plan
MAX_POINTS = 1_000  # samples of one trajectory
MAX_TEXT = 1_024  # [characters] of a free-text field (edge, method, reason, class)
_INT64 = 2**63 - 1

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
class VerifyReport:
    """One attempt of the CasADi cross-check of a plan (``riskgame.verify/1``).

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


#: what an attempt of the cross-check can end with
VERIFY_STATUSES = ("ok", "disagree", "failed", "skipped")


# ---------------------------------------------------------------------------------- encoders


def encode_state(state: WorldState, *, check: bool = True) -> bytes:
    """``riskgame.state/1`` bytes of ``state``; raises :class:`MessageError` if invalid.

    A state of plain values (``str`` ids, ``float`` numbers, ``int`` step and lane index, as
    the bridge builds them) that passes the decoder's rules takes :func:`_fast_state`: the same
    bytes, without building the JSON object tree or running the decoder on them. Anything else
    takes the general path below, whose errors are the reference.
    """
    data = _fast_state(state)
    return data if data is not None else _encode_state_general(state, check)


def _encode_state_general(state: WorldState, check: bool) -> bytes:
    obj = {
        "schema": STATE_SCHEMA,
        "world": state.world,
        "step": state.step,
        "time": state.time,
        "dt": state.dt,
        "vehicles": [
            {
                "id": v.id,
                "role": v.role,
                "x": v.x,
                "y": v.y,
                "speed": v.speed,
                "heading": v.heading,
                "accel": v.accel,
                "edge": v.edge,
                "lane_index": v.lane_index,
                "lane_pos": v.lane_pos,
                "lateral_offset": v.lateral_offset,
                "length": v.length,
                "width": v.width,
            }
            for v in state.vehicles
        ],
    }
    return _dump(obj, decode_state if check else None)


# The fast path of encode_state. It writes exactly what json.dumps writes for the object of
# encode_state - keys in the same order, compact separators, numbers by float.__repr__ and
# int.__repr__ (json's C encoder; "%r" and "%d" of an exact float or int), strings that need no
# JSON escape between quotes - and only for a state that decode_state accepts: every rule of
# decode_state that a state of exact str, float and int values can break is checked below, on
# whole columns at once (slices of one flat list of the vehicles' fields). Anything else - a
# bool, a numpy scalar, a subclass, a string that needs escaping, an invalid value - and it
# returns None: the general path, the reference for bytes and errors, takes over.
_VEHICLE_FIELDS = ("id", "role", "x", "y", "speed", "heading", "accel", "edge", "lane_index",
                   "lane_pos", "lateral_offset", "length", "width")  # fmt: skip
_NF = len(_VEHICLE_FIELDS)
_vehicle_fields = attrgetter(*_VEHICLE_FIELDS)
_PLAIN_TYPES = frozenset((str, float, int))
_STATE_HEAD = '{"schema":"%s","world":"%%s","step":%%d,"time":%%r,"dt":%%r,"vehicles":[' % STATE_SCHEMA
# one vehicle: id, role, length and width filled in once per fleet, the rest per state
_VEHICLE_JSON = ('{"id":"%s","role":"%s","x":%%r,"y":%%r,"speed":%%r,"heading":%%r,"accel":%%r,"edge":"%%s",'
                 '"lane_index":%%d,"lane_pos":%%r,"lateral_offset":%%r,"length":%r,"width":%r}')  # fmt: skip
_PER_STATE_COLUMNS = (2, 3, 4, 5, 6, 9, 10)  # the number columns of _VEHICLE_FIELDS but length, width
# the last fleet (ids, roles, lengths, widths, the "vehicles" format): the bridge sends the same
# vehicles step after step, so their fixed part is checked and written once
_fleet: tuple | None = None
_ROLE_SET = frozenset(ROLES)
_MAX_KNOWN = 100_000  # strings remembered per set below (then it starts over)
_known_ids: set[str] = set()  # valid key chunks that JSON writes as '"' + s + '"'
_known_texts: set[str] = set()  # texts up to MAX_TEXT characters that JSON writes as '"' + s + '"'
_encode_str = json.encoder.encode_basestring_ascii


def _learn(strings: list, known: set[str], accept: Callable[[str], bool]) -> bool:
    """Whether every string is in ``known``, adding those of type ``str`` that ``accept`` and JSON
    writes without escapes."""
    for value in strings:
        if value not in known:
            if type(value) is not str or not accept(value) or _encode_str(value) != f'"{value}"':
                return False
            if len(known) >= _MAX_KNOWN:
                known.clear()
            known.add(value)
    return True


def _is_text(value: str) -> bool:
    return len(value) <= MAX_TEXT


def _fleet_format(ids: list, roles: list, lengths: list, widths: list) -> str | None:
    """The format of the "vehicles" list for these fixed fields (None: not for the fast path)."""
    if not (
        _ROLE_SET.issuperset(roles)
        and (_known_ids.issuperset(ids) or _learn(ids, _known_ids, is_valid_chunk))
        and len(set(ids)) == len(ids)
        and min(lengths) > 0.0
        and min(widths) > 0.0
        and math.isfinite(sum(lengths) + sum(widths))
    ):
        return None
    return ",".join([_VEHICLE_JSON % (vid.replace("%", "%%"), *fixed) for vid, *fixed in zip(ids, roles, lengths, widths)])


def _fast_state(state: WorldState) -> bytes | None:
    """``encode_state(state)`` for a plainly typed, valid state; None for anything else."""
    global _fleet
    try:
        world, step, time, dt, vehicles = state.world, state.step, state.time, state.dt, state.vehicles
        if not (type(step) is int and 0 <= step <= _INT64 and type(time) is float and type(dt) is float and dt > 0.0):
            return None
        if not (type(world) is str and (world in _known_ids or _learn([world], _known_ids, is_valid_chunk))):
            return None
        n = len(vehicles)
        if n > MAX_VEHICLES:
            return None
        flat = list(chain.from_iterable(map(_vehicle_fields, vehicles)))
        if len(flat) != n * _NF:
            return None
        total = time + dt
        body = ""
        if n:
            # exact str, float, int only (no bool, no subclass); the strings must be known (so
            # str) in the string columns; a sum of a number column fails on a str, and it is
            # finite only if every term is finite (an int too large for a float raises)
            ids, roles, lengths, widths = flat[0::_NF], flat[1::_NF], flat[11::_NF], flat[12::_NF]
            edges, lanes = flat[7::_NF], flat[8::_NF]
            if not (
                _PLAIN_TYPES.issuperset(map(type, flat))
                and set(map(type, lanes)) == {int}
                and 0 <= min(lanes)
                and max(lanes) <= _INT64
                and (_known_texts.issuperset(edges) or _learn(edges, _known_texts, _is_text))
                and set(map(type, lengths)) == {float}  # (5 == 5.0, but json writes 5)
                and set(map(type, widths)) == {float}
            ):
                return None
            for i in _PER_STATE_COLUMNS:
                total += sum(flat[i::_NF])
            fleet = _fleet
            if fleet is None or fleet[0] != ids or fleet[1] != roles or fleet[2] != lengths or fleet[3] != widths:
                body = _fleet_format(ids, roles, lengths, widths)
                if body is None:
                    return None
                _fleet = fleet = (ids, roles, lengths, widths, body)
            body = fleet[4]
            # what is left per vehicle: x, y, speed, heading, accel, edge, lane_index, lane_pos, lateral_offset
            del flat[12::13], flat[11::12], flat[1::11], flat[0::10]
        if not math.isfinite(total):
            return None
        data = (_STATE_HEAD % (world, step, time, dt) + body % tuple(flat) + "]}").encode("ascii")
    except Exception:  # whatever it is, the general path meets it again and reports it
        return None
    return data if len(data) <= MAX_PAYLOAD_BYTES else None


def encode_plan(plan: Plan, *, check: bool = True) -> bytes:
    """``riskgame.plan/1`` bytes of ``plan``; raises :class:`MessageError` if invalid."""
    solver = plan.solver
    obj = {
        "schema": PLAN_SCHEMA,
        "world": plan.world,
        "ego": plan.ego,
        "step": plan.step,
        "time": plan.time,
        "dt": plan.dt,
        "horizon": len(plan.trajectory),
        "trajectory": _enc_points(plan.trajectory),
        "predictions": {h: _enc_points(points) for h, points in plan.predictions.items()},
        "humans": {
            h: {"cmetric": e.cmetric, "theta": e.theta, "class": e.cls, "window_s": e.window_s}
            for h, e in plan.humans.items()
        },
        "theta_ego": plan.theta_ego,
        "solver": {
            "method": solver.method,
            "iterations": solver.iterations,
            "converged": solver.converged,
            "solve_ms": solver.solve_ms,
            "breakdown_clamped": list(solver.breakdown_clamped),
            "fallback": solver.fallback,
            "reason": solver.reason,
            **({"theta_game": {k: _finite_or_none(v) for k, v in solver.theta_game.items()}} if solver.theta_game else {}),
            **({"theta_bound": {k: _finite_or_none(v) for k, v in solver.theta_bound.items()}}
               if solver.theta_bound else {}),
        },
    }
    if plan.shield is not None:  # optional (absent: the plan was not checked by a shield)
        sh = plan.shield
        obj["shield"] = {
            "intervened": sh.intervened,
            "rule": sh.rule,
            "against": sh.against,
            "min_margin_m": sh.min_margin_m,
            "decel": sh.decel,
            "unresolved": sh.unresolved,
            "first_danger_s": sh.first_danger_s,
        }
    return _dump(obj, decode_plan if check else None)


def _enc_points(points) -> list:
    return [
        {"t": p.t, "x": p.x, "y": p.y, "speed": p.speed, "heading": p.heading, "accel": p.accel}
        for p in points
    ]


def encode_verify(report: VerifyReport, *, check: bool = True) -> bytes:
    """``riskgame.verify/1`` bytes of ``report``; raises :class:`MessageError` if invalid.

    Absent figures (``None``) are left out of the message, so a receiver that predates ``status``
    drops a ``failed`` or ``skipped`` report as incomplete instead of reading it as a success.
    """
    obj = {"schema": VERIFY_SCHEMA, "world": report.world, "ego": report.ego, "step": report.step,
           "status": report.status}
    optional = {
        "max_abs_gain_diff": report.max_abs_gain_diff,
        "max_abs_traj_diff_m": report.max_abs_traj_diff_m,
        "nash_gap": list(report.nash_gap) if report.nash_gap else None,
        "ibr_iterations": report.ibr_iterations,
        "ms": report.ms,
        "reason": report.reason,
        "nash_gap_rel": list(report.nash_gap_rel) if report.nash_gap_rel else None,
        "max_abs_offset_diff": report.max_abs_offset_diff,
        "risk_diff_rel": report.risk_diff_rel,
        "x0_cov_scale": report.x0_cov_scale,
        "players": report.players or None,
        "states": report.states or None,
        "ipopt_iterations": list(report.ipopt_iterations) if report.ipopt_iterations else None,
    }
    obj.update({k: v for k, v in optional.items() if v is not None})
    return _dump(obj, decode_verify if check else None)


def encode_status(status: Mapping[str, object], *, check: bool = True) -> bytes:
    """``riskgame.status/1`` bytes of a status dict.

    ``status`` holds ``role`` (``"planner"``, ``"bridge"``), ``world``, ``id`` (the ego of a
    planner; a name for a bridge), ``uptime_s`` [s], ``config`` and ``counters`` (JSON objects);
    ``schema`` is added (if given, it must be :data:`STATUS_SCHEMA`).
    """
    if not isinstance(status, Mapping):
        raise MessageError("bad_type", f"status: expected a mapping, got {type(status).__name__}")
    if status.get("schema", STATUS_SCHEMA) != STATUS_SCHEMA:
        raise MessageError("bad_schema", f"schema: {_show(status['schema'])} is not {STATUS_SCHEMA!r}")
    obj = {"schema": STATUS_SCHEMA, **{k: v for k, v in status.items() if k != "schema"}}
    return _dump(obj, decode_status if check else None)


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
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list | tuple) else ()
    for key, value in items:
        found = _non_finite_path(value, f"{path}[{key}]" if not isinstance(key, str) else _join(path, key))
        if found:
            return found
    return ""


# ---------------------------------------------------------------------------------- decoders


def decode_state(payload: bytes, limits: StateLimits | None = None) -> WorldState:
    """The :class:`WorldState` in a ``riskgame.state/1`` payload; raises :class:`MessageError`.

    ``limits``: also refuse a well-formed state outside these plausibility bounds (reason
    ``implausible``, the detail naming the value and the bound); None: the form only."""
    obj = _load(payload, STATE_SCHEMA)
    world = _id(obj, "world", "")
    step = _int(obj, "step", "")
    time = _float(obj, "time", "")
    dt = _float(obj, "dt", "", positive=True)
    vehicles_raw = _list(obj, "vehicles", "", MAX_VEHICLES)
    vehicles = tuple(_vehicle(v, f"vehicles[{i}]") for i, v in enumerate(vehicles_raw))
    seen: set[str] = set()
    for i, v in enumerate(vehicles):
        if v.id in seen:
            raise MessageError("duplicate_id", f"vehicles[{i}].id: {_show(v.id)} appears twice")
        seen.add(v.id)
    state = WorldState(world=world, step=step, time=time, dt=dt, vehicles=vehicles)
    if limits is not None:
        problem = state_problem(state, limits)
        if problem is not None:
            raise MessageError("implausible", problem)
    return state


def decode_plan(payload: bytes) -> Plan:
    """The :class:`Plan` in a ``riskgame.plan/1`` payload; raises :class:`MessageError`.

    ``horizon``, if present, must equal the number of trajectory points (``Plan.horizon``).
    """
    obj = _load(payload, PLAN_SCHEMA)
    world = _id(obj, "world", "")
    ego = _id(obj, "ego", "")
    step = _int(obj, "step", "")
    time = _float(obj, "time", "")
    dt = _float(obj, "dt", "", positive=True)
    trajectory = _points(_get(obj, "trajectory", ""), "trajectory")
    if not trajectory:
        raise MessageError("bad_value", "trajectory: empty (a plan has at least one point)")
    if "horizon" in obj:
        horizon = _int(obj, "horizon", "")
        if horizon != len(trajectory):
            raise MessageError(
                "bad_value", f"horizon: {horizon} but trajectory has {len(trajectory)} points"
            )
    predictions = {
        human: _points(raw, f"predictions[{_show(human)}]")
        for human, raw in _id_map(obj, "predictions", "").items()
    }
    humans = {
        human: _human(raw, f"humans[{_show(human)}]")
        for human, raw in _id_map(obj, "humans", "").items()
    }
    return Plan(
        world=world,
        ego=ego,
        step=step,
        time=time,
        dt=dt,
        trajectory=trajectory,
        predictions=predictions,
        humans=humans,
        theta_ego=_float(obj, "theta_ego", "", default=0.0),
        solver=_solver(obj["solver"], "solver") if "solver" in obj else SolverReport(),
        shield=_shield(obj["shield"], "shield") if obj.get("shield") is not None else None,
    )


def decode_verify(payload: bytes) -> VerifyReport:
    """The :class:`VerifyReport` in a ``riskgame.verify/1`` payload; raises :class:`MessageError`.

    A message without ``status`` is an ``ok`` report (the original form): its figures are
    required, as they are for every ``ok``; ``disagree`` may carry them, ``failed`` and
    ``skipped`` need a ``reason``.
    """
    obj = _load(payload, VERIFY_SCHEMA)
    status = _text(obj, "status", "", default="ok")
    if status not in VERIFY_STATUSES:
        raise MessageError("bad_value", f"status: {_show(status)} is not one of {', '.join(VERIFY_STATUSES)}")
    need = status == "ok"
    absent = None if not need else _MISSING

    def opt_float(key):
        return _float(obj, key, "", default=absent if key in _VERIFY_FIGURES else None, minimum=0.0)

    gaps = _list(obj, "nash_gap", "", MAX_VEHICLES, required=need)
    rel = _list(obj, "nash_gap_rel", "", MAX_VEHICLES, required=False)
    its = _list(obj, "ipopt_iterations", "", MAX_VEHICLES, required=False)
    reason = obj.get("reason")
    reason = None if reason is None else _as_text(reason, "reason")
    if status in ("failed", "skipped") and not reason:
        raise MessageError("missing_field", f"reason: a {status} report needs one")
    return VerifyReport(
        world=_id(obj, "world", ""),
        ego=_id(obj, "ego", ""),
        step=_int(obj, "step", ""),
        max_abs_gain_diff=opt_float("max_abs_gain_diff"),
        max_abs_traj_diff_m=opt_float("max_abs_traj_diff_m"),
        nash_gap=tuple(_as_float(g, f"nash_gap[{i}]") for i, g in enumerate(gaps)),
        ibr_iterations=_int(obj, "ibr_iterations", "", default=absent),
        ms=_float(obj, "ms", "", default=absent if need else 0.0, minimum=0.0),
        status=status,
        reason=reason,
        nash_gap_rel=tuple(_as_float(g, f"nash_gap_rel[{i}]") for i, g in enumerate(rel)),
        max_abs_offset_diff=opt_float("max_abs_offset_diff"),
        risk_diff_rel=opt_float("risk_diff_rel"),
        x0_cov_scale=opt_float("x0_cov_scale"),
        players=_int(obj, "players", "", default=0),
        states=_int(obj, "states", "", default=0),
        ipopt_iterations=tuple(_int({f"ipopt_iterations[{i}]": k}, f"ipopt_iterations[{i}]", "")
                               for i, k in enumerate(its)),
    )


#: the figures an ``ok`` report must carry (the fields of the original message)
_VERIFY_FIGURES = ("max_abs_gain_diff", "max_abs_traj_diff_m")


def decode_status(payload: bytes) -> dict:
    """The fields of a ``riskgame.status/1`` payload as a dict; raises :class:`MessageError`."""
    obj = _load(payload, STATUS_SCHEMA)
    return {
        "schema": obj["schema"],
        "role": _text(obj, "role", "", nonempty=True),
        "world": _id(obj, "world", ""),
        "id": _id(obj, "id", ""),
        "uptime_s": _float(obj, "uptime_s", "", minimum=0.0),
        "config": _object(obj, "config", ""),
        "counters": _object(obj, "counters", ""),
    }


# ------------------------------------------------------------------------- parsing helpers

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


def _get(obj: dict, key: str, path: str) -> object:
    if key not in obj:
        raise MessageError("missing_field", f"{_join(path, key)}: required field missing")
    return obj[key]


def _as_float(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MessageError("bad_type", f"{where}: expected a number, got {_kind(value)}")
    try:
        result = float(value)
    except OverflowError:
        raise MessageError("non_finite", f"{where}: integer too large for a float") from None
    if not math.isfinite(result):  # unreachable: the parser marks these; kept as the invariant
        raise MessageError("non_finite", f"{where}: not finite")
    return result


def _float(obj: dict, key: str, path: str, *, default: object = _MISSING,
           minimum: float | None = None, positive: bool = False) -> float:
    value = obj.get(key, _MISSING)
    if type(value) is not float:  # the parser's floats are finite; the rest takes the slow path
        if value is _MISSING and default is not _MISSING:
            return default  # type: ignore[return-value]
        value = _as_float(_get(obj, key, path), _join(path, key))
    if positive and not value > 0.0:
        raise MessageError("bad_value", f"{_join(path, key)}: {value!r} is not positive")
    if minimum is not None and value < minimum:
        raise MessageError("bad_value", f"{_join(path, key)}: {value!r} is below {minimum!r}")
    return value


def _int(obj: dict, key: str, path: str, *, default: object = _MISSING, minimum: int = 0) -> int:
    value = obj.get(key, _MISSING)
    if type(value) is int and minimum <= value <= _INT64:
        return value
    if value is _MISSING and default is not _MISSING:
        return default  # type: ignore[return-value]
    where = _join(path, key)
    value = _get(obj, key, path)
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError("bad_type", f"{where}: expected an integer, got {_kind(value)}")
    raise MessageError("bad_value", f"{where}: {_show(value)} is outside [{minimum}, 2**63-1]")


def _bool(obj: dict, key: str, path: str, *, default: bool) -> bool:
    if key not in obj:
        return default
    value = obj[key]
    if not isinstance(value, bool):
        raise MessageError("bad_type", f"{_join(path, key)}: expected a boolean, got {_kind(value)}")
    return value


def _as_text(value: object, where: str, *, nonempty: bool = False) -> str:
    if not isinstance(value, str):
        raise MessageError("bad_type", f"{where}: expected a string, got {_kind(value)}")
    if len(value) > MAX_TEXT:
        raise MessageError("too_large", f"{where}: {len(value)} characters, limit {MAX_TEXT}")
    if nonempty and not value:
        raise MessageError("bad_value", f"{where}: empty")
    return value


def _text(obj: dict, key: str, path: str, *, default: object = _MISSING, nonempty: bool = False) -> str:
    value = obj.get(key, _MISSING)
    if type(value) is str and len(value) <= MAX_TEXT and (value or not nonempty):
        return value
    if value is _MISSING and default is not _MISSING:
        return default  # type: ignore[return-value]
    return _as_text(_get(obj, key, path), _join(path, key), nonempty=nonempty)


def _as_id(value: object, where: str) -> str:
    if type(value) is str and is_valid_chunk(value):
        return value
    if not isinstance(value, str):
        raise MessageError("bad_type", f"{where}: expected a string, got {_kind(value)}")
    try:
        return validate_chunk(where, value)
    except InvalidKeyChunk as exc:
        raise MessageError("bad_id", str(exc)) from None


def _id(obj: dict, key: str, path: str) -> str:
    return _as_id(_get(obj, key, path), _join(path, key))


def _list(obj: dict, key: str, path: str, limit: int, *, required: bool = True) -> list:
    if key not in obj and not required:
        return []
    where = _join(path, key)
    return _as_list(_get(obj, key, path), where, limit)


def _as_list(value: object, where: str, limit: int) -> list:
    if not isinstance(value, list):
        raise MessageError("bad_type", f"{where}: expected an array, got {_kind(value)}")
    if len(value) > limit:
        raise MessageError("too_large", f"{where}: {len(value)} entries, limit {limit}")
    return value


def _object(obj: dict, key: str, path: str) -> dict:
    value = _get(obj, key, path)
    if not isinstance(value, dict):
        raise MessageError("bad_type", f"{_join(path, key)}: expected an object, got {_kind(value)}")
    return value


def _id_map(obj: dict, key: str, path: str) -> dict:
    """An optional object keyed by vehicle ids (``predictions``, ``humans``)."""
    if key not in obj:
        return {}
    where = _join(path, key)
    value = _object(obj, key, path)
    if len(value) > MAX_VEHICLES:
        raise MessageError("too_large", f"{where}: {len(value)} entries, limit {MAX_VEHICLES}")
    for vid in value:
        _as_id(vid, f"{where} key")
    return value


def _vehicle(raw: object, where: str) -> VehicleState:
    if not isinstance(raw, dict):
        raise MessageError("bad_type", f"{where}: expected an object, got {_kind(raw)}")
    role = _text(raw, "role", where)
    if role not in ROLES:
        raise MessageError("bad_value", f"{where}.role: {_show(role)} is not one of {', '.join(ROLES)}")
    return VehicleState(
        id=_id(raw, "id", where),
        role=role,
        x=_float(raw, "x", where),
        y=_float(raw, "y", where),
        speed=_float(raw, "speed", where),
        heading=_float(raw, "heading", where),
        accel=_float(raw, "accel", where, default=0.0),
        edge=_text(raw, "edge", where, default=""),
        lane_index=_int(raw, "lane_index", where, default=0, minimum=-1),  # -1: off the road (the bridge's convention)
        lane_pos=_float(raw, "lane_pos", where, default=0.0),
        lateral_offset=_float(raw, "lateral_offset", where, default=0.0),
        length=_float(raw, "length", where, default=5.0, positive=True),
        width=_float(raw, "width", where, default=1.8, positive=True),
    )


def _points(raw: object, where: str) -> tuple[TrajectoryPoint, ...]:
    points = []
    previous = -math.inf
    for i, p in enumerate(_as_list(raw, where, MAX_POINTS)):
        at = f"{where}[{i}]"
        if not isinstance(p, dict):
            raise MessageError("bad_type", f"{at}: expected an object, got {_kind(p)}")
        point = TrajectoryPoint(
            t=_float(p, "t", at),
            x=_float(p, "x", at),
            y=_float(p, "y", at),
            speed=_float(p, "speed", at),
            heading=_float(p, "heading", at, default=0.0),
            accel=_float(p, "accel", at, default=0.0),
        )
        if not point.t > previous:
            raise MessageError("non_monotone", f"{at}.t: {point.t!r} does not exceed the previous {previous!r}")
        previous = point.t
        points.append(point)
    return tuple(points)


def _human(raw: object, where: str) -> HumanEstimate:
    if not isinstance(raw, dict):
        raise MessageError("bad_type", f"{where}: expected an object, got {_kind(raw)}")
    cmetric = _get(raw, "cmetric", where)
    return HumanEstimate(
        cmetric=None if cmetric is None else _as_float(cmetric, f"{where}.cmetric"),
        theta=_float(raw, "theta", where),
        cls=_text(raw, "class", where, nonempty=True),
        window_s=_float(raw, "window_s", where, default=0.0, minimum=0.0),
    )


def _solver(raw: object, where: str) -> SolverReport:
    if not isinstance(raw, dict):
        raise MessageError("bad_type", f"{where}: expected an object, got {_kind(raw)}")
    clamped = _list(raw, "breakdown_clamped", where, MAX_VEHICLES, required=False)
    reason = raw.get("reason")
    return SolverReport(
        method=_text(raw, "method", where, default="ileq", nonempty=True),
        iterations=_int(raw, "iterations", where, default=0),
        converged=_bool(raw, "converged", where, default=False),
        solve_ms=_float(raw, "solve_ms", where, default=0.0, minimum=0.0),
        breakdown_clamped=tuple(
            _as_text(p, f"{where}.breakdown_clamped[{i}]", nonempty=True) for i, p in enumerate(clamped)
        ),
        fallback=_bool(raw, "fallback", where, default=False),
        reason=None if reason is None else _as_text(reason, f"{where}.reason"),
        theta_game=_id_numbers(raw, "theta_game", where, none_is=math.nan),
        theta_bound=_id_numbers(raw, "theta_bound", where, none_is=math.inf),
    )


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _id_numbers(raw: dict, key: str, where: str, none_is: float) -> dict:
    """An optional object of vehicle id -> number (null: ``none_is``, e.g. an infinite bound)."""
    obj = raw.get(key)
    if obj is None:
        return {}
    path = _join(where, key)
    if not isinstance(obj, dict):
        raise MessageError("bad_type", f"{path}: expected an object, got {_kind(obj)}")
    if len(obj) > MAX_VEHICLES:
        raise MessageError("bad_value", f"{path}: more than {MAX_VEHICLES} entries")
    out = {}
    for vid, v in obj.items():
        if v is None:
            out[vid] = none_is
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out[vid] = float(v)
        else:
            raise MessageError("bad_value", f"{path}.{vid}: expected a finite number or null, got {v!r}")
    return out


def _optional(raw: dict, key: str, where: str, convert: Callable[[object, str], object]) -> object:
    value = raw.get(key)
    return None if value is None else convert(value, _join(where, key))


def _shield(raw: object, where: str) -> ShieldReport:
    if not isinstance(raw, dict):
        raise MessageError("bad_type", f"{where}: expected an object, got {_kind(raw)}")
    return ShieldReport(
        intervened=_bool(raw, "intervened", where, default=False),
        rule=_optional(raw, "rule", where, lambda v, w: _as_text(v, w, nonempty=True)),
        against=_optional(raw, "against", where, _as_text),
        min_margin_m=_optional(raw, "min_margin_m", where, _as_float),
        decel=_float(raw, "decel", where, default=0.0, minimum=0.0),
        unresolved=_bool(raw, "unresolved", where, default=False),
        first_danger_s=_optional(raw, "first_danger_s", where, _as_float),
    )
