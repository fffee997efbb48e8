"""The station's MAVLink relay: the only thing that talks to the field, so the link trusts only its vehicles.

MAVSDK 4.1 trusts any sender of a system id and answers it, binds its UDP ports with SO_REUSEADDR (a second
program can take them), cannot sign, and its Python binding exposes only system and component ids. So MAVSDK
talks to the relay over one private loopback UDP port per vehicle, and the relay, on its own thread:

- opens the fleet's field endpoints (``endpoints.py``), one per distinct connection (several vehicles may share
  one: a radio, mavlink-router);
- binds each vehicle's system id to the first peer (address and port, TCP connection, serial line) of the
  vehicle's own endpoint that sent a valid frame with it, and forwards only that peer's frames of that id to
  the vehicle's private port;
- rejects, counts and reports (``on_event``) for the whole flight: spoofers (a fleet id from another peer or
  another endpoint), strangers (ids not in the fleet) and, with a signing key, unsigned or badly signed frames;
- sends what MAVSDK sends for a vehicle only to that vehicle's peer, and drops anything MAVSDK addresses to
  another system; with a signing key it signs everything it sends (MAVLink 2 signing, ``frames.Signing``).

A thread rather than the asyncio loop: the station's watchdog halts the fleet through MAVSDK when the loop is
stuck, and that HOLD must still reach the vehicles.
"""

from __future__ import annotations

import collections
import selectors
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from groundstation.link.endpoints import KINDS, Endpoint, Peer
from groundstation.link.frames import Frame, FrameReader, Signing, decode
from groundstation.link.urls import ConnectionUrl

REPORT_S = 5.0  # a rejection goes on being reported this often (with counts) for as long as it goes on
TICK_S = 0.05  # stream flushes and reconnects at least this often
MAX_DATAGRAM_BYTES = 1400  # to MAVSDK: datagrams no larger than PX4's
_MAX_REPORT_KEYS = 1024  # rejection reports tracked one by one; beyond, a flood from many sources is summed up

OnRelayEvent = Callable[[str, str, int | None], None]  # (text, level, system_id), called on the relay thread


@dataclass(eq=False)
class _Route:
    """One vehicle: its endpoint, its bound peer and its private loopback socket to MAVSDK."""

    system_id: int
    endpoint: Endpoint
    private: socket.socket
    peer: Peer | None = None
    mavsdk_addr: tuple[str, int] | None = None
    reader: FrameReader = field(default_factory=FrameReader)
    decoder: mavlink.MAVLink = field(default_factory=lambda: mavlink.MAVLink(None))

    def to_mavsdk(self, frames: list[bytes]) -> None:
        if self.mavsdk_addr is None:
            return  # MAVSDK has not sent its first heartbeat to us yet
        chunks, chunk = [], b""
        for frame in frames:
            if len(chunk) + len(frame) > MAX_DATAGRAM_BYTES:
                chunks.append(chunk)
                chunk = b""
            chunk += frame
        for data in [*chunks, chunk] if chunk else chunks:
            try:
                self.private.sendto(data, self.mavsdk_addr)
            except OSError:  # MAVSDK's receive buffer is full: UDP semantics, the next update follows
                pass


