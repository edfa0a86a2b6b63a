"""The link to an NI gRPC Device Server: TLS, keepalive, and a deadline on every RPC.

``nidaqmx`` passes no deadline to its RPCs, so on a half-open connection every call, the e-stop's abort included,
would block forever; the channel built here puts a deadline on every call and keepalive pings on the connection.
TLS takes PEM files, without NI's ``nitlsconfig`` tool. How: docs/internals/drivers.md."""

from __future__ import annotations

import contextlib
import socket
import ssl
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from daqctl.errors import ConfigError, DeviceLost

#: Keepalive ping period while calls are in flight, s.
KEEPALIVE_S = 5.0
#: How long a ping may go unanswered before the connection counts as dead, s.
KEEPALIVE_TIMEOUT_S = 5.0
#: Added to a call's own time (wait, write timeout) for its deadline, s.
DEADLINE_MARGIN_S = 2.0


@dataclass(frozen=True)
class GrpcTls:
    """PEM files: the CA that signed the server's certificate; a client certificate and key for mutual TLS."""

    ca_path: Path
    cert_path: Path | None = None
    key_path: Path | None = None

    def credentials(self, grpc: Any) -> Any:
        """``grpc.ssl_channel_credentials`` from the files (read now, so a bad path is a clear error)."""
        if (self.cert_path is None) != (self.key_path is None):
            raise ConfigError("--grpc-cert and --grpc-key go together (mutual TLS)", code="config.tls")
        try:
            ca = self.ca_path.read_bytes()
            cert = self.cert_path.read_bytes() if self.cert_path is not None else None
            key = self.key_path.read_bytes() if self.key_path is not None else None
        except OSError as e:
            raise ConfigError(f"{e.filename}: cannot read TLS file: {e.strerror}", code="config.tls") from None
        return grpc.ssl_channel_credentials(root_certificates=ca, private_key=key, certificate_chain=cert)


class _CallDetails(NamedTuple):
    method: str
    timeout: float | None
    metadata: Any
    credentials: Any
    wait_for_ready: bool | None
    compression: Any


@dataclass(frozen=True)
class GrpcLink:
    """Where the NI gRPC Device Server is and how to reach it.

    Args:
        address: ``host:port``.
        tls: TLS files; ``None`` for a plain connection (only sensible on 127.0.0.1 or a closed lab network).
        connect_timeout_s: How long to wait for the connection when opening.
        rpc_timeout_s: Deadline of every RPC that carries no time of its own.
        abort_timeout_s: Deadline of the abort and of the zero after it (the e-stop path).
    """

    address: str
    tls: GrpcTls | None = None
    connect_timeout_s: float = 5.0
    rpc_timeout_s: float = 5.0
    abort_timeout_s: float = 2.0

    @property
    def secure(self) -> bool:
        """Whether the link uses TLS."""
        return self.tls is not None

    def open_channel(self) -> tuple[Any, Any]:
        """``(channel, raw_channel)``: the channel with deadlines for every call, and the one under it."""
        grpc = _grpc()
        options = [
            ("grpc.keepalive_time_ms", int(KEEPALIVE_S * 1000)),
            ("grpc.keepalive_timeout_ms", int(KEEPALIVE_TIMEOUT_S * 1000)),
            ("grpc.keepalive_permit_without_calls", 0),
        ]
        if self.tls is not None:
            raw = grpc.secure_channel(self.address, self.tls.credentials(grpc), options=options)
        else:
            raw = grpc.insecure_channel(self.address, options=options)
        return grpc.intercept_channel(raw, _deadline_interceptor(grpc, self)), raw

    def connect(self) -> tuple[Any, Any]:
        """Open the channel and wait until it is ready.

        Raises:
            DeviceLost: not reachable within ``connect_timeout_s``, with what was found (refused,
                TLS refused, plain vs TLS mismatch).
        """
        grpc = _grpc()
        channel, raw = self.open_channel()
        settled = threading.Event()
        seen: list[Any] = []
        ends = (grpc.ChannelConnectivity.READY, grpc.ChannelConnectivity.TRANSIENT_FAILURE)

        def on_state(state: Any) -> None:
            if state in ends:
                seen.append(state)
                settled.set()

        # The first failure to connect (refused, TLS refused) is an answer: no need to wait it out.
        raw.subscribe(on_state, try_to_connect=True)
        settled.wait(self.connect_timeout_s)
        raw.unsubscribe(on_state)
        if seen and seen[-1] == grpc.ChannelConnectivity.READY:
            return channel, raw
        channel.close()
        when = "" if seen else f" within {self.connect_timeout_s:g} s"
        raise DeviceLost(
            f"NI gRPC Device Server at {self.address} not reachable{when}: {diagnose(self.address, self.tls)}",
            code="daq.device_lost",
        )

    @contextlib.contextmanager
    def deadline(self, seconds: float) -> Iterator[None]:
        """Give this thread's RPCs at most ``seconds`` each while inside the block."""
        previous = getattr(_override, "seconds", None)
        _override.seconds = seconds if previous is None else min(previous, seconds)
        try:
            yield
        finally:
            _override.seconds = previous

    def deadline_for(self, request: Any) -> float:
        """The deadline of one call: its own time plus a margin, or the default (shortened by :meth:`deadline`)."""
        own: float | None = None
        for field in ("time_to_wait", "timeout"):
            value = getattr(request, field, None)
            if isinstance(value, float | int) and value >= 0:
                own = float(value) + DEADLINE_MARGIN_S
                break
        seconds = own if own is not None else self.rpc_timeout_s
        override = getattr(_override, "seconds", None)
        return seconds if override is None else min(seconds, override)


