"""Zenoh key expressions of ``docs/contracts/messages.md``.

Every id placed in a key (a world, an ego, a vehicle) is one key chunk: :func:`validate_chunk`
refuses what would change the key's meaning (``/`` splits chunks; ``*``, ``$``, ``?``, ``#`` are
Zenoh syntax; a leading ``@`` makes a verbatim chunk that wildcards never match) and what cannot
be written on a command line or a log line (whitespace, control characters).
"""

from __future__ import annotations

import re

PREFIX = "riskgame"
DEFAULT_WORLD = "default"
MAX_ID_LEN = 256  # [characters] per id

_FORBIDDEN = frozenset("*$?#/")


class InvalidKeyChunk(ValueError):
    """An id that cannot be one chunk of a Zenoh key; the message is one line naming it."""


_FORBIDDEN_RE = re.compile(r"[*$?#/ ]")


def is_valid_chunk(value: str) -> bool:
    """Whether :func:`validate_chunk` accepts ``value`` (fast, no message)."""
    # isprintable() is False for control characters and every whitespace but " "
    return (
        0 < len(value) <= MAX_ID_LEN
        and value.isprintable()
        and _FORBIDDEN_RE.search(value) is None
        and not value.startswith("@")
    )


def validate_chunk(name: str, value: object) -> str:
    """Return ``value`` if it can be one key chunk, else raise :class:`InvalidKeyChunk`.

    ``name`` says what the id is (``"world"``, ``"ego"``, ``"vehicles[3].id"``) for the message,
    e.g. ``invalid ego 'a/b': contains '/' (forbidden: * $ ? # /)``.
    """
    if isinstance(value, str) and is_valid_chunk(value):
        return value
    if not isinstance(value, str):
        raise InvalidKeyChunk(f"invalid {name}: expected a string, got {type(value).__name__}")
    shown = _show(value)
    if not value:
        raise InvalidKeyChunk(f"invalid {name}: empty")
    if len(value) > MAX_ID_LEN:
        raise InvalidKeyChunk(f"invalid {name} {shown}: longer than {MAX_ID_LEN} characters")
    for char in value:
        if char in _FORBIDDEN:
            raise InvalidKeyChunk(f"invalid {name} {shown}: contains {char!r} (forbidden: * $ ? # /)")
        if char.isspace() or not char.isprintable():
            raise InvalidKeyChunk(f"invalid {name} {shown}: contains whitespace or a control character")
    if value.startswith("@"):
        raise InvalidKeyChunk(f"invalid {name} {shown}: starts with '@' (a Zenoh verbatim chunk)")
    return value


def _show(value: str, limit: int = 60) -> str:
    """``repr`` of an id, shortened: always one line."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 4] + "...'"


def state_key(world: str) -> str:
    """``riskgame/<world>/state``: bridge -> planners."""
    return f"{PREFIX}/{validate_chunk('world', world)}/state"


def plan_key(world: str, ego: str) -> str:
    """``riskgame/<world>/plan/<ego>``: planner -> bridge, viewers."""
    return f"{PREFIX}/{validate_chunk('world', world)}/plan/{validate_chunk('ego', ego)}"


def plan_wildcard(world: str) -> str:
    """``riskgame/<world>/plan/*``: every ego's plan in one world."""
    return f"{PREFIX}/{validate_chunk('world', world)}/plan/*"


def verify_key(world: str, ego: str) -> str:
    """``riskgame/<world>/verify/<ego>``: planner -> anyone (CasADi cross-check)."""
    return f"{PREFIX}/{validate_chunk('world', world)}/verify/{validate_chunk('ego', ego)}"


def planner_status_key(world: str, ego: str) -> str:
    """``riskgame/<world>/planner/<ego>/status``: the planner's status queryable."""
    return f"{PREFIX}/{validate_chunk('world', world)}/planner/{validate_chunk('ego', ego)}/status"


def planner_status_wildcard(world: str) -> str:
    """``riskgame/<world>/planner/*/status``: every planner's status queryable in one world."""
    return f"{PREFIX}/{validate_chunk('world', world)}/planner/*/status"


def bridge_status_key(world: str) -> str:
    """``riskgame/<world>/bridge/status``: the bridge's status queryable."""
    return f"{PREFIX}/{validate_chunk('world', world)}/bridge/status"


def planner_alive_key(world: str, ego: str) -> str:
    """``riskgame/<world>/planner/<ego>/alive``: the planner's liveliness token."""
    return f"{PREFIX}/{validate_chunk('world', world)}/planner/{validate_chunk('ego', ego)}/alive"


def planner_alive_wildcard(world: str) -> str:
    """``riskgame/<world>/planner/*/alive``: every planner's liveliness token in one world."""
    return f"{PREFIX}/{validate_chunk('world', world)}/planner/*/alive"


def bridge_alive_key(world: str) -> str:
    """``riskgame/<world>/bridge/alive``: the bridge's liveliness token."""
    return f"{PREFIX}/{validate_chunk('world', world)}/bridge/alive"


def ego_of_key(key: object) -> str:
    """The ``<ego>`` chunk of a plan, verify or planner key (e.g. a sample's ``key_expr``).

    Raises :class:`InvalidKeyChunk` if ``key`` is not one of those keys.
    """
    parts = str(key).split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] in ("plan", "verify"):
        return validate_chunk("ego", parts[3])
    if len(parts) == 5 and parts[0] == PREFIX and parts[2] == "planner":
        return validate_chunk("ego", parts[3])
    raise InvalidKeyChunk(f"key {_show(str(key))} names no ego")
