"""One link carrying every vehicle of the swarm, as a radio or mavlink-router delivers them to a ground station.

Kinds (``SwarmConfig.link``; ``udp`` is the default one-port-per-vehicle link of ``swarm.py``):

- ``udp-shared``: one UDP socket on 127.0.0.1:vehicle_base_port for all vehicles, sending to
  127.0.0.1:gcs_base_port until a ground station talks, then to whoever talked last (as PX4's UDP link);
- ``tcp-server``: listens on 127.0.0.1:vehicle_base_port (the station connects: ``tcpout://``);
- ``tcp-client``: connects to 127.0.0.1:gcs_base_port, retrying every 0.5 s (the station listens: ``tcpin://``);
- ``pty``: a pseudo-terminal pair; the station opens ``path`` (``serial://<path>:57600``).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import Callable

KINDS = ("udp", "udp-shared", "tcp-server", "tcp-client", "pty")
STREAM_KINDS = ("tcp-server", "tcp-client", "pty")
RECONNECT_S = 0.5

OnData = Callable[[bytes, object], None]  # (bytes, sender address or None)


class SharedLink:
    """Base: ``open`` starts it on the running loop, ``send`` never blocks, ``close`` releases everything."""

    path = ""  # where a ground station reaches it, for the ready line

    def __init__(self, gcs_port: int, vehicle_port: int, on_data: OnData) -> None:
        self._gcs_port, self._vehicle_port, self._on_data = gcs_port, vehicle_port, on_data

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, on_data: OnData) -> None:
        self.on_data = on_data

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.on_data(data, addr)


class UdpShared(SharedLink):
    async def open(self) -> None:
        self._remote = ("127.0.0.1", self._gcs_port)
        self._transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            lambda: _Datagrams(self._received), local_addr=("127.0.0.1", self._vehicle_port))
        self.path = f"udp 127.0.0.1:{self._vehicle_port} -> 127.0.0.1:{self._gcs_port}"

    def _received(self, data: bytes, addr: object) -> None:
        self._remote = addr  # type: ignore[assignment]
        self._on_data(data, addr)

    def send(self, data: bytes) -> None:
        self._transport.sendto(data, self._remote)

    def close(self) -> None:
        self._transport.close()


class _Stream(SharedLink):
    """Shared by the TCP kinds: the current connection's writer, a reader task per connection."""

    _writers: list[asyncio.StreamWriter]

    async def _read(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        try:
            while data := await reader.read(65536):
                self._on_data(data, None)
        except OSError:
            pass
        finally:
            self._writers.remove(writer)
            writer.close()

    def send(self, data: bytes) -> None:
        for writer in self._writers:
            if writer.transport.get_write_buffer_size() < 65536:  # a stalled reader loses data, as a radio does
                writer.write(data)

    def close(self) -> None:
        for writer in list(self._writers):
            writer.close()


class TcpServer(_Stream):
    async def open(self) -> None:
        self._writers = []
        self._server = await asyncio.start_server(self._read, "127.0.0.1", self._vehicle_port)
        self.path = f"tcp server 127.0.0.1:{self._vehicle_port}"

    def close(self) -> None:
        self._server.close()
        super().close()


class TcpClient(_Stream):
    async def open(self) -> None:
        self._writers = []
        self._task = asyncio.get_running_loop().create_task(self._connect())
        self.path = f"tcp client -> 127.0.0.1:{self._gcs_port}"

    async def _connect(self) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_connection("127.0.0.1", self._gcs_port)
            except OSError:
                await asyncio.sleep(RECONNECT_S)
                continue
            await self._read(reader, writer)

    def close(self) -> None:
        self._task.cancel()
        super().close()


class Pty(SharedLink):
    async def open(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline, before any byte goes through
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        asyncio.get_running_loop().add_reader(self._master, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self._master, 65536)
        except (BlockingIOError, OSError):
            return
        self._on_data(data, None)

    def send(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):  # a full pty buffer loses data, as a radio does
            os.write(self._master, data)

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self._master)
        os.close(self._master)
        os.close(self._slave)


def make(kind: str, gcs_port: int, vehicle_port: int, on_data: OnData) -> SharedLink:
    """The shared link of a kind other than ``udp``."""
    cls = {"udp-shared": UdpShared, "tcp-server": TcpServer, "tcp-client": TcpClient, "pty": Pty}[kind]
    return cls(gcs_port, vehicle_port, on_data)
