"""Zenoh sessions: the only module of flexbridge that imports zenoh.

It turns :class:`ZenohSettings` (from a role's TOML file and the common command-line
flags ``--mode --connect --listen --zenoh-config --multicast-scouting``) into a
``zenoh.Config`` and opens sessions, and it names the quality of service each stream
gets. Everything else talks to the objects it returns.

Precedence when building a config (``docs/network.md``): what the user set with a flag
or in the TOML, over the user's Zenoh JSON5 file (``--zenoh-config``, ``config_file`` or
the ``ZENOH_CONFIG`` environment variable, as Zenoh's own tools read it), over the role's
defaults. A value the file sets is never replaced by a default. Then the role's rules
(only the slave and the router listen; gossip off; the slave caps message size) and the
security profile (mutual TLS, the access rules), which refuse to contradict the file.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, Self, TypeVar

import zenoh

from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import ConfigError, SessionError
from flexbridge.common.messages import SCHEMA_VERSION, Message
from flexbridge.common.security import (
    Profile,
    endpoint_is_secure,
    exposed_plain,
    tls_section,
)

__all__ = [
    "ZenohSettings",
    "build_config",
    "command_qos",
    "latest_only",
    "open_session",
    "state_qos",
]


def _insert(conf: zenoh.Config, key: str, value: Any, what: str) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as e:
        raise ConfigError(f"zenoh {what} = {value!r}: rejected by Zenoh: {e}") from None


@dataclass(frozen=True, slots=True)
class Role:
    """What a kind of process needs from the network, where its user said nothing."""

    name: str
    mode: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    listen_when_connecting: bool = True
    """Keep the default listener when told where to connect (a replay then does not)."""


LOCAL_ENDPOINT = "127.0.0.1:7447"
ROLES: dict[str, Role] = {
    "slave": Role("slave", "peer", listen=(f"tcp/{LOCAL_ENDPOINT}",)),
    "router": Role("router", "router", listen=(f"tcp/{LOCAL_ENDPOINT}",)),
    "master": Role("master", "peer", connect=(f"tcp/{LOCAL_ENDPOINT}",)),
    "console": Role("console", "peer", connect=(f"tcp/{LOCAL_ENDPOINT}",)),
    "replay": Role(
        "replay", "peer", listen=(f"tcp/{LOCAL_ENDPOINT}",), listen_when_connecting=False
    ),
    # the slave's telemetry process: it only publishes, so it listens nowhere, ever
    "telemetry": Role("telemetry", "peer"),
}
"""Each role's defaults: they apply only where neither a flag, the TOML nor the user's
Zenoh file says otherwise. With security on, their tcp/ endpoints become tls/. Only the
slave, the router and a replay (which stands in for a slave) listen by default; no role
may listen beyond loopback without TLS unless told ``insecure``."""

SLAVE_MAX_MESSAGE_BYTES = 65_536
"""The largest message the slave's links reassemble: 16x the largest payload it accepts,
so a 200 MB put is dropped by Zenoh before it is copied into Python."""


def _file_sets(conf: zenoh.Config, fresh: zenoh.Config, key: str) -> bool:
    return bool(conf.get_json(key) != fresh.get_json(key))


def _secure(endpoints: tuple[str, ...]) -> tuple[str, ...]:
    return tuple("tls/" + e.split("/", 1)[1] if e.startswith("tcp/") else e for e in endpoints)


def build_config(
    settings: ZenohSettings, role: str = "console", security: Profile | None = None
) -> zenoh.Config:
    """The ``zenoh.Config`` for ``settings`` in ``role``.

    Precedence: what the user set (flags and TOML) over the user's Zenoh JSON5 file over
    the role's defaults; a value the file sets is never overridden by a default. Then the
    role's rules: only the slave and the router listen, gossip is off, the slave's links
    cap message size and do without shared memory; with ``security``, mutual TLS and (on
    the enforcing process) the access rules.

    Raises:
        ConfigError: the JSON5 file is unreadable or invalid, Zenoh rejects a value, the
            security profile contradicts the endpoints, or the slave or router would listen
            beyond loopback without TLS (unless ``security.insecure``).
    """
    r = ROLES[role]
    fresh = zenoh.Config()
    path_text = settings.config_file or os.environ.get("ZENOH_CONFIG", "")
    if path_text:
        path = Path(path_text)
        if not path.is_file():
            raise ConfigError(f"zenoh config_file = {str(path)!r}: no such file")
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as e:
            raise ConfigError(f"{path}: not a valid Zenoh JSON5 configuration: {e}") from None
    else:
        conf = zenoh.Config()

    def unset(key: str) -> bool:
        return not _file_sets(conf, fresh, key)

    on = security is not None and security.settings.enabled
    _apply_network(conf, settings, r, on, unset)
    _apply_links(conf, settings, r, unset)
    if on:
        assert security is not None
        _apply_security(conf, fresh, security)
    _check_exposure(conf, r, security)
    return conf


def _apply_network(
    conf: zenoh.Config, settings: ZenohSettings, r: Role, on: bool, unset: Any
) -> None:
    """Mode and endpoints: the user's, else the file's, else the role's."""
    if settings.mode:
        _insert(conf, "mode", settings.mode, "mode")
    elif unset("mode"):
        _insert(conf, "mode", r.mode, "mode")
    told = {
        name: bool(getattr(settings, name)) or not unset(f"{name}/endpoints")
        for name in ("listen", "connect")
    }
    client = (json.loads(conf.get_json("mode")) or r.mode) == "client"
    defaults = {
        # an empty listen list is no listener (Zenoh's peer default opens one everywhere);
        # a client never listens, and a role told where to connect may not either
        "listen": () if client or (told["connect"] and not r.listen_when_connecting) else r.listen,
        # a process told where to listen connects nowhere it was not told
        "connect": None if told["listen"] else r.connect,
    }
    for name in ("listen", "connect"):
        mine: tuple[str, ...] = getattr(settings, name)
        default = defaults[name]
        if mine:
            _insert(conf, f"{name}/endpoints", list(mine), name)
        elif unset(f"{name}/endpoints") and default is not None:
            _insert(conf, f"{name}/endpoints", list(_secure(default) if on else default), name)


