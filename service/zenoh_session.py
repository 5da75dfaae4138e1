"""Zenoh plumbing shared by the bridge and the planner service (eclipse-zenoh 1.x).

* :func:`make_config`: peer mode on loopback by default, multicast scouting off, explicit
  endpoints, an optional json5 file whose endpoints the command line overrides and whose
  strings may name environment variables (``"${RISKGAME_TLS_DIR}/ca.pem"``).
* :func:`put_json`, :func:`declare_json_publisher`: payloads go out as ``application/json``.
* :func:`declare_decoding_subscriber`: decode each sample, count and drop the malformed ones.
* :func:`wait_for_liveliness`, :class:`LivelinessWatch`, :func:`wait_for_subscribers`:
  readiness signals with timeouts, so nothing synchronizes by sleeping.
* :func:`status_queryable`, :func:`query_status`: the ``riskgame.status/1`` queryable.

Callbacks given to zenoh run on zenoh's threads; an exception escaping one is printed with a
traceback and otherwise lost, so every callback here handles its own errors. Undeclaring an
entity waits until its running callbacks return: never undeclare while holding a lock that a
callback takes.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import threading
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import zenoh

from riskgame.service.codec import MessageError, decode_status, encode_status
from riskgame.service.counters import RejectCounter
from riskgame.service.keys import InvalidKeyChunk

_LOG = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
# listen endpoints when neither the caller nor a config file gives any: loopback only
DEFAULT_LISTEN = {"peer": ("tcp/127.0.0.1:0",), "router": ("tcp/127.0.0.1:7447",), "client": ()}
JSON = zenoh.Encoding.APPLICATION_JSON

_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_PATH_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")
_HOST = re.compile(r"\[[0-9A-Fa-f:.%\w]+\]|[^\s\[\]:/]+")


class ZenohConfigError(ValueError):
    """A bad mode, endpoint or config file; the message is one line."""


class StatusError(RuntimeError):
    """A status queryable answered with an error reply."""


# ------------------------------------------------------------------------------- configuration


def validate_endpoint(endpoint: object, *, listen: bool = False) -> str:
    """Return ``endpoint`` if it reads ``<protocol>/<address>[?<metadata>][#<config>]``.

    For tcp, udp, tls, quic and ws the address is ``<host>:<port>`` (IPv6 in brackets); port 0
    (any free port) only for ``listen``. Raises :class:`ZenohConfigError`.
    """
    example = "e.g. tcp/127.0.0.1:7447"
    if not isinstance(endpoint, str):
        raise ZenohConfigError(f"endpoint must be a string, got {type(endpoint).__name__}")
    shown = repr(endpoint) if len(endpoint) <= 80 else repr(endpoint[:76]) + "..."
    base = endpoint.split("#", 1)[0].split("?", 1)[0]
    protocol, sep, address = base.partition("/")
    if not sep or not protocol or not address or any(c.isspace() for c in endpoint):
        raise ZenohConfigError(f"invalid endpoint {shown}: expected <protocol>/<address>, {example}")
    if protocol in _PATH_PROTOCOLS:
        return endpoint
    if protocol not in _HOST_PORT_PROTOCOLS:
        known = ", ".join(_HOST_PORT_PROTOCOLS + _PATH_PROTOCOLS)
        raise ZenohConfigError(f"invalid endpoint {shown}: unknown protocol {protocol!r} (one of {known})")
    host, colon, port = address.rpartition(":")
    if not colon or not _HOST.fullmatch(host) or not port.isdigit():
        raise ZenohConfigError(f"invalid endpoint {shown}: expected {protocol}/<host>:<port>, {example}")
    low = 0 if listen else 1
    if not low <= int(port) <= 65535:
        raise ZenohConfigError(f"invalid endpoint {shown}: port {port} outside {low}..65535")
    return endpoint


def make_config(
    mode: str | None = "peer",
    connect: Iterable[str] | None = (),
    listen: Iterable[str] | None = (),
    config_file: str | Path | None = None,
    *,
    multicast_scouting: bool = False,
    variables: Mapping[str, str] | None = None,
) -> zenoh.Config:
    """A :class:`zenoh.Config` for one riskgame process.

    Parameters
    ----------
    mode : ``"peer"`` (default), ``"client"`` or ``"router"``; ``None`` keeps the file's mode.
    connect : endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]``; replace the file's.
    listen : endpoints to listen on; replace the file's. Without either, a peer listens on
        ``tcp/127.0.0.1:0`` and a router on ``tcp/127.0.0.1:7447`` (loopback, not zenoh's
        all-interfaces default).
    config_file : a zenoh json5 config file (deployments: ``deploy/``), loaded first. Inside its
        strings, ``${NAME}`` and ``${NAME:-default}`` are replaced by ``variables[NAME]``
        (see :func:`expand_variables`).
    multicast_scouting : UDP multicast discovery; off, so peers meet only through endpoints
        (and gossip over the links those make).
    variables : the values for ``${NAME}`` in ``config_file``; default the environment.

    Raises :class:`ZenohConfigError` with one line for a bad mode, endpoint or file.
    """
    connect = _endpoints(connect, listen=False)
    listen = _endpoints(listen, listen=True)
    if mode is not None and mode not in MODES:
        raise ZenohConfigError(f"invalid zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    if config_file is None:
        conf = zenoh.Config()
    else:
        path = Path(config_file)
        if not path.is_file():
            raise ZenohConfigError(f"zenoh config file {str(path)!r} not found")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ZenohConfigError(f"zenoh config file {str(path)!r}: {exc}") from None
        try:
            if path.suffix in (".yaml", ".yml") or _VARIABLE.search(text) is None:
                conf = zenoh.Config.from_file(str(path))
            else:
                expanded = expand_variables(text, os.environ if variables is None else variables)
                conf = zenoh.Config.from_json5(expanded)
        except ValueError as exc:
            raise ZenohConfigError(f"zenoh config file {str(path)!r}: {exc}") from None
        except zenoh.ZError as exc:
            raise ZenohConfigError(f"zenoh config file {str(path)!r}: {_zenoh_message(exc)}") from None
    if mode is not None:
        _insert(conf, "mode", mode)
    _insert(conf, "scouting/multicast/enabled", multicast_scouting)
    if connect:
        _insert(conf, "connect/endpoints", list(connect))
    if listen:
        _insert(conf, "listen/endpoints", list(listen))
    elif config_file is None:
        _insert(conf, "listen/endpoints", list(DEFAULT_LISTEN[mode or "peer"]))
    return conf


_VARIABLE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def expand_variables(text: str, variables: Mapping[str, str]) -> str:
    """``text`` (a json5 config) with each ``${NAME}`` inside a string replaced by ``variables[NAME]``.

    ``${NAME:-default}`` gives ``default`` when ``NAME`` is unset or empty. Only string literals
    are expanded (comments are left as they are), and values are escaped for the string, so a
    value cannot change the file's structure. Raises ``ValueError`` naming every unset variable
    that has no default.
    """
    missing: list[str] = []

    def substitute(match: re.Match, quote: str) -> str:
        name, default = match.group(1), match.group(2)
        value = variables.get(name)
        if not value:
            if value is None and default is None:
                missing.append(name)
                return ""
            value = default or ""
        escaped = json.dumps(str(value))[1:-1]
        return escaped.replace("'", "\\'") if quote == "'" else escaped

    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c in "\"'":  # a string literal: expand inside it
            j = i + 1
            while j < n and text[j] != c:
                j += 2 if text[j] == "\\" else 1
            out.append(c + _VARIABLE.sub(lambda m: substitute(m, c), text[i + 1:j]) + text[j:j + 1])
            i = j + 1
        elif text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(text[i:j])
            i = j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            out.append(text[i:j])
            i = j
        else:
            out.append(c)
            i += 1
    if missing:
        names = ", ".join(dict.fromkeys(missing))
        raise ValueError(f"unset variable{'s' if len(set(missing)) > 1 else ''} {names} (set it in the environment)")
    return "".join(out)


def _endpoints(endpoints: Iterable[str] | None, *, listen: bool) -> tuple[str, ...]:
    if endpoints is None:
        return ()
    if isinstance(endpoints, str):
        endpoints = (endpoints,)
    return tuple(validate_endpoint(e, listen=listen) for e in endpoints)


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"zenoh config {key} = {json.dumps(value)}: {_zenoh_message(exc)}") from None


def _zenoh_message(exc: BaseException) -> str:
    """The first line of a zenoh error without its Rust source location."""
    text = " ".join(str(exc).splitlines())
    text = re.sub(r" at /\S+:\d+\.?", "", text)
    return text[:300]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests: listen on it at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# ------------------------------------------------------------------------------------ publishing


def declare_json_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher on ``key`` whose samples carry encoding ``application/json``."""
    return session.declare_publisher(key, encoding=JSON)


