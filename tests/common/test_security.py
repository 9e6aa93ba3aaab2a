"""The security profile's pure parts: names, the TLS section, the rules, where one may listen."""

from __future__ import annotations

import functools
import json
import os
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import ConfigError
from flexbridge.common.keys import Keys
from flexbridge.common.security import (
    Profile,
    RosterSettings,
    SecuritySettings,
    acl_section,
    cert_name,
    endpoint_is_loopback,
    exposed_plain,
    key_holders,
    profile_for,
    tls_section,
)
from flexbridge.common.session import build_config
from flexbridge.common.states import Command
from flexbridge.tools import certs

ROSTER = RosterSettings(masters=("m1", "m2"), operators=("or1",), monitors=("nurse",))


def test_certificate_names_bind_role_and_id() -> None:
    assert cert_name("master", "m1") == "master.m1"
    assert cert_name("slave", "lap1") == "slave.lap1"
    with pytest.raises(ValueError, match="role"):
        cert_name("admin", "x")
    with pytest.raises(ValueError, match="id"):
        cert_name("master", "a/b")


def test_certs_makes_a_ca_and_leaves_with_private_keys_0600(tmp_path: Path) -> None:
    ca = certs.init_ca(tmp_path)
    path = certs.issue(tmp_path, "slave", "lap1", ["127.0.0.1", "pi.local"])
    for key in (tmp_path / "ca.key", tmp_path / "slave.lap1.key"):
        assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "slave.lap1"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "pi.local" in san.get_values_for_type(x509.DNSName)
    issuer = x509.load_pem_x509_certificate(ca.read_bytes())
    cert.verify_directly_issued_by(issuer)  # raises if the CA did not sign it
    with pytest.raises(certs.CertError, match="never overwrites"):
        certs.issue(tmp_path, "slave", "lap1")
    with pytest.raises(certs.CertError, match="never overwrites"):
        certs.init_ca(tmp_path)
    with pytest.raises(certs.CertError, match="no CA here"):
        certs.issue(tmp_path / "elsewhere", "master", "m1")
    assert any("slave.lap1; hosts 127.0.0.1, pi.local" in line for line in certs.describe(tmp_path))


@pytest.mark.process
def test_a_slaves_certificate_keeps_the_loopback_names_beside_its_hosts(tmp_path: Path) -> None:
    """The step-1 certificate of docs/network.md still lets a tool on the Pi use 127.0.0.1."""
    cli = [sys.executable, "-m", "flexbridge.tools", "certs"]
    run = functools.partial(subprocess.run, capture_output=True, text=True, timeout=60)
    assert run([*cli, "init", "--dir", str(tmp_path)]).returncode == 0
    hosts = ["--host", "pi.local", "--host", "192.168.1.20"]
    assert run([*cli, "issue", "--dir", str(tmp_path), "slave", "lap1", *hosts]).returncode == 0
    cert = x509.load_pem_x509_certificate((tmp_path / "slave.lap1.pem").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "pi.local"]
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == [
        "127.0.0.1",
        "::1",
        "192.168.1.20",
    ]


def test_no_router_is_granted_the_instruments_keys_unless_the_roster_names_it() -> None:
    keys = Keys()
    names = [
        c
        for s in acl_section(keys, RosterSettings(), slave_behind=False)["subjects"]
        for c in s["cert_common_names"]
    ]
    assert not any(n.startswith("router.") for n in names)
    named = acl_section(keys, RosterSettings(routers=("edge",)), slave_behind=False)
    assert _allowed(named, "router.edge", "ingress", "put") == {f"{keys.base}/**"}


def test_the_tls_section_names_the_three_files_and_turns_mtls_on(tmp_path: Path) -> None:
    certs.init_ca(tmp_path)
    certs.issue(tmp_path, "master", "m1")
    tls = tls_section(SecuritySettings(enabled=True, certs_dir=str(tmp_path)), "master.m1")
    assert tls["enable_mtls"] is True
    assert tls["root_ca_certificate"] == str(tmp_path / "ca.pem")
    assert tls["connect_certificate"] == str(tmp_path / "master.m1.pem")
    with pytest.raises(ConfigError, match=r"master\.m2\.pem, .*master\.m2\.key: no such file"):
        tls_section(SecuritySettings(enabled=True, certs_dir=str(tmp_path)), "master.m2")
    with pytest.raises(ConfigError, match=r"needs security\.certs_dir"):
        tls_section(SecuritySettings(enabled=True), "master.m1")


def _rules_of(acl: dict[str, Any], cn: str) -> list[dict[str, Any]]:
    subjects = [s["id"] for s in acl["subjects"] if cn in s["cert_common_names"]]
    ids = {r for p in acl["policies"] if set(p["subjects"]) & set(subjects) for r in p["rules"]}
    return [r for r in acl["rules"] if r["id"] in ids]


def _allowed(acl: dict[str, Any], cn: str, flow: str, message: str) -> set[str]:
    return {
        k
        for r in _rules_of(acl, cn)
        if flow in r["flows"] and message in r["messages"]
        for k in r["key_exprs"]
    }