_override = threading.local()


def _grpc() -> Any:
    import importlib

    return importlib.import_module("grpc")


def _deadline_interceptor(grpc: Any, link: GrpcLink) -> Any:
    """A unary client interceptor that gives every call a deadline (keeps a shorter one the caller set)."""

    class DeadlineInterceptor(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor):  # type: ignore[misc]
        def _details(self, details: Any, request: Any) -> Any:
            timeout = link.deadline_for(request)
            if details.timeout is not None:
                timeout = min(timeout, details.timeout)
            return _CallDetails(
                details.method,
                timeout,
                details.metadata,
                details.credentials,
                getattr(details, "wait_for_ready", None),
                getattr(details, "compression", None),
            )

        def intercept_unary_unary(self, continuation: Callable[..., Any], details: Any, request: Any) -> Any:
            return continuation(self._details(details, request), request)

        def intercept_unary_stream(self, continuation: Callable[..., Any], details: Any, request: Any) -> Any:
            return continuation(self._details(details, request), request)

    return DeadlineInterceptor()


def diagnose(address: str, tls: GrpcTls | None, timeout_s: float = 2.0) -> str:
    """Why a channel did not become ready, found by a plain TCP connect and a TLS handshake of our own."""
    host, _, port_text = address.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        return f"{address!r} is not host:port"
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as e:
        return f"nothing accepts connections there ({e.strerror or e})"
    with sock:
        ctx = ssl.create_default_context()
        ctx.set_alpn_protocols(["h2"])
        if tls is None:
            ctx.check_hostname = False
            ctx.verify_mode = ssl.CERT_NONE
        else:
            ctx.load_verify_locations(cafile=str(tls.ca_path))
            if tls.cert_path is not None and tls.key_path is not None:
                ctx.load_cert_chain(str(tls.cert_path), str(tls.key_path))
        sock.settimeout(timeout_s)
        try:
            with ctx.wrap_socket(sock, server_hostname=host):
                pass
        except ssl.SSLCertVerificationError as e:
            trusted_by = tls.ca_path if tls else "this client"
            return f"TLS: the server's certificate is not trusted by {trusted_by} ({e.verify_message})"
        except ssl.SSLError as e:
            if tls is None:
                return "it accepts connections, but the gRPC handshake did not complete (plain TCP expected)"
            why = e.reason or e
            return f"TLS handshake failed ({why}): is the server plain TCP, or does it want a client certificate?"
        except OSError as e:
            return f"the connection was accepted, then {e.strerror or 'dropped'}: is it a gRPC server?"
        if tls is None:
            return "the server speaks TLS: pass --grpc-ca (the CA that signed its certificate)"
        return (
            "the TLS handshake succeeds, but gRPC does not: does the server want a client certificate "
            "(--grpc-cert/--grpc-key)?"
        )
