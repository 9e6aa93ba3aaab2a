"""The security profile: mutual TLS and access control, on Zenoh's own mechanisms.

Nothing here encrypts or signs anything itself. It names the certificates (the common
names the access rules bind to), builds Zenoh's ``transport/link/tls`` section from a
folder that ``flexbridge certs`` made, and builds Zenoh's ``access_control`` section from
a roster: who may command, who may reset and estop, who may only read. Every function is
pure; :mod:`flexbridge.common.session` puts the sections into a ``zenoh.Config``.

The rules (``docs/network.md``), default deny:

* a master ``<id>`` (certificate ``master.<id>``) may put only on ``servo_jv/<id>``,
  declare only ``alive/master/<id>``, and query only ``state_command/<id>`` (enable,
  disable, pause, resume), ``teleop/set_scale/<id>`` and ``safety/estop/<id>``;
* an operator ``<name>`` (``operator.<name>``) may query ``safety/reset/<name>`` and
  ``safety/estop/<name>``, and read like a monitor;
* a monitor ``<name>`` (``monitor.<name>``) may subscribe, read liveliness, query
  ``info`` and declare ``alive/monitor/<name>``; one also listed in ``stop_buttons`` may
  query ``safety/estop/<name>`` as well, and nothing more;
* the slave (``slave.<instrument>``) sends the state and telemetry; behind a router, the
  router's rules give it its own keys, and the slave's rules let the rostered routers
  (``router.<name>``), which enforce the same rules, carry them.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexbridge.common.config import id_problem, section, setting
from flexbridge.common.errors import ConfigError
from flexbridge.common.keys import Keys
from flexbridge.common.states import Command

CERT_ROLES = ("slave", "master", "operator", "monitor", "router")
"""The kinds of certificate ``flexbridge certs`` issues; the common name is ``<role>.<id>``."""

SECURE_PROTOCOLS = ("tls", "quic")
"""Zenoh link protocols that authenticate and encrypt."""

CA_FILE = "ca.pem"


def cert_name(role: str, ident: str) -> str:
    """The certificate common name of one identity: ``<role>.<id>``."""
    if role not in CERT_ROLES:
        raise ValueError(f"role = {role!r}: must be one of {', '.join(CERT_ROLES)}")
    why = id_problem(ident)
    if why:
        raise ValueError(f"{role} id {ident!r}: {why}")
    return f"{role}.{ident}"


@dataclass(frozen=True, slots=True)
class SecuritySettings:
    """The ``[security]`` table of every role."""

    enabled: bool = setting(
        False,
        "mutual TLS on every link (endpoints tls/...); on the slave, also the access rules",
    )
    certs_dir: str = setting(
        "", "folder with ca.pem, <identity>.pem and <identity>.key (from flexbridge certs)"
    )
    identity: str = setting(
        "",
        "this process's certificate name; empty: the role's own (slave.<instrument>, master.<id>)",
    )
    insecure: bool = setting(
        False,
        "let the slave or the router listen beyond loopback without TLS: anyone who reaches "
        "the port can then command the instrument",
    )


@dataclass(frozen=True, slots=True)
class RosterSettings:
    """Who may do what, by the ids in their certificates (``[security.roster]``)."""

    masters: tuple[str, ...] = setting(
        (), "master ids that may command (certificate master.<id>)", check=id_problem
    )
    operators: tuple[str, ...] = setting(
        (), "operators that may reset and estop (certificate operator.<name>)", check=id_problem
    )
    monitors: tuple[str, ...] = setting(
        (), "monitors and recorders that may read (certificate monitor.<name>)", check=id_problem
    )
    stop_buttons: tuple[str, ...] = setting(
        (),
        "monitors that may also estop, and nothing more (certificate monitor.<name>)",
        check=id_problem,
    )
    routers: tuple[str, ...] = setting(
        (),
        "routers that relay for this instrument (certificate router.<name>); they enforce "
        "the same rules, so the slave lets them carry its keys (none unless named)",
        check=id_problem,
    )


@dataclass(frozen=True, slots=True)
class SlaveSecuritySettings(SecuritySettings):
    """The slave's ``[security]`` table: the common one and the roster."""

    roster: RosterSettings = section(RosterSettings, "who may do what (access control)")


@dataclass(frozen=True, slots=True)
class Profile:
    """The security profile one session is opened with."""

    settings: SecuritySettings
    identity: str = ""
    """The certificate name this process presents."""
    acl: dict[str, Any] | None = None
    """Zenoh's access_control section, on the process that enforces the rules."""
    check_files: bool = True
    """Require the certificate files to exist (off only to print a config for elsewhere)."""


