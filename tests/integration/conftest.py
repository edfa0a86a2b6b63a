"""A real daqctl service: uvicorn in a subprocess on 127.0.0.1 (free port), simulated backend, temp state dir.

Why a subprocess and not an in-process TestClient: what these tests prove is
about the real thing — a process that can be SIGTERM'd and ``kill -9``'d, a
journal that must survive it, and the event stream over a real socket.

:class:`InProcessServer` is the same app under the same uvicorn on a real socket,
in the test's own process, for the tests that must reach the simulated card to
inject a fault (a zero that fails, a start that hangs) while requests arrive.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import httpx
import pytest

from daqctl.client import Client
from tests.conftest import step_seq

if TYPE_CHECKING:
    from api.container import Container
    from daqctl.sim_backend.simdaq import SimDaq

ROOT = Path(__file__).resolve().parents[2]
TOKENS = {
    "viewer": "viewer-token-0123456789abcdef",
    "operator": "operator-token-0123456789abcdef",
}
STARTUP_S = 60.0


def free_port() -> int:
    """A port nobody listens on right now (127.0.0.1)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def step_sequence(repeat: int, *, direction: str = "+", name: str | None = None, home: bool = False) -> dict[str, Any]:
    """A 2×2 stepping sequence lasting ``repeat`` × 0.1 s of device time.

    ``home``: every MPM to ``x-y-`` first (0.16 s more): what a sequence after a cancel or an
    e-stop needs, as a step cut short leaves the corners it would change unknown.
    """
    doc = step_seq("x", 3, 1, repeat=repeat, return_a=7, direction=direction)
    if home:
        doc["items"].insert(0, {"type": "home", "corner": "x-y-"})
    if name:
        doc["name"] = name
    return doc


