"""The keystore: one certificate per identity, signed by the world's CA; enclaves that can be
deployed alone; and one clear line for everything wrong with one."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shutil
import stat
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from karma_dmapf.cli.zenoh import zenoh_config
from karma_dmapf.security.acl import access_control, mesh_control
from karma_dmapf.security.cli import main as keystore_main
from karma_dmapf.security.keystore import VALID_DAYS, KeystoreError, check_counts, check_enclave, create, load


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return create(tmp_path_factory.mktemp("ks") / "keys", "demo", 3, viewers=2)


def test_every_identity_has_a_certificate_of_the_worlds_ca_naming_it(store):
    ca = x509.load_pem_x509_certificate(store.ca.read_bytes())
    assert store.identities() == ["agent-1", "agent-2", "agent-3", "coordinator", "hub", "viewer", "viewer-2"]
    for name in store.identities():
        cert_path, key_path = store.enclave(name)
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        assert cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value == name
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        assert stat.S_IMODE(key_path.stat().st_mode) == 0o600  # private keys: the owner only
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert name in sans.get_values_for_type(x509.DNSName) and "hub" in sans.get_values_for_type(x509.DNSName)


def test_an_enclave_holds_what_its_process_needs_and_no_one_elses_key(store):
    enclave = store.root / "enclaves" / "agent-2"
    assert sorted(p.name for p in enclave.iterdir()) == ["acl.json", "ca.pem", "cert.pem", "key.pem", "mesh-acl.json",
                                                         "world.json"]
    alone = load(enclave)
    assert (alone.world, alone.agents, alone.identities()) == ("demo", 3, ["agent-2"])
    assert alone.enclave("agent-2")[1] == enclave / "key.pem"
    with pytest.raises(KeystoreError, match="enclave of 'agent-2', not of 'agent-3'"):
        alone.enclave("agent-3")
    assert not any("private" in str(p) for p in store.root.joinpath("enclaves").rglob("*"))


def _args(keystore, world="demo", **kw):
    base = dict(mode="client", multicast_scouting=False, no_gossip=False, listen=[], connect=["tls/127.0.0.1:7447"],
                lease_ms=None, cfg=[], keystore=str(keystore), world=world, insecure=False)
    return argparse.Namespace(**(base | kw))


@pytest.mark.processes
def test_a_process_secures_its_session_with_its_enclave_or_says_why_not(store):
    conf = zenoh_config(_args(store.root / "enclaves" / "agent-1"), identity="agent-1")
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and tls["connect_certificate"].endswith("agent-1/cert.pem")
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    with pytest.raises(ValueError, match="not of 'agent-2'"):
        zenoh_config(_args(store.root / "enclaves" / "agent-1"), identity="agent-2")
    with pytest.raises(ValueError, match="for world 'demo', not 'other'"):
        zenoh_config(_args(store.root, world="other"), identity="agent-1")
    with pytest.raises(ValueError, match="tls/ only"):
        zenoh_config(_args(store.root, connect=["tcp/127.0.0.1:7447"]), identity="agent-1")
    with pytest.raises(ValueError, match="not a karma keystore"):
        zenoh_config(_args(store.root / "enclaves"), identity="agent-1")


def test_the_hubs_rules_let_each_identity_write_only_the_keys_it_uses():
    acl = access_control("demo", 2)
    writes = {r["id"]: r["key_exprs"] for r in acl["rules"] if " writes (" in r["id"]}
    assert writes == {
        "coordinator writes (put)": ["karma/demo/coordinator/all", "karma/demo/coordinator/to/agent-$*",
                                     "karma/demo/coordinator/events"],
        "coordinator writes (serve)": ["karma/demo/coordinator/start", "karma/demo/coordinator/history"],
        "coordinator writes (token)": ["karma/demo/coordinator/alive"],
        "agent-1 writes (put)": ["karma/demo/agent-1/all", "karma/demo/agent-1/to/coordinator",
                                 "karma/demo/agent-1/to/agent-$*"],
        "agent-1 writes (serve)": ["karma/demo/agent-1/traj"], "agent-1 writes (token)": ["karma/demo/agent-1/alive"],
        "agent-2 writes (put)": ["karma/demo/agent-2/all", "karma/demo/agent-2/to/coordinator",
                                 "karma/demo/agent-2/to/agent-$*"],
        "agent-2 writes (serve)": ["karma/demo/agent-2/traj"], "agent-2 writes (token)": ["karma/demo/agent-2/alive"],
    }  # a viewer writes nothing
    never = {r["id"]: (r["permission"], r["key_exprs"]) for r in acl["rules"] if r["id"].endswith("never writes")}
    assert never == {"agent-1 never writes": ("deny", ["karma/demo/agent-1/to/agent-1"]),
                     "agent-2 never writes": ("deny", ["karma/demo/agent-2/to/agent-2"])}
    viewer = next(p for p in acl["policies"] if p["subjects"] == ["viewer"])
    assert viewer["rules"] == ["viewer subscribes", "viewer reads"]
    assert acl["default_permission"] == "deny"
    reads = {r["id"].split()[0]: r["key_exprs"] for r in acl["rules"] if r["id"].endswith(" reads")}
    assert reads["agent-1"] == ["karma/demo/*/to/agent-1", "karma/demo/*/all"]
    # a query must reach the queryable that answers it (without this no query of a secured world had an answer)
    egress = next(r for r in acl["rules"] if r["id"] == "members get answers and presence")
    assert "query" in egress["messages"]


def test_every_channel_a_role_sends_a_message_on_is_one_its_rules_let_it_write():
    from karma_dmapf.protocol import keys
    from karma_dmapf.protocol.checks import SENDS
    from karma_dmapf.security.acl import writes

    for (role, channel) in SENDS:
        name = "coordinator" if role == "coordinator" else "agent-1"
        key = {"to/agent": f"karma/demo/{name}/to/agent-$*"}.get(channel, f"karma/demo/{name}/{channel}")
        assert key in sum(writes("demo", name).values(), []), (role, channel)
        assert keys.channel_of("demo", key.replace("$*", "2")) == channel


def test_the_mesh_refuses_writes_under_anothers_prefix_and_on_channels_one_never_writes():
    mesh = {r["id"]: r["key_exprs"] for r in mesh_control("demo", 2)["rules"]}
    assert all("karma/demo/viewer/**" in denied for rule, denied in mesh.items() if rule.endswith(" forges"))
    assert "karma/demo/agent-2/**" in mesh["agent-1 forges"] and "karma/demo/agent-1/**" not in mesh["agent-1 forges"]
    assert {"karma/demo/agent-1/events", "karma/demo/agent-1/start", "karma/demo/agent-1/to/agent-1",
            "karma/demo/agent-1/traj"} <= set(mesh["agent-1 strays (put)"])
    assert "karma/demo/agent-1/all" not in mesh["agent-1 strays (put)"]
    assert "karma/demo/agent-1/traj" not in mesh["agent-1 strays (serve)"]
    assert "karma/demo/coordinator/events" not in mesh["coordinator strays (put)"]
    assert mesh["members never delete"] == ["karma/demo/**"]


def test_the_keystore_command(tmp_path, capsys):
    target = tmp_path / "keys"
    assert keystore_main(["create", str(target), "--world", "w", "--agents", "2"]) == 0
    assert keystore_main(["create", str(target), "--world", "w", "--agents", "2", "--exist-ok"]) == 0
    capsys.readouterr()
    for argv, message in [(["create", str(target), "--world", "w", "--agents", "2"], "not empty"),
                          (["create", str(target), "--world", "w", "--agents", "3", "--exist-ok"], "with 2 agents"),
                          (["create", str(tmp_path / "k2"), "--world", "bad/world", "--agents", "2"], "world name"),
                          (["create", str(tmp_path / "k3"), "--world", "w", "--agents", "0"], "agents"),
                          (["show", str(tmp_path)], "not a karma keystore")]:
        with pytest.raises(SystemExit) as exc:
            keystore_main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert exc.value.code == 2 and len(err) == 1 and message in err[0], (argv, err)
    assert keystore_main(["show", str(target / "enclaves" / "agent-2")]) == 0
    assert json.loads(capsys.readouterr().out)["identities"] == ["agent-2"]


def _open(**kw):
    base = dict(mode="peer", multicast_scouting=False, no_gossip=False, listen=[], connect=[], lease_ms=None, cfg=[],
                keystore=None, world="demo", insecure=False)
    return argparse.Namespace(**(base | kw))


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_the_zenoh_settings_the_flags_make():
    conf = zenoh_config(_open())
    assert _get(conf, "mode") == "peer" and _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"] and _get(conf, "connect/endpoints") == []
    conf = zenoh_config(_open(mode="client", connect=["tcp/127.0.0.1:7447"], lease_ms=900, no_gossip=True,
                              multicast_scouting=True, cfg=['transport/unicast/max_links:2']))
    assert _get(conf, "mode") == "client" and _get(conf, "listen/endpoints") == []
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"] and _get(conf, "connect/exit_on_failure") is False
    assert _get(conf, "transport/link/tx/lease") == 900 and _get(conf, "scouting/gossip/enabled") is False
    assert _get(conf, "scouting/multicast/enabled") is True and _get(conf, "transport/unicast/max_links") == 2
    assert _get(zenoh_config(_open(), default_listen=False), "listen/endpoints") == []
    for bad, flag in ((dict(cfg=["nocolon"]), "KEY:JSON"), (dict(cfg=["mode:notjson"]), "--cfg"),
                      (dict(listen=["notanendpoint"]), "--listen")):
        with pytest.raises(ValueError, match=flag):
            zenoh_config(_open(**bad))


def test_only_a_secured_coordinator_or_hub_listens_beyond_loopback():
    with pytest.raises(ValueError, match="--keystore"):
        zenoh_config(_open(listen=["tcp/0.0.0.0:7447"]), identity="coordinator")
    with pytest.raises(ValueError, match="--insecure"):
        zenoh_config(_open(listen=["tcp/10.0.0.1:7447"], mode="router"), identity="hub")
    zenoh_config(_open(listen=["tcp/0.0.0.0:7447"], insecure=True), identity="coordinator")
    zenoh_config(_open(listen=["tcp/127.0.0.1:7447"]), identity="coordinator")
    zenoh_config(_open(listen=["tcp/0.0.0.0:7447"]), identity="agent-1")  # an agent serves nobody


def test_the_access_control_a_secured_session_carries_by_mode(store):
    root = store.root
    hub = zenoh_config(_args(root, mode="router", listen=["tls/127.0.0.1:7447"], connect=[]), identity="hub")
    peer = zenoh_config(_args(root, mode="peer", connect=["tls/127.0.0.1:7447"]), identity="agent-1")
    client = zenoh_config(_args(root), identity="agent-1")
    assert _get(hub, "access_control")["enabled"] and _get(peer, "access_control")["enabled"]
    assert _get(hub, "access_control") != _get(peer, "access_control")  # the hub's rules, the mesh's deny rules
    assert not _get(client, "access_control").get("enabled")  # a client is held to the rules by its hub
    assert _get(hub, "listen/endpoints") == ["tls/127.0.0.1:7447"]
    with pytest.raises(ValueError, match="tls/ only"):
        zenoh_config(_args(root, mode="router", listen=["tcp/127.0.0.1:7447"], connect=[]), identity="hub")


# ---------------------------------------------------------------------- keys checked at start
# Every file of an enclave that TLS would refuse when connecting is refused when the program
# starts, before any session: one line naming the file, exit 2. The certificates are made here.

def _ca_key(store):
    from cryptography.hazmat.primitives import serialization

    return serialization.load_pem_private_key((store.root / "private" / "ca.key.pem").read_bytes(), None)


def _issue(store, name, public_key, before, after, ca=False):
    """A certificate for ``name`` signed by the store's CA, valid from ``before`` to ``after``."""
    from cryptography.hazmat.primitives import hashes

    ca_cert = x509.load_pem_x509_certificate(store.ca.read_bytes())
    subject = ca_cert.subject if ca else x509.Name([x509.NameAttribute(x509.oid.NameOID.COMMON_NAME, name)])
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(ca_cert.subject).public_key(public_key)
            .serial_number(x509.random_serial_number()).not_valid_before(before).not_valid_after(after)
            .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
            .sign(_ca_key(store), hashes.SHA256()).public_bytes(_pem_encoding()))


