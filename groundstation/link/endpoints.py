"""Field-side endpoints of the relay: where vehicles, radios and mavlink-routers talk to the station.

Each endpoint registers its file objects with the relay's selector and hands received frames, with the peer they
came from, to ``on_frames``. A peer is one UDP source address, one TCP connection or the serial line. Endpoints
that talk to a fixed place (udpout, tcpout, serial) have a ``fixed_peer`` the station may send to before the
vehicle spoke; listening endpoints (udpin, tcpin) only answer peers that spoke.

UDP ports are bound without SO_REUSEADDR/SO_REUSEPORT, so no other program can bind the same port while the
station runs (Linux refuses a second UDP binder unless every binder asked for sharing).
"""

from __future__ import annotations

import errno
import os
import selectors
import socket
import termios
import time
import tty
from collections.abc import Callable

from groundstation.errors import LinkError
from groundstation.link.frames import Frame, FrameReader
from groundstation.link.urls import ConnectionUrl

MAX_PEERS = 256  # udpin: remember at most this many source addresses (a flood from many ports evicts unbound ones)
MAX_PENDING_BYTES = 65536  # a stream peer that cannot keep up loses what does not fit
RECONNECT_S = 1.0  # tcpout: retry a refused or dropped connection this often
_RECV_BYTES = 65536

OnFrames = Callable[["Endpoint", "Peer", list[Frame]], None]


class Peer:
    """One sender on an endpoint; ``send`` never blocks (a stream peer buffers what the kernel did not take)."""

    def __init__(self, name: str, write: Callable[[bytes], int], stream: bool) -> None:
        self.name = name
        self.reader = FrameReader()
        self.closed = False
        self.bound = False  # some vehicle talks through this peer (set by the relay)
        self._write, self._stream, self._pending = write, stream, bytearray()

    def send(self, data: bytes) -> None:
        if self.closed:
            return
        if not self._stream:
            try:
                self._write(data)
            except OSError:  # no listener yet (ECONNREFUSED) or a full buffer: MAVLink is lossy anyway
                pass
            return
        self._pending += data
        self.flush()

    def flush(self) -> None:
        """Write what a stream peer still owes (drops it all past ``MAX_PENDING_BYTES``)."""
        if not self._pending or self.closed:
            return
        try:
            written = self._write(bytes(self._pending))
        except BlockingIOError:
            written = 0
        except OSError:
            self.closed = True
            return
        del self._pending[:written]
        if len(self._pending) > MAX_PENDING_BYTES:
            self._pending.clear()


class Endpoint:
    """Base: a connection URL of the fleet, opened on the relay's selector."""

    fixed_peer: Peer | None = None

    def __init__(self, url: ConnectionUrl, selector: selectors.BaseSelector, on_frames: OnFrames) -> None:
        self.url, self._selector, self._on_frames = url, selector, on_frames
        self._files: list[socket.socket | int] = []

    def open(self) -> None:
        raise NotImplementedError

    def tick(self, now_s: float) -> None:
        """Periodic work on the relay thread (stream flushes, reconnects)."""
        if self.fixed_peer is not None:
            self.fixed_peer.flush()

    def close(self) -> None:
        for f in self._files:
            try:
                self._selector.unregister(f)
            except (KeyError, ValueError):
                pass
            if isinstance(f, int):
                os.close(f)
            else:
                f.close()
        self._files.clear()

    def _register(self, f: socket.socket | int, callback: Callable[[], None]) -> None:
        self._selector.register(f, selectors.EVENT_READ, callback)
        self._files.append(f)

    def _forget(self, f: socket.socket | int) -> None:
        self._files.remove(f)
        self._selector.unregister(f)
        if isinstance(f, int):
            os.close(f)
        else:
            f.close()


class UdpIn(Endpoint):
    """``udpin://ip:port``: bound exclusively; every source address is a peer."""

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.url.host, self.url.port))
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise LinkError(
                    f"UDP port {self.url.port} ({self.url.mavsdk_url}) is already in use by another program "
                    "(another ground station?); stop it or choose another port"
                ) from exc
            raise LinkError(f"cannot listen on {self.url.mavsdk_url}: {exc.strerror}") from exc
        sock.setblocking(False)
        self._sock, self._peers = sock, dict[tuple[str, int], Peer]()
        self._register(sock, self._readable)

    def _readable(self) -> None:
        for _ in range(64):
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # an ICMP error of an earlier send
            peer = self._peers.get(addr)
            if peer is None:
                if len(self._peers) >= MAX_PEERS:
                    self._peers = {a: p for a, p in self._peers.items() if p.bound}
                peer = self._peers[addr] = Peer(
                    f"udp {addr[0]}:{addr[1]}", lambda d, a=addr: self._sock.sendto(d, a), stream=False)
            self._on_frames(self, peer, peer.reader.datagram(data))


