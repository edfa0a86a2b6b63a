"""TLS to the device server: with the right CA a run succeeds; without it, or with the wrong one, a clear error.

The test makes its own CA and certificates (``cryptography``), serves the
simulated device server with them, and runs the real CLI against it.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from daqctl.cli.main import main
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import ServerTls, SimGrpcServer, start_server
from tests.conftest import RIGS, ROOT

RIG = str(RIGS / "daa-2x2.toml")
SEQ = str(ROOT / "examples" / "sequences" / "steps-2x2.json")


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey | None = None) -> None:
    path.with_suffix(".crt").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    if key is not None:
        path.with_suffix(".key").write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            )
        )


def _ca(cn: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = _key()
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _leaf(
    cn: str, ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey], *, server: bool
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = _key()
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca[0].subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
    )
    if server:
        builder = builder.add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
    return builder.sign(ca[1], hashes.SHA256()), key


@dataclass(frozen=True)
class Pki:
    ca: Path
    wrong_ca: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    d = tmp_path_factory.mktemp("pki")
    ca = _ca("daqctl test CA")
    _write(d / "ca", ca[0])
    _write(d / "wrong-ca", _ca("somebody else's CA")[0])
    cert, key = _leaf("localhost", ca, server=True)
    _write(d / "server", cert, key)
    cert, key = _leaf("daqctl service", ca, server=False)
    _write(d / "client", cert, key)
    return Pki(d / "ca.crt", d / "wrong-ca.crt", d / "server.crt", d / "server.key", d / "client.crt", d / "client.key")


@pytest.fixture(scope="module")
def tls_server(rig_2x2: Rig, pki: Pki) -> Iterator[SimGrpcServer]:
    srv = start_server(rig_2x2, physics=False, tls=ServerTls(pki.server_cert, pki.server_key))
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def mtls_server(rig_2x2: Rig, pki: Pki) -> Iterator[SimGrpcServer]:
    srv = start_server(rig_2x2, physics=False, tls=ServerTls(pki.server_cert, pki.server_key, pki.ca))
    yield srv
    srv.stop()


def _run(address: str, *extra: str) -> list[str]:
    return ["run", SEQ, "--rig", RIG, "--backend", "nidaqmx", "--grpc", address, "--json", *extra]


@pytest.mark.slow
def test_with_the_ca_a_run_succeeds(tls_server: SimGrpcServer, pki: Pki, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(_run(tls_server.address, "--grpc-ca", str(pki.ca))) == 0
    assert json.loads(capsys.readouterr().out)["outcome"] == "completed"
    assert tls_server.card.all_zero() and tls_server.sessions.tasks() == []


@pytest.mark.slow
@pytest.mark.parametrize(
    ("extra", "says"),
    [
        ((), "the server speaks TLS: pass --grpc-ca"),
        (("--grpc-ca", "WRONG"), "TLS: the server's certificate is not trusted by"),
    ],
)
def test_without_the_ca_or_with_the_wrong_one_it_fails_clearly(
    tls_server: SimGrpcServer, pki: Pki, capsys: pytest.CaptureFixture[str], extra: tuple[str, ...], says: str
) -> None:
    args = [str(pki.wrong_ca) if a == "WRONG" else a for a in extra]
    assert main(_run(tls_server.address, *args)) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert tls_server.sessions.tasks() == []  # nothing reached the card


@pytest.mark.slow
def test_mutual_tls_needs_the_client_certificate(
    mtls_server: SimGrpcServer, pki: Pki, capsys: pytest.CaptureFixture[str]
) -> None:
    ok = main(
        _run(
            mtls_server.address,
            "--grpc-ca",
            str(pki.ca),
            "--grpc-cert",
            str(pki.client_cert),
            "--grpc-key",
            str(pki.client_key),
        )
    )
    assert ok == 0
    capsys.readouterr()
    assert main(_run(mtls_server.address, "--grpc-ca", str(pki.ca))) == 4
    err = capsys.readouterr().err
    assert "client certificate" in err and "Traceback" not in err


@pytest.mark.slow
def test_doctor_and_probe_speak_tls_too(
    tls_server: SimGrpcServer, pki: Pki, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["doctor", "--rig", RIG, "--grpc", tls_server.address, "--grpc-ca", str(pki.ca)]) == 0
    assert "(TLS) answers" in capsys.readouterr().out
    assert main(["sim-probe", "--grpc", tls_server.address, "--grpc-ca", str(pki.ca), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["outputs_v"]["ao0"] == 0.0


def test_the_service_config_carries_the_tls_files(pki: Pki, tmp_path: Path) -> None:
    from api.settings import ServiceSettings
    from daqctl.errors import ConfigError

    config = tmp_path / "service.toml"
    config.write_text(
        f'backend = "nidaqmx"\ngrpc = "rigpc:31763"\ngrpc_ca = "{pki.ca}"\n'
        f'grpc_cert = "{pki.client_cert}"\ngrpc_key = "{pki.client_key}"\n'
    )
    link = ServiceSettings(config=config).grpc_link()
    assert link is not None and link.address == "rigpc:31763" and link.tls is not None
    assert (link.tls.ca_path, link.tls.cert_path, link.tls.key_path) == (pki.ca, pki.client_cert, pki.client_key)
    with pytest.raises(ConfigError, match="grpc_cert and grpc_key go together"):
        ServiceSettings(grpc="rigpc:31763", grpc_cert=pki.client_cert).grpc_link()
    assert ServiceSettings(grpc="rigpc:31763").grpc_link() == type(link)("rigpc:31763")  # plain: no TLS