def _pem_encoding():
    from cryptography.hazmat.primitives.serialization import Encoding

    return Encoding.PEM


def _key_of(enclave):
    from cryptography.hazmat.primitives import serialization

    return serialization.load_pem_private_key((enclave / "key.pem").read_bytes(), None)


def _corrupt_pem(path):
    lines = path.read_bytes().splitlines()
    lines[2] = b"!" * len(lines[2])  # the framing stays, the body is no longer base64 DER
    path.write_bytes(b"\n".join(lines) + b"\n")


def _replace_with_dir(path):
    path.unlink()
    path.mkdir()


def _expire(enclave, store, name, days):
    now = dt.datetime.now(dt.UTC)
    span = (now - dt.timedelta(days=30), now - dt.timedelta(days=1)) if days < 0 else \
        (now + dt.timedelta(days=1), now + dt.timedelta(days=30))
    (enclave / "cert.pem").write_bytes(_issue(store, name, _key_of(enclave).public_key(), *span))


def _expire_ca(enclave, store):
    now = dt.datetime.now(dt.UTC)
    ca_key = _ca_key(store)
    (enclave / "ca.pem").write_bytes(_issue(store, "", ca_key.public_key(), now - dt.timedelta(days=30),
                                            now - dt.timedelta(days=1), ca=True))


