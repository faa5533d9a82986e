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
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from karma_dmapf.protocol import keys
from karma_dmapf.security.acl import access_control, mesh_control

#: How long the certificates of a keystore are valid.
VALID_DAYS = 825
#: The names every certificate answers to (so that a process may connect by any of them).
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "hub", "coordinator")
#: The most agents a keystore is made for. The largest world the project runs is 600 agents (the
#: warehouse profile, in karma-sim); over processes, 100. Every enclave carries the mesh's rules,
#: which name every other member, so a keystore grows with the square of its members: measured,
#: 200 agents make 0.3 GB in all; at 1 000 the mesh rules are 31 MB, copied into each of 1 000
#: enclaves (31 GB). 10 000 would be terabytes: no world anyone can run (and create() also refuses
#: a keystore the disk has no room for, before writing any of it).
MAX_AGENTS = 1000
#: The most viewer identities: a viewer only watches, and each one is one more member in every rule.
MAX_VIEWERS = 100
#: The most further host names per certificate: each is in every certificate, which every TLS
#: handshake sends, and a few dozen name every machine a deployment reaches the hub by.
MAX_HOSTS = 64
#: The longest host name DNS allows.
MAX_HOST_LENGTH = 253
#: The largest certificate or key file read at start: a PEM certificate of this keystore is under
#: 1 KB, so anything near this is not one (and is not read whole into memory).
MAX_PEM_BYTES = 1 << 20
_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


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
        if not d.is_dir():
            raise KeystoreError(f"the keystore {self.root} has no enclave for {identity!r} ({d} is missing)")
        cert, key = d / "cert.pem", d / "key.pem"
        for path in (cert, key):  # the file by name: the user has to know which one to restore
            if not path.is_file():
                raise KeystoreError(f"{path} is {'not a file' if path.exists() else 'missing'}: the enclave of "
                                    f"{identity!r} needs its certificate and private key")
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
        if not 1 <= store.agents <= MAX_AGENTS:
            raise ValueError(f"{store.agents} agents")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise KeystoreError(f"{root} is not a karma keystore ({exc})") from None
    for path, what in ((store.ca, "CA"), (store.acl, "access-control file")):
        if not path.is_file():
            raise KeystoreError(f"{path} is {'not a file' if path.exists() else 'missing'}: "
                                f"the keystore {root} lacks its {what}")
    return store


def check_enclave(cert_path: Path, key_path: Path, ca_path: Path, identity: str | None = None,
                  now: dt.datetime | None = None) -> None:
    """Refuse (KeystoreError naming the file) a certificate, key or CA that TLS would refuse at connect time."""
    from cryptography.exceptions import InvalidSignature

    now = now or dt.datetime.now(dt.UTC)
    ca = _certificate(ca_path, now)
    try:
        is_ca = ca.extensions.get_extension_for_class(_x509().BasicConstraints).value.ca
    except _x509().ExtensionNotFound:
        is_ca = False
    if not is_ca:
        raise KeystoreError(f"{ca_path} is not the certificate of a certificate authority")
    cert = _certificate(cert_path, now)
    try:
        # the issuer's name and the signature under the CA's public key: a certificate of another
        # keystore of the same world has the same issuer name, so only the signature tells
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise KeystoreError(f"{cert_path} was not signed by the CA of {ca_path} (a certificate of another "
                            "keystore?)") from None
    key = _private_key(key_path)
    if _spki(key.public_key()) != _spki(cert.public_key()):
        raise KeystoreError(f"{key_path} is not the private key of {cert_path}")
    if identity is not None:
        names = [a.value for a in cert.subject.get_attributes_for_oid(_x509().oid.NameOID.COMMON_NAME)]
        if names != [identity]:  # the hub's access control knows a process by this name only
            raise KeystoreError(f"{cert_path} is the certificate of {', '.join(map(str, names)) or 'no one'}, "
                                f"not of {identity!r}")


def _x509():
    from cryptography import x509

    return x509