class Relay:
    """Owns the field endpoints and one private loopback port per vehicle; ``open()`` starts the thread."""

    def __init__(
        self,
        connections: Mapping[int, ConnectionUrl],
        *,
        signing_key: bytes | None = None,
        on_event: OnRelayEvent | None = None,
    ) -> None:
        self._connections = dict(connections)
        self._signing = Signing(signing_key) if signing_key is not None else None
        self._on_event = on_event
        self._selector = selectors.DefaultSelector()
        self._endpoints: dict[str, Endpoint] = {}
        self._routes: dict[int, _Route] = {}
        self._reports: dict[tuple[str, int, str], int] = {}
        self._overflow = 0
        self.counters: collections.Counter[str] = collections.Counter()
        self.last_rejection: dict[int, str] = {}  # system id -> why its latest frame was refused
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread = threading.Thread(target=self._run, name="mavlink-relay", daemon=True)

    def open(self) -> None:
        """Open every endpoint and private port (LinkError naming the one that failed), then start relaying."""
        try:
            for system_id, url in self._connections.items():
                endpoint = self._endpoints.get(url.mavsdk_url)
                if endpoint is None:
                    endpoint = KINDS[url.kind](url, self._selector, self._from_field)
                    endpoint.open()
                    self._endpoints[url.mavsdk_url] = endpoint
                private = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                private.bind(("127.0.0.1", 0))
                private.setblocking(False)
                route = _Route(system_id, endpoint, private)
                self._routes[system_id] = route
                self._selector.register(private, selectors.EVENT_READ, lambda r=route: self._from_mavsdk(r))
            self._selector.register(self._wake_r, selectors.EVENT_READ, lambda: None)
        except BaseException:
            self.close()
            raise
        self._thread.start()

    def mavsdk_url(self, system_id: int) -> str:
        """Where MAVSDK reaches this vehicle: the relay's private port for it."""
        return f"udpout://127.0.0.1:{self._routes[system_id].private.getsockname()[1]}"

    def cpu_time_s(self) -> float:
        """CPU time the relay thread has used so far, seconds (0 before it started)."""
        if self._thread.ident is None or not self._thread.is_alive():
            return 0.0
        return time.clock_gettime(time.pthread_getcpuclockid(self._thread.ident))

    def close(self) -> None:
        """Stop the thread, close every socket and device."""
        self._stop.set()
        if self._thread.is_alive():
            self._wake_w.send(b"x")
            self._thread.join(timeout=5)
        for endpoint in self._endpoints.values():
            endpoint.close()
        for route in self._routes.values():
            route.private.close()
        self._endpoints.clear()
        self._routes.clear()
        self._selector.close()
        self._wake_r.close()
        self._wake_w.close()

    # -- relay thread -----------------------------------------------------------------------------------------

    def _run(self) -> None:
        next_tick_s = next_report_s = 0.0
        while not self._stop.is_set():
            for key, _ in self._selector.select(TICK_S):
                try:
                    key.data()
                except Exception as exc:  # noqa: BLE001 - a bug here must not cut every vehicle off: report it
                    self.counters["relay_errors"] += 1
                    if self.counters["relay_errors"] == 1:
                        self._event(f"relay error (reported once, relaying goes on): {exc!r}", "error", None)
            now_s = time.monotonic()
            if now_s >= next_tick_s:
                next_tick_s = now_s + TICK_S
                for endpoint in self._endpoints.values():
                    endpoint.tick(now_s)
            if now_s >= next_report_s:
                next_report_s = now_s + REPORT_S
                self._report_ongoing()

    def _from_field(self, endpoint: Endpoint, peer: Peer, frames: list[Frame]) -> None:
        """Frames from a field peer: forward each vehicle's own, reject the rest."""
        self.counters["field_reads"] += 1
        forward: dict[_Route, list[bytes]] = {}
        for frame in frames:
            route = self._routes.get(frame.system_id)
            if route is None:
                self._reject("stranger", frame.system_id, peer, endpoint, "not in the fleet")
            elif route.endpoint is not endpoint:
                self._reject("spoofer", frame.system_id, peer, endpoint,
                             f"vehicle {frame.system_id} is on {route.endpoint.url.mavsdk_url}")
            elif route.peer is not None and not route.peer.closed and route.peer is not peer:
                self._reject("spoofer", frame.system_id, peer, endpoint,
                             f"vehicle {frame.system_id} talks from {route.peer.name}")
            elif self._signing is not None and not self._signing.verify(frame):
                self._reject("unsigned", frame.system_id, peer, endpoint,
                             "unsigned or wrongly signed (is the signing key the same on both sides?)")
            else:
                if route.peer is not peer:
                    route.peer, peer.bound = peer, True
                    self._event(f"vehicle {frame.system_id} bound to {peer.name} on {endpoint.url.mavsdk_url}",
                                "info", frame.system_id)
                forward.setdefault(route, []).append(frame.data)
                self.counters["to_station"] += 1
        for route, data in forward.items():
            route.to_mavsdk(data)

    def _from_mavsdk(self, route: _Route) -> None:
        """What MAVSDK sends for one vehicle: only to that vehicle's peer, only messages for that vehicle."""
        for _ in range(64):
            try:
                data, addr = route.private.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if route.mavsdk_addr is None and addr[0] == "127.0.0.1":
                route.mavsdk_addr = addr
            if addr != route.mavsdk_addr:
                self.counters["not_mavsdk"] += 1
                continue
            peer = route.peer if route.peer is not None and not route.peer.closed else route.endpoint.fixed_peer
            if peer is None:
                self.counters["held"] += 1  # a listening endpoint: nowhere to send before the vehicle spoke
                continue
            out = []
            for frame in route.reader.datagram(data):
                msg = decode(route.decoder, frame)
                if msg is None or getattr(msg, "target_system", 0) not in (0, route.system_id):
                    self.counters["misaddressed"] += 1
                    continue
                out.append(self._signing.sign(msg) if self._signing is not None else frame.data)
            if out:
                peer.send(b"".join(out))
                self.counters["to_vehicles"] += len(out)

    def _reject(self, kind: str, system_id: int, peer: Peer, endpoint: Endpoint, why: str) -> None:
        self.counters[kind] += 1
        self.last_rejection[system_id] = f"{_WHAT[kind].rstrip(':')} from {peer.name}: {why}"
        key = (kind, system_id, peer.name)
        count = self._reports.get(key)
        if count is not None:
            self._reports[key] = count + 1
        elif len(self._reports) >= _MAX_REPORT_KEYS:
            self._overflow += 1
        else:
            self._reports[key] = 0
            level = "info" if kind == "stranger" else "warning"
            self._event(f"rejected {_WHAT[kind]} system {system_id} from {peer.name} on "
                        f"{endpoint.url.mavsdk_url}: {why}", level, system_id if kind != "stranger" else None)

    def _report_ongoing(self) -> None:
        for (kind, system_id, peer_name), count in self._reports.items():
            if count:
                self._event(f"still rejecting {_WHAT[kind]} system {system_id} from {peer_name}: {count} "
                            f"messages in the last {REPORT_S:g} s", "info" if kind == "stranger" else "warning",
                            system_id if kind != "stranger" else None)
                self._reports[(kind, system_id, peer_name)] = 0
        if self._overflow:
            self._event(f"rejected {self._overflow} more messages from too many senders to list", "warning", None)
            self._overflow = 0

    def _event(self, text: str, level: str, system_id: int | None) -> None:
        if self._on_event is not None:
            self._on_event(f"link: {text}", level, system_id)


_WHAT = {"stranger": "a stranger:", "spoofer": "a spoofer:", "unsigned": "unauthenticated"}
