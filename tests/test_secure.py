"""``ncs secure-config``: the files it writes, the ACL it sets, and a TLS router that enforces them.

Unit tests check the files (modes, certificates, passwords, configurations) and the ACL against
an expectation written out by hand. The integration tests open a router with the generated
``router.json5`` and show that (a) a client without a certificate, with another CA's or with a
wrong password cannot open its session, (b) a role that holds valid credentials but is not the
key's writer cannot put on ``downlink/rx``, while the relay can, and (c) a lockstep run through
the TLS router gives the counts and metrics of the same seed on loopback.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from ncs.core.errors import ConfigError
from ncs.network.acl import access_control, put_keys
from ncs.network.keys import ROLES, RunKeys, writer_of
from ncs.runtime import secure
from ncs.runtime.secure import SecureRequest, write_secure_config
from ncs.runtime.session import ZenohOptions, free_port

SECRET, PUBLIC = 0o600, 0o644


def _json5(path: Path) -> dict:
    """The generated configurations are JSON after one comment line."""
    return json.loads(path.read_text().split("\n", 1)[1])


def _made(tmp_path: Path, **options) -> tuple[Path, int]:
    port = free_port()
    out = tmp_path / "secure"
    write_secure_config(SecureRequest(out, f"tls/127.0.0.1:{port}", f"tls/127.0.0.1:{port}", **options))
    return out, port


# -- the ACL, written out by hand ------------------------------------------------------------
EXPECTED_PUTS = {
    "plant": {"ncs/demo/data/r$*/uplink/tx", "ncs/demo/ctl/r$*/advance", "ncs/demo/ctl/status/plant",
              "ncs/demo/ctl/status/plant-w$*"},
    "controller": {"ncs/demo/data/r$*/downlink/tx", "ncs/demo/ctl/r$*/ack", "ncs/demo/ctl/status/controller",
                   "ncs/demo/ctl/status/controller-w$*"},
    "relay": {"ncs/demo/data/r$*/uplink/rx", "ncs/demo/data/r$*/downlink/rx", "ncs/demo/ctl/r$*/grant",
              "ncs/demo/ctl/status/relay"},
    "monitor": {"ncs/demo/ctl/status/monitor"},
    "orchestrator": {"ncs/demo/ctl/command", "ncs/demo/ctl/status/orchestrator"},
}


def _allowed(acl: dict, role: str, message: str, flow: str = "ingress") -> set[str]:
    """The key expressions on which ``role``'s policy allows ``message`` in ``flow``."""
    (policy,) = [p for p in acl["policies"] if p["subjects"] == [role]]
    rules = {rule["id"]: rule for rule in acl["rules"]}
    keys: set[str] = set()
    for rule_id in policy["rules"]:
        rule = rules[rule_id]
        assert rule["permission"] == "allow"
        if message in rule["messages"] and flow in rule["flows"]:
            keys |= set(rule["key_exprs"])
    return keys


@pytest.mark.parametrize("role", ROLES)
def test_the_acl_lets_each_role_put_only_on_its_own_keys(role: str) -> None:
    acl = access_control("demo")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {"id": role, "cert_common_names": [role], "usernames": [role]} in acl["subjects"]
    assert _allowed(acl, role, "put") == EXPECTED_PUTS[role]
    assert _allowed(acl, role, "delete") == set()
    # A fleet's plant and controller workers go by plant-w0, controller-w1, ...
    names = [role, f"{role}-w$*"] if role in ("plant", "controller") else [role]
    assert _allowed(acl, role, "liveliness_token") == {
        key for name in names
        for key in (f"ncs/demo/alive/{name}", f"ncs/demo/alive/{name}-files", f"ncs/demo/instance/{name}/*")}
    assert _allowed(acl, role, "declare_queryable") == _allowed(acl, role, "reply") == {
        f"ncs/demo/ctl/files/{name}/*" for name in names}
    for reading in ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"):
        assert _allowed(acl, role, reading) == {"ncs/demo/**"}
    for message in ("put", "delete", "reply", "liveliness_token", "query", "declare_subscriber"):
        assert _allowed(acl, role, message, "egress") == {"ncs/demo/**"}


def test_the_acl_of_every_run_differs_only_in_the_run_chunk() -> None:
    every = json.dumps(access_control("*"))
    assert every == json.dumps(access_control("demo")).replace("ncs/demo/", "ncs/*/")


