"""Free loopback port blocks for tests (UDP, contiguous).

Drawn from 20000-32000 (below Linux's ephemeral range, so the OS does not hand them out meanwhile), or from the range
in ``SIM_STUB_PORTS`` ("LOW-HIGH"): processes that pick at once (test workers) give each its own range, since a
block checked free here may stay unbound for a while (a station binds the ground-side ports only when it connects)
and another process would find it free too.
"""

from __future__ import annotations

import os
import random
import socket
import threading

DEFAULT_RANGE = (20000, 32000)
RANGE_ENV = "SIM_STUB_PORTS"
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
    low, high = port_range()
    with _lock:
        for _ in range(attempts):
            base = rng.randrange(low, high - n)
            block = range(base, base + n)
            if any(p in _handed_out for p in block) or not all(_udp_free(p) for p in block):
                continue
            _handed_out.update(block)
            return base
    raise OSError(f"no block of {n} free UDP ports found")


def port_range() -> tuple[int, int]:
    """The (low, high) range ports are drawn from: ``SIM_STUB_PORTS`` ("LOW-HIGH") or the default."""
    text = os.environ.get(RANGE_ENV)
    if not text:
        return DEFAULT_RANGE
    low, _, high = text.partition("-")
    try:
        bounds = int(low), int(high)
    except ValueError:
        raise ValueError(f"{RANGE_ENV}={text!r}: expected LOW-HIGH, e.g. 20000-24000") from None
    if not 1024 <= bounds[0] < bounds[1] <= 65536:
        raise ValueError(f"{RANGE_ENV}={text!r}: expected 1024 <= LOW < HIGH <= 65536")
    return bounds


def free_port_blocks(n: int) -> tuple[int, int]:
    """(gcs_base_port, vehicle_base_port): two free blocks of n UDP ports each."""
    return free_udp_ports(n), free_udp_ports(n)
