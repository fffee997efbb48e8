"""A virtual-time asyncio event loop with an in-memory UDP network: code written for real time runs unchanged,
as fast as the CPU allows, and deterministically.

:class:`VirtualTimeLoop` is an ``asyncio.BaseEventLoop`` whose ``time()`` is a virtual clock. Its "selector"
never blocks: when no callback is ready, ``select(timeout)`` moves the clock forward by ``timeout`` (to the next
scheduled callback) and reports no I/O. So ``asyncio.sleep``, ``call_later``, ``wait_for`` and timeouts all work
in virtual seconds, and computation takes no virtual time at all (a tick never runs late).

There is no real I/O: the only transports are :meth:`VirtualTimeLoop.create_datagram_endpoint`'s in-memory
datagram endpoints, addressed like UDP sockets (``("127.0.0.1", port)``), delivered on the next loop iteration at
the same virtual instant. Executors (threads) are refused, and so are sockets, pipes, subprocesses and signals
(``BaseEventLoop`` raises NotImplementedError for them). A loop with nothing ready and nothing scheduled would
wait forever, and one whose callbacks spin at one instant would never move its clock: :class:`Deadlock` is raised
instead. Timers never run before they are due (asyncio runs them up to its clock resolution early).
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")
Address = tuple[str, int]


SPIN_LIMIT = 100_000  # loop iterations at one virtual instant before it counts as spinning (missions: < 100)


class Deadlock(RuntimeError):
    """The virtual clock can never move on: nothing is ready and nothing is scheduled (a real loop would block
    forever on I/O that cannot come), or callbacks keep scheduling each other at one instant (SPIN_LIMIT)."""


class _VirtualSelector(selectors.BaseSelector):
    """``select(timeout)`` advances the loop's virtual clock by ``timeout`` and returns no events."""

    def __init__(self, loop: VirtualTimeLoop) -> None:
        self._loop = loop
        self._spins = 0  # iterations since the clock last moved

    def select(self, timeout: float | None = None) -> list[Any]:
        if timeout is None:
            raise Deadlock("virtual-time loop: nothing ready, nothing scheduled (would block forever)")
        loop = self._loop
        now_s = loop._now_s
        if timeout > 0:
            loop._now_s += timeout
        # asyncio runs a timer up to its clock resolution before it is due; in real time the clock moves on
        # meanwhile, here it would not, and a coroutine re-arming a timeout for the remainder (deadline minus
        # now, below the resolution) would spin at one instant for ever: the clock moves to the due time
        head = loop._scheduled[0] if loop._scheduled else None
        if head is not None and loop._now_s < head.when() < loop._now_s + loop._clock_resolution:
            loop._now_s = head.when()
        if loop._now_s != now_s:
            self._spins = 0
        else:
            self._spins += 1
            if self._spins > SPIN_LIMIT:
                raise Deadlock(f"virtual-time loop: {SPIN_LIMIT} iterations at t = {now_s:.6f} s without the clock "
                               "moving (callbacks spinning at one instant)")  # fmt: skip
        return []

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        raise NotImplementedError("no real I/O in a virtual-time loop")

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        raise NotImplementedError("no real I/O in a virtual-time loop")

    def get_map(self) -> dict[Any, selectors.SelectorKey]:
        return {}

    def close(self) -> None:
        pass