#: (name, the file the line must name, what to do to an enclave, words the line says)
BAD_ENCLAVES = [
    ("missing certificate", "cert.pem", lambda e, s, o, n: (e / "cert.pem").unlink(), "missing"),
    ("missing key", "key.pem", lambda e, s, o, n: (e / "key.pem").unlink(), "missing"),
    ("missing CA", "ca.pem", lambda e, s, o, n: (e / "ca.pem").unlink(), "missing"),
    ("certificate not PEM", "cert.pem", lambda e, s, o, n: (e / "cert.pem").write_text("not a cert\n"), "not a PEM"),
    ("key not PEM", "key.pem", lambda e, s, o, n: (e / "key.pem").write_bytes(b"\x00\x01garbage"), "not a PEM"),
    ("CA not PEM", "ca.pem", lambda e, s, o, n: (e / "ca.pem").write_text(""), "not a PEM"),
    ("certificate corrupt", "cert.pem", lambda e, s, o, n: _corrupt_pem(e / "cert.pem"), "corrupt"),
    ("key corrupt", "key.pem", lambda e, s, o, n: _corrupt_pem(e / "key.pem"), "corrupt"),
    ("CA corrupt", "ca.pem", lambda e, s, o, n: _corrupt_pem(e / "ca.pem"), "corrupt"),
    ("certificate unreadable", "cert.pem", lambda e, s, o, n: _replace_with_dir(e / "cert.pem"), "not a file"),
    ("key of another identity", "key.pem",
     lambda e, s, o, n: shutil.copy(s.root / "enclaves" / ("hub" if n == "viewer" else "viewer") / "key.pem", e),
     "not the private key"),
    ("certificate expired", "cert.pem", lambda e, s, o, n: _expire(e, s, n, -1), "expired"),
    ("certificate not yet valid", "cert.pem", lambda e, s, o, n: _expire(e, s, n, +1), "not valid before"),
    ("CA expired", "ca.pem", lambda e, s, o, n: _expire_ca(e, s), "expired"),
    ("certificate and key of another CA", "cert.pem",
     lambda e, s, o, n: [shutil.copy(o.root / "enclaves" / n / f, e / f) for f in ("cert.pem", "key.pem")],
     "not signed by the CA"),
    ("CA of another keystore", "ca.pem", lambda e, s, o, n: shutil.copy(o.ca, e / "ca.pem"), "not signed by the CA"),
]
if os.geteuid() != 0:  # root reads a file whatever its mode: the directory case above stands in for it
    BAD_ENCLAVES.append(("key unreadable", "key.pem", lambda e, s, o, n: (e / "key.pem").chmod(0), "cannot be read"))


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    base = tmp_path_factory.mktemp("pristine")
    # the other keystore is of the same world: its CA has the same name, only the signatures differ
    return create(base / "keys", "demo", 1), create(base / "other", "demo", 1)