@dataclass
class LiveServer:
    """One service process; ``restart()`` keeps its state directory and port."""

    state_dir: Path
    sim_speed: float
    env_extra: dict[str, str] = field(default_factory=dict)
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen[bytes] | None = None
    starts: int = 0
    _log: TextIO | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return self.state_dir.parent / f"server-{self.port}.log"

    def headers(self, role: str | None) -> dict[str, str]:
        return {"Authorization": f"Bearer {TOKENS[role]}"} if role else {}

    def client(self, role: str = "operator") -> Client:
        return Client(self.url, TOKENS[role], timeout_s=30.0)

    def http(self, role: str | None = "operator") -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers(role), timeout=30.0)

    def command(self) -> list[str]:
        """The service's command line (a subclass picks another backend)."""
        return [
            sys.executable,
            "-m",
            "api",
            "--backend",
            "sim",
            "--rig",
            str(ROOT / "deploy/rigs/daa-2x2.toml"),
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--state-dir",
            str(self.state_dir),
            "--sim-speed",
            str(self.sim_speed),
        ]

    def start(self) -> LiveServer:
        env = {k: v for k, v in os.environ.items() if not k.startswith("DAQCTL_")}
        env["DAQCTL_TOKENS"] = json.dumps([{"name": role, "role": role, "token": tok} for role, tok in TOKENS.items()])
        env["DAQCTL_SSE_KEEPALIVE_S"] = "1"
        env["DAQCTL_ESTOP_PORT"] = "0"  # any free port: /health says which
        env.update(self.env_extra)
        self._log = self.log_path.open("a", encoding="utf-8")
        self.proc = subprocess.Popen(
            self.command(),
            cwd=ROOT,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self.starts += 1
        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                if httpx.get(f"{self.url}/api/v1/health", timeout=1.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        self.kill9()
        raise RuntimeError(f"server did not start in {STARTUP_S} s:\n{self.log_tail()}")

    def log_tail(self, n: int = 40) -> str:
        try:
            return "\n".join(self.log_path.read_text(encoding="utf-8").splitlines()[-n:])
        except OSError:
            return ""

    def log_events(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log_path.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
        return out

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def stop(self, timeout_s: float = 20.0) -> int | None:
        """SIGTERM and wait (then SIGKILL if it hangs); returns the exit status."""
        if self.proc is None:
            return None
        rc = self.proc.poll()
        if rc is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                rc = self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                rc = self.proc.wait(10)
        self.proc = None
        self._close_log()
        return rc

    def kill9(self) -> None:
        """``kill -9``: no handler runs, nothing is flushed but what was committed."""
        if self.proc is not None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)
            self.proc = None
        self._close_log()

    def restart(self) -> LiveServer:
        self.stop()
        return self.start()


ServerFactory = Callable[..., LiveServer]


@pytest.fixture
def start_server(tmp_path: Path) -> Iterator[ServerFactory]:
    """Start servers (each with its own state dir under tmp_path); all are stopped at the end."""
    servers: list[LiveServer] = []

    def start(*, sim_speed: float = 10.0, name: str = "state", **env: str) -> LiveServer:
        s = LiveServer(tmp_path / name, sim_speed, {f"DAQCTL_{k.upper()}": v for k, v in env.items()})
        servers.append(s)
        return s.start()

    yield start
    for s in servers:
        s.stop()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One shared server (10× simulated speed) for tests that leave it as they found it."""
    s = LiveServer(tmp_path_factory.mktemp("shared") / "state", 10.0)
    s.start()
    yield s
    s.stop()


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll ``predicate`` until true; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(poll_s)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


@dataclass
class InProcessServer:
    """The service under real uvicorn on 127.0.0.1, in this process (its simulated card within reach)."""

    state_dir: Path
    sim_speed: float
    port: int = field(default_factory=free_port)
    estop_zero_wait_s: float = 0.5
    rig_path: Path = ROOT / "deploy/rigs/daa-2x2.toml"
    _server: Any = None
    _thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def headers(self, role: str | None) -> dict[str, str]:
        return {"Authorization": f"Bearer {TOKENS[role]}"} if role else {}

    def http(self, role: str | None = "operator") -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers(role), timeout=30.0)

    def client(self, role: str = "operator") -> Client:
        return Client(self.url, TOKENS[role], timeout_s=30.0)

    @property
    def estop_url(self) -> str:
        """The e-stop listener's URL (``estop_url`` of ``/health``)."""
        url = httpx.get(f"{self.url}/api/v1/health", timeout=10).json()["estop_url"]
        assert isinstance(url, str)
        return url

    @property
    def container(self) -> Container:
        container: Container | None = self._server.config.app.state.container
        assert container is not None, "the service is not running"
        return container

    @property
    def card(self) -> SimDaq:
        from daqctl.sim_backend.simdaq import SimDaq

        driver = self.container.scheduler.controller.driver
        assert isinstance(driver, SimDaq)
        return driver

    @property
    def cards(self) -> list[SimDaq]:
        """Every simulated card the service drives: the one, or each card of a set (the master first)."""
        from daqctl.drivers.card_set import CardSet
        from daqctl.sim_backend.simdaq import SimDaq

        driver = self.container.scheduler.controller.driver
        drivers = [c.driver for c in driver.cards] if isinstance(driver, CardSet) else [driver]
        assert all(isinstance(d, SimDaq) for d in drivers)
        return [d for d in drivers if isinstance(d, SimDaq)]

    def start(self) -> InProcessServer:
        import uvicorn

        from api.server import create_app
        from api.settings import ServiceSettings, TokenConfig

        settings = ServiceSettings(
            rig_path=self.rig_path,
            backend="sim",
            host="127.0.0.1",
            port=self.port,
            state_dir=self.state_dir,
            sim_speed=self.sim_speed,
            sse_keepalive_s=1.0,
            estop_port=0,
            estop_zero_wait_s=self.estop_zero_wait_s,
            tokens=[TokenConfig.model_validate({"name": r, "role": r, "token": t}) for r, t in TOKENS.items()],
        )
        app = create_app(settings)
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_config=None, access_log=False)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="test-uvicorn", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + STARTUP_S
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the in-process server did not start")
            time.sleep(0.05)
        return self

    def stop(self) -> None:
        if self._server is not None and self._thread is not None:
            if self._server.config.app.state.container is not None:
                for card in self.cards:
                    card.fail_zeros(False)  # a failed test must not leave a card unable to zero
            self._server.should_exit = True
            self._thread.join(30)
            assert not self._thread.is_alive(), "the in-process server did not stop"
        self._thread = None


@pytest.fixture
def inprocess_server(tmp_path: Path) -> Iterator[Callable[..., InProcessServer]]:
    """Start in-process servers; each is stopped at the end (outputs zeroed, journal closed)."""
    servers: list[InProcessServer] = []

    def start(*, sim_speed: float = 2.0, estop_zero_wait_s: float = 0.5, rig: Path | None = None) -> InProcessServer:
        s = InProcessServer(tmp_path / f"state-{len(servers)}", sim_speed, estop_zero_wait_s=estop_zero_wait_s)
        if rig is not None:
            s.rig_path = rig
        servers.append(s)
        return s.start()

    yield start
    for s in servers:
        s.stop()


# ---- the simulated device server, in real time, for the tests about the card --------------------


def card_only_rig(directory: Path) -> Path:
    """The 2×2 rig without its [physics] tables, in ``directory``: tests about the card, not the plate."""
    text = (ROOT / "deploy" / "rigs" / "daa-2x2.toml").read_text(encoding="utf-8")
    path = directory / "daa-2x2-card-only.toml"
    path.write_text(text[: text.index("\n[physics]")] + "\n", encoding="utf-8")
    return path


def daqctl_cli(*args: str) -> list[str]:
    """The command line of ``daqctl ARGS`` with this interpreter."""
    return [sys.executable, "-m", "daqctl.cli.main", *args]


@dataclass
class DeviceServer:
    """A running ``daqctl sim-grpc-server``: its process, address and a channel to probe it."""

    proc: subprocess.Popen[bytes]
    address: str
    channel: Any

    def probe(self) -> dict[str, Any]:
        """What the card outputs now (in-process, to poll cheaply)."""
        from daqctl.sim_backend.grpc_server.probe import read_probe

        return read_probe(self.channel)

    def probe_cli(self) -> dict[str, Any]:
        """The same through ``daqctl sim-probe --json``, as a user runs it."""
        out = subprocess.run(daqctl_cli("sim-probe", "--grpc", self.address, "--json"), capture_output=True, timeout=30)
        assert out.returncode == 0, out.stderr.decode()
        answer: dict[str, Any] = json.loads(out.stdout)
        return answer


@contextlib.contextmanager
def sim_device_server(rig_file: Path, log_dir: Path, *, startup_s: float = STARTUP_S) -> Iterator[DeviceServer]:
    """``daqctl sim-grpc-server --sim-speed 1`` on a free port, until it answers a probe; killed after."""
    import grpc

    from daqctl.errors import DaqError

    port = free_port()
    log = (log_dir / "sim-grpc-server.log").open("wb")
    proc = subprocess.Popen(
        daqctl_cli("sim-grpc-server", "--rig", str(rig_file), "--port", str(port), "--sim-speed", "1"),
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    srv = DeviceServer(proc, f"127.0.0.1:{port}", grpc.insecure_channel(f"127.0.0.1:{port}"))
    try:
        deadline = time.monotonic() + startup_s
        while True:
            assert proc.poll() is None, "sim-grpc-server exited"
            try:
                srv.probe()
                break
            except DaqError:
                assert time.monotonic() < deadline, "sim-grpc-server did not answer"
                time.sleep(0.2)
        yield srv
    finally:
        srv.channel.close()
        proc.kill()
        proc.wait(10)
        log.close()


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 2×2 rig without its [physics] tables: the card tests are about the card, not the plate."""
    return card_only_rig(tmp_path_factory.mktemp("rig"))


@pytest.fixture(scope="module")
def device_server(rig_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[DeviceServer]:
    """``daqctl sim-grpc-server`` for this module's tests, in real time (``--sim-speed 1``)."""
    with sim_device_server(rig_file, tmp_path_factory.mktemp("devsrv")) as srv:
        yield srv
