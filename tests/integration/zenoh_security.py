"""Test credentials and Zenoh session files for the secured vehicle (config/zenoh/).

Everything secret is generated into the test's directory: random passwords in a
``user:password`` dictionary file (mode 600) and, for mutual TLS, a throw-away CA and one
certificate per role made with the ``openssl`` command line (the ``cryptography`` package
is not installed here). The shipped JSON5 files are used as they are, with only their
paths, passwords and the vehicle namespace replaced (the adaptation config/zenoh/vehicle.json5
documents), so the tests exercise the files users install.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[2]
ZENOH_DIR = ROOT / "config" / "zenoh"
SHIPPED_NAMESPACE = "quad1"
SHIPPED_USERS_FILE = "/etc/companion/zenoh-users.txt"
SHIPPED_TLS_DIR = "/etc/companion/tls"
ROLES = ("ground", "mocap", "monitor")


def _private(path: Path, text: str) -> Path:
    """Write a secret file readable by its owner only (``chmod 600``)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(path, 0o600)
    return path


@dataclass(frozen=True)
class Credentials:
    users_file: Path
    passwords: dict[str, str]  # user -> password


def write_users(directory: Path, users: tuple[str, ...] = ROLES) -> Credentials:
    """A dictionary file with a fresh random password per user (mode 600)."""
    pw = {u: secrets.token_urlsafe(18) for u in users}
    path = _private(directory / "zenoh-users.txt", "".join(f"{u}:{p}\n" for u, p in pw.items()))
    return Credentials(path, pw)


def vehicle_config(directory: Path, creds: Credentials, namespace: str) -> Path:
    """config/zenoh/vehicle.json5 with the test's dictionary file and namespace."""
    text = (ZENOH_DIR / "vehicle.json5").read_text()
    assert SHIPPED_USERS_FILE in text
    text = text.replace(f'"{SHIPPED_USERS_FILE}"', json.dumps(str(creds.users_file)))
    text = text.replace(f'"{SHIPPED_NAMESPACE}/', f'"{namespace}/')
    path = directory / "vehicle.json5"
    path.write_text(text)
    return path


def client_config(directory: Path, template: str, user: str, password: str) -> Path:
    """A client template (ground.json5, mocap-bridge.json5) with the test's credentials
    (mode 600: it holds a password)."""
    text = (ZENOH_DIR / template).read_text()
    shipped_user = "ground" if template.startswith("ground") else "mocap"
    placeholder = f"CHANGE-ME-{shipped_user}-password"
    assert placeholder in text
    text = text.replace(f'user: "{shipped_user}"', f"user: {json.dumps(user)}")
    text = text.replace(f'"{placeholder}"', json.dumps(password))
    return _private(directory / f"{user}-{template}", text)


def peer(
    endpoint: str,
    *,
    user: str | None = None,
    password: str | None = None,
    tls: dict[str, str | bool] | None = None,
) -> zenoh.Config:
    """A (rogue or legitimate) client session connecting to ``endpoint``."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if user is not None:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    if password is not None:
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    for k, v in (tls or {}).items():
        c.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return c


# --- mutual TLS ------------------------------------------------------------------------------


def have_openssl() -> bool:
    return shutil.which("openssl") is not None


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@dataclass(frozen=True)
class Pki:
    dir: Path
    ca: Path

    def cert(self, cn: str) -> Path:
        return self.dir / f"{cn}.pem"

    def key(self, cn: str) -> Path:
        return self.dir / f"{cn}-key.pem"

    def client_tls(self, cn: str | None, ca: Path | None = None) -> dict[str, str | bool]:
        """The ``transport/link/tls`` keys of a client presenting ``cn``'s certificate."""
        out: dict[str, str | bool] = {"root_ca_certificate": str(ca or self.ca)}
        if cn is not None:
            out |= {
                "connect_certificate": str(self.cert(cn)),
                "connect_private_key": str(self.key(cn)),
                "enable_mtls": True,
            }
        return out


def make_pki(directory: Path, names: tuple[str, ...], *, ca_name: str = "ca") -> Pki:
    """A CA and, per name, an EC P-256 key and a certificate with CN=name signed by it
    (serverAuth + clientAuth, subjectAltName localhost / 127.0.0.1, valid 2 days). The
    same commands are in the README ("Securing the links")."""
    directory.mkdir(parents=True, exist_ok=True)
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl(
        "req", "-x509", *ec, "-keyout", f"{ca_name}-key.pem", "-out", f"{ca_name}.pem",
        "-days", "2", "-subj", f"/CN=companion-test-{ca_name}",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=directory,
    )  # fmt: skip
    ext = directory / "leaf.ext"
    ext.write_text(
        "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n"
    )
    for cn in names:
        _openssl(
            "req", *ec, "-keyout", f"{cn}-key.pem", "-out", f"{cn}.csr", "-subj", f"/CN={cn}",
            cwd=directory,
        )  # fmt: skip
        _openssl(
            "x509", "-req", "-in", f"{cn}.csr", "-CA", f"{ca_name}.pem",
            "-CAkey", f"{ca_name}-key.pem", "-CAcreateserial", "-out", f"{cn}.pem",
            "-days", "2", "-sha256", "-extfile", str(ext),
            cwd=directory,
        )  # fmt: skip
        os.chmod(directory / f"{cn}-key.pem", 0o600)
    os.chmod(directory / f"{ca_name}-key.pem", 0o600)
    return Pki(directory, directory / f"{ca_name}.pem")


def vehicle_tls_config(directory: Path, pki: Pki, namespace: str) -> Path:
    """config/zenoh/vehicle-tls.json5 with the test's CA, certificate and namespace."""
    text = (ZENOH_DIR / "vehicle-tls.json5").read_text()
    for shipped, real in (
        (f"{SHIPPED_TLS_DIR}/ca.pem", pki.ca),
        (f"{SHIPPED_TLS_DIR}/vehicle.pem", pki.cert("vehicle")),
        (f"{SHIPPED_TLS_DIR}/vehicle-key.pem", pki.key("vehicle")),
    ):
        assert f'"{shipped}"' in text, shipped
        text = text.replace(f'"{shipped}"', json.dumps(str(real)))
    text = text.replace(f'"{SHIPPED_NAMESPACE}/', f'"{namespace}/')
    path = directory / "vehicle-tls.json5"
    path.write_text(text)
    return path


def client_tls_config(directory: Path, pki: Pki, cn: str) -> Path:
    """A client session file presenting ``cn``'s certificate (what the commented TLS block
    of ground.json5 / mocap-bridge.json5 describes)."""
    conf = {
        "mode": "peer",
        "connect": {"endpoints": []},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": pki.client_tls(cn)}},
    }
    path = directory / f"{cn}-tls.json5"
    path.write_text(json.dumps(conf, indent=2))
    return path