def _pem_file(path: Path, what: str) -> bytes:
    """The bytes of a PEM file, or KeystoreError saying why there are none."""
    try:
        size = path.stat().st_size
        if not path.is_file():
            raise KeystoreError(f"{path} is not a file: {what} expected")
        if size > MAX_PEM_BYTES:
            raise KeystoreError(f"{path} is {size} bytes: not {what}")
        return path.read_bytes()
    except FileNotFoundError:
        raise KeystoreError(f"{path} is missing: {what} expected") from None
    except OSError as exc:
        raise KeystoreError(f"{path} cannot be read: {exc.strerror or exc}") from None


def _certificate(path: Path, now: dt.datetime):
    """A PEM certificate that is valid at ``now``, or KeystoreError naming the file."""
    data = _pem_file(path, "a PEM certificate")
    if b"-----BEGIN CERTIFICATE-----" not in data:
        raise KeystoreError(f"{path} is not a PEM certificate")
    try:
        cert = _x509().load_pem_x509_certificate(data)
    except ValueError:
        raise KeystoreError(f"{path} is a corrupt PEM certificate") from None
    if now < cert.not_valid_before_utc:
        raise KeystoreError(f"{path} is not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")
    if now > cert.not_valid_after_utc:
        raise KeystoreError(f"{path} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    return cert


def _private_key(path: Path):
    """An unencrypted PEM private key, or KeystoreError naming the file."""
    from cryptography.exceptions import UnsupportedAlgorithm
    from cryptography.hazmat.primitives import serialization

    data = _pem_file(path, "a PEM private key")
    if b"PRIVATE KEY-----" not in data:
        raise KeystoreError(f"{path} is not a PEM private key")
    try:
        return serialization.load_pem_private_key(data, password=None)
    except TypeError:  # the processes start unattended: nobody would type a passphrase
        raise KeystoreError(f"{path} is an encrypted private key: the processes need it unencrypted") from None
    except (ValueError, UnsupportedAlgorithm):
        raise KeystoreError(f"{path} is a corrupt PEM private key") from None


def _spki(public_key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return public_key.public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)


def check_counts(agents: int, viewers: int = 1, hosts: tuple[str, ...] = ()) -> None:
    """Refuse (KeystoreError) counts and host names no keystore should be made for."""
    if not 1 <= agents <= MAX_AGENTS:
        raise KeystoreError(f"a keystore is made for 1 to {MAX_AGENTS} agents, not {agents}")
    if not 1 <= viewers <= MAX_VIEWERS:
        raise KeystoreError(f"a keystore is made for 1 to {MAX_VIEWERS} viewers, not {viewers}")
    extra = [h for h in dict.fromkeys(hosts) if h not in DEFAULT_HOSTS]
    if len(extra) > MAX_HOSTS:
        raise KeystoreError(f"at most {MAX_HOSTS} further host names, not {len(extra)}")
    for host in extra:
        try:
            ipaddress.ip_address(host)
            continue
        except ValueError:
            pass
        if len(host) > MAX_HOST_LENGTH or not _HOST.match(host):
            raise KeystoreError(f"{host[:60]!r}{'...' if len(host) > 60 else ''} is neither a host name nor an "
                                "IP address")


def create(root: str | os.PathLike, world: str, agents: int, hosts: tuple[str, ...] = DEFAULT_HOSTS,
           viewers: int = 1) -> Keystore:
    """Make a keystore for a world of ``agents`` agents (KeystoreError if the folder holds files)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    keys.check_world(world)
    check_counts(agents, viewers, hosts)
    hosts = tuple(dict.fromkeys(hosts))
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
    _check_room(root, (len(names) + 1) * (sum(map(len, shared.values())) + 4096))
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


def _check_room(root: Path, need: int) -> None:
    """Refuse a keystore the disk cannot hold, before the first file (not a half-written one at ENOSPC)."""
    probe = root
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = shutil.disk_usage(probe).free
    except OSError:
        return  # nothing to measure by: the writing will say what goes wrong
    if need > free:
        raise KeystoreError(f"the keystore would take {need / 1e9:.1f} GB and {probe} has {free / 1e9:.1f} GB free")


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
