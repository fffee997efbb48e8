"""Connection URLs: accept MAVSDK 4, legacy MAVSDK and pymavlink spellings; produce the MAVSDK 4 form.

Accepted (a listening host must be an IPv4 address; ``localhost`` is fine only for ``udpout``):

- ``udpin://127.0.0.1:14540`` and pymavlink's ``udpin:127.0.0.1:14540`` -> ``udpin://127.0.0.1:14540``
- ``udpin://:14540``, ``udp://:14540``, ``udp://0.0.0.0:14540`` -> ``udpin://0.0.0.0:14540``
- ``udpout://10.0.0.2:14580`` (or ``udpout:10.0.0.2:14580``) -> ``udpout://10.0.0.2:14580``
- ``tcpout://host:port``, ``serial:///dev/ttyUSB0:57600`` -> unchanged

``udp://`` is MAVSDK 3's (and pymavlink's ``udp:``) *listen* form, so it becomes ``udpin``.
"""

from __future__ import annotations

import errno
import ipaddress
import re
import socket
from dataclasses import dataclass

from groundstation.errors import LinkError

_URL = re.compile(r"^(?P<scheme>[a-z]+):(?://)?(?P<host>[^:/?]*):(?P<port>[^:/?]+)$")
_PASS_THROUGH = ("tcpout://", "tcpin://", "serial://", "serial_flowcontrol://")
_LISTEN_SCHEMES = {"udpin": "udpin", "udp": "udpin"}
_SEND_SCHEMES = {"udpout": "udpout"}


@dataclass(frozen=True)
class ConnectionUrl:
    """A validated connection: ``mavsdk_url`` for MAVSDK 4; ``listen_port`` set for ``udpin``."""

    mavsdk_url: str
    listen_host: str | None = None
    listen_port: int | None = None


def parse_connection(text: str) -> ConnectionUrl:
    """Translate a user-written connection string; raise LinkError saying what is wrong with it."""
    text = text.strip()
    if text.startswith(_PASS_THROUGH):
        return ConnectionUrl(text)
    match = _URL.match(text)
    if match is None:
        raise LinkError(
            f"invalid connection {text!r}: expected udpin://<ip>:<port>, udpin:<ip>:<port>, "
            "udpout://<host>:<port>, udp://:<port>, tcpout://<host>:<port> or serial://<device>:<baud>"
        )
    scheme, host, port_text = match["scheme"], match["host"], match["port"]
    if not (port_text.isascii() and port_text.isdigit()) or not 0 < int(port_text) < 65536:
        raise LinkError(f"invalid connection {text!r}: port {port_text!r} is not a number from 1 to 65535")
    port = int(port_text)
    if scheme in _LISTEN_SCHEMES:
        host = host or "0.0.0.0"
        if not _is_ipv4(host):
            raise LinkError(
                f"invalid connection {text!r}: a listening (udpin) connection needs a local IP address "
                f"such as 127.0.0.1 or 0.0.0.0, not {host!r}"
            )
        return ConnectionUrl(f"udpin://{host}:{port}", host, port)
    if scheme in _SEND_SCHEMES:
        if not host or host == "0.0.0.0":
            raise LinkError(
                f"invalid connection {text!r}: udpout needs the vehicle's address, e.g. 127.0.0.1"
            )
        return ConnectionUrl(f"udpout://{host}:{port}")
    raise LinkError(
        f"invalid connection {text!r}: unknown scheme {scheme!r} (use udpin, udpout, udp or tcpout)"
    )


def check_port_free(url: ConnectionUrl) -> None:
    """Refuse a udpin port another process already listens on.

    MAVSDK binds with SO_REUSEADDR, so a second ground station on the same port would silently steal the
    vehicle's traffic instead of failing; a plain bind (without SO_REUSEADDR) detects the owner.
    """
    if url.listen_port is None:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind((url.listen_host or "0.0.0.0", url.listen_port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise LinkError(
                    f"UDP port {url.listen_port} ({url.mavsdk_url}) is already in use by another program "
                    "(another ground station?); stop it or choose another port"
                ) from exc
            raise LinkError(f"cannot listen on {url.mavsdk_url}: {exc.strerror}") from exc


def _is_ipv4(host: str) -> bool:
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        return False
    return True
