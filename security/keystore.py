"""A world's keystore, in the spirit of ROS 2's ``sros2``: a certificate authority, one enclave
per process, and the access-control rules of the world.

Layout of a keystore folder::

    world.json                the world's name, its number of agents, the identities
    ca.pem                    the certificate authority (every process trusts it)
    private/ca.key.pem        the CA's key (only to issue certificates: never deployed)
    acl.json                  the hub's access_control configuration
    mesh-acl.json             every peer's, for a world that meshes
    enclaves/<identity>/      everything one process needs, and nothing of anyone else's:
        cert.pem, key.pem     its certificate and private key
        ca.pem, acl.json, mesh-acl.json, world.json (naming the identity)

``--keystore`` takes the whole keystore (on a machine that runs the whole world) or one
enclave folder (a deployment: docker-compose.yml mounts each service's enclave only, so that a
compromised robot holds no one else's key and cannot issue certificates).

An identity is the common name of a certificate and the chunk of every key that process
writes (:mod:`protocol.keys`): ``coordinator``, ``agent-<k>``, ``viewer`` and ``hub``. Keys are
made with a maintained library (``cryptography``), never by shelling out, and private keys are
written readable by their owner only.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path

from karma_dmapf.protocol import keys
from karma_dmapf.security.acl import access_control, mesh_control

#: How long the certificates of a keystore are valid.
VALID_DAYS = 825
#: The names every certificate answers to (so that a process may connect by any of them).
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "hub", "coordinator")


class KeystoreError(ValueError):
    """A keystore that cannot be made or used, with the reason."""


@dataclass(frozen=True)
class Keystore:
    """A keystore on disk: a whole one, or one identity's enclave (``only`` names it)."""

    root: Path
    world: str
    agents: int
    only: str | None = None

    @property
    def ca(self) -> Path:
        """The certificate authority's certificate."""
        return self.root / "ca.pem"

    @property
    def acl(self) -> Path:
        """The hub's access-control configuration."""
        return self.root / "acl.json"

    @property
    def mesh_acl(self) -> Path:
        """A mesh peer's access-control configuration."""
        return self.root / "mesh-acl.json"

    def enclave(self, identity: str) -> tuple[Path, Path]:
        """(certificate, private key) of one identity."""
        if self.only is not None and identity != self.only:
            raise KeystoreError(f"{self.root} is the enclave of {self.only!r}, not of {identity!r}")
        d = self.root if self.only is not None else self.root / "enclaves" / identity
        cert, key = d / "cert.pem", d / "key.pem"
        if not (cert.is_file() and key.is_file()):
            raise KeystoreError(f"the keystore {self.root} has no enclave for {identity!r}")
        return cert, key

    def identities(self) -> list[str]:
        """Every identity with an enclave."""
        if self.only is not None:
            return [self.only]
        return sorted(p.name for p in (self.root / "enclaves").iterdir() if p.is_dir())


def load(root: str | os.PathLike) -> Keystore:
    """A keystore or an enclave made by :func:`create` (KeystoreError if it is neither)."""
    root = Path(root)
    try:
        meta = json.loads((root / "world.json").read_text(encoding="utf-8"))
        only = meta.get("identity")
        store = Keystore(root, keys.check_world(meta["world"]), int(meta["agents"]),
                         None if only is None else str(only))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise KeystoreError(f"{root} is not a karma keystore ({exc})") from None
    if not store.ca.is_file() or not store.acl.is_file():
        raise KeystoreError(f"the keystore {root} lacks its CA or its access-control file")
    return store


def create(root: str | os.PathLike, world: str, agents: int, hosts: tuple[str, ...] = DEFAULT_HOSTS,
           viewers: int = 1) -> Keystore:
    """Make a keystore for a world of ``agents`` agents (KeystoreError if the folder holds files)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    keys.check_world(world)
    if agents < 1:
        raise KeystoreError("a keystore needs at least one agent")
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise KeystoreError(f"{root} is not empty: a keystore is made in a new or empty folder")
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(x509.oid.NameOID.COMMON_NAME, f"karma {world} CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
          .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    names = [keys.HUB_NAME, keys.COORDINATOR_NAME] + [keys.identity(a) for a in range(1, agents + 1)]
    names += [keys.VIEWER_NAME if v == 0 else f"{keys.VIEWER_NAME}-{v + 1}" for v in range(viewers)]
    shared = {"ca.pem": ca.public_bytes(_pem()),
              "acl.json": json.dumps(access_control(world, agents, viewers), indent=1).encode(),
              "mesh-acl.json": json.dumps(mesh_control(world, agents, viewers), indent=1).encode()}
    for file, data in shared.items():
        _write(root / file, data)
    _write(root / "private" / "ca.key.pem", _key_bytes(ca_key), private=True)
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        alt = [x509.DNSName(name)] + [_san(h) for h in hosts]
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(x509.oid.NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=VALID_DAYS))
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                                                      x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        d = root / "enclaves" / name
        _write(d / "cert.pem", cert.public_bytes(_pem()))
        _write(d / "key.pem", _key_bytes(key), private=True)
        for file, data in shared.items():
            _write(d / file, data)
        _write(d / "world.json", json.dumps({"world": world, "agents": agents, "identity": name}, indent=1).encode())
    _write(root / "world.json", json.dumps({"world": world, "agents": agents, "identities": names}, indent=1).encode())
    return Keystore(root, world, agents)


def _pem():
    from cryptography.hazmat.primitives.serialization import Encoding

    return Encoding.PEM


def _key_bytes(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _san(host: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write(path: Path, data: bytes, private: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700 if private else 0o755)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