def test_the_rules_give_each_identity_its_own_keys_and_nothing_else() -> None:
    keys = Keys()
    acl = acl_section(keys, ROSTER, slave_behind=False)
    assert acl["default_permission"] == "deny"
    b = keys.base
    assert _allowed(acl, "master.m1", "ingress", "put") == {
        f"{b}/servo_jv/m1",
        f"{b}/link/pong/m1",  # its answers to the slave's probes
        f"{b}/link/quality/m1",  # its view of the link
    }
    assert _allowed(acl, "master.m1", "ingress", "liveliness_token") == {f"{b}/alive/master/m1"}
    assert _allowed(acl, "master.m1", "ingress", "query") == {
        f"{b}/state_command/m1",
        f"{b}/safety/estop/m1",
        f"{b}/teleop/set_scale/m1",  # the motion scale, its own while it owns TELEOP
        f"{b}/info",
    }
    assert _allowed(acl, "operator.or1", "ingress", "query") == {
        f"{b}/safety/reset/or1",
        f"{b}/safety/estop/or1",
        f"{b}/info",
    }
    assert _allowed(acl, "monitor.nurse", "ingress", "put") == set()
    assert _allowed(acl, "monitor.nurse", "ingress", "query") == {f"{b}/info"}
    assert _allowed(acl, "monitor.nurse", "ingress", "liveliness_token") == {
        f"{b}/alive/monitor/nurse"
    }
    # a monitor receives state and the link's views, never another master's commands
    assert f"{b}/servo_jv/m1" not in _allowed(acl, "monitor.nurse", "egress", "put")
    assert f"{b}/link/pong/m1" not in _allowed(acl, "monitor.nurse", "egress", "put")
    assert f"{b}/link/quality/*" in _allowed(acl, "monitor.nurse", "egress", "put")
    assert f"{b}/link/ping" in _allowed(acl, "master.m1", "egress", "put")
    # on the slave itself its own traffic is local; a peer with its certificate (a twin)
    # may exchange the slave tokens only, so that the twin check sees it
    presence = {f"{b}/alive/slave/**"}
    assert _allowed(acl, "slave.lap1", "ingress", "liveliness_token") == presence
    assert _allowed(acl, "slave.lap1", "egress", "liveliness_token") == presence
    for message in ("put", "query", "declare_subscriber", "declare_queryable"):
        assert _allowed(acl, "slave.lap1", "ingress", message) == set()
    behind = acl_section(keys, ROSTER, slave_behind=True)
    assert _allowed(behind, "slave.lap1", "ingress", "put") == {f"{b}/**"}


def test_zenoh_accepts_the_rules_it_is_given() -> None:
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl_section(Keys(), ROSTER, slave_behind=True)))
    assert json.loads(conf.get_json("access_control/enabled")) is True


def test_the_audit_names_the_certificates_that_can_use_a_key() -> None:
    assert key_holders(ROSTER, Command.ENABLE, "m1") == ["master.m1"]
    assert key_holders(ROSTER, Command.RESET, "or1") == ["operator.or1"]
    assert key_holders(ROSTER, Command.RESET, "m1") == []
    assert key_holders(ROSTER, Command.ENABLE, "stranger") == []


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:1", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("udp/10.0.0.1:7447", False),
        ("tcp/pi.local:7447", False),
        ("tcp/127.0.0.1:7447#iface=eth0", True),
    ],
)
def test_loopback_is_told_apart(endpoint: str, loopback: bool) -> None:
    assert endpoint_is_loopback(endpoint) is loopback


def test_only_plain_endpoints_beyond_loopback_are_exposed() -> None:
    assert exposed_plain(["tls/0.0.0.0:7447", "tcp/127.0.0.1:1", "quic/[::]:1"]) == []
    assert exposed_plain(["tcp/0.0.0.0:7447"]) == ["tcp/0.0.0.0:7447"]


def test_security_on_needs_tls_endpoints_and_defaults_become_tls(tmp_path: Path) -> None:
    certs.init_ca(tmp_path)
    certs.issue(tmp_path, "slave", "lap1")
    sec = SecuritySettings(enabled=True, certs_dir=str(tmp_path))
    profile = profile_for(sec, "slave", "lap1", Keys(), ROSTER)
    conf = build_config(ZenohSettings(), "slave", profile)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    with pytest.raises(ConfigError, match="is not TLS"):
        build_config(ZenohSettings(listen=("tcp/127.0.0.1:7447",)), "slave", profile)
    build_config(ZenohSettings(listen=("tls/0.0.0.0:7447",)), "slave", profile)  # secure: fine


def test_a_users_tls_file_is_never_silently_replaced(tmp_path: Path) -> None:
    certs.init_ca(tmp_path)
    certs.issue(tmp_path, "master", "m1")
    own = tmp_path / "z.json5"
    own.write_text(
        '{ transport: { link: { tls: { root_ca_certificate: "'
        + str(tmp_path / "ca.pem")
        + '" } } } }'
    )
    # the file's TLS is kept as it is when the profile is off
    conf = build_config(ZenohSettings(config_file=str(own), connect=("tls/127.0.0.1:1",)), "master")
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == str(
        tmp_path / "ca.pem"
    )
    on = Profile(SecuritySettings(enabled=True, certs_dir=str(tmp_path)), "master.m1")
    with pytest.raises(ConfigError, match="set TLS in one place"):
        build_config(
            ZenohSettings(config_file=str(own), connect=("tls/127.0.0.1:1",)), "master", on
        )


def test_a_stop_button_monitor_may_estop_and_nothing_more() -> None:
    keys = Keys()
    b = keys.base
    roster = RosterSettings(monitors=("nurse", "desk"), stop_buttons=("desk",))
    acl = acl_section(keys, roster, slave_behind=False)
    assert _allowed(acl, "monitor.desk", "ingress", "query") == {
        f"{b}/info",
        f"{b}/safety/estop/desk",
    }
    assert _allowed(acl, "monitor.nurse", "ingress", "query") == {f"{b}/info"}
    assert key_holders(roster, Command.ESTOP, "desk") == ["monitor.desk"]
    assert key_holders(roster, Command.RESET, "desk") == []
