"""MAVLink over sockets: byte links for the endpoints of :mod:`fleet.mavlink.endpoint`.

The driver and the vehicle simulator use these rather than ``mavutil.mavlink_connection`` because
mavutil's TCP client prints to stdout, blocks in ``sleep`` while it reconnects, and keeps a half-parsed frame
of the old connection in its parser. A link here only moves bytes: each chunk it returns names the
*stream* it came from (a TCP connection or a UDP peer), and :class:`~fleet.mavlink.codec.MavlinkCodec`
keeps one pymavlink parser per stream, so a frame cut by a reconnect never runs into the next
connection's bytes.

Concurrency: a link's :meth:`recv` is called by one thread and :meth:`send` by any number of threads;
each link's ``_lock`` guards its socket set against a reconnect or an accept happening while another
thread sends.
"""

from __future__ import annotations

import errno
import selectors
import socket
import threading
import time
from dataclasses import dataclass
from typing import Final, Protocol

from fleet.errors import ConfigError
from fleet.mavlink.endpoint import Endpoint, parse_endpoint

__all__ = [
    "ByteLink",
    "Chunk",
    "TcpClientLink",
    "TcpServerLink",
    "UdpLink",
    "open_link",
]

_UDP_MAX: Final = 65535
_TCP_READ: Final = 65536


@dataclass(frozen=True, slots=True)
class Chunk:
    """Bytes received from one stream (a TCP connection or a UDP peer), at one receive call."""

    data: bytes
    stream: int


class ByteLink(Protocol):
    """Moves MAVLink bytes; knows nothing of messages."""

    def recv(self, timeout_s: float) -> list[Chunk]:
        """Bytes that arrived within ``timeout_s`` (s, wall time); an empty list when none did."""
        ...

    def send(self, data: bytes) -> None:
        """Send to the peer(s); best effort: dropped when there is no peer."""
        ...

    @property
    def connected(self) -> bool:
        """Whether there is a peer to send to right now."""
        ...

    def close(self) -> None:
        """Close every socket; idempotent."""
        ...


class UdpLink:
    """``udpin`` (bound, replies to peers heard from) or ``udpout`` (sends to a fixed address).

    Each peer address is its own stream: datagrams from different peers are parsed apart.
    """

    def __init__(self, endpoint: Endpoint, *, peer_timeout_s: float = 10.0) -> None:
        if endpoint.kind not in ("udpin", "udpout"):
            raise ValueError(f"UdpLink needs a udpin or udpout endpoint, got {endpoint}")
        self.endpoint = endpoint
        self._peer_timeout_s = peer_timeout_s
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._dest: tuple[str, int] | None = None
        if endpoint.kind == "udpin":
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((endpoint.host, endpoint.port))
        else:
            self._dest = (socket.gethostbyname(endpoint.host), endpoint.port)
        self._lock = threading.Lock()  # guards _peers and _streams
        self._peers: dict[tuple[str, int], float] = {}
        self._streams: dict[tuple[str, int], int] = {}
        self._closed = False

    @property
    def local_port(self) -> int:
        """The bound port (useful with port 0)."""
        return int(self._sock.getsockname()[1])

    @property
    def connected(self) -> bool:
        if self._dest is not None:
            return True
        now = time.monotonic()
        with self._lock:
            return any(now - t < self._peer_timeout_s for t in self._peers.values())

    def recv(self, timeout_s: float) -> list[Chunk]:
        if self._closed:
            time.sleep(timeout_s)
            return []
        sel = selectors.DefaultSelector()
        try:
            sel.register(self._sock, selectors.EVENT_READ)
            if not sel.select(timeout_s):
                return []
        except (OSError, ValueError):  # closed by another thread
            return []
        finally:
            sel.close()
        out: list[Chunk] = []
        for _ in range(256):
            try:
                data, addr = self._sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                # ICMP port-unreachable from an earlier send surfaces here on Linux; it is not fatal.
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET, errno.EBADF):
                    break
                raise
            with self._lock:
                self._peers[addr] = time.monotonic()
                stream = self._streams.setdefault(addr, len(self._streams))
            out.append(Chunk(data, stream))
        return out

    def send(self, data: bytes) -> None:
        if self._closed:
            return
        if self._dest is not None:
            targets = [self._dest]
        else:
            now = time.monotonic()
            with self._lock:
                targets = [a for a, t in self._peers.items() if now - t < self._peer_timeout_s]
        for addr in targets:
            try:
                self._sock.sendto(data, addr)
            except OSError:
                pass  # best effort, like a radio

    def close(self) -> None:
        self._closed = True
        self._sock.close()


