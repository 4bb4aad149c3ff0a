"""Zenoh session setup from one typed config, and ZenohTransport (the Transport over Zenoh).

Sim and field differ only in ZenohConfig values: on loopback peers listen on an explicit
``tcp/127.0.0.1:PORT`` and meet through one seed endpoint with gossip scouting; on a radio LAN
turn multicast scouting on (and/or connect to a router per site). See docs/COMMS.md.

Threads: ``put`` appends to a bounded queue (drop-oldest, counted) that one background thread
drains into zenoh publishers, so the caller never waits on the network. Handlers run on zenoh's
callback threads. If ``zenoh.open`` fails (e.g. the listen port is taken), a background thread
retries; subscriptions, tokens and puts made meanwhile are declared/queued and go out once open.
Zenoh peers themselves retry unreachable connect endpoints in the background, so an agent starts
and flies with no peer reachable. Processes that use zenoh must be started with the *spawn*
method (a process forked after ``zenoh.open`` hangs).
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable, Mapping

from .errors import ConfigError, TransportError
from .keys import Keys
from .netcheck import check_endpoint
from .transport import Handler, call_handler

__all__ = ["DEFAULT_SEED_ENDPOINT", "SeedSession", "ZenohConfig", "ZenohTransport", "add_zenoh_args",
           "config_from_args", "open_seed", "open_session"]

log = logging.getLogger(__name__)

DEFAULT_SEED_ENDPOINT = "tcp/127.0.0.1:7447"
_MODES = ("peer", "router", "client")


@dataclass(frozen=True)
class ZenohConfig:
    """Everything that differs between sim, field LAN and multi-host deployments."""

    mode: str = "peer"  # zenoh mode: "peer" (default), "router" (one per site) or "client"
    listen_endpoints: tuple[str, ...] = ("tcp/127.0.0.1:0",)  # where to accept links; port 0 = any free port
    connect_endpoints: tuple[str, ...] = (DEFAULT_SEED_ENDPOINT,)  # seeds/routers to connect to (retried forever)
    multicast_scouting: bool = False  # discover peers by UDP multicast (field radio LAN); off on loopback
    multicast_interface: str = "auto"  # interface (name or IP) for multicast scouting
    multicast_address: str = "224.0.0.224:7446"  # multicast group:port for scouting
    gossip_scouting: bool = True  # learn peers through peers (needed for a mesh from one seed)
    link_lease_ms: int = 2000  # link lease: a silent peer (and its liveliness) drops after ~lease
    swarm: str = "sim"  # key namespace d2oc/<swarm>/
    congestion_control: str = "drop"  # zenoh congestion control: "drop" (a congested link loses
    # the payload, others unaffected) or "block" (the publish thread waits; our queue then drops)
    publish_queue_len: int = 256  # bounded publish queue; the oldest payload is dropped when full
    drop_log_every: int = 100  # log one line per this many queue drops
    history: bool = True  # late joiners get the latest payload of every cached key
    cached_topics: tuple[str, ...] = ("samples", "status")  # last key chunks whose latest payload is cached
    open_retry_s: float = 2.0  # wait between zenoh.open retries when opening fails
    close_timeout_s: float = 5.0  # bound on session close (an upstream bug can stall it)
    security: Any = None  # comms.security.FieldSecurity: mutual TLS + CN-keyed access control (None = off)

    def __post_init__(self) -> None:
        if isinstance(self.security, Mapping):
            # local import: comms.security loads pymavlink, paid only with field security
            from .security.field import FieldSecurity

            object.__setattr__(self, "security", FieldSecurity.from_dict(self.security))
        if self.mode not in _MODES:
            raise ConfigError(f"zenoh mode {self.mode!r} not one of {_MODES}")
        for name in ("listen_endpoints", "connect_endpoints", "cached_topics"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, (tuple, list)):
                raise ConfigError(f"{name} must be a list of strings, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        for ep in self.listen_endpoints + self.connect_endpoints:
            check_endpoint(ep)  # protocol known, port in 0..65535 (ConfigError names it)
        for ep in self.listen_endpoints:
            if "0.0.0.0" in ep or "[::]" in ep:
                log.warning("listening on %s: a wildcard address slows discovery; prefer an explicit IP", ep)
        if not 100 <= self.link_lease_ms <= 600_000:
            raise ConfigError(f"link_lease_ms {self.link_lease_ms} not in 100..600000")
        if self.congestion_control not in ("drop", "block"):
            raise ConfigError(f"congestion_control {self.congestion_control!r} not 'drop' or 'block'")
        if self.publish_queue_len < 1 or self.drop_log_every < 1:
            raise ConfigError("publish_queue_len and drop_log_every must be >= 1")
        if not (self.open_retry_s > 0 and self.close_timeout_s > 0):
            raise ConfigError("open_retry_s and close_timeout_s must be > 0")
        Keys(self.swarm)  # validates the swarm name

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ZenohConfig":
        """Build from a TOML/JSON table; unknown keys are errors."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown zenoh config keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    @property
    def keys(self) -> Keys:
        return Keys(self.swarm)

    def to_zenoh_dict(self) -> dict[str, Any]:
        """The zenoh JSON5 configuration this config stands for."""
        lease = int(self.link_lease_ms)
        return {
            "mode": self.mode,
            "listen": {"endpoints": list(self.listen_endpoints)},
            "connect": {"endpoints": list(self.connect_endpoints), "exit_on_failure": False},
            "scouting": {
                "multicast": {"enabled": bool(self.multicast_scouting),
                              "interface": self.multicast_interface,
                              "address": self.multicast_address},
                "gossip": {"enabled": bool(self.gossip_scouting)},
            },
            "timestamping": {"enabled": {"router": True, "peer": True, "client": True}},
            "transport": {"link": {"tx": {"lease": lease, "keep_alive": 4}}},
        } if self.security is None else self._secured_dict(lease)

    def _secured_dict(self, lease: int) -> dict[str, Any]:
        # local import: comms.security loads pymavlink, paid only with field security
        from .security.field import access_control_dict, tls_dict

        sec = self.security
        out = dict(self.__class__.to_zenoh_dict(_replace_security(self, None)))
        out["transport"] = {"link": {"tx": {"lease": lease, "keep_alive": 4}, "tls": tls_dict(sec)}}
        if sec.access_control:
            out["access_control"] = access_control_dict(sec, self.swarm)
        return out

    def to_zenoh_config(self):
        # local import: zenoh costs ~0.3 s, paid only when a session is used
        import zenoh

        try:
            return zenoh.Config.from_json5(json.dumps(self.to_zenoh_dict()))
        except Exception as exc:  # zenoh raises its own error types
            raise ConfigError(f"zenoh rejected the configuration: {exc}") from exc