def _broken_enclave(tmp_path, pristine, case, identity):
    store, other = pristine
    _, file, mutate, _ = case
    enclave = tmp_path / f"{case[0].replace(' ', '-')}-{identity}"
    shutil.copytree(store.root / "enclaves" / identity, enclave)
    mutate(enclave, store, other, identity)
    return enclave, enclave / file


def _program(name):
    here = Path(sys.executable).parent / name
    if here.exists():
        return [str(here)]
    return [sys.executable, "-m", {"karma-agent": "karma_dmapf.agent.cli", "karma-coordinator":
                                   "karma_dmapf.coordinator.cli", "karma-keystore": "karma_dmapf.security.cli"}[name]]


@pytest.mark.processes
def test_a_bad_certificate_key_or_ca_is_refused_at_start_naming_the_file(tmp_path, pristine):
    # no hub anywhere: a process that got past the check would wait for one until the timeout kills it
    endpoint = "tls/127.0.0.1:9"
    runs = []
    for case in BAD_ENCLAVES:
        for program, identity, extra in (("karma-agent", "agent-1", ["--id", "1"]),
                                         ("karma-coordinator", "coordinator", ["--agents", "1", "--grid", "5"])):
            enclave, file = _broken_enclave(tmp_path, pristine, case, identity)
            argv = _program(program) + extra + ["--world", "demo", "--keystore", str(enclave), "--connect", endpoint]
            runs.append((case, program, file, argv))

    def run(item):
        return subprocess.run(item[3], capture_output=True, text=True, timeout=60)

    with ThreadPoolExecutor(8) as pool:
        done = list(pool.map(run, runs))
    for (case, program, file, _), proc in zip(runs, done):
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1, (case[0], program, proc.returncode, proc.stderr)
        assert str(file) in err[0] and case[3] in err[0] and err[0].startswith(f"{program}: error: --keystore:"), \
            (case[0], program, err)