class UdpOut(Endpoint):
    """``udpout://host:port``: a connected UDP socket (the kernel drops datagrams from anywhere else)."""

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.connect((self.url.host, self.url.port))
        except OSError as exc:
            sock.close()
            raise LinkError(f"cannot open {self.url.mavsdk_url}: {exc.strerror or exc}") from exc
        sock.setblocking(False)
        self._sock = sock
        self.fixed_peer = Peer(f"udp {self.url.host}:{self.url.port}", sock.send, stream=False)
        self._register(sock, self._readable)

    def _readable(self) -> None:
        assert self.fixed_peer is not None
        for _ in range(64):
            try:
                data = self._sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ECONNREFUSED: nothing listens there (yet)
            self._on_frames(self, self.fixed_peer, self.fixed_peer.reader.datagram(data))


class TcpIn(Endpoint):
    """``tcpin://ip:port``: the station listens; every accepted connection is a peer."""

    def open(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT only: Linux never shares a listener
        try:
            server.bind((self.url.host, self.url.port))
            server.listen(8)
        except OSError as exc:
            server.close()
            raise LinkError(f"cannot listen on {self.url.mavsdk_url}: {exc.strerror}") from exc
        server.setblocking(False)
        self._server = server
        self._peers: list[Peer] = []
        self._register(server, self._accept)

    def _accept(self) -> None:
        try:
            conn, addr = self._server.accept()
        except OSError:
            return
        conn.setblocking(False)
        peer = Peer(f"tcp {addr[0]}:{addr[1]}", conn.send, stream=True)
        self._peers.append(peer)
        self._register(conn, lambda: self._readable(conn, peer))

    def _readable(self, conn: socket.socket, peer: Peer) -> None:
        try:
            data = conn.recv(_RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            peer.closed = True
            self._peers.remove(peer)
            self._forget(conn)
            return
        self._on_frames(self, peer, peer.reader.stream(data))

    def tick(self, now_s: float) -> None:
        for peer in self._peers:
            peer.flush()


class TcpOut(Endpoint):
    """``tcpout://host:port``: the station connects, and reconnects every ``RECONNECT_S`` while it cannot."""

    def open(self) -> None:
        self._sock: socket.socket | None = None
        self._next_try_s = 0.0
        self.tick(time.monotonic())

    def tick(self, now_s: float) -> None:
        if self._sock is not None:
            super().tick(now_s)
            return
        if now_s < self._next_try_s:
            return
        self._next_try_s = now_s + RECONNECT_S
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(0.2)  # loopback and a LAN answer at once; a dead host costs the relay 0.2 s per second
        try:
            sock.connect((self.url.host, self.url.port))
        except OSError:
            sock.close()
            return
        sock.setblocking(False)
        self._sock = sock
        self.fixed_peer = Peer(f"tcp {self.url.host}:{self.url.port}", sock.send, stream=True)
        self._register(sock, self._readable)

    def _readable(self) -> None:
        assert self._sock is not None and self.fixed_peer is not None
        try:
            data = self._sock.recv(_RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.fixed_peer.closed = True
            self._forget(self._sock)
            self._sock = None
            return
        self._on_frames(self, self.fixed_peer, self.fixed_peer.reader.stream(data))


class Serial(Endpoint):
    """``serial:///dev/ttyX:baud``: raw 8N1 at the given baud rate."""

    def open(self) -> None:
        try:
            fd = os.open(self.url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"cannot open {self.url.mavsdk_url}: {exc.strerror}") from exc
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.url.baud}")
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, AttributeError) as exc:
            os.close(fd)
            raise LinkError(f"cannot set up {self.url.mavsdk_url}: {exc}") from exc
        self._fd = fd
        self.fixed_peer = Peer(f"serial {self.url.device}", lambda d: os.write(fd, d), stream=True)
        self._register(fd, self._readable)

    def _readable(self) -> None:
        assert self.fixed_peer is not None
        try:
            data = os.read(self._fd, _RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: the other end (a pty's master, a USB radio) went away
            data = b""
        if not data:
            self.fixed_peer.closed = True
            self._forget(self._fd)
            return
        self._on_frames(self, self.fixed_peer, self.fixed_peer.reader.stream(data))


KINDS: dict[str, type[Endpoint]] = {"udpin": UdpIn, "udpout": UdpOut, "tcpin": TcpIn, "tcpout": TcpOut,
                                    "serial": Serial}