def _replace_security(cfg: "ZenohConfig", security) -> "ZenohConfig":
    return replace(cfg, security=security)


def add_zenoh_args(parser, prefix: str = "zenoh-") -> None:
    """Add the Zenoh flags every program shares (``--zenoh-connect`` etc.; ``prefix=""`` for bare names).

    Read them back with ``config_from_args(args, prefix)``. Defaults are ZenohConfig's.
    """
    d = ZenohConfig()
    g = parser.add_argument_group("zenoh")
    g.add_argument(f"--{prefix}connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (default {d.connect_endpoints[0]}); 'none' for no seed")
    g.add_argument(f"--{prefix}listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {d.listen_endpoints[0]})")
    g.add_argument(f"--{prefix}mode", choices=_MODES, default=None, help=f"zenoh mode (default {d.mode})")
    g.add_argument(f"--{prefix}multicast", action="store_true", default=None,
                   help="enable multicast scouting (field radio LAN)")
    g.add_argument(f"--{prefix}lease-ms", type=int, default=None, help=f"link lease in ms (default {d.link_lease_ms})")
    if not any(a.dest == "swarm" for a in parser._actions):
        g.add_argument("--swarm", default=None, help=f"swarm name, keys d2oc/<swarm>/... (default {d.swarm})")