def put_json(target: zenoh.Session | zenoh.Publisher, key: str | None, payload: bytes) -> None:
    """Put a JSON payload (bytes from :mod:`riskgame.service.codec`) as ``application/json``.

    ``target`` is a session (``key`` required) or a publisher (``key`` ``None`` or its own key).
    """
    if isinstance(target, zenoh.Publisher):
        if key is not None and str(target.key_expr) != key:
            raise ValueError(f"publisher is on {str(target.key_expr)!r}, not {key!r}")
        target.put(payload, encoding=JSON)
    else:
        if key is None:
            raise ValueError("put_json on a session needs a key")
        target.put(key, payload, encoding=JSON)


def declare_decoding_subscriber(
    session: zenoh.Session,
    key: str,
    decode: Callable[[bytes], object],
    handle: Callable[[object, zenoh.Sample], None],
    rejects: RejectCounter,
) -> zenoh.Subscriber:
    """Subscribe to ``key``; call ``handle(decode(payload), sample)`` for each valid sample.

    A payload ``decode`` refuses (:class:`MessageError`) is counted in ``rejects`` and dropped;
    so is one that ``handle`` refuses by raising :class:`MessageError` or
    :class:`~riskgame.service.keys.InvalidKeyChunk` (reason ``bad_id``). DELETE samples are
    ignored. Any other exception from ``handle`` is a bug: the first is logged with its
    traceback, all are counted as ``handler_error``, and the subscription goes on.
    ``handle`` runs on a zenoh thread.
    """
    traced = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        where = str(sample.key_expr)
        try:
            handle(decode(sample.payload.to_bytes()), sample)
        except MessageError as err:
            rejects.reject_error(err, key=where)
        except InvalidKeyChunk as err:
            rejects.reject("bad_id", str(err), key=where)
        except Exception as exc:  # keep receiving: one failing message must not end the subscription
            if not traced.is_set():
                traced.set()
                _LOG.exception("handling a message on %s failed (later failures are counted)", where)
            rejects.reject("handler_error", f"{type(exc).__name__}: {exc}", key=where)

    return session.declare_subscriber(key, on_sample)