def test_the_hub_and_the_viewer_check_their_enclaves_too(tmp_path, pristine):
    for case in BAD_ENCLAVES:
        for identity, mode in (("hub", "router"), ("viewer", "client")):
            enclave, file = _broken_enclave(tmp_path, pristine, case, identity)
            args = _args(enclave, mode=mode, listen=["tls/127.0.0.1:0"] if mode == "router" else [],
                         connect=[] if mode == "router" else ["tls/127.0.0.1:9"])
            with pytest.raises(ValueError) as exc:
                zenoh_config(args, mode=mode, identity=identity)
            assert str(file) in str(exc.value) and case[3] in str(exc.value), (case[0], identity, exc.value)


def test_a_whole_keystore_is_checked_like_an_enclave(tmp_path, pristine):
    store, _ = pristine
    root = tmp_path / "keys"
    shutil.copytree(store.root, root)
    check_enclave(*load(root).enclave("agent-1"), load(root).ca, "agent-1")
    _corrupt_pem(root / "enclaves" / "agent-1" / "cert.pem")
    with pytest.raises(ValueError, match=f"{root / 'enclaves' / 'agent-1' / 'cert.pem'} is a corrupt"):
        zenoh_config(_args(root), identity="agent-1")
    (root / "ca.pem").unlink()
    with pytest.raises(ValueError, match=f"{root / 'ca.pem'} is missing"):
        zenoh_config(_args(root), identity="coordinator")


def test_a_certificate_must_name_its_process_and_be_valid_now(pristine):
    store, _ = pristine
    cert, key = store.enclave("coordinator")
    with pytest.raises(KeystoreError, match=f"{cert} is the certificate of coordinator, not of 'agent-1'"):
        check_enclave(cert, key, store.ca, "agent-1")
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=VALID_DAYS + 1)
    with pytest.raises(KeystoreError, match=f"{store.ca} expired"):
        check_enclave(cert, key, store.ca, "coordinator", now=later)
    with pytest.raises(KeystoreError, match="not the certificate of a certificate authority"):
        check_enclave(cert, key, cert, "coordinator")


def test_the_keystore_command_bounds_its_counts(tmp_path):
    target = tmp_path / "keys"
    started = time.monotonic()
    proc = subprocess.run(_program("karma-keystore") + ["create", str(target), "--world", "w", "--agents", "100000000"],
                          capture_output=True, text=True, timeout=60)
    assert time.monotonic() - started < 10  # refused before a single key is made
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "1 to 1000 agents, not 100000000" in err[0], proc.stderr
    assert not target.exists()
    for argv, message in [(["--agents", "1001"], "not 1001"), (["--agents", "2", "--viewers", "101"], "viewers"),
                          (["--agents", "2"] + [f"--host=h{i}" for i in range(65)], "at most 64 further host names"),
                          (["--agents", "2", "--host", "not a host"], "neither a host name"),
                          (["--agents", "2", "--host", "a" * 300], "neither a host name")]:
        with pytest.raises(SystemExit) as exc:
            keystore_main(["create", str(target), "--world", "w", *argv])
        assert exc.value.code == 2, argv
        with pytest.raises(KeystoreError, match=message):
            check_counts(*_counts(argv))
    assert not target.exists()
    with pytest.raises(KeystoreError, match="1 to 1000 agents"):
        create(target, "w", 10**8)
    assert keystore_main(["create", str(target), "--world", "w", "--agents", "1", "--host", "10.0.0.7",
                          "--host", "robot-1.example.org"]) == 0


def _counts(argv):
    opts = argparse.ArgumentParser()
    opts.add_argument("--agents", type=int)
    opts.add_argument("--viewers", type=int, default=1)
    opts.add_argument("--host", action="append", default=[])
    a = opts.parse_args(argv)
    return a.agents, a.viewers, tuple(a.host)


def test_a_keystore_claiming_too_many_agents_is_not_one(tmp_path, pristine):
    store, _ = pristine
    root = tmp_path / "keys"
    shutil.copytree(store.root, root)
    meta = json.loads((root / "world.json").read_text())
    (root / "world.json").write_text(json.dumps(meta | {"agents": 10**9}))
    with pytest.raises(KeystoreError, match="not a karma keystore"):
        load(root)
