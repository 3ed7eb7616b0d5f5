"""covplan sweep on a cluster that runs only our code: a real TLS `dask scheduler` with two
TLS `dask worker` processes on loopback (certificates made here with `cryptography`) gives
the embedded cluster's sweep.csv; a client whose certificate is not the cluster CA's, or one
without any, is refused; a plain tcp:// scheduler off loopback is refused before any
connection unless --insecure; a bad security file is one line.

Small on purpose: the paper's cylinder at a 0.25 m voxel (120 landmarks), two 10 s runs."""

from __future__ import annotations

import contextlib
import datetime
import ipaddress
import os
import signal
import socket
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from cp_helpers import ROOT
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from covplan.cli import app
from covplan.errors import InputError
from covplan.sweep import _dask

BIN = Path(sys.executable).parent
SWEEP_ARGS = ["--agents", "2:3", "--seed-count", "1", "--standoff", "2.5", "--target-seen", "0.9",
              "--duration", "10"]
MISSION = f"""
name: small
structure: {{path: {ROOT / 'examples' / 'sim_cylinder.ply'}, voxel: 0.25, k: 10}}
footprint: {{D: 2.5}}
collision: {{rho: 0.5}}
agents: {{count: 3, layout: ring, names: d}}
planner:
  duration: 20.0
  dt: 0.02
  bounds: {{min: [-10, -10, 0.5], max: [10, 10, 10]}}
"""
STARTUP = 120.0  # s, at most, for the scheduler and both workers on a loaded machine

runner = CliRunner()


# ------------------------------------------------------------------ certificates
def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(folder: Path, cn: str, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey,
           password: bytes | None = None) -> None:
    (folder / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    enc = (serialization.BestAvailableEncryption(password) if password
           else serialization.NoEncryption())
    (folder / f"{cn}.key").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, enc))


def _builder(subject: str, issuer: x509.Name, key: ec.EllipticCurvePrivateKey
             ) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.timezone.utc)
    return (x509.CertificateBuilder().subject_name(_name(subject)).issuer_name(issuer)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1)))