def test_each_key_of_a_run_is_put_on_only_by_its_writer_through_the_acl() -> None:
    """Zenoh's own key-expression matching over every key of robots 0, 7 and 123456: a role's put rules
    cover a key exactly when network/keys.py names the role its writer."""
    import zenoh

    keys = RunKeys("demo")
    concrete = [keys.command, *(keys.status(role) for role in ROLES), keys.all_status.replace("*", "nobody"),
                keys.status("plant-w3"), keys.status("controller-w12"),
                "ncs/demo/ctl/files/plant/plant_trace.csv", "ncs/other/ctl/command"]
    for robot in (0, 7, 123456):
        concrete += list(keys.robot(robot)[2:])
    for key in concrete:
        for role in ROLES:
            covered = any(zenoh.KeyExpr(allowed).intersects(zenoh.KeyExpr(key)) for allowed in put_keys(role, "demo"))
            assert covered == (writer_of(key) == role and key.startswith("ncs/demo/")), (key, role)


# -- the files ---------------------------------------------------------------------------------
def test_the_folder_holds_a_ca_certificates_keys_passwords_and_configs(tmp_path: Path) -> None:
    out, port = _made(tmp_path, hosts=("robot.lan", "10.0.0.7"))
    expected = {"ca.pem": PUBLIC, "router.pem": PUBLIC, "router.key": SECRET, "usrpwd.txt": SECRET,
                "router.json5": SECRET}
    for role in ROLES:
        expected |= {f"{role}.pem": PUBLIC, f"{role}.key": SECRET, f"{role}.json5": SECRET}
    assert {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()} == expected
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    assert [p.name for p in tmp_path.iterdir()] == ["secure"]  # no staging folder left behind

    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is True
    passwords = dict(line.split(":", 1) for line in (out / "usrpwd.txt").read_text().splitlines())
    assert sorted(passwords) == sorted(ROLES)
    assert len(set(passwords.values())) == len(ROLES) and min(len(p) for p in passwords.values()) >= 32
    for name, usage in (("router", ExtendedKeyUsageOID.SERVER_AUTH),
                        *((role, ExtendedKeyUsageOID.CLIENT_AUTH) for role in ROLES)):
        cert = x509.load_pem_x509_certificate((out / f"{name}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)
        assert list(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == [usage]
        assert cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is False
        key = (out / f"{name}.key").read_bytes()
        assert b"BEGIN PRIVATE KEY" in key
    router = x509.load_pem_x509_certificate((out / "router.pem").read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert names.get_values_for_type(x509.DNSName) == ["robot.lan"]
    assert [str(a) for a in names.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.0.0.7"]
    assert isinstance(router.public_key(), ec.EllipticCurvePublicKey)

    conf = _json5(out / "router.json5")
    assert conf["mode"] == "router" and conf["listen"]["endpoints"] == [f"tls/127.0.0.1:{port}"]
    assert conf["transport"]["link"]["protocols"] == ["tls"]
    assert conf["transport"]["link"]["tls"]["enable_mtls"] is True
    assert conf["transport"]["auth"]["usrpwd"] == {"dictionary_file": str((out / "usrpwd.txt").absolute())}
    assert conf["access_control"] == access_control("*")
    for role in ROLES:
        conf = _json5(out / f"{role}.json5")
        assert conf["mode"] == "client" and conf["connect"]["endpoints"] == [f"tls/127.0.0.1:{port}"]
        assert conf["transport"]["auth"]["usrpwd"] == {"user": role, "password": passwords[role]}
        tls = conf["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
        assert tls["connect_certificate_base64"].encode() == _b64(out / f"{role}.pem")
        assert tls["connect_private_key_base64"].encode() == _b64(out / f"{role}.key")
        assert tls["root_ca_certificate_base64"].encode() == _b64(out / "ca.pem")


def _b64(path: Path) -> bytes:
    import base64

    return base64.b64encode(path.read_bytes())


def test_default_listen_is_every_interface_and_router_dir_names_the_dictionary(tmp_path: Path) -> None:
    request = SecureRequest(tmp_path / "s4", "tls/192.168.1.20:7447", router_dir=Path("/etc/ncs"))
    assert request.router_listen == "tls/0.0.0.0:7447"
    assert SecureRequest(tmp_path / "s6", "tls/[fd00::1]:7000").router_listen == "tls/[::]:7000"
    write_secure_config(request)
    conf = _json5(tmp_path / "s4" / "router.json5")
    assert conf["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/etc/ncs/usrpwd.txt"


@pytest.mark.parametrize(("options", "exc", "match"), [
    ({"router_endpoint": "tcp/127.0.0.1:7447"}, ConfigError, r"--router-endpoint: expected tls/HOST:PORT"),
    ({"router_endpoint": "tls/127.0.0.1:0"}, ConfigError, r"--router-endpoint: expected tls/HOST:PORT"),
    ({"router_endpoint": "tls/under_score:7447"}, ConfigError, r"--router-endpoint: expected a host name"),
    ({"listen": "tls/0.0.0.0:x"}, ConfigError, r"--listen: expected tls/HOST:PORT"),
    ({"hosts": ("-bad",)}, ConfigError, r"--host: expected a host name or an IP address, got '-bad'"),
    ({"run": "a.b"}, ConfigError, r"--run: expected letters, digits, '-' or '_', got 'a\.b'"),
    ({"days": 0}, ConfigError, r"--days: expected 1\.\.36500 days, got 0"),
    ({"router_dir": Path("etc/ncs")}, ConfigError, r"--router-dir: expected an absolute path on the router's host, "
                                                   r"got 'etc/ncs'"),
])
def test_bad_requests_are_refused(tmp_path: Path, options: dict, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        SecureRequest(tmp_path / "s", **options)
    assert list(tmp_path.iterdir()) == []


def test_an_existing_folder_is_kept_unless_force_and_an_error_leaves_nothing(tmp_path: Path, monkeypatch) -> None:
    out, _ = _made(tmp_path)
    before = (out / "usrpwd.txt").read_text()
    with pytest.raises(ConfigError, match="OUT_DIR: expected a new folder"):
        write_secure_config(SecureRequest(out))
    assert (out / "usrpwd.txt").read_text() == before

    real, written = secure._write, []

    def fail_on_the_fourth(path: Path, data: bytes, mode: int) -> None:
        if len(written) == 3:
            raise OSError(28, "No space left on device", str(path))
        written.append(path.name)
        real(path, data, mode)

    monkeypatch.setattr(secure, "_write", fail_on_the_fourth)
    with pytest.raises(OSError, match="No space left"):
        write_secure_config(SecureRequest(out, force=True))
    assert (out / "usrpwd.txt").read_text() == before  # the old folder, whole
    assert [p.name for p in tmp_path.iterdir()] == ["secure"]
    monkeypatch.setattr(secure, "_write", real)
    write_secure_config(SecureRequest(out, force=True))
    assert (out / "usrpwd.txt").read_text() != before
    assert [p.name for p in tmp_path.iterdir()] == ["secure"]


def test_force_replaces_only_a_folder_this_command_wrote(tmp_path: Path) -> None:
    project = tmp_path / "project"
    (project / "src").mkdir(parents=True)
    (project / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match=r"^OUT_DIR: expected a folder written by ncs secure-config .*"
                                          r"holding 'notes.txt' and 1 more$"):
        write_secure_config(SecureRequest(project, force=True))
    assert sorted(p.name for p in project.iterdir()) == ["notes.txt", "src"]
    assert (project / "notes.txt").read_text() == "mine"
    assert [p.name for p in tmp_path.iterdir()] == ["project"]


def test_a_role_template_names_each_process_its_own_file(tmp_path: Path) -> None:
    out, _ = _made(tmp_path)
    options = ZenohOptions(config_file=str(out / "{role}.json5"))
    assert options.config_of("plant") == str(out / "plant.json5")
    assert json.loads(options.build("relay").get_json("transport/auth/usrpwd/user")) == "relay"
    assert options.as_args() == ["--zenoh-config", str(out / "{role}.json5")]
    with pytest.raises(ConfigError, match=r"--zenoh-config: expected an existing file, got '.*/nobody\.json5'"):
        options.build("nobody")
    with pytest.raises(ConfigError, match=r"--zenoh-config: expected a file name without \{role\} here"):
        options.build()


# -- a TLS router enforcing it ----------------------------------------------------------------
def _client(out: Path, role: str, drop: tuple[str, ...] = (), **changes):
    """``role``'s generated configuration without the TLS fields ``drop``, usrpwd fields changed."""
    import zenoh

    conf = _json5(out / f"{role}.json5")
    for name in drop:
        del conf["transport"]["link"]["tls"][name]
    conf["transport"]["auth"]["usrpwd"].update(changes)
    return zenoh.Config.from_json5(json.dumps(conf))


@pytest.fixture
def router(tmp_path: Path):
    """A router session with the generated router.json5, in this process: (folder, session)."""
    import zenoh

    out, _ = _made(tmp_path)
    with zenoh.open(zenoh.Config.from_file(str(out / "router.json5"))) as session:
        yield out, session


@pytest.mark.integration
def test_a_client_without_a_certificate_or_the_password_cannot_open_its_session(router, tmp_path: Path) -> None:
    """The session's open fails (the client's connect has no retry); a valid client's succeeds."""
    import zenoh

    out, _ = router
    (tmp_path / "other").mkdir()
    other, _ = _made(tmp_path / "other")  # another CA: a plant certificate the router's CA did not sign
    foreign = _client(out, "plant")
    for name in ("connect_certificate_base64", "connect_private_key_base64"):
        field = _json5(other / "plant.json5")["transport"]["link"]["tls"][name]
        foreign.insert_json5(f"transport/link/tls/{name}", json.dumps(field))
    strangers = {
        "no certificate": _client(out, "plant", drop=("connect_certificate_base64", "connect_private_key_base64")),
        "another CA's certificate": foreign,
        "a wrong password": _client(out, "plant", password="guess"),
        "another role's password": _client(out, "plant", password=_json5(out / "relay.json5")["transport"]
                                           ["auth"]["usrpwd"]["password"]),
        "no password": _client(out, "plant", user=None, password=None),
    }
    for what, conf in strangers.items():
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(conf).close()
            pytest.fail(f"a client with {what} opened its session")
    with zenoh.open(_client(out, "plant")):
        pass


@pytest.mark.integration
def test_only_the_relay_may_put_on_downlink_rx(router) -> None:
    """What the router's own subscriber sees of puts on the run's downlink/rx.

    Each client then puts on its own status key; puts from one client arrive in order, so when
    the status has arrived, the put before it would have too.
    """
    import zenoh

    out, session = router
    keys = RunKeys("demo")
    target = keys.robot(0).downlink_rx
    seen: list[tuple[str, bytes]] = []
    statuses: dict[str, threading.Event] = {}

    def on_sample(sample) -> None:
        seen.append((str(sample.key_expr), sample.payload.to_bytes()))
        if "/ctl/status/" in str(sample.key_expr):
            statuses[sample.payload.to_bytes().decode()].set()

    session.declare_subscriber("ncs/**", on_sample)
    for role in ("monitor", "plant", "controller", "orchestrator", "relay"):
        statuses[role] = threading.Event()
        with zenoh.open(_client(out, role)) as client:
            client.put(target, role.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
            client.put(keys.status(role), role.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
            assert statuses[role].wait(10.0), f"{role}'s status never arrived"
    assert [payload for key, payload in seen if key == target] == [b"relay"]


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_lockstep_run_through_the_tls_router_counts_as_on_loopback(tmp_path: Path) -> None:
    from ncs.config.loading import load_config
    from ncs.runtime.supervisor import RunRequest, run_distributed

    out, _ = _made(tmp_path)
    router = subprocess.Popen([sys.executable, "-m", "ncs.cli.app", "router", "--zenoh-config",
                               str(out / "router.json5")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, env={**os.environ, "COLUMNS": "300"})
    try:
        assert router.stdout.readline().startswith("router: listening on tls/127.0.0.1:")
        config = load_config(overrides=["duration=5.0", "trigger.kind=time"])  # every key, every sample
        secured = run_distributed(RunRequest(config, 4, "lockstep", tmp_path / "tls",
                                             ZenohOptions(config_file=str(out / "{role}.json5"))))
    finally:
        router.terminate()
        assert router.wait(10) == 128 + 15  # SIGTERM, as every command a signal ends
        assert router.stdout.read().strip().endswith("error: interrupted by signal 15 (SIGTERM): the router stopped")
    local = run_distributed(RunRequest(config, 4, "lockstep", tmp_path / "local", ZenohOptions()))
    assert secured["n_updates"] == local["n_updates"] > 0
    assert secured["links"] == local["links"]
    assert secured["receivers"] == local["receivers"]
    for metric in ("iae_ss", "iac_ss", "n_samples", "reduction"):
        assert secured[metric] == local[metric], metric
    for role in ("plant", "controller", "relay", "monitor"):
        assert secured["processes"][role]["rejected"]["total"] == 0