def wait_for_subscribers(publisher: zenoh.Publisher, timeout: float) -> bool:
    """Block until some subscriber matches ``publisher`` (True) or ``timeout`` [s] passes."""
    matched = threading.Event()

    def on_status(status: zenoh.MatchingStatus) -> None:
        if status.matching:
            matched.set()

    listener = publisher.declare_matching_listener(on_status)
    try:
        # declared first, then read: a match in between is seen by one or the other.
        # (``matching_status`` is a MatchingStatus object, not the bool its stub says.)
        if _matching(publisher.matching_status):
            return True
        return matched.wait(timeout)
    finally:
        listener.undeclare()


def _matching(status: object) -> bool:
    return bool(getattr(status, "matching", status))


# ------------------------------------------------------------------------------------ liveliness


class LivelinessWatch:
    """The set of live liveliness tokens matching ``key`` (which may hold wildcards).

    Declares a liveliness subscriber with history, so tokens declared before the watch are
    reported too. Use as a context manager, or :meth:`close` it.
    """

    def __init__(self, session: zenoh.Session, key: str):
        self._key = key
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(key, self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        token = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(token)
            else:
                self._alive.discard(token)
            self._cond.notify_all()

    @property
    def alive(self) -> frozenset[str]:
        """Keys of the tokens alive now."""
        with self._cond:
            return frozenset(self._alive)

    def wait_alive(self, timeout: float, key: str | None = None) -> bool:
        """Block until a token (``key``, or any) is alive: True, or False after ``timeout`` [s]."""
        with self._cond:
            return self._cond.wait_for(lambda: (key in self._alive) if key else bool(self._alive), timeout)

    def wait_gone(self, timeout: float, key: str | None = None) -> bool:
        """Block until the token ``key`` (or every token) is gone: True, or False after ``timeout``.

        Meaningful once :meth:`wait_alive` saw the token: right after declaration the history
        may not have arrived yet.
        """
        with self._cond:
            return self._cond.wait_for(lambda: (key not in self._alive) if key else not self._alive, timeout)

    def close(self) -> None:
        """Undeclare the subscriber."""
        self._sub.undeclare()

    def __enter__(self) -> LivelinessWatch:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def wait_for_liveliness(session: zenoh.Session, key: str, timeout: float) -> bool:
    """Block until a liveliness token matching ``key`` is alive (True) or ``timeout`` [s] passes."""
    with LivelinessWatch(session, key) as watch:
        return watch.wait_alive(timeout)


# ---------------------------------------------------------------------------------------- status


def status_queryable(
    session: zenoh.Session, key: str, get_status: Callable[[], dict]
) -> zenoh.Queryable:
    """Declare a queryable on ``key`` answering ``riskgame.status/1``.

    ``get_status()`` returns the fields of :func:`~riskgame.service.codec.encode_status`
    (``role``, ``world``, ``id``, ``uptime_s``, ``config``, ``counters``); it runs on a zenoh
    thread, so it must be thread-safe. A failure goes back to the querier as an error reply.
    """

    def on_query(query: zenoh.Query) -> None:
        with query:  # finalizes the query when done, so the querier is not left waiting
            try:
                payload = encode_status(get_status())
            except MessageError as exc:
                _LOG.warning("status on %s not sent: %s", key, exc)
                query.reply_err(f"status not encodable: {exc}", encoding=zenoh.Encoding.TEXT_PLAIN)
                return
            except Exception as exc:  # a bug in get_status: log it, answer, keep serving
                _LOG.exception("status on %s failed", key)
                query.reply_err(f"status failed: {type(exc).__name__}: {exc}", encoding=zenoh.Encoding.TEXT_PLAIN)
                return
            try:
                query.reply(key, payload, encoding=JSON)
            except zenoh.ZError as exc:  # e.g. the session is closing
                _LOG.warning("status reply on %s failed: %s", key, _zenoh_message(exc))

    return session.declare_queryable(key, on_query)


def query_status(session: zenoh.Session, key: str, timeout: float = 2.0) -> list[dict]:
    """The statuses of the queryables matching ``key`` (wildcards allowed), decoded.

    Raises :class:`StatusError` for an error reply, :class:`MessageError` for a bad payload.
    """
    statuses = []
    for reply in session.get(key, timeout=timeout):
        if reply.ok is None:
            message = reply.err.payload.to_bytes().decode("utf-8", "replace")
            raise StatusError(f"status on {key}: {' '.join(message.splitlines())}")
        statuses.append(decode_status(reply.ok.payload.to_bytes()))
    return statuses
