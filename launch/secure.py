"""``zfleet run --secure``: mutual TLS with one certificate per role, and a router ACL.

:class:`SecureFleet` writes into ``<run>/secure/``: a throw-away CA, the router's certificate
(SAN ``localhost``, ``127.0.0.1`` and any extra names), one client certificate per principal
(CN ``world``, ``agent-<id>``, ``observer``; see :mod:`zfleet.middleware.fleet.acl`), the router's
zenoh config (TLS listen + ``access_control``) and one client config per principal. Certificates
are made with the ``openssl`` command line (the ``cryptography`` package is not a dependency).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zfleet.middleware.dds.session import DEFAULT_HOST, free_port
from zfleet.middleware.fleet.acl import (
    OBSERVER_CN,
    WORLD_CN,
    Principal,
    access_control,
    agent_cn,
    fleet_principals,
)
from zfleet.middleware.fleet.keys import FleetKeys

from .errors import UsageError

DAYS = 30


class SecureSetupError(UsageError):
    """Certificates or configs could not be made (no openssl, bad endpoint)."""


def _openssl(*args: str) -> None:
    r = subprocess.run(["openssl", *args], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise SecureSetupError(f"openssl {args[0]} failed: {r.stderr.strip()[-400:]}")


def make_ca(out: Path, cn: str = "zfleet run CA") -> tuple[Path, Path]:
    """A self-signed EC P-256 CA in ``out``: (ca.pem, ca-key.pem)."""
    if shutil.which("openssl") is None:
        raise SecureSetupError("--secure needs the openssl command line")
    out.mkdir(parents=True, exist_ok=True)
    cert, key = out / "ca.pem", out / "ca-key.pem"
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-sha256",
        "-days",
        str(DAYS),
        "-subj",
        f"/CN={cn}",
        "-keyout",
        str(key),
        "-out",
        str(cert),
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
    )
    os.chmod(key, 0o600)
    return cert, key


def issue(
    out: Path,
    name: str,
    cn: str,
    ca: tuple[Path, Path],
    *,
    server: bool = False,
    sans: Sequence[str] = (),
) -> tuple[Path, Path]:
    """A certificate ``<name>.pem`` + ``<name>-key.pem`` for ``CN=cn`` signed by ``ca``."""
    cert, key = out / f"{name}.pem", out / f"{name}-key.pem"
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        _openssl(
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-sha256",
            "-subj",
            f"/CN={cn}",
            "-keyout",
            str(key),
            "-out",
            str(csr),
        )
        usage = "serverAuth,clientAuth" if server else "clientAuth"
        san = ",".join(sans) if sans else f"DNS:{cn}"
        ext.write_text(
            "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
            f"extendedKeyUsage={usage}\nsubjectAltName={san}\n"
        )
        _openssl(
            "x509",
            "-req",
            "-sha256",
            "-days",
            str(DAYS),
            "-in",
            str(csr),
            "-CA",
            str(ca[0]),
            "-CAkey",
            str(ca[1]),
            "-CAserial",
            str(Path(tmp) / "ca.srl"),
            "-CAcreateserial",
            "-extfile",
            str(ext),
            "-out",
            str(cert),
        )
    os.chmod(key, 0o600)
    return cert, key


def _write_json5(path: Path, doc: dict[str, Any], comment: str) -> Path:
    path.write_text(f"// {comment}\n{json.dumps(doc, indent=1)}\n")
    return path


@dataclass
class SecureFleet:
    """The certificates, router config and per-principal client configs of one secure run."""

    folder: Path
    listen: list[str]
    router_config: Path
    client_configs: dict[str, Path] = field(default_factory=dict)  # CN -> config file
    principals: list[Principal] = field(default_factory=list)

    @classmethod
    def create(
        cls,
        folder: Path,
        fleet: str,
        agent_ids: Iterable[str],
        listen: Sequence[str] = (),
        observers: Sequence[str] = (OBSERVER_CN,),
        extra_sans: Sequence[str] = (),
        mtls: bool = True,
        external: Iterable[str] = (),
    ) -> SecureFleet:
        """Make the CA, certificates and configs in ``folder`` for fleet ``fleet``
        (``external``: the leaders the DDS bridge may drive)."""
        endpoints = list(listen) or [f"tls/{DEFAULT_HOST}:{free_port()}"]
        bad = [ep for ep in endpoints if not ep.startswith(("tls/", "quic/"))]
        if bad:
            raise SecureSetupError(f"--secure needs tls/ (or quic/) endpoints, got {bad}")
        folder.mkdir(parents=True, exist_ok=True)
        keys = FleetKeys(fleet)
        principals = fleet_principals(keys, agent_ids, observers, external=external)
        ca = make_ca(folder)
        sans = ["DNS:router", "DNS:localhost", f"IP:{DEFAULT_HOST}", *extra_sans]
        rcert, rkey = issue(folder, "router", "router", ca, server=True, sans=sans)
        router_doc = {
            "transport": {
                "link": {
                    "tls": {
                        "root_ca_certificate": str(ca[0]),
                        "listen_certificate": str(rcert),
                        "listen_private_key": str(rkey),
                        "enable_mtls": mtls,
                    }
                }
            },
            "access_control": access_control(keys, principals),
        }
        router_cfg = _write_json5(
            folder / "zenoh-router.json5",
            router_doc,
            f"zfleet --secure router of fleet {fleet!r}: mTLS + ACL",
        )
        configs: dict[str, Path] = {}
        for p in principals:
            cert, key = issue(folder, p.name, p.name, ca)
            doc = {
                "transport": {
                    "link": {
                        "tls": {
                            "root_ca_certificate": str(ca[0]),
                            "connect_certificate": str(cert),
                            "connect_private_key": str(key),
                            "enable_mtls": mtls,
                            "verify_name_on_connect": True,
                        }
                    }
                }
            }
            configs[p.name] = _write_json5(
                folder / f"zenoh-{p.name}.json5", doc, f"zfleet --secure client {p.name} ({p.role})"
            )
        return cls(folder, endpoints, router_cfg, configs, principals)

    def config_for(self, child: str) -> Path:
        """The client config of a launcher child: ``world``, a vehicle id, or an observer."""
        if child == WORLD_CN:
            return self.client_configs[WORLD_CN]
        cn = agent_cn(child)
        if cn in self.client_configs:
            return self.client_configs[cn]
        return self.client_configs.get(child, self.client_configs[OBSERVER_CN])

    def child_args(self, child: str) -> list[str]:
        """Extra ``zfleet`` argv of a launcher child: ``--zenoh-config <its config>``."""
        return ["--zenoh-config", str(self.config_for(child))]


def for_scenario(sc: Any, out_dir: Path, listen: Sequence[str] = ()) -> SecureFleet:
    """A :class:`SecureFleet` for a launch scenario, in ``<out_dir>/secure``."""
    return SecureFleet.create(
        out_dir / "secure",
        str(sc.fleet),
        [v.id for v in sc.vehicles],
        listen,
        external=[v.id for v in sc.vehicles if v.external],
    )
