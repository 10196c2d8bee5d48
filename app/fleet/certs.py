"""``uvd fleet certs``: a CA, router, robot and dashboard certificates, and the Zenoh JSON5
configs that use them (mutual TLS, access control), for tests and small sites.

Identities are certificate common names (Zenoh's ``cert_common_names`` ACL subjects):
``router``, ``dashboard`` and ``robot.<site>.<name>`` per robot. A site with its own PKI
issues certificates with these common names from its CA and uses :func:`router_config` /
:func:`client_config` (or the files written here) with its own paths.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError

NAME = re.compile(r"^[A-Za-z0-9_-]+$")
DASHBOARD_CN = "dashboard"
ROUTER_CN = "router"
#: the robot's keys, relative to ``uvd/<site>/<robot>``
ROBOT_KEYS = "uvd/{site}/{robot}/**"


def robot_cn(site: str, robot: str) -> str:
    return f"robot.{site}.{robot}"


def parse_robots(spec: str) -> list[tuple[str, str]]:
    """``site/name,site/name`` -> [(site, name), ...]; a bad entry is a ConfigError."""
    out: list[tuple[str, str]] = []
    for item in (s.strip() for s in spec.split(",")):
        parts = item.split("/")
        if len(parts) != 2 or not all(NAME.match(p) for p in parts):
            raise ConfigError(
                f"--robots {item!r}: each entry is site/name (letters, digits, - and _)"
            )
        if (parts[0], parts[1]) in out:
            raise ConfigError(f"--robots {item!r}: named twice")
        out.append((parts[0], parts[1]))
    if not out:
        raise ConfigError("--robots: name at least one site/name")
    return out


def access_control(robots: list[tuple[str, str]]) -> dict[str, Any]:
    """Zenoh 1.x ``access_control``: default deny; each robot may publish, declare
    queryables and its liveliness token, and reply, under its own ``uvd/<site>/<robot>/**``
    only, and receive queries there (and the subscriptions' declarations); the dashboard
    may subscribe to ``uvd/**`` and query (the abort queryable included) and receives
    everything under ``uvd/**``. Flows are the router's: ``ingress`` is what a client sends
    it, ``egress`` what it forwards to a client.
    """
    rules: list[dict[str, Any]] = [
        {
            "id": "dashboard-in",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": [
                "declare_subscriber",
                "query",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            "key_exprs": ["uvd/**"],
        },
        {
            "id": "dashboard-out",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
            "key_exprs": ["uvd/**"],
        },
    ]
    subjects: list[dict[str, Any]] = [{"id": "dashboard", "cert_common_names": [DASHBOARD_CN]}]
    policies: list[dict[str, Any]] = [
        {"id": "dashboard", "rules": ["dashboard-in", "dashboard-out"], "subjects": ["dashboard"]}
    ]
    for site, robot in robots:
        rid = f"{site}.{robot}"
        keys = [ROBOT_KEYS.format(site=site, robot=robot)]
        rules += [
            {
                "id": f"robot-in.{rid}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put", "delete", "declare_queryable", "liveliness_token", "reply"],
                "key_exprs": keys,
            },
            {
                "id": f"robot-out.{rid}",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["query"],
                "key_exprs": keys,
            },
            {
                # the dashboard's subscriptions (``uvd/*/*/status``: wider than the robot's
                # keys), declared to the robot: without them its publishers see no
                # subscriber and send nothing. It learns only that someone listens.
                "id": f"robot-subs.{rid}",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["declare_subscriber"],
                "key_exprs": ["uvd/**"],
            },
        ]
        subjects.append({"id": f"robot.{rid}", "cert_common_names": [robot_cn(site, robot)]})
        policies.append(
            {
                "id": f"robot.{rid}",
                "rules": [f"robot-in.{rid}", f"robot-out.{rid}", f"robot-subs.{rid}"],
                "subjects": [f"robot.{rid}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    listen: list[str], ca: Path, cert: Path, key: Path, robots: list[tuple[str, str]]
) -> dict[str, Any]:
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(ca),
                    "listen_certificate": str(cert),
                    "listen_private_key": str(key),
                    "enable_mtls": True,
                }
            }
        },
        "access_control": access_control(robots),
    }


def client_config(connect: list[str], ca: Path, cert: Path, key: Path) -> dict[str, Any]:
    return {
        "mode": "client",
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(ca),
                    "connect_certificate": str(cert),
                    "connect_private_key": str(key),
                    "enable_mtls": True,
                }
            }
        },
    }


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def make_certs(
    out: Path,
    robots: list[tuple[str, str]],
    router_hosts: list[str],
    listen: list[str],
    connect: list[str],
    days: int = 825,
) -> list[Path]:
    """Writes ca.pem, {router,dashboard,robot.<site>.<name>}.{pem,key} and router.json5,
    dashboard.json5, robot.<site>.<name>.json5 under ``out``. Returns the written paths."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out}: cannot be created ({e.strerror})") from None
    if not os.access(out, os.W_OK):
        raise ConfigError(f"--out {out}: not writable")
    out = out.resolve()
    now = dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)

    def name(cn: str) -> x509.Name:
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "uvd fleet"),
                x509.NameAttribute(NameOID.COMMON_NAME, cn),
            ]
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(name("uvd fleet CA"))
        .issuer_name(name("uvd fleet CA"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    written: list[Path] = []
    pem = serialization.Encoding.PEM

    def save(stem: str, key: Any, cert: Any) -> tuple[Path, Path]:
        cp, kp = out / f"{stem}.pem", out / f"{stem}.key"
        cp.write_bytes(cert.public_bytes(pem))
        _write_private(
            kp,
            key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
        )
        written.extend([cp, kp])
        return cp, kp

    ca_path = out / "ca.pem"
    ca_path.write_bytes(ca_cert.public_bytes(pem))
    written.append(ca_path)
    _write_private(
        out / "ca.key",
        ca_key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
    )
    written.append(out / "ca.key")

    def issue(cn: str, server: bool) -> tuple[Path, Path]:
        key = ec.generate_private_key(ec.SECP256R1())
        sans: list[x509.GeneralName] = [x509.DNSName(cn)]
        if server:
            for h in router_hosts:
                try:
                    sans.append(x509.IPAddress(ipaddress.ip_address(h)))
                except ValueError:
                    sans.append(x509.DNSName(h))
        usage = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] * server)
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        return save(cn, key, cert)

    def config(stem: str, conf: dict[str, Any]) -> None:
        p = out / f"{stem}.json5"
        p.write_text(json.dumps(conf, indent=2) + "\n")
        written.append(p)

    rc, rk = issue(ROUTER_CN, server=True)
    config("router", router_config(listen, ca_path, rc, rk, robots))
    dc, dk = issue(DASHBOARD_CN, server=False)
    config("dashboard", client_config(connect, ca_path, dc, dk))
    for site, robot in robots:
        cn = robot_cn(site, robot)
        c, k = issue(cn, server=False)
        config(cn, client_config(connect, ca_path, c, k))
    return written
