"""Free loopback port blocks for tests (UDP, contiguous)."""

from __future__ import annotations

import random
import socket
import threading

_LOW, _HIGH = 20000, 32000  # below Linux's ephemeral range, so the OS will not hand these out meanwhile
_handed_out: set[int] = set()
_lock = threading.Lock()


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_udp_ports(n: int, attempts: int = 200) -> int:
    """First port of n contiguous UDP ports free on 127.0.0.1 (and not handed out before in this process)."""
    rng = random.SystemRandom()
    with _lock:
        for _ in range(attempts):
            base = rng.randrange(_LOW, _HIGH - n)
            block = range(base, base + n)
            if any(p in _handed_out for p in block) or not all(_udp_free(p) for p in block):
                continue
            _handed_out.update(block)
            return base
    raise OSError(f"no block of {n} free UDP ports found")


def free_port_blocks(n: int) -> tuple[int, int]:
    """(gcs_base_port, vehicle_base_port): two free blocks of n UDP ports each."""
    return free_udp_ports(n), free_udp_ports(n)
