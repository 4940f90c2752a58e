"""`fleet hub` names what is wrong in words that fit a listening hub: TLS files that are not
PEM (exit 2, before zenoh sees them), a port already taken (exit 1), no secret (exit 2)."""

from __future__ import annotations

import socket

import pytest

from bus_sim.identity import SECRET_ENV
from bus_sim.zenoh_config import free_port
from fleet.cli.hub import credential_command, hub_command
from fleet.deploy.certs import hub_certificate


@pytest.fixture(autouse=True)
def secret(monkeypatch):
    monkeypatch.setenv(SECRET_ENV, "hub-errors-secret")


@pytest.mark.parametrize("bad", ["cert", "key", "ca"])
def test_garbage_tls_files_are_refused_before_the_hub_opens(tmp_path, capsys, bad):
    good = hub_certificate(tmp_path / "certs", ["127.0.0.1"])
    files = {"cert": good.cert, "key": good.key, "ca": good.ca}
    garbage = tmp_path / f"{bad}.pem"
    garbage.write_text("-----BEGIN GARBAGE-----\nnot base64\n")
    files[bad] = str(garbage)
    code = hub_command([f"tls/127.0.0.1:{free_port()}"], [], tls_cert=files["cert"],
                       tls_key=files["key"], tls_ca=files["ca"])
    err = capsys.readouterr().err
    assert code == 2, err
    what = {"cert": "certificate", "key": "private key", "ca": "root CA"}[bad]
    assert f"tls: {what} file {garbage} is not" in err and "credential" not in err


def test_a_taken_port_says_so(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert hub_command([f"tcp/127.0.0.1:{port}"], []) == 1
    err = capsys.readouterr().err
    assert "could not listen" in err and "credential" not in err


def test_no_secret_no_hub(monkeypatch, capsys):
    monkeypatch.delenv(SECRET_ENV)
    assert hub_command([f"tcp/127.0.0.1:{free_port()}"], []) == 2
    assert f"set {SECRET_ENV}" in capsys.readouterr().err


def test_credential_prints_one_identity(capsys):
    assert credential_command("outsider") == 0
    user, _, password = capsys.readouterr().out.strip().partition(":")
    assert user == "outsider" and len(password) == 64
    assert credential_command("nobody") == 2
    assert "no identity of the fleet" in capsys.readouterr().err