def _apply_links(conf: zenoh.Config, settings: ZenohSettings, r: Role, unset: Any) -> None:
    """Lease, reconnection, scouting, and the slave's limits on what it receives."""
    if unset("transport/link/tx/lease"):
        _insert(conf, "transport/link/tx/lease", settings.lease_ms, "lease_ms")
    # a link that comes back is found again within about reconnect_ms: the retry period
    # starts at a quarter of it, and one attempt (Zenoh's open timeout) lasts at most that
    if unset("connect/retry"):
        retry = {
            "period_init_ms": max(50, settings.reconnect_ms // 4),
            "period_max_ms": settings.reconnect_ms,
            "period_increase_factor": 2,
        }
        _insert(conf, "connect/retry", retry, "reconnect_ms")
    if unset("transport/unicast/open_timeout"):
        _insert(conf, "transport/unicast/open_timeout", settings.reconnect_ms, "reconnect_ms")
    if settings.multicast_scouting or unset("scouting/multicast/enabled"):
        _insert(conf, "scouting/multicast/enabled", settings.multicast_scouting, "multicast")
    if r.name != "router" and unset("scouting/gossip/enabled"):
        _insert(conf, "scouting/gossip/enabled", False, "gossip")
    if r.name == "slave":
        _insert(conf, "transport/link/rx/max_message_size", SLAVE_MAX_MESSAGE_BYTES, "rx")
        _insert(conf, "transport/shared_memory/enabled", False, "shared memory")


SHOWN = (
    "mode",
    "connect/endpoints",
    "connect/retry",
    "listen/endpoints",
    "scouting/multicast/enabled",
    "scouting/gossip/enabled",
    "transport/link/tx/lease",
    "transport/unicast/open_timeout",
    "transport/link/rx/max_message_size",
    "transport/shared_memory/enabled",
    "transport/link/tls",
    "access_control",
)
"""What flexbridge decides in a Zenoh configuration (everything else is Zenoh's default)."""


def config_overlay(conf: zenoh.Config) -> dict[str, Any]:
    """The parts of ``conf`` that flexbridge decides, as nested plain data.

    Unset values (nulls) and Zenoh's defaults are left out, so the result is a Zenoh
    configuration file of its own: ``zenohd -c`` or ``--zenoh-config`` read it.
    """
    fresh = zenoh.Config()
    out: dict[str, Any] = {}
    for path in SHOWN:
        if not _file_sets(conf, fresh, path):
            continue
        value = json.loads(conf.get_json(path))
        if isinstance(value, dict):
            value = {k: v for k, v in value.items() if v is not None}
        node = out
        *parents, leaf = path.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _endpoints(conf: zenoh.Config, name: str) -> list[str]:
    value = json.loads(conf.get_json(f"{name}/endpoints"))
    if isinstance(value, dict):  # Zenoh's mode-dependent default
        mode = json.loads(conf.get_json("mode")) or "peer"
        value = value.get(mode, [])
    return [str(e) for e in value]


def _apply_security(conf: zenoh.Config, fresh: zenoh.Config, security: Profile) -> None:
    if _file_sets(conf, fresh, "transport/link/tls/root_ca_certificate"):
        raise ConfigError(
            "security.enabled = true and the Zenoh file sets transport.link.tls too: "
            "set TLS in one place"
        )
    for name in ("connect", "listen"):
        plain = [e for e in _endpoints(conf, name) if not endpoint_is_secure(e)]
        if plain:
            raise ConfigError(
                f"security.enabled = true but {name} endpoint {plain[0]} is not TLS: "
                f"use tls/{plain[0].split('/', 1)[-1]}"
            )
    tls = tls_section(security.settings, security.identity, check_files=security.check_files)
    _insert(conf, "transport/link/tls", tls, "tls")
    if security.acl is not None:
        if _file_sets(conf, fresh, "access_control/enabled"):
            raise ConfigError(
                "security.enabled = true builds the access rules from the roster, and the "
                "Zenoh file sets access_control too: set them in one place"
            )
        _insert(conf, "access_control", security.acl, "access_control")


def _check_exposure(conf: zenoh.Config, r: Role, security: Profile | None) -> None:
    listen = _endpoints(conf, "listen")
    insecure = security is not None and security.settings.insecure
    exposed = exposed_plain(listen)
    if exposed and not insecure:
        raise ConfigError(
            f"the {r.name} would listen on {exposed[0]} without TLS: anyone who reaches it "
            "could reach the instrument through it. Make certificates with 'flexbridge certs' and "
            "set [security] enabled = true (endpoints tls/...), or, on an isolated bench "
            "network only, pass --insecure"
        )


def effective_endpoints(
    settings: ZenohSettings, role: str = "console", security: Profile | None = None
) -> tuple[list[str], list[str]]:
    """(listen, connect): where a session of ``role`` would listen and connect.

    The role's defaults and the Zenoh file included: what a start-up line should name.

    Raises:
        ConfigError: as :func:`build_config`.
    """
    conf = build_config(settings, role, security)
    return _endpoints(conf, "listen"), _endpoints(conf, "connect")


_IN_USE = re.compile(r"bound to ((?:tcp|tls|udp|quic)/\S+?:(\d+))")


def port_taken(text: str, listen: list[str]) -> str | None:
    """Zenoh's "address in use" error as one line: the endpoint, who holds it, the way out.

    None when ``text`` is another error.
    """
    if "Address already in use" not in text and "os error 98" not in text:
        return None
    found = _IN_USE.search(text)
    endpoint = found.group(1) if found else (listen[0] if listen else "the endpoint")
    port = int(found.group(2)) if found else None
    holder = who_listens(port) if port is not None else None
    who = f"{holder} holds it" if holder else "another process holds it (a slave, a router?)"
    other = f" (e.g. --listen {endpoint.rsplit(':', 1)[0]}:{port + 1})" if port else ""
    return (
        f"cannot listen on {endpoint}: the port is taken; {who}. Stop it, or listen "
        f"elsewhere with --listen{other}"
    )


def who_listens(port: int) -> str | None:
    """``pid N (command line)`` of a process listening on TCP ``port`` here.

    From Linux's /proc, as far as this user may see; None elsewhere or when it cannot be told.
    """
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table, encoding="ascii") as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if len(cols) > 9 and cols[3] == "0A" and int(cols[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{cols[9]}]")
    if not inodes:
        return None
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
            if not any(os.readlink(f"/proc/{pid}/fd/{fd}") in inodes for fd in fds):
                continue
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        return f"pid {pid} ({cmd[:120]})"
    return None


def unreached(session: zenoh.Session, connect: Sequence[str]) -> str | None:
    """Why nothing is heard, when no Zenoh peer or router is connected.

    Per endpoint: whether anything listens there (a TCP connect), and what a listener that
    opened no session means.

    None while a peer or a router is connected (then the silence is the instrument's id,
    or a slave that is not there behind a router).
    """
    info = session.info
    if list(info.peers_zid()) or list(info.routers_zid()):
        return None
    said = []
    for endpoint in connect:
        proto, _, rest = endpoint.partition("/")
        host, _, port_text = rest.split("#", 1)[0].rpartition(":")
        if proto not in ("tcp", "tls") or not port_text.isdigit():
            continue
        host, port = host.strip("[]"), int(port_text)
        try:
            with socket.create_connection((host, port), timeout=0.5):
                pass
        except OSError:
            said.append(f"nothing listens at {endpoint} (is the slave running, at that address?)")
            continue
        if proto == "tcp":
            said.append(
                f"something listens at {endpoint} but no Zenoh session opened: a slave under "
                "the security profile speaks TLS only (--certs DIR and tls/HOST:PORT)"
            )
        else:
            said.append(
                f"something listens at {endpoint} but the TLS session failed: check the "
                "certificates (--certs DIR: the same CA, this machine's own certificate) and "
                "that the peer speaks TLS"
            )
    return "; ".join(said) or "no Zenoh peer or router connected"


@contextmanager
def open_session(
    settings: ZenohSettings, role: str = "console", security: Profile | None = None
) -> Iterator[zenoh.Session]:
    """Open a Zenoh session and close it on the way out, whatever happens.

    Raises:
        ConfigError: ``settings`` do not make a valid Zenoh configuration.
        SessionError: Zenoh could not open the session (a listen endpoint in use, ...).

    A session left open keeps non-daemon threads alive and hangs the interpreter at exit,
    so every session in flexbridge is opened here, inside a ``with``.
    """
    conf = build_config(settings, role, security)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        taken = port_taken(str(e), _endpoints(conf, "listen"))
        raise SessionError(taken or f"cannot open a Zenoh session: {e}") from None
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]  # the zenoh stub leaves it untyped