def config_from_args(args, prefix: str = "zenoh-", **overrides) -> ZenohConfig:
    """ZenohConfig from flags added by add_zenoh_args; ``overrides`` win over flags (ConfigError)."""
    dest = prefix.replace("-", "_")
    values: dict[str, Any] = {}
    connect = getattr(args, f"{dest}connect", None)
    if connect is not None:
        values["connect_endpoints"] = () if connect == ["none"] else tuple(connect)
    listen = getattr(args, f"{dest}listen", None)
    if listen is not None:
        values["listen_endpoints"] = tuple(listen)
    for flag, name in (("mode", "mode"), ("multicast", "multicast_scouting"), ("lease_ms", "link_lease_ms")):
        v = getattr(args, f"{dest}{flag}", None)
        if v is not None:
            values[name] = v
    if getattr(args, "swarm", None) is not None:
        values["swarm"] = args.swarm
    values.update(overrides)
    return ZenohConfig.from_dict(values)


def open_session(config: ZenohConfig):
    """Open a raw zenoh.Session for ``config`` (TransportError on failure)."""
    # local import: zenoh costs ~0.3 s, paid only when a session is used
    import zenoh

    try:
        return zenoh.open(config.to_zenoh_config())
    except ConfigError:
        raise
    except Exception as exc:
        raise TransportError(f"zenoh.open failed (listen {list(config.listen_endpoints)}): {_clean(exc)}") from exc


def _clean(exc: Exception) -> str:
    """zenoh's error text without the Rust source locations."""
    return re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", str(exc)).strip()


