"""A TCP proxy on 127.0.0.1 that can go silent: a server that accepts connections and then never answers.

Between a client and a device server it forwards bytes both ways until
:meth:`FreezingProxy.freeze`; from then on it keeps every connection open and
accepts new ones, but forwards nothing (no answers, no keepalive acks), exactly
what a half-open TCP connection or a hung server looks like to the client.
"""

from __future__ import annotations

import contextlib
import socket
import threading


class FreezingProxy:
    """Forward ``127.0.0.1:<port>`` to ``upstream`` until frozen."""

    def __init__(self, upstream: str) -> None:
        host, _, port = upstream.rpartition(":")
        self._upstream = (host, int(port))
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = int(self._listener.getsockname()[1])
        self._frozen = threading.Event()
        self._closed = threading.Event()
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, name="proxy-accept", daemon=True).start()

    @property
    def address(self) -> str:
        """``127.0.0.1:<port>``."""
        return f"127.0.0.1:{self.port}"

    def freeze(self) -> None:
        """Stop forwarding anything; keep every connection open."""
        self._frozen.set()

    def close(self) -> None:
        """Close every connection and the listener."""
        self._closed.set()
        with self._lock:
            socks, self._sockets = self._sockets, []
        for s in [self._listener, *socks]:
            with contextlib.suppress(OSError):
                s.close()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            with self._lock:
                self._sockets.append(client)
            if self._frozen.is_set():
                continue  # accepted, never answered
            try:
                server = socket.create_connection(self._upstream, timeout=5)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._sockets.append(server)
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        src.settimeout(0.1)
        while not self._closed.is_set():
            if self._frozen.is_set():
                self._closed.wait(0.1)  # hold the connection, read nothing, send nothing
                continue
            try:
                data = src.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                with contextlib.suppress(OSError):
                    dst.shutdown(socket.SHUT_WR)
                return
            if self._frozen.is_set():
                continue  # arrived as the freeze began: dropped
            try:
                dst.sendall(data)
            except OSError:
                return