def encoding_name(cls: type[Message]) -> str:
    """The Zenoh encoding of a flexbridge payload: msgpack, its type and wire version.

    ``application/msgpack;flexbridge.<Type>.v<version>``, so ``z_sub`` and other Zenoh
    tools can tell what they see (docs/protocol.md says how to decode it).
    """
    return f"application/msgpack;flexbridge.{cls.__name__}.v{SCHEMA_VERSION}"


def payload_encoding(cls: type[Message]) -> zenoh.Encoding:
    """The ``zenoh.Encoding`` of :func:`encoding_name`."""
    return zenoh.Encoding(encoding_name(cls))


def cdr_encoding(ros_type: str) -> zenoh.Encoding:
    """The Zenoh encoding of a ROS 2 CDR payload of ``ros_type`` (``sensor_msgs/msg/...``)."""
    return zenoh.Encoding.APPLICATION_CDR.with_schema(ros_type)


def command_qos() -> dict[str, Any]:
    """QoS of the command stream: a late velocity is worse than a lost one."""
    return {
        "priority": zenoh.Priority.REAL_TIME,
        "express": True,
        "congestion_control": zenoh.CongestionControl.DROP,
    }


def state_qos() -> dict[str, Any]:
    """QoS of state and telemetry streams."""
    return {"priority": zenoh.Priority.DATA, "congestion_control": zenoh.CongestionControl.DROP}