def _close_bounded(session, timeout_s: float) -> None:
    t = threading.Thread(target=session.close, name="zenoh-close", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        log.warning("zenoh session close did not finish within %.1f s; leaving it to the daemon thread", timeout_s)


# ----------------------------------------------------------------------------------------------

class _Decl:
    """A declaration (subscriber, liveliness token or liveliness subscriber) made once the session is open."""

    def __init__(self, owner: "ZenohTransport", make: Callable[[Any], Any]) -> None:
        self._owner = owner
        self._make = make
        self._handle = None
        self.closed = False
        self._lock = threading.Lock()

    def declare(self, session) -> None:
        with self._lock:
            if self.closed or self._handle is not None:
                return
            self._handle = self._make(session)

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            handle, self._handle = self._handle, None
        self._owner._forget(self)
        if handle is not None:
            try:
                handle.undeclare()
            except Exception as exc:  # the session may be closing already
                log.debug("undeclare failed: %s", exc)


class ZenohTransport:
    """The Transport protocol over one zenoh session (see the module docstring for threading)."""

    def __init__(self, config: ZenohConfig | None = None, name: str = "") -> None:
        self.config = config if config is not None else ZenohConfig()
        self.name = name or "zenoh"
        self.keys = self.config.keys
        self._session = None
        self._publishers: dict[str, Any] = {}
        self._decls: list[_Decl] = []
        self._queue: deque[tuple[str, bytes]] = deque()
        self._cv = threading.Condition()
        self._closed = False
        self._stats = {"queued": 0, "published": 0, "dropped_queue": 0, "publish_errors": 0,
                       "delivered": 0, "handler_errors": 0, "open_attempts": 0}
        self._lock = threading.Lock()
        self._opened = threading.Event()
        self._try_open()
        if self._session is None:
            threading.Thread(target=self._open_loop, name=f"{self.name}-open", daemon=True).start()
        self._worker = threading.Thread(target=self._drain, name=f"{self.name}-pub", daemon=True)
        self._worker.start()

    # -- session lifecycle ------------------------------------------------------------------
    def _try_open(self) -> bool:
        with self._lock:
            self._stats["open_attempts"] += 1
        try:
            session = open_session(self.config)
        except TransportError as exc:
            first = self._stats["open_attempts"] == 1
            log.log(logging.WARNING if first else logging.DEBUG, "%s: %s; retrying every %.1f s",
                    self.name, exc, self.config.open_retry_s)
            return False
        with self._lock:
            if self._closed:
                _close_bounded(session, self.config.close_timeout_s)
                return False
            self._session = session
            decls = list(self._decls)
        for d in decls:
            try:
                self._declare(d, session)
            except TransportError:
                log.exception("%s: a declaration failed after the session opened", self.name)
        self._opened.set()
        with self._cv:
            self._cv.notify_all()
        return True

    def _open_loop(self) -> None:
        while not self._closed and self._session is None:
            time.sleep(self.config.open_retry_s)
            if not self._closed:
                self._try_open()

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._closed

    def wait_open(self, timeout_s: float) -> bool:
        return self._opened.wait(timeout_s)

    @property
    def session(self):
        """The underlying zenoh.Session (None until open)."""
        return self._session

    def stats(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._stats)
        with self._cv:
            out["queue_len"] = len(self._queue)
        return out

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._stats[name] += n

    # -- publishing -------------------------------------------------------------------------
    def put(self, key: str, payload: bytes) -> None:
        """Queue ``payload`` for ``key``; never blocks (drops the oldest queued payload when full)."""
        if self._closed:
            raise TransportError(f"{self.name}: put on a closed transport")
        if "*" in key or "$" in key:
            raise TransportError(f"put needs a concrete key, got {key!r}")
        dropped = 0
        with self._cv:
            if len(self._queue) >= self.config.publish_queue_len:
                self._queue.popleft()
                dropped = 1
            self._queue.append((key, bytes(payload)))
            self._cv.notify()
        with self._lock:
            self._stats["queued"] += 1
            if dropped:
                self._stats["dropped_queue"] += 1
                n = self._stats["dropped_queue"]
        if dropped and (n == 1 or n % self.config.drop_log_every == 0):
            log.warning("%s: publish queue full (%d): dropped the oldest payload (%d dropped so far)",
                        self.name, self.config.publish_queue_len, n)

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until the publish queue is empty (tests and shutdown); True when it emptied."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._queue and not self._closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.05))
            return not self._queue

    def _drain(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._queue or self._session is None):
                    self._cv.wait(0.5)
                if self._closed:
                    return
                key, payload = self._queue.popleft()
                self._cv.notify_all()
            try:
                self._publisher(key).put(payload)
                self._count("published")
            except Exception as exc:  # zenoh errors must not kill the worker
                self._count("publish_errors")
                log.warning("%s: publish on %s failed: %s", self.name, key, exc)

    def _publisher(self, key: str):
        pub = self._publishers.get(key)
        if pub is None:
            # local import: zenoh costs ~0.3 s, paid only when a session is used
            import zenoh
            import zenoh.ext as zext

            topic = key.rsplit("/", 1)[-1]
            cc = zenoh.CongestionControl.DROP if self.config.congestion_control == "drop" \
                else zenoh.CongestionControl.BLOCK
            if self.config.history and topic in self.config.cached_topics:
                pub = zext.declare_advanced_publisher(
                    self._session, key, congestion_control=cc,
                    cache=zext.CacheConfig(max_samples=1), publisher_detection=True,
                    sample_miss_detection=zext.MissDetectionConfig())
            else:
                pub = self._session.declare_publisher(key, congestion_control=cc)
            self._publishers[key] = pub
        return pub

    # -- subscribing ------------------------------------------------------------------------
    def _register(self, make: Callable[[Any], Any]) -> _Decl:
        if self._closed:
            raise TransportError(f"{self.name}: declaration on a closed transport")
        d = _Decl(self, make)
        with self._lock:
            self._decls.append(d)
            session = self._session
        if session is not None:
            self._declare(d, session)
        return d

    def _declare(self, d: _Decl, session) -> None:
        try:
            d.declare(session)
        except Exception as exc:
            raise TransportError(f"{self.name}: zenoh declaration failed: {exc}") from exc

    def _forget(self, d: _Decl) -> None:
        with self._lock:
            if d in self._decls:
                self._decls.remove(d)

    def subscribe(self, key_expr: str, handler: Handler, history: bool | None = None) -> _Decl:
        """Deliver ``handler(key, payload)``; with history, first the latest cached payloads too."""
        use_history = self.config.history if history is None else history

        def on_sample(sample) -> None:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            ok = call_handler(handler, key, payload)
            self._count("delivered")
            if not ok:
                self._count("handler_errors")

        def make(session):
            if use_history:
                # local import: zenoh costs ~0.3 s, paid only when a session is used
                import zenoh.ext as zext

                return zext.declare_advanced_subscriber(
                    session, key_expr, on_sample,
                    history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1))
            return session.declare_subscriber(key_expr, on_sample)

        return self._register(make)

    def declare_token(self, key: str) -> _Decl:
        """A liveliness token on ``key``, alive while this transport (or the token) is open."""
        return self._register(lambda session: session.liveliness().declare_token(key))

    def subscribe_liveliness(self, key_expr: str, handler: Callable[[str, bool], None],
                             history: bool = True) -> _Decl:
        """Call ``handler(key, alive)`` on token appearance (True) and disappearance (False)."""
        # local import: zenoh costs ~0.3 s, paid only when a session is used
        import zenoh

        def on_sample(sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            try:
                handler(str(sample.key_expr), alive)
            except Exception:
                log.exception("liveliness handler failed on %s", sample.key_expr)

        return self._register(lambda session: session.liveliness().declare_subscriber(
            key_expr, on_sample, history=history))

    # -- shutdown ---------------------------------------------------------------------------
    def close(self) -> None:
        """Flush briefly, undeclare everything, close the session (bounded in time). Idempotent."""
        if self._closed:
            return
        self.flush(0.5)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._worker.join(2.0)
        with self._lock:
            decls, self._decls = list(self._decls), []
            session, self._session = self._session, None
        for d in decls:
            d.close()
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception as exc:
                log.debug("publisher undeclare failed: %s", exc)
        self._publishers.clear()
        if session is not None:
            _close_bounded(session, self.config.close_timeout_s)

    def __enter__(self) -> "ZenohTransport":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------

@dataclass
class SeedSession:
    """A zenoh session that only listens on the seed endpoint (what the mission launcher opens)."""

    endpoint: str
    mode: str
    session: Any = field(repr=False)
    close_timeout_s: float = 5.0

    def close(self) -> None:
        if self.session is not None:
            _close_bounded(self.session, self.close_timeout_s)
            self.session = None

    def __enter__(self) -> "SeedSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_seed(endpoint: str = DEFAULT_SEED_ENDPOINT, mode: str = "peer", multicast_scouting: bool = False,
              link_lease_ms: int = 2000, security=None) -> SeedSession:
    """Open a zenoh peer (or router) listening on ``endpoint`` and connecting nowhere.

    Agents and the ground station connect to it; with gossip on they then mesh directly. The
    seed carries no application traffic of its own. TransportError when the port is taken.
    ``security`` (a comms.security.FieldSecurity) opens it with the field profile (tls/, checked).
    """
    cfg = ZenohConfig(mode=mode, listen_endpoints=(endpoint,), connect_endpoints=(),
                      multicast_scouting=multicast_scouting, link_lease_ms=link_lease_ms)
    if security is not None:
        # local import: comms.security loads pymavlink, paid only with field security
        from .security.field import check_field_profile, field_config

        cfg = field_config(cfg, security)
        check_field_profile(cfg)
    return SeedSession(endpoint=endpoint, mode=mode, session=open_session(cfg))