def make_ca(folder: Path, cn: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A self-signed CA: ``<cn>.pem`` and ``<cn>.key`` in ``folder``."""
    key = ec.generate_private_key(ec.SECP256R1())
    usage = x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                          content_commitment=False, key_encipherment=False,
                          data_encipherment=False, key_agreement=False, encipher_only=False,
                          decipher_only=False)
    cert = (_builder(cn, _name(cn), key)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(usage, critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    _write(folder, cn, cert, key)
    return cert, key


def issue(folder: Path, ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey], cn: str,
          password: bytes | None = None) -> None:
    """A certificate signed by ``ca``: ``<cn>.pem`` and ``<cn>.key``."""
    ca_cert, ca_key = ca
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (_builder(cn, ca_cert.subject, key)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256()))
    _write(folder, cn, cert, key, password)


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """The cluster's CA and the certificates of its scheduler, worker and client; another CA
    with a certificate of its own ("rogue"); a security file per client identity."""
    d = tmp_path_factory.mktemp("pki")
    ca = make_ca(d, "ca")
    for cn in ("scheduler", "worker", "client"):
        issue(d, ca, cn)
    issue(d, ca, "locked", password=b"secret")
    other = make_ca(d, "other-ca")
    issue(d, other, "rogue")
    (d / "client.yaml").write_text("ca: ca.pem\ncert: client.pem\nkey: client.key\n")
    # a certificate from another CA, the cluster's CA trusted: the scheduler refuses it
    (d / "rogue.yaml").write_text("ca: ca.pem\ncert: rogue.pem\nkey: rogue.key\n")
    # the other CA trusted: our end refuses the scheduler's certificate
    (d / "stranger.yaml").write_text("ca: other-ca.pem\ncert: rogue.pem\nkey: rogue.key\n")
    return d


# ------------------------------------------------------------------ a TLS cluster
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["NUMBA_NUM_THREADS"] = "1"
    return env


def _tls_flags(pki: Path, who: str) -> list[str]:
    return ["--tls-ca-file", str(pki / "ca.pem"), "--tls-cert", str(pki / f"{who}.pem"),
            "--tls-key", str(pki / f"{who}.key")]


def _log_tail(path: Path) -> str:
    with contextlib.suppress(OSError):
        return path.read_text(errors="replace")[-2000:]
    return ""


@contextlib.contextmanager
def tls_cluster(pki: Path, logs: Path, workers: int) -> Iterator[str]:
    """A `dask scheduler --protocol tls` and ``workers`` TLS `dask worker` processes on
    loopback, all running when this yields the scheduler's address; every process (and its
    children) is ended on the way out, whatever happened."""
    port = free_port()
    addr = f"tls://127.0.0.1:{port}"
    procs: list[tuple[subprocess.Popen, Path]] = []

    def start(args: list[str], log: Path) -> None:
        with open(log, "wb") as fh:
            procs.append((subprocess.Popen(args, env=_env(), stdout=fh, stderr=subprocess.STDOUT,
                                           start_new_session=True), log))

    try:
        start([str(BIN / "dask"), "scheduler", "--protocol", "tls", "--host", "127.0.0.1",
               "--port", str(port), "--no-dashboard", *_tls_flags(pki, "scheduler")],
              logs / "scheduler.log")
        for k in range(workers):
            start([str(BIN / "dask"), "worker", addr, "--nthreads", "1", "--nworkers", "1",
                   "--host", "127.0.0.1", "--no-dashboard", *_tls_flags(pki, "worker")],
                  logs / f"worker{k}.log")
        from distributed import Client

        tls = _dask.read_security(pki / "client.yaml")
        deadline = time.monotonic() + STARTUP
        while True:  # the scheduler may not listen yet: Client's own retries, bounded
            dead = [log for p, log in procs if p.poll() is not None]
            assert not dead, f"{dead[0].name} exited:\n{_log_tail(dead[0])}"
            try:
                with Client(addr, security=tls.security(), timeout=5) as c:
                    c.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise AssertionError("the TLS cluster did not come up in time:\n" + "\n".join(
                        f"{log.name}: {_log_tail(log)}" for _, log in procs)) from None
                time.sleep(0.5)
        yield addr
    finally:
        for p, _ in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p, _ in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("m") / "small.yaml"
    p.write_text(MISSION)
    return p


def one_line(r) -> str:  # type: ignore[no-untyped-def]
    """The CLI's one-line error: exit 2, no traceback."""
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    lines = [x for x in r.output.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    return lines[0]


# ------------------------------------------------------------------ on a real TLS cluster
def test_a_sweep_over_tls_matches_the_embedded_cluster_and_strangers_are_refused(
        mission_file, pki, tmp_path):
    local = tmp_path / "local"
    r = runner.invoke(app, ["sweep", str(mission_file), "-o", str(local), *SWEEP_ARGS,
                            "--workers", "2"])
    assert r.exit_code == 0, r.output
    logs = tmp_path / "logs"
    logs.mkdir()
    with tls_cluster(pki, logs, 2) as addr:
        out = tmp_path / "tls"
        r = runner.invoke(app, ["sweep", str(mission_file), "-o", str(out), *SWEEP_ARGS,
                                "--scheduler", addr, "--security", str(pki / "client.yaml"),
                                "--workers", "2"])
        assert r.exit_code == 0, r.output
        assert (out / "sweep.csv").read_bytes() == (local / "sweep.csv").read_bytes()
        assert (out / "sweep.yaml").read_bytes() == (local / "sweep.yaml").read_bytes()
        # the runs ran on the workers, which listen on TLS themselves
        import csv

        with open(out / "timing.csv", newline="") as fh:
            workers = {row["worker"] for row in csv.DictReader(fh)}
        assert workers and all(w.startswith("tls://127.0.0.1:") for w in workers), workers
        # plan --starts takes the same options
        r = runner.invoke(app, ["plan", str(mission_file), "-o", str(tmp_path / "plan"),
                                "--starts", "2", "--duration", "10", "--scheduler", addr,
                                "--security", str(pki / "client.yaml"), "--workers", "2"])
        assert r.exit_code == 0, r.output
        doc = yaml.safe_load((tmp_path / "plan" / "plan.yaml").read_text())
        assert [x["run"] for x in doc["starts"]["runs"]] == [0, 1]

        # a certificate from another CA: the scheduler refuses it during the handshake
        line = one_line(runner.invoke(app, [
            "sweep", str(mission_file), "-o", str(tmp_path / "rogue"), *SWEEP_ARGS,
            "--scheduler", addr, "--security", str(pki / "rogue.yaml")]))
        # (the scheduler's alert, or its closing the connection at once when the alert is lost
        # in a race with the client's first write)
        assert line.startswith(f"error: --scheduler {addr}: TLS refused: the scheduler "), line
        assert f"{pki / 'rogue.pem'} (not signed by its CA)" in line or \
            f"not signed by its CA ({pki / 'rogue.pem'})" in line
        # trusting another CA: we refuse the scheduler's certificate
        line = one_line(runner.invoke(app, [
            "sweep", str(mission_file), "-o", str(tmp_path / "stranger"), *SWEEP_ARGS,
            "--scheduler", addr, "--security", str(pki / "stranger.yaml")]))
        assert "TLS refused: the scheduler's certificate is not signed by ca" in line
        assert "other-ca.pem" in line
        # a tls:// scheduler and no certificate at all: refused on our side, before connecting
        line = one_line(runner.invoke(app, [
            "sweep", str(mission_file), "-o", str(tmp_path / "none"), *SWEEP_ARGS,
            "--scheduler", addr]))
        assert line.startswith(f"error: --scheduler {addr}: a tls:// scheduler needs --security")
        # plain TCP to the TLS port (loopback, so allowed): the scheduler drops it
        line = one_line(runner.invoke(app, [
            "sweep", str(mission_file), "-o", str(tmp_path / "plain"), *SWEEP_ARGS,
            "--scheduler", addr.replace("tls://", "tcp://")]))
        assert "cannot reach a dask scheduler" in line
        assert not any((tmp_path / n).exists() for n in ("rogue", "stranger", "none", "plain"))

        # and what the scheduler itself does with a TLS client that shows no certificate (a
        # bare ssl socket, since covplan never connects so): no byte of dask's protocol
        host, port = addr.removeprefix("tls://").rsplit(":", 1)
        ctx = ssl.create_default_context(cafile=str(pki / "ca.pem"))
        ctx.check_hostname = False
        got: bytes | Exception
        with socket.create_connection((host, int(port)), timeout=10) as raw, \
                ctx.wrap_socket(raw) as s:
            try:
                got = s.recv(1)
            except (ssl.SSLError, ConnectionError) as exc:
                got = exc
        assert got == b"" or isinstance(got, (ssl.SSLError, ConnectionError)), got
        if isinstance(got, ssl.SSLError):
            assert "CERTIFICATE_REQUIRED" in str(got) or "HANDSHAKE" in str(got), got

        # the handshake that tells a refusal apart when dask's own connection lost the alert
        rogue = _dask.read_security(pki / "rogue.yaml")
        said = _dask._tls_probe(addr, rogue)
        assert said is not None and str(pki / "rogue.pem") in said, said
        assert "not signed by ca" in str(_dask._tls_probe(addr, _dask.read_security(
            pki / "stranger.yaml")))
        assert _dask._tls_probe(addr, _dask.read_security(pki / "client.yaml")) is None

        # the cluster still serves us after all that
        with _dask.client(addr, 2, tls=_dask.read_security(pki / "client.yaml")) as c:
            assert c.submit(sum, [1, 2, 3]).result(timeout=30) == 6


# ------------------------------------------------------------------ before any connection
@pytest.fixture
def no_connections(monkeypatch) -> list[object]:
    """Every outgoing socket connection attempt recorded and refused (none must happen)."""
    tried: list[object] = []

    def refuse(self, address, *_a):  # type: ignore[no-untyped-def]
        tried.append(address)
        raise ConnectionRefusedError(111, "no connections in this test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    return tried


@pytest.mark.parametrize("address", ["tcp://10.255.255.1:8786", "10.255.255.1:8786",
                                     "tcp://[fd00::1]:8786", "tcp://[::ffff:10.255.255.1]:8786"])
def test_plain_tcp_off_loopback_is_refused_before_any_connection(mission_file, tmp_path,
                                                                 no_connections, address):
    for cmd in (["sweep", str(mission_file), "-o", str(tmp_path / "s"), *SWEEP_ARGS],
                ["plan", str(mission_file), "-o", str(tmp_path / "p"), "--starts", "2"]):
        line = one_line(runner.invoke(app, [*cmd, "--scheduler", address]))
        assert f"--scheduler {address}: refused: plain tcp:// to " in line
        assert "arbitrary Python on every worker" in line and "--insecure" in line
    assert no_connections == []
    assert not (tmp_path / "s").exists() and not (tmp_path / "p").exists()


def test_which_hosts_are_loopback(monkeypatch, no_connections):
    check = _dask.check_scheduler
    for a in ("tcp://127.0.0.1:8786", "tcp://127.3.2.1:1", "tcp://[::1]:8786", "localhost:8786",
              "tcp://LOCALHOST:8786", "tcp://[::ffff:127.0.0.1]:8786"):
        assert check(a, None) is False, a  # accepted, no --insecure needed
    # names are resolved (here by a stand-in resolver: no DNS traffic in a test)
    table = {"myself.example": ["127.0.1.1", "::1"], "head.example": ["10.1.2.3"],
             "split.example": ["127.0.0.1", "192.0.2.7"]}

    def resolve(host, port, *a, **k):  # type: ignore[no-untyped-def]
        if host not in table:
            raise socket.gaierror(socket.EAI_NONAME, "unknown")
        return [(socket.AF_INET6 if ":" in ip else socket.AF_INET, socket.SOCK_STREAM, 6, "",
                 (ip, port)) for ip in table[host]]

    monkeypatch.setattr(socket, "getaddrinfo", resolve)
    assert check("tcp://myself.example:8786", None) is False
    for a in ("tcp://head.example:8786", "tcp://split.example:8786", "tcp://nowhere.example:1",
              "tcp://10.255.255.1:8786"):
        with pytest.raises(InputError, match="not this machine's loopback"):
            check(a, None)
        assert check(a, None, insecure=True) is True  # accepted, with the warning's flag
    assert no_connections == []


@given(st.ip_addresses())
def test_a_plain_tcp_address_is_accepted_without_insecure_only_on_loopback(ip):
    # IP literals: nothing is resolved, nothing connected
    host = f"[{ip}]" if ip.version == 6 else str(ip)
    mapped = getattr(ip, "ipv4_mapped", None)
    loopback = (mapped or ip).is_loopback
    assert loopback == (ip in ipaddress.ip_network("127.0.0.0/8") or str(ip) == "::1"
                        or (mapped is not None and mapped in ipaddress.ip_network("127.0.0.0/8")))
    if loopback:
        assert _dask.check_scheduler(f"tcp://{host}:8786", None) is False
    else:
        with pytest.raises(InputError, match="not this machine's loopback"):
            _dask.check_scheduler(f"tcp://{host}:8786", None)
    assert _dask.check_scheduler(f"tcp://{host}:8786", None, insecure=True) is (not loopback)


def test_scheduler_addresses_and_security_that_do_not_fit(mission_file, pki, tmp_path,
                                                           no_connections):
    tls = _dask.read_security(pki / "client.yaml")
    assert (tls.ca, tls.cert, tls.key) == (pki / "ca.pem", pki / "client.pem", pki / "client.key")
    with pytest.raises(InputError, match="is plain tcp://; expected its tls:// address"):
        _dask.check_scheduler("tcp://127.0.0.1:8786", tls)
    for bad in ("inproc://x", "ucx://10.0.0.1:8786", "tcp://", "tcp://h:port"):
        with pytest.raises(InputError, match="expected the address of a dask scheduler"):
            _dask.check_scheduler(bad, tls)
    base = ["sweep", str(mission_file), "-o", str(tmp_path / "s"), *SWEEP_ARGS]
    line = one_line(runner.invoke(app, [*base, "--security", str(pki / "client.yaml")]))
    assert line == ("error: --security: needs --scheduler tls://host:port (the embedded "
                    "cluster runs on this machine only)")
    assert no_connections == []


def security_file(folder: Path, pki: Path, text: str) -> Path:
    p = folder / "sec.yaml"
    p.write_text(text.format(pki=pki))
    return p


@pytest.mark.parametrize(("text", "expected"), [
    ("ca: {pki}/ca.pem\ncert: {pki}/client.pem\n", "sec.yaml: key: missing required key"),
    ("ca: {pki}/ca.pem\ncert: {pki}/client.pem\nkey: {pki}/client.key\ncrl: x\n",
     "sec.yaml: crl: unknown key; expected only ca, cert and key"),
    ("ca: {pki}/ca.pem\ncert: 3\nkey: {pki}/client.key\n",
     "sec.yaml: cert: expected the path of a PEM file, got a number (3)"),
    ("ca: {pki}/nope.pem\ncert: {pki}/client.pem\nkey: {pki}/client.key\n",
     "sec.yaml: ca: {pki}/nope.pem: no such file"),
    ("ca: {pki}\ncert: {pki}/client.pem\nkey: {pki}/client.key\n",
     "sec.yaml: ca: {pki} is a folder; expected a PEM file"),
    ("ca: {pki}/client.key\ncert: {pki}/client.pem\nkey: {pki}/client.key\n",
     "sec.yaml: ca: {pki}/client.key: expected a PEM certificate"),
    ("ca: {pki}/ca.pem\ncert: {pki}/client.key\nkey: {pki}/client.key\n",
     "sec.yaml: cert: {pki}/client.key: expected a PEM certificate"),
    ("ca: {pki}/ca.pem\ncert: {pki}/client.pem\nkey: {pki}/rogue.key\n",
     "sec.yaml: key: {pki}/rogue.key: a private key that does not belong to the certificate "
     "{pki}/client.pem"),
    ("ca: {pki}/ca.pem\ncert: {pki}/client.pem\nkey: {pki}/client.pem\n",
     "sec.yaml: key: {pki}/client.pem: no PEM private key"),
    ("ca: {pki}/ca.pem\ncert: {pki}/locked.pem\nkey: {pki}/locked.key\n",
     "sec.yaml: key: {pki}/locked.key: an encrypted key; expected an unencrypted one"),
    ("[ca, cert, key]\n", "sec.yaml: expected a mapping"),
    ("ca: [\n", "sec.yaml: not valid YAML"),
])
def test_a_bad_security_file_is_one_line(mission_file, pki, tmp_path, no_connections, text,
                                         expected):
    sec = security_file(tmp_path, pki, text)
    line = one_line(runner.invoke(app, [
        "sweep", str(mission_file), "-o", str(tmp_path / "s"), *SWEEP_ARGS,
        "--scheduler", "tls://127.0.0.1:9", "--security", str(sec)]))
    assert expected.format(pki=pki) in line, line
    assert no_connections == [] and not (tmp_path / "s").exists()


def test_security_paths_are_relative_to_the_file_and_unreadable_files_are_one_line(
        pki, tmp_path):
    sec = pki / "relative.yaml"
    sec.write_text("ca: ./ca.pem\ncert: client.pem\nkey: client.key\n")
    assert _dask.read_security(sec).key == pki / "client.key"
    # a path through a file: an error other than "no such file" (root reads any mode bits)
    sec = security_file(tmp_path, pki, "ca: {pki}/ca.pem\ncert: {pki}/client.pem\n"
                        "key: {pki}/client.key/k\n")
    with pytest.raises(InputError, match=r"sec.yaml: key: .*client.key/k: cannot read \(Not a "):
        _dask.read_security(sec)


def test_insecure_accepts_plain_tcp_off_loopback_with_a_warning(capsys, no_connections):
    from covplan.cli._cluster import check_cluster

    assert check_cluster("tcp://10.255.255.1:8786", None, True) is None
    said = capsys.readouterr().err
    assert "warning: --insecure: plain tcp:// to tcp://10.255.255.1:8786" in said
    assert check_cluster("tcp://127.0.0.1:8786", None, True) is None  # loopback: no warning
    assert capsys.readouterr().err == ""
    assert no_connections == []