class Undeclarable(Protocol):
    """Anything Zenoh declared: a subscriber, a publisher, a queryable, a token."""

    def undeclare(self) -> None:
        """Take the declaration back."""


D = TypeVar("D", bound=Undeclarable)


class Declarations:
    """Entities declared together and undeclared together, in reverse order.

    Used as a context manager: whatever :meth:`add` was given is undeclared on the way
    out, the last first, each failure suppressed (a session already closing), so that a
    declaration that failed halfway leaves nothing behind.
    """

    def __init__(self) -> None:
        """An empty set."""
        self._entities: list[Undeclarable] = []

    def add(self, entity: D) -> D:
        """Keep ``entity`` for undeclaring; returns it."""
        self._entities.append(entity)
        return entity

    def close(self) -> None:
        """Undeclare everything, in reverse order."""
        while self._entities:
            with contextlib.suppress(Exception):
                self._entities.pop().undeclare()

    def __enter__(self) -> Self:
        """The set itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Undeclare everything."""
        self.close()


def is_put(sample: zenoh.Sample) -> bool:
    """True for a PUT sample (a liveliness token appearing), False for a DELETE."""
    return bool(sample.kind == zenoh.SampleKind.PUT)


def latest_only() -> zenoh.handlers.RingChannel[zenoh.Sample]:
    """A receive handler that keeps only the newest sample (a ring of one)."""
    return zenoh.handlers.RingChannel(1)


def identity_id(identity: str) -> str:
    """The id part of a certificate name (``operator.or1`` -> ``or1``)."""
    return identity.split(".", 1)[1] if "." in identity else identity