class TcpClientLink:
    """``tcp:HOST:PORT`` client that reconnects, without blocking, every ``reconnect_s`` while down.

    Every connection is a new stream.
    """

    def __init__(self, endpoint: Endpoint, *, reconnect_s: float = 0.5) -> None:
        if endpoint.kind != "tcp":
            raise ValueError(f"TcpClientLink needs a tcp endpoint, got {endpoint}")
        self.endpoint = endpoint
        self._reconnect_s = reconnect_s
        self._lock = threading.Lock()  # guards _sock and _stream
        self._sock: socket.socket | None = None
        self._stream = -1
        self._next_try = 0.0
        self._closed = False
        self.connections = 0
        """How many connections were made so far."""

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._sock is not None

    def _try_connect(self) -> None:
        now = time.monotonic()
        if now < self._next_try:
            return
        self._next_try = now + self._reconnect_s
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(min(self._reconnect_s, 1.0))
        try:
            sock.connect((self.endpoint.host, self.endpoint.port))
        except OSError:
            sock.close()
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        with self._lock:
            self._sock = sock
            self._stream += 1
            self.connections += 1

    def _drop(self, sock: socket.socket) -> None:
        with self._lock:
            if self._sock is sock:
                self._sock = None
        sock.close()

    def recv(self, timeout_s: float) -> list[Chunk]:
        if self._closed:
            time.sleep(timeout_s)
            return []
        with self._lock:
            sock, stream = self._sock, self._stream
        if sock is None:
            self._try_connect()
            with self._lock:
                sock, stream = self._sock, self._stream
            if sock is None:
                time.sleep(min(timeout_s, self._reconnect_s))
                return []
        sel = selectors.DefaultSelector()
        try:
            sel.register(sock, selectors.EVENT_READ)
            ready = sel.select(timeout_s)
        except (OSError, ValueError):
            return []
        finally:
            sel.close()
        if not ready:
            return []
        try:
            data = sock.recv(_TCP_READ)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            self._drop(sock)
            return []
        if not data:  # EOF: the server went away
            self._drop(sock)
            return []
        return [Chunk(data, stream)]

    def send(self, data: bytes) -> None:
        with self._lock:
            sock = self._sock
        if sock is None or self._closed:
            return
        try:
            _send_all(sock, data)
        except OSError:
            self._drop(sock)

    def close(self) -> None:
        self._closed = True
        with self._lock:
            sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()


class TcpServerLink:
    """``tcpin:HOST:PORT`` server: accepts any number of clients and sends to all of them.

    Every accepted client is a new stream.
    """

    def __init__(self, endpoint: Endpoint) -> None:
        if endpoint.kind != "tcpin":
            raise ValueError(f"TcpServerLink needs a tcpin endpoint, got {endpoint}")
        self.endpoint = endpoint
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((endpoint.host, endpoint.port))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self._lock = threading.Lock()  # guards _clients
        self._clients: dict[int, socket.socket] = {}
        self._next_stream = 0
        self._closed = False

    @property
    def local_port(self) -> int:
        return int(self._listener.getsockname()[1])

    @property
    def connected(self) -> bool:
        with self._lock:
            return bool(self._clients)

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def recv(self, timeout_s: float) -> list[Chunk]:
        if self._closed:
            time.sleep(timeout_s)
            return []
        sel = selectors.DefaultSelector()
        with self._lock:
            clients = dict(self._clients)
        try:
            sel.register(self._listener, selectors.EVENT_READ, None)
            for stream, sock in clients.items():
                sel.register(sock, selectors.EVENT_READ, stream)
            ready = sel.select(timeout_s)
        except (OSError, ValueError):
            sel.close()
            return []
        sel.close()
        out: list[Chunk] = []
        for key, _ in ready:
            if key.data is None:
                self._accept()
                continue
            stream = int(key.data)
            sock = clients[stream]
            try:
                data = sock.recv(_TCP_READ)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if data:
                out.append(Chunk(data, stream))
            else:
                self._drop(stream)
        return out

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except OSError:
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        with self._lock:
            self._clients[self._next_stream] = sock
            self._next_stream += 1

    def _drop(self, stream: int) -> None:
        with self._lock:
            sock = self._clients.pop(stream, None)
        if sock is not None:
            sock.close()

    def send(self, data: bytes) -> None:
        with self._lock:
            clients = list(self._clients.items())
        for stream, sock in clients:
            try:
                _send_all(sock, data)
            except OSError:
                self._drop(stream)

    def close(self) -> None:
        self._closed = True
        with self._lock:
            clients, self._clients = list(self._clients.values()), {}
        for sock in clients:
            sock.close()
        self._listener.close()


def _send_all(sock: socket.socket, data: bytes, timeout_s: float = 1.0) -> None:
    """Write all of ``data`` to a non-blocking socket, waiting at most ``timeout_s`` for buffer space."""
    view = memoryview(data)
    deadline = time.monotonic() + timeout_s
    while view:
        try:
            n = sock.send(view)
            view = view[n:]
        except (BlockingIOError, InterruptedError):
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("peer does not read") from None
            sel = selectors.DefaultSelector()
            try:
                sel.register(sock, selectors.EVENT_WRITE)
                sel.select(min(left, 0.05))
            finally:
                sel.close()


def open_link(endpoint: str | Endpoint, *, key: str = "endpoint") -> ByteLink:
    """The transport for an endpoint string (``tcp:`` is a client; a server is ``tcpin:``)."""
    ep = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint, key=key)
    try:
        if ep.kind in ("udpin", "udpout"):
            return UdpLink(ep)
        if ep.kind == "tcp":
            return TcpClientLink(ep)
        return TcpServerLink(ep)
    except OSError as exc:
        raise ConfigError(f"{key} {ep} cannot be opened: {exc.strerror or exc}") from exc
