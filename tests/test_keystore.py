"""The keystore: one certificate per identity, signed by the world's CA; enclaves that can be
deployed alone; and one clear line for everything wrong with one."""

from __future__ import annotations

import argparse
import json
import stat

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from karma_dmapf.cli.zenoh import zenoh_config
from karma_dmapf.security.acl import access_control
from karma_dmapf.security.cli import main as keystore_main
from karma_dmapf.security.keystore import KeystoreError, create, load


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


def test_the_hubs_rules_let_each_identity_write_only_under_its_own_prefix():
    acl = access_control("demo", 2)
    writes = {r["id"].split()[0]: r["key_exprs"] for r in acl["rules"] if r["id"].endswith(" writes")}
    assert writes == {"coordinator": ["karma/demo/coordinator/**"], "agent-1": ["karma/demo/agent-1/**"],
                      "agent-2": ["karma/demo/agent-2/**"], "viewer": ["karma/demo/viewer/**"]}
    assert acl["default_permission"] == "deny"
    reads = {r["id"].split()[0]: r["key_exprs"] for r in acl["rules"] if r["id"].endswith(" reads")}
    assert reads["agent-1"] == ["karma/demo/*/to/agent-1", "karma/demo/*/all"]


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