def profile_for(
    settings: SecuritySettings,
    role: str,
    ident: str,
    keys: Keys | None = None,
    roster: RosterSettings | None = None,
) -> Profile:
    """The profile of a process of ``role`` (a cert role) whose own id is ``ident``.

    The identity is ``settings.identity`` or ``<role>.<ident>``; with ``keys`` and
    ``roster`` the profile also carries the access rules (the slave, or a router with
    ``role == "router"``, which then gives the slave its own keys too).
    """
    identity = settings.identity or cert_name(role, ident)
    acl = None
    if settings.enabled and keys is not None and roster is not None:
        acl = acl_section(keys, roster, slave_behind=role == "router")
    return Profile(settings, identity, acl)


def tls_section(
    security: SecuritySettings, identity: str, *, check_files: bool = True
) -> dict[str, Any]:
    """Zenoh's ``transport/link/tls`` for ``identity``'s certificate (mutual TLS).

    Raises:
        ConfigError: the folder or (with ``check_files``) one of its three files is missing.
    """
    if not security.certs_dir:
        raise ConfigError(
            "security.enabled = true needs security.certs_dir (a folder made by 'flexbridge certs')"
        )
    folder = Path(security.certs_dir)
    files = {
        "ca": folder / CA_FILE,
        "cert": folder / f"{identity}.pem",
        "key": folder / f"{identity}.key",
    }
    missing = [str(p) for p in files.values() if check_files and not p.is_file()]
    if missing:
        raise ConfigError(
            f"security: {', '.join(missing)}: no such file (make it with "
            f"'flexbridge certs issue --dir {folder} ...')"
        )
    return {
        "root_ca_certificate": str(files["ca"]),
        "listen_certificate": str(files["cert"]),
        "listen_private_key": str(files["key"]),
        "connect_certificate": str(files["cert"]),
        "connect_private_key": str(files["key"]),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


# --- access control ---

READ_KEYS = (
    "operating_state",
    "measured_js",
    "jaw/measured_js",
    "jaw/scissor",
    "setpoint_js",
    "diagnostics",
    "diagnostics/audit",
    "link/ping",
    "link/quality/*",
)
"""The slave's state, telemetry and link probes, and every end's view of the link: what
every authenticated reader may receive."""


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": keys,
    }


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", text)