class VirtualTimeLoop(asyncio.BaseEventLoop):
    """An asyncio loop on a virtual clock (seconds, from ``start_s``) with an in-memory datagram network."""

    def __init__(self, start_s: float = 0.0) -> None:
        super().__init__()
        self._now_s = float(start_s)
        self._selector = _VirtualSelector(self)
        self.network = VirtualNetwork(self)

    def time(self) -> float:
        """The virtual clock (seconds)."""
        return self._now_s

    def _process_events(self, event_list: list[Any]) -> None:
        pass

    def _write_to_self(self) -> None:
        pass  # only call_soon_threadsafe uses it; nothing waits in a real select here

    def run_in_executor(self, executor: Any, func: Callable[..., T], *args: Any) -> asyncio.Future[T]:
        raise RuntimeError("no executor threads in a virtual-time loop (lockstep mode)")

    def set_default_executor(self, executor: Any) -> None:
        raise RuntimeError("no executor threads in a virtual-time loop (lockstep mode)")

    async def create_datagram_endpoint(  # type: ignore[override]
        self,
        protocol_factory: Callable[[], asyncio.DatagramProtocol],
        local_addr: Address | None = None,
        remote_addr: Address | None = None,
        **_options: Any,
    ) -> tuple[asyncio.DatagramTransport, asyncio.DatagramProtocol]:
        """An in-memory datagram endpoint bound to ``local_addr`` (OSError EADDRINUSE when taken)."""
        protocol = protocol_factory()
        transport = self.network.bind(local_addr, remote_addr, protocol)
        protocol.connection_made(transport)
        return transport, protocol


class VirtualDatagramTransport(asyncio.DatagramTransport):
    """One bound in-memory endpoint; ``sendto`` hands the bytes to whoever is bound at the address."""

    def __init__(self, network: VirtualNetwork, local: Address, remote: Address | None,
                 protocol: asyncio.DatagramProtocol) -> None:  # fmt: skip
        super().__init__()
        self._network, self._local, self._remote, self._protocol = network, local, remote, protocol
        self._closing = False

    def sendto(self, data: bytes | bytearray | memoryview, addr: Address | None = None) -> None:
        if not self._closing:
            self._network.send(self._local, addr or self._remote, bytes(data))

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        if name == "sockname":
            return self._local
        if name == "peername":
            return self._remote
        return default

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        if not self._closing:
            self._closing = True
            self._network.unbind(self._local)
            self._network.loop.call_soon(self._protocol.connection_lost, None)

    def abort(self) -> None:
        self.close()

    def get_protocol(self) -> asyncio.BaseProtocol:
        return self._protocol

    def set_protocol(self, protocol: asyncio.BaseProtocol) -> None:
        self._protocol = protocol  # type: ignore[assignment]


class VirtualNetwork:
    """Datagram routing between the loop's endpoints by address; counts what was delivered and dropped."""

    def __init__(self, loop: VirtualTimeLoop) -> None:
        self.loop = loop
        self._endpoints: dict[Address, VirtualDatagramTransport] = {}
        self._next_port = 40000
        self.delivered = 0
        self.unrouted = 0  # sent to an address nobody is bound to (as UDP: silently lost)

    def bind(self, local: Address | None, remote: Address | None,
             protocol: asyncio.DatagramProtocol) -> VirtualDatagramTransport:  # fmt: skip
        if local is None or local[1] == 0:
            host = "127.0.0.1" if local is None else local[0]
            while (host, self._next_port) in self._endpoints:
                self._next_port += 1
            local = (host, self._next_port)
        local = (str(local[0]), int(local[1]))
        if local in self._endpoints:
            import errno

            raise OSError(errno.EADDRINUSE, f"virtual address {local[0]}:{local[1]} is already bound")
        transport = VirtualDatagramTransport(self, local, remote, protocol)
        self._endpoints[local] = transport
        return transport

    def unbind(self, local: Address) -> None:
        self._endpoints.pop(local, None)

    def send(self, src: Address, dst: Address | None, data: bytes) -> None:
        target = self._endpoints.get((str(dst[0]), int(dst[1]))) if dst is not None else None
        if target is None:
            self.unrouted += 1
            return
        self.delivered += 1
        self.loop.call_soon(target.get_protocol().datagram_received, data, src)  # type: ignore[attr-defined]


def run_virtual(main: Coroutine[Any, Any, T], *, start_s: float = 0.0) -> T:
    """Run ``main`` to completion on a fresh :class:`VirtualTimeLoop` (like ``asyncio.run``)."""
    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(start_s)) as runner:
        return runner.run(main)