def acl_section(keys: Keys, roster: RosterSettings, *, slave_behind: bool) -> dict[str, Any]:
    """Zenoh's ``access_control`` for one instrument and its roster, default deny.

    ``slave_behind``: the rules run on a router, so the slave is a remote subject too and
    gets its own keys; on the slave itself (False) its own traffic is local and unfiltered.
    """
    b = keys.base
    reads = [f"{b}/{k}" for k in READ_KEYS]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def grant(kind: str, cn: str, own: list[dict[str, Any]]) -> None:
        sid = f"{_slug(keys.instrument)}:{kind}:{_slug(cn)}"  # unique across instruments
        subjects.append({"id": sid, "cert_common_names": [cn]})
        for r in own:
            r["id"] = f"{sid}:{r['id']}"
        rules.extend(own)
        policies.append({"rules": [r["id"] for r in own], "subjects": [sid]})

    def reader(ident: str, role: str) -> list[dict[str, Any]]:
        return [
            _rule("subscribe", "ingress", ["declare_subscriber"], [f"{b}/**"]),
            _rule(
                "liveliness",
                "ingress",
                ["declare_liveliness_subscriber", "liveliness_query"],
                [f"{b}/alive/**"],
            ),
            _rule("info", "ingress", ["query"], [f"{b}/info"]),
            _rule("token", "ingress", ["liveliness_token"], [f"{b}/alive/{role}/{ident}"]),
            _rule("state", "egress", ["put"], reads),
            _rule("info_reply", "egress", ["reply"], [f"{b}/info"]),
            _rule("tokens", "egress", ["liveliness_token"], [f"{b}/alive/**"]),
            _rule(
                "declarations",
                "egress",
                ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber"],
                [f"{b}/**"],
            ),
        ]

    for m in roster.masters:
        asks = [f"{b}/state_command/{m}", f"{b}/safety/estop/{m}", keys.set_scale(m)]
        own = [
            _rule("command", "ingress", ["put"], [keys.servo_jv(m)]),
            _rule("link", "ingress", ["put"], [keys.link_pong(m), keys.link_quality(m)]),
            _rule("token", "ingress", ["liveliness_token"], [keys.alive_master(m)]),
            _rule("state_command", "ingress", ["query"], asks),
            _rule("replies", "egress", ["reply"], asks),
        ]
        own += [r for r in reader(m, "master") if r["id"] not in ("token",)]
        grant("master", cert_name("master", m), own)
    for o in roster.operators:
        safety = [f"{b}/safety/reset/{o}", f"{b}/safety/estop/{o}"]
        own = [
            _rule("safety", "ingress", ["query"], safety),
            _rule("replies", "egress", ["reply"], safety),
            *reader(o, "monitor"),
        ]
        grant("operator", cert_name("operator", o), own)
    for n in roster.monitors:
        own = reader(n, "monitor")
        if n in roster.stop_buttons:
            estop = [f"{b}/safety/estop/{n}"]
            own += [
                _rule("estop", "ingress", ["query"], estop),
                _rule("estop_reply", "egress", ["reply"], estop),
            ]
        grant("monitor", cert_name("monitor", n), own)
    everything = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "declare_queryable",
        "reply",
        "liveliness_token",
        "declare_liveliness_subscriber",
        "liveliness_query",
    ]

    def carrier(cn: str) -> None:
        grant(
            "carrier",
            cn,
            [
                _rule("own_keys_in", "ingress", list(everything), [f"{b}/**"]),
                _rule("own_keys_out", "egress", list(everything), [f"{b}/**"]),
            ],
        )

    for r in roster.routers:
        carrier(cert_name("router", r))
    if slave_behind:
        carrier(cert_name("slave", keys.instrument))
    else:
        # a second slave with this instrument's certificate, peer to peer: its presence
        # only (the slave tokens, both ways), so that the twin check sees it and it sees
        # this one; nothing it could command or publish
        presence = [f"{b}/alive/slave/**"]
        tokens = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
        grant(
            "twin",
            cert_name("slave", keys.instrument),
            [
                _rule("presence_in", "ingress", tokens, presence),
                _rule("presence_out", "egress", [*tokens, "reply"], presence),
            ],
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def merge_acl(sections: list[dict[str, Any]]) -> dict[str, Any]:
    """One ``access_control`` from several instruments' (a router that carries them all).

    Each instrument's rules, subjects and policies are kept as they are: a certificate
    bound to one instrument's keys gains nothing on another's.
    """
    merged: dict[str, Any] = {
        "enabled": True,
        "default_permission": "deny",
        "rules": [],
        "subjects": [],
        "policies": [],
    }
    for one in sections:
        for part in ("rules", "subjects", "policies"):
            merged[part].extend(one[part])
    return merged


# --- where a process may listen ---

_LOOPBACK_NAMES = ("localhost",)


def endpoint_is_loopback(endpoint: str) -> bool:
    """True when a ``<proto>/<host>:<port>`` endpoint binds to loopback only."""
    rest = endpoint.split("/", 1)[1] if "/" in endpoint else endpoint
    rest = rest.split("#", 1)[0]
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    host = host.strip("[]")
    if host in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name or interface: assume it reaches the network


def endpoint_is_secure(endpoint: str) -> bool:
    """True for an endpoint on an authenticated, encrypted protocol."""
    return endpoint.split("/", 1)[0] in SECURE_PROTOCOLS


def exposed_plain(endpoints: list[str]) -> list[str]:
    """The listen endpoints that reach beyond loopback without TLS."""
    return [e for e in endpoints if not endpoint_is_secure(e) and not endpoint_is_loopback(e)]


def key_holders(roster: RosterSettings, command: Command, sender: str) -> list[str]:
    """The certificate names the rules let use ``sender``'s key for ``command``."""
    names = []
    if sender in roster.masters and command is not Command.RESET:
        names.append(cert_name("master", sender))
    if sender in roster.operators and command in (Command.RESET, Command.ESTOP):
        names.append(cert_name("operator", sender))
    if sender in roster.stop_buttons and sender in roster.monitors and command is Command.ESTOP:
        names.append(cert_name("monitor", sender))
    return names


def estop_refusal(slave_config: dict[str, Any], identity: str, secure: bool) -> str | None:
    """Why ``identity`` may not estop under the slave's rules (``info.config``), or None.

    The slave's own ``[security]`` decides: it must run the profile, and its roster must
    bind the estop key of the identity's id to this very certificate (an operator, or a
    monitor listed in ``stop_buttons``). ``secure``: this process runs the profile too.
    """
    if not secure or not identity:
        return "this process holds no identity (the security profile: --certs DIR --identity NAME)"
    section_ = slave_config.get("security")
    if not isinstance(section_, dict) or section_.get("enabled") is not True:
        return "the slave does not run the security profile, so no identity is granted anything"
    raw = section_.get("roster")
    try:
        roster = RosterSettings(**{k: tuple(v) for k, v in dict(raw or {}).items()})
    except (TypeError, ValueError) as e:
        return f"the slave's roster is not one this version reads ({e})"
    ident = identity.split(".", 1)[1] if "." in identity else identity
    if identity not in key_holders(roster, Command.ESTOP, ident):
        return (
            f"the slave's access rules do not grant {identity} estop (an operator, or a "
            "monitor listed in stop_buttons, may)"
        )
    return None
